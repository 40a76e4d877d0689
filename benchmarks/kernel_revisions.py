"""The compiled step of one revision's kernel against another's, side by side in one
process: ``TensegrityModel.step_batch``'s kernel (``kernel.step_batch``) at B = 1 (a lone
system: a single env, ``simulate``, an EKF's f) and at B = 256 on one thread (the native
vector env spreads the same lane groups over threads, ``step_batch_parallel``); with
``--ekf``, the single env's EKF prediction instead: ``kernel.sampled_step_jacobian``, one
control step's f(x, u) and its Jacobian F of one estimate (revisions since ground
contact, whose signature it has); with ``--draws``, the envs' noise draws instead:
``philox.py``'s batched normals (``_scaled_normals_serial`` and ``_parallel``) for 256
copies x each env's node forces of one control step (substeps x nodes x axes numbers a
copy), and on one thread its readings' noise (the sensor's p numbers a copy, each with its
own scale), in ns per normal.

    python benchmarks/kernel_revisions.py [--rev acfecdd] [--rev HEAD] [--rev worktree]
                                          [--rounds 7] [--env X-v0 --env Icosahedron-v0]
                                          [--ekf | --draws] [--json FILE]

Each revision's ``tenseg_gym/physics/kernel.py`` (``philox.py`` with ``--draws``; ``git
show REV:...``; ``worktree``: the file as it is on disk) is loaded as its own module,
compiled in this process (no disk cache, so nothing from another revision is reused),
and called with the current model's arrays (an older kernel without ground contact gets
the arguments it takes, on the free-structure IDs only). Every round times each case
with every revision in turn (interleaved), ``3000 / B`` calls of one control step
(``frame_skip`` substeps of RK4; 20 draws with ``--draws``) each; the report gives
microseconds per copy-step (ns per normal with ``--draws``), min and median over the
rounds, and each revision's median over the first one's (timed by
``timing.interleaved_rounds``). The JSON names each revision's code: its commit (for
``worktree``, HEAD's, and whether the timed file differs from it) and the timed
source's sha256. Older kernels get the leading arguments their ``step_batch`` takes
(this works while the signatures share that prefix and ``MemberLaw`` keeps the fields
they read, as at acfecdd). Compiling takes about a minute per revision. The machine is
shared: read the ratios, and rerun.
"""

from __future__ import annotations

import argparse
import datetime
import hashlib
import importlib.util
import inspect
import os
import statistics
import subprocess
import tempfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import timing

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs
from tenseg_gym.envs.registration import ENV_IDS, ROLL_ENV_IDS
from tenseg_gym.physics import kernel, philox

REPO = Path(__file__).resolve().parents[1]
KERNEL = "tenseg_gym/physics/kernel.py"
PHILOX = "tenseg_gym/physics/philox.py"
#: the batch of --draws (the native vector env's 256 copies)
DRAW_COPIES = 256


def _source(rev: str, file: str = KERNEL) -> str:
    """The text of ``file`` at revision ``rev`` (``worktree``: as it is on disk)."""
    if rev == "worktree":
        return (REPO / file).read_text()
    try:
        return subprocess.run(
            ["git", "-C", str(REPO), "show", f"{rev}:{file}"],
            check=True, capture_output=True, text=True,
        ).stdout  # fmt: skip
    except subprocess.CalledProcessError as error:
        message = f"kernel_revisions: no {file} at {rev!r}: {error.stderr.strip()}"
        raise SystemExit(message) from None


def _load(rev: str, source: str, folder: Path, file: str = KERNEL, needs: str = "step_batch"):
    """The module of ``file`` at revision ``rev`` from its ``source``, compiled without the
    disk cache; a clear exit if it has no ``needs`` to time."""
    path = folder / f"{Path(file).stem}_{len(list(folder.iterdir()))}.py"
    # a kernel that draws node forces imports the package's philox (these modes time no
    # draws; --draws loads each revision's philox.py itself)
    source = source.replace("from .philox import", "from tenseg_gym.physics.philox import")
    path.write_text(source.replace("cache=True", "cache=False"))
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, needs):
        raise SystemExit(f"kernel_revisions: {file} at {rev!r} has no {needs} to time")
    return module


def _git(*arguments: str) -> str:
    return subprocess.run(
        ["git", "-C", str(REPO), *arguments], check=True, capture_output=True, text=True
    ).stdout.strip()


def _provenance(rev: str, source: str, file: str = KERNEL) -> dict[str, object]:
    """What code a revision's figures come from: its full commit hash (for ``worktree``,
    HEAD's, and whether ``file`` differs from it), and the sha256 of the timed source."""
    digest = hashlib.sha256(source.encode()).hexdigest()
    try:
        if rev == "worktree":
            head = _git("rev-parse", "--verify", "HEAD^{commit}")
            changed = bool(_git("status", "--porcelain", "--", file))
            return {"commit": head, "file_changed_since_commit": changed, "sha256": digest}
        return {"commit": _git("rev-parse", "--verify", f"{rev}^{{commit}}"), "sha256": digest}
    except (subprocess.CalledProcessError, FileNotFoundError) as error:
        raise SystemExit(f"kernel_revisions: cannot read the commit of {rev!r}: {error}") from None


def _cases(env_ids: list[str]) -> list[tuple[str, int, tuple, bool]]:
    """(env, B, step_batch arguments, has ground) per env and batch size."""
    cases = []
    for env_id in env_ids:
        env = gym.make(f"TensegGym/{env_id}")
        env.reset(seed=0)
        task = env.unwrapped.task
        model = task.model
        steps, dt = task.frame_skip, task.dt / task.frame_skip
        rest0 = model.rest_lengths(np.zeros(model.n_controls))
        for batch in (1, 256):
            r = np.ascontiguousarray(np.repeat(task.r_eq[None], batch, axis=0))
            states = np.zeros((batch, model.n_nodes, model.dim + 1))
            if model.contact is not None:
                states[:] = model.initial_contact_state(task.r_eq)
            arguments = (
                r, np.zeros_like(r), steps, dt, kernel.RK4, model.law,
                np.ascontiguousarray(np.repeat(rest0[None], batch, axis=0)), model.inv_mass,
                np.zeros((batch, steps, model.n_nodes, model.dim)), model.gravity,
                model.contact, states,
            )  # fmt: skip
            cases.append((env_id, batch, arguments, model.contact is not None))
        env.close()
    return cases


#: parameters of ``sampled_step_jacobian`` (the EKF's f and F of one estimate) since
#: ground contact (2026-12-15); an older signature is not timed with --ekf
EKF_PARAMETERS = 19


def _ekf_cases(env_ids: list[str]) -> list[tuple[str, str, tuple, bool]]:
    """(env, "ekf", sampled_step_jacobian arguments, has ground) per env: one control
    step's f(x, u) and F = df/dx at the reference state, as the single env's EKF calls it
    (``TensegritySystem.f_and_F``)."""
    cases = []
    for env_id in env_ids:
        env = gym.make(f"TensegGym/{env_id}", estimator="ekf")
        env.reset(seed=0)
        system = env.unwrapped.task.system
        model = system.model
        arguments = (
            system.reference_state.copy(), np.zeros(model.n_controls), system._rv_from_x,
            system._x_from_rv, system.substeps, system.physics_dt, system.method, model.law,
            model.rest_length, model.inv_mass, model.external_forces, model.gravity,
            model.contact, system._held_contact_state(), system.contact_state is None,
            model.actuated, system._work, np.empty(system.dim_x),
            np.empty((system.dim_x, system.dim_x)),
        )  # fmt: skip
        cases.append((env_id, "ekf", arguments, model.contact is not None))
        env.close()
    return cases


def _draw_cases(env_ids: list[str]) -> list[tuple[str, str, int, tuple, tuple]]:
    """(env, what, numbers a copy, arguments of the batched draw, paths) per env and
    purpose: DRAW_COPIES copies' node forces of one control step (as
    ``sensing.rollout.process_forces`` draws them: offset (1,), scale (1,); both paths)
    and their readings' noise (the env's sensor, cable lengths by default: offset 0 and
    the sensor's scale (p,), as ``task.noisy_lengths_batch`` draws it, on one thread)."""
    cases = []
    for env_id in env_ids:
        env = gym.make(f"TensegGym/{env_id}")
        task = env.unwrapped.task
        size = task.frame_skip * task.model.n_nodes * task.model.dim
        readings, scale = task.dim_y, np.array(task.sensor_std, dtype=np.float64).reshape(-1)
        env.close()
        rng = np.random.default_rng(0)
        keys = np.stack([philox.draw_key(rng) for _ in range(DRAW_COPIES)])
        steps = np.zeros(DRAW_COPIES, dtype=np.int64)
        forces = (keys, steps, 0, np.zeros(1), np.ones(1), np.empty((DRAW_COPIES, size)))
        cases.append((env_id, "forces", size, forces, PATHS))
        scale = np.ascontiguousarray(np.broadcast_to(scale, (readings,)))
        noise = (keys, steps, 1, np.zeros(1), scale, np.empty((DRAW_COPIES, readings)))
        cases.append((env_id, "readings", readings, noise, PATHS[:1]))
    return cases


#: the batched draws timed: one thread, and over the threads
PATHS = ("_scaled_normals_serial", "_scaled_normals_parallel")


def _run_draws(args, revisions, sources, provenance, env_ids: list[str], folder) -> int:
    """--draws: load each revision's philox.py and time its batched draws."""
    modules = [
        _load(rev, text, Path(folder.name), PHILOX, "_scaled_normals_serial")
        for rev, text in zip(revisions, sources, strict=True)
    ]
    cases = _draw_cases(env_ids)
    timed, rows = [], []
    for env_id, what, size, arguments, paths in cases:
        for path in paths:
            for k, module in enumerate(modules):
                call = getattr(module, path, None)
                if call is None:
                    raise SystemExit(f"kernel_revisions: {revisions[k]} has no {path}")
                values = _copy(arguments, len(arguments))
                timed.append((lambda call=call, values=values: call(*values), 20))
                rows.append((env_id, what, size, path, k))
    seconds = timing.interleaved_rounds(timed, args.rounds)
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"ns per normal, {DRAW_COPIES} copies, {args.rounds} interleaved rounds, min / median;"
        f" {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, {stamp}; revisions "
        f"{', '.join(revisions)}"
    )
    report, first = [], {}
    cells: dict[tuple[str, str, int, str], list[str]] = {}
    for (env_id, what, size, path, k), values in zip(rows, seconds, strict=True):
        ns = [t / (DRAW_COPIES * size) * 1e9 for t in values]
        median = statistics.median(ns)
        cell = (env_id, what, size, path)
        first.setdefault(cell, median)
        ratio = median / first[cell]
        cells.setdefault(cell, []).append(
            f"{revisions[k]}: {min(ns):.2f} / {median:.2f} ({ratio:.2f}x)"
        )
        report.append(
            {"env": env_id, "draws": what, "numbers_per_copy": size, "path": path,
             "revision": revisions[k], **provenance[k], "min_ns": min(ns), "median_ns": median,
             "per_round_ns": ns}
        )  # fmt: skip
    for (env_id, what, size, path), texts in cells.items():
        label = "serial  " if path.endswith("serial") else "parallel"
        print(f"  {env_id:16s} {what:8s} {size:4d} {label} " + "   ".join(texts))
    if args.json is not None:
        outputs.write_json(
            args.json, {"date": stamp, "rounds": args.rounds, "timed": "draws", "cases": report}
        )
    return 0


def _copy(arguments: tuple, count: int) -> list:
    return [a.copy() if isinstance(a, np.ndarray) else a for a in arguments[:count]]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rev", action="append", help="git revision, or 'worktree' (repeat)")
    parser.add_argument("--env", action="append", help="env ID without TensegGym/ (repeat)")
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument(
        "--ekf", action="store_true",
        help="time the EKF's f and F of one estimate (sampled_step_jacobian) instead",
    )  # fmt: skip
    parser.add_argument(
        "--draws", action="store_true",
        help="time the noise draws (philox.py's batched normals) instead",
    )  # fmt: skip
    parser.add_argument("--json", type=Path, metavar="FILE", help="write the figures to FILE")
    args = parser.parse_args(argv)
    if args.ekf and args.draws:
        parser.error("--ekf and --draws time different things: give one")
    if args.json is not None:
        try:
            outputs.check_output_file(args.json, "--json")
        except outputs.OutputPathError as exc:
            parser.error(str(exc))
    if args.rounds < 1:
        parser.error("--rounds must be >= 1")
    revisions = args.rev or ["acfecdd", "worktree"]
    env_ids = list(dict.fromkeys(args.env or ["X-v0", "Icosahedron-v0"]))
    known = sorted(name.removeprefix("TensegGym/") for name in {**ENV_IDS, **ROLL_ENV_IDS})
    for env_id in env_ids:
        if env_id not in known:
            parser.error(f"--env {env_id!r} is not one of {', '.join(known)}")
    file = PHILOX if args.draws else KERNEL
    sources = [_source(rev, file) for rev in revisions]
    provenance = [
        _provenance(rev, text, file) for rev, text in zip(revisions, sources, strict=True)
    ]
    folder = tempfile.TemporaryDirectory()  # kept until the end: numba reads the sources
    try:
        run = _run_draws if args.draws else _run
        return run(args, revisions, sources, provenance, env_ids, folder)
    finally:
        folder.cleanup()


def _run(args, revisions, sources, provenance, env_ids: list[str], folder) -> int:
    """Load, compile and time the revisions (``main``'s body)."""
    loaded = zip(revisions, sources, strict=True)
    modules = [_load(rev, text, Path(folder.name)) for rev, text in loaded]
    name = "sampled_step_jacobian" if args.ekf else "step_batch"
    counts = []
    for rev, module in zip(revisions, modules, strict=True):
        function = getattr(module, name, None)
        count = -1 if function is None else len(inspect.signature(function.py_func).parameters)
        if args.ekf and count != EKF_PARAMETERS:
            raise SystemExit(f"kernel_revisions: {rev}'s {name} has another signature (--ekf)")
        counts.append(count)
    cases = _ekf_cases(env_ids) if args.ekf else _cases(env_ids)
    for env_id, _, _, ground in cases:
        for rev, count in zip(revisions, counts, strict=True):
            if ground and count < 12:
                raise SystemExit(f"kernel_revisions: {rev} has no ground contact ({env_id})")
    # each (case, revision) steps its own copy of the arrays through the warm-up call
    # (which compiles it, outside the timing) and every round; from rest at equilibrium
    # and without noise, the state stays there
    timed = []
    for _, batch, arguments, _ in cases:
        calls = 300 if batch == "ekf" else max(3, 3000 // batch)
        for module, count in zip(modules, counts, strict=True):
            values = _copy(arguments, count)
            call = getattr(module, name)
            timed.append((lambda call=call, values=values: call(*values), calls))
    seconds = timing.interleaved_rounds(timed, args.rounds)
    times: dict[tuple[str, int, int], list[float]] = {}
    index = 0
    for env_id, batch, _, _ in cases:
        for k in range(len(modules)):
            per = 1 if batch == "ekf" else batch
            times[(env_id, batch, k)] = [t / per * 1e6 for t in seconds[index]]
            index += 1
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"us per {'f and F of one estimate' if args.ekf else 'copy-step'}, {args.rounds} "
        f"interleaved rounds, min / median; {os.cpu_count()} "
        f"CPUs, load {os.getloadavg()[0]:.1f}, {stamp}; revisions {', '.join(revisions)}"
    )
    report = []
    for env_id, batch, _, _ in cases:
        first = statistics.median(times[(env_id, batch, 0)])
        cells = []
        for k, rev in enumerate(revisions):
            values = times[(env_id, batch, k)]
            median = statistics.median(values)
            cells.append(f"{rev}: {min(values):.2f} / {median:.2f} ({median / first:.2f}x)")
            report.append(
                {"env": env_id, "batch": batch, "revision": rev, **provenance[k],
                 "min_us": min(values),
                 "median_us": median, "per_round_us": values}
            )  # fmt: skip
        label = "EKF   " if batch == "ekf" else f"B={batch:<4d}"
        print(f"  {env_id:16s} {label} " + "   ".join(cells))
    if args.json is not None:
        outputs.write_json(
            args.json, {"date": stamp, "rounds": args.rounds, "timed": name, "cases": report}
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
