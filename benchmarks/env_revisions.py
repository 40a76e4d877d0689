"""The native vector env's step at two revisions, interleaved in short bursts.

    python benchmarks/env_revisions.py [--rev 4e268f3] [--rev worktree]
                                       [--case X-v0 --case Icosahedron-v0]
                                       [--num-envs 256] [--bursts 40] [--steps 50]
                                       [--json FILE]

Each revision runs in its own worker process, from a git worktree of that revision in a
temporary folder (``worktree``: this checkout as it is on disk), with the revision's
package first on ``sys.path``. Both workers build ``gym.make_vec(ID, num_envs,
vectorization_mode="vector_entry_point")``, reset it with seed 0 and warm it up (50
steps; a new worktree compiles its kernels first, minutes), then take turns: one burst
of ``steps`` env steps (random actions drawn once, the same in both) in one, then one in
the other, the order swapped every burst. On a shared, noisy host a whole-run median
moves with the load by more than a change does (``benchmarks/envs.py`` times one
revision); bursts side by side see the same load, so the ratio of each burst pair is
what to read. Reported per case: each revision's median and fastest burst (us per
env-step) and the median (quartiles) of the per-pair ratio second / first revision.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from tenseg_gym import outputs

ROOT = Path(__file__).resolve().parent.parent

WORKER = r"""
import sys, time
import gymnasium as gym
import numpy as np
import tenseg_gym

env_id, num_envs = sys.argv[1], int(sys.argv[2])
envs = gym.make_vec(
    f"TensegGym/{env_id}", num_envs=num_envs, vectorization_mode="vector_entry_point"
)
envs.reset(seed=0)
rng = np.random.default_rng(0)
actions = [rng.uniform(-1, 1, envs.action_space.shape).astype(np.float32) for _ in range(50)]
for a in actions:
    envs.step(a)
print("ready", tenseg_gym.__file__, flush=True)
k = 0
for line in sys.stdin:
    steps = int(line)
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(actions[k % len(actions)])
        k += 1
    print((time.perf_counter() - start) / steps / num_envs * 1e6, flush=True)
"""


def _checkout(rev: str, folder: Path) -> Path:
    """The source tree of ``rev``: this checkout for ``worktree``, else a detached git
    worktree in ``folder``."""
    if rev == "worktree":
        return ROOT
    try:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(folder), rev],
            check=True, capture_output=True, text=True,
        )  # fmt: skip
    except subprocess.CalledProcessError as error:
        raise SystemExit(f"cannot check out {rev!r}: {error.stderr.strip()}") from None
    return folder


def _worker(tree: Path, env_id: str, num_envs: int) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WORKER, env_id, str(num_envs)],
        cwd=tree, env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    line = proc.stdout.readline()
    if not line.startswith("ready"):
        proc.kill()
        raise SystemExit(f"the worker of {tree} for {env_id} did not start (see its error above)")
    loaded = Path(line.split(maxsplit=1)[1].strip()).resolve()
    if tree.resolve() not in loaded.parents:
        proc.kill()
        raise SystemExit(f"the worker of {tree} imported tenseg_gym from {loaded}")
    return proc


def _burst(proc: subprocess.Popen, steps: int) -> float:
    proc.stdin.write(f"{steps}\n")
    proc.stdin.flush()
    line = proc.stdout.readline()
    if not line:
        raise SystemExit("a worker stopped (see its error above)")
    return float(line)


def measure(trees: dict[str, Path], env_id: str, num_envs: int, bursts: int, steps: int) -> dict:
    names = list(trees)
    procs = {name: _worker(trees[name], env_id, num_envs) for name in names}
    times: dict[str, list[float]] = {name: [] for name in names}
    try:
        for b in range(bursts):
            for name in names if b % 2 == 0 else names[::-1]:
                times[name].append(_burst(procs[name], steps))
    finally:
        for proc in procs.values():
            proc.stdin.close()
            proc.wait(timeout=60)
    first, second = names
    ratios = [s / f for f, s in zip(times[first], times[second], strict=True)]
    q1, _, q3 = statistics.quantiles(ratios, n=4)
    return {
        "case": env_id,
        "us_per_env_step": {
            name: {"median": statistics.median(t), "min": min(t), "bursts": t}
            for name, t in times.items()
        },
        "ratio_median": statistics.median(ratios),
        "ratio_quartiles": [q1, q3],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--rev", action="append", help="git revision or 'worktree' (twice)")
    parser.add_argument("--case", action="append", help="env ID without TensegGym/ (repeat)")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--bursts", type=int, default=40)
    parser.add_argument("--steps", type=int, default=50, help="env steps per burst")
    parser.add_argument("--json", help="write the results here (checked before the run)")
    args = parser.parse_args()
    revisions = args.rev or ["HEAD", "worktree"]
    if len(revisions) != 2 or revisions[0] == revisions[1]:
        parser.error("give two different revisions (--rev A --rev B)")
    if args.num_envs < 1 or args.bursts < 2 or args.steps < 1:
        parser.error("--num-envs and --steps must be >= 1 and --bursts >= 2")
    if args.json:
        outputs.check_output_file(args.json, "--json file")
    cases = args.case or ["X-v0", "Icosahedron-v0"]
    results = []
    with tempfile.TemporaryDirectory(prefix="env-revisions-") as scratch:
        trees = {}
        try:
            for i, rev in enumerate(revisions):
                trees[rev] = _checkout(rev, Path(scratch) / f"rev{i}")
            for env_id in cases:
                results.append(measure(trees, env_id, args.num_envs, args.bursts, args.steps))
        finally:
            for tree in trees.values():
                if tree != ROOT:
                    subprocess.run(
                        ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
                        capture_output=True,
                    )  # fmt: skip
    now = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    load = os.getloadavg()[0]
    print(
        f"native vector env, {args.num_envs} copies, {args.bursts} bursts of {args.steps} "
        f"steps a revision, interleaved; {os.cpu_count()} CPUs, load {load:.1f}, "
        f"{platform.machine()}, {now}"
    )
    first, second = revisions
    for result in results:
        t = result["us_per_env_step"]
        q1, q3 = result["ratio_quartiles"]
        print(
            f"  {result['case']:16s} {first}: {t[first]['median']:.2f} (fastest "
            f"{t[first]['min']:.2f}) us   {second}: {t[second]['median']:.2f} (fastest "
            f"{t[second]['min']:.2f}) us   {second} / {first}: {result['ratio_median']:.3f} "
            f"({q1:.3f}-{q3:.3f})"
        )
    if args.json:
        data = {"revisions": revisions, "date": now, "load": load, "results": results}
        outputs.write_json(args.json, data)


if __name__ == "__main__":
    main()
