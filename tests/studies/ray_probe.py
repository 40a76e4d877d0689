"""Runs under a local Ray of 2 CPUs started here, as the tests ask; prints JSON.

``python -m tests.studies.ray_probe map`` maps ``math.factorial`` over 0..19 with the
ray backend; ``python -m tests.studies.ray_probe cli ARGS...`` runs ``tenseg ARGS...``
(e.g. ``bench --quick --backend ray --json PATH``); ``python -m tests.studies.ray_probe
rl_results ARGS...`` runs ``benchmarks/rl_results.py ARGS... --backend ray``. Each way
the output says whether the backend used this Ray instance (and left it running)
instead of starting its own.
Ray runs in a child process of the tests, so the test process never forks after
``ray.init``.
"""

from __future__ import annotations

import json
import math
import os
import runpy
import sys
from pathlib import Path

os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # before Ray reads it

import ray  # noqa: E402

from tenseg_gym.cli import main  # noqa: E402
from tenseg_gym.studies.backends import open_backend  # noqa: E402


def run(argv: list[str]) -> dict:
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1")
    out: dict = {"cluster_cpus": ray.cluster_resources().get("CPU")}
    if argv[0] == "map":
        with open_backend("ray") as backend:
            out["results"] = sorted(backend.imap_unordered(math.factorial, list(range(20))))
    elif argv[0] == "rl_results":
        script = Path(__file__).resolve().parents[2] / "benchmarks" / "rl_results.py"
        runpy.run_path(str(script))["main"]([*argv[1:], "--backend", "ray"])
    else:
        out["code"] = main(argv[1:])
    out["ray_still_running"] = ray.is_initialized()
    ray.shutdown()
    return out


if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1:])))
