"""The ``tenseg`` command: ``tenseg paper | ...``.

Each sub-command is a thin layer over a library function; bad arguments exit with
status 2 and a one-line message.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _paper(args: argparse.Namespace) -> int:
    from .paper import run_paper_study, write_paper_outputs

    study = run_paper_study(t_final=args.t_final, dt=args.dt)
    paths = write_paper_outputs(study, Path(args.out), Path(args.json) if args.json else None)
    slowest = max(v.real for v in study.closed_loop_eigenvalues)
    print("Paper Section VI (X tensegrity, Luenberger observer)")
    print(f"  open-loop eigenvalues: max real part {max(study.open_loop_eigenvalues.real):+.4f}")
    print(f"  closed-loop eigenvalues (A - L C): max real part {slowest:+.4f}")
    print(
        f"  |e(0)| = {study.error_norm[0]:.4f}, |e({study.t[-1]:g} s)| = {study.error_norm[-1]:.3e}"
    )
    for kind, path in paths.items():
        print(f"  wrote {kind}: {path}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tenseg", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    paper = commands.add_parser("paper", help="reproduce the paper's Section VI (Fig. 2)")
    paper.add_argument("--out", default="out/paper", help="output folder (default out/paper)")
    paper.add_argument("--json", default=None, help="JSON file (default OUT/paper.json)")
    paper.add_argument("--t-final", type=float, default=20.0, help="horizon in s (default 20)")
    paper.add_argument("--dt", type=float, default=0.01, help="output step in s (default 0.01)")
    paper.set_defaults(run=_paper)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    return args.run(args)


if __name__ == "__main__":
    sys.exit(main())
