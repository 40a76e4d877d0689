"""Large structures: time and peak memory to load, build and step tower-K.

For each K a fresh Python process (so its peak RSS is its own) loads ``tower-K``
(3 (K+1) nodes, 9 K + 3 members; the library spec, form-found by the force-density
method), builds ``TensegrityModel(pairs="members")`` and steps 1000 RK4 steps of
dt = 1e-3 s from a perturbed rest state (``model.step_batch``, one copy). It prints:

* ``load s``: ``load_structure`` (parsing, validation, form finding);
* ``model s``: the model constructor;
* ``1st 1000 steps s``: the first ``step_batch`` call, numba's cache load included
  (what a user waits for); ``warm s``: the same 1000 steps again;
* ``total s``: import + load + model + first 1000 steps, wall time of the process;
* ``peak RSS MB``: ``ru_maxrss`` of the process at the end (imports included).

The goal (issue 16): tower-1000 in under 10 s and 1 GB. ``--maps K,...`` also times the
dense maps on first use (``model.N``, then ``linearize``), which are O(n^2) memory and
O(n^3) time, for the (smaller) sizes given. ``--baseline DIR`` runs the same child
process with another checkout of the project first on ``PYTHONPATH`` (e.g. the main
branch before this change), side by side in the same run, for K <= ``--baseline-max-k``
(a dense build of larger towers takes minutes and gigabytes).

    python benchmarks/large.py                      # K = 100, 300, 1000
    python benchmarks/large.py --ks 100,1000,2000 --maps 50,100 --json large.json
    python benchmarks/large.py --ks 100,200 --baseline /path/to/old/checkout
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

from tenseg_gym import outputs

ROOT = Path(__file__).resolve().parents[1]

CHILD = """
import json, resource, sys, time
start = time.perf_counter()
import numpy as np
import tenseg_gym as tg
k, maps = int(sys.argv[1]), sys.argv[2] == "1"
out = {"K": k, "package": tg.__file__}
t = time.perf_counter(); s = tg.load_structure(f"tower-{k}")
out["load_s"] = time.perf_counter() - t
out["nodes"], out["members"] = s.n_nodes, s.n_members
t = time.perf_counter(); m = tg.TensegrityModel(s, pairs="members")
out["model_s"] = time.perf_counter() - t
rng = np.random.default_rng(0)
r = np.ascontiguousarray(s.nodes[None] + 1e-3 * rng.standard_normal((1, s.n_nodes, 3)))
v = np.zeros_like(r)
t = time.perf_counter(); m.step_batch(r, v, None, 1e-3, substeps=1000)
out["first_steps_s"] = time.perf_counter() - t
out["total_s"] = time.perf_counter() - start
t = time.perf_counter(); m.step_batch(r, v, None, 1e-3, substeps=1000)
out["warm_steps_s"] = time.perf_counter() - t
out["finite"] = bool(np.isfinite(r).all())
out["rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
if maps:
    t = time.perf_counter(); m.N; out["N_s"] = time.perf_counter() - t
    t = time.perf_counter(); m.linearize(s.nodes); out["linearize_s"] = time.perf_counter() - t
    out["maps_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps(out))
"""


def run_child(k: int, maps: bool, checkout: Path, timeout: float) -> dict:
    """One size in a fresh process with ``checkout`` first on PYTHONPATH."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(checkout), str(ROOT)])}
    try:
        done = subprocess.run(
            [sys.executable, "-c", CHILD, str(k), "1" if maps else "0"],
            capture_output=True,
            text=True,
            env=env,
            cwd=checkout,  # python -c puts the working folder first on sys.path
            timeout=timeout,
        )
    except subprocess.TimeoutExpired:
        return {"K": k, "error": f"did not finish in {timeout:g} s"}
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["?"])[-1]
        return {"K": k, "error": f"exit {done.returncode}: {last[:200]}"}
    return json.loads(done.stdout.strip().splitlines()[-1])


def _row(label: str, res: dict) -> str:
    if "error" in res:
        return f"{label:>9} {res['K']:>6}  {res['error']}"
    return (
        f"{label:>9} {res['K']:>6} {res['nodes']:>6} {res['members']:>7} {res['load_s']:>7.2f} "
        f"{res['model_s']:>8.3f} {res['first_steps_s']:>9.2f} {res['warm_steps_s']:>7.2f} "
        f"{res['total_s']:>8.2f} {res['rss_mb']:>9.0f}"
    )


def _ints(text: str) -> list[int]:
    try:
        values = [int(v) for v in text.split(",") if v]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated whole numbers, got {text!r}"
        ) from None
    if not values or min(values) < 1:
        raise argparse.ArgumentTypeError(f"expected whole numbers >= 1, got {text!r}")
    return values


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--ks", type=_ints, default=[100, 300, 1000], help="tower sizes K")
    parser.add_argument("--maps", type=_ints, default=[], help="sizes K to time the maps at")
    parser.add_argument("--baseline", type=Path, help="another checkout, run side by side")
    parser.add_argument(
        "--baseline-max-k", type=int, default=300, help="largest K run with --baseline"
    )
    parser.add_argument("--timeout", type=float, default=600.0, help="seconds per child")
    parser.add_argument("--json", type=Path, help="write the numbers to this file")
    args = parser.parse_args(argv)
    if args.baseline is not None and not (args.baseline / "tenseg_gym").is_dir():
        parser.error(f"--baseline {args.baseline}: no tenseg_gym package there")
    if args.json is not None:
        try:
            outputs.check_output_file(args.json, "--json")
        except outputs.OutputPathError as exc:
            parser.error(str(exc))
    stamp = datetime.now(timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    print(f"tower-K, pairs='members', 1000 RK4 steps of 1e-3 s; {stamp}")
    print(f"python {platform.python_version()}, {platform.machine()}, {os.cpu_count()} CPUs")
    print(
        f"{'code':>9} {'K':>6} {'nodes':>6} {'members':>7} {'load s':>7} {'model s':>8} "
        f"{'1st 1000':>9} {'warm s':>7} {'total s':>8} {'peak RSS MB':>9}"
    )
    report: dict = {"date": stamp, "cpus": os.cpu_count(), "rows": [], "baseline": [], "maps": []}
    for k in args.ks:
        if args.baseline is not None and k <= args.baseline_max_k:
            old = run_child(k, False, args.baseline, args.timeout)
            report["baseline"].append(old)
            print(_row("baseline", old), flush=True)
        new = run_child(k, False, ROOT, args.timeout)
        report["rows"].append(new)
        print(_row("this", new), flush=True)
    for k in args.maps:
        res = run_child(k, True, ROOT, args.timeout)
        report["maps"].append(res)
        if "error" in res:
            print(f"maps tower-{k}: {res['error']}")
        else:
            print(
                f"maps tower-{k} (n_z = {3 * (res['nodes'] - 1)}): N {res['N_s']:.2f} s, "
                f"linearize {res['linearize_s']:.2f} s, peak RSS {res['maps_rss_mb']:.0f} MB"
            )
    goal = next((r for r in report["rows"] if r.get("K") == 1000 and "error" not in r), None)
    if goal is not None:
        met = goal["total_s"] < 10 and goal["rss_mb"] < 1024
        print(
            f"goal tower-1000 < 10 s and < 1 GB: {'met' if met else 'NOT met'} "
            f"({goal['total_s']:.2f} s, {goal['rss_mb']:.0f} MB)"
        )
    if args.json is not None:
        outputs.write_json(args.json, report, indent=2)
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
