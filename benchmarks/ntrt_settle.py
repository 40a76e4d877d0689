"""NTRT files settled by find_equilibrium (gravity off): residual and wall time per file.

Extracts the files from an NTRTsim git checkout (a bare git dir works: ``git archive``),
loads each with ``load_structure`` and times ``find_equilibrium`` (``pairs="members"``).
It prints per file: nodes, the start residual, the final residual, the accepted residual
(``residual_tolerance``: max(1e-8 N, 1e-12 max_k mu_k L_k)), the largest node move and
the seconds. Times are wall time on whatever else the machine is doing: compare runs
side by side, not with another day's numbers.

    python benchmarks/ntrt_settle.py                       # the four large robots
    python benchmarks/ntrt_settle.py --files resources/YamlStructures/Spider.yaml
    python benchmarks/ntrt_settle.py --repo /path/to/NTRTsim/.git
"""

from __future__ import annotations

import argparse
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import tenseg_gym as tg
from tenseg_gym.physics.equilibrium import force_residual, residual_tolerance

REPO = "/work/.mirror/NASA-Tensegrity-Robotics-Toolkit+NTRTsim/repo"
FILES = [
    "src/dev/ultra-spine/HorizontalSpine/TetrahedralSpine.yaml",
    "resources/YamlStructures/MountainGoat.yaml",
    "resources/YamlStructures/BigPuppy.yaml",
    "resources/YamlStructures/Centipede.yaml",
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repo", default=REPO, help=f"NTRTsim git dir (default {REPO})")
    parser.add_argument("--files", nargs="+", default=FILES, help="paths inside the repo")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        archive = subprocess.run(
            ["git", "-C", args.repo, "archive", "HEAD", "resources", "src/dev"],
            check=True,
            capture_output=True,
        ).stdout
        subprocess.run(["tar", "x", "-C", folder], input=archive, check=True)
        print(
            f"{'file':60s} {'nodes':>5s} {'start N':>9s} {'final N':>9s} {'accept N':>9s}"
            f" {'moved m':>8s} {'s':>6s}"
        )
        for name in args.files:
            structure = tg.load_structure(Path(folder) / name)
            model = tg.TensegrityModel(structure, pairs="members")
            start = time.perf_counter()
            r = tg.find_equilibrium(model)
            seconds = time.perf_counter() - start
            start_residual = force_residual(model, structure.nodes)
            accept = residual_tolerance(model, structure.nodes)
            moved = np.abs(r - structure.nodes).max()
            print(
                f"{name:60s} {structure.n_nodes:5d} {start_residual:9.2e}"
                f" {force_residual(model, r):9.2e} {accept:9.1e} {moved:8.3f} {seconds:6.1f}",
                flush=True,
            )


if __name__ == "__main__":
    main()
