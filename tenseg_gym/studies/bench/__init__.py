"""``tenseg bench``: Monte Carlo benchmark of state estimators on tensegrity structures.

:mod:`.config` (scenarios, presets, the definition of every metric), :mod:`.run`
(simulation and scoring), :mod:`.report` (table, JSON, CSV, plots).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from rich.console import Console

from ...outputs import OutputPathError, check_output_file, check_output_folder
from ..backends import BackendError
from .config import (
    BUILTIN_ESTIMATORS,
    DEFAULT_SCENARIOS,
    REGIMES,
    SAMPLE_TIME,
    STRUCTURES,
    BenchConfig,
    Cell,
    Task,
    command_line,
    default_jobs,
    resolve_config,
)
from .report import observability_lines, render_table, write_csv, write_json, write_plots
from .run import aggregate, run_bench, run_task

__all__ = [
    "BUILTIN_ESTIMATORS",
    "DEFAULT_SCENARIOS",
    "REGIMES",
    "SAMPLE_TIME",
    "STRUCTURES",
    "BenchConfig",
    "Cell",
    "Task",
    "aggregate",
    "command_line",
    "default_jobs",
    "observability_lines",
    "render_table",
    "resolve_config",
    "run",
    "run_bench",
    "run_task",
    "write_csv",
    "write_json",
    "write_plots",
]


def run(args: argparse.Namespace) -> int:
    """``tenseg bench``: resolve the flags, run, print the table, write the outputs."""
    if args.noise is not None and not all(math.isfinite(v) and v > 0 for v in args.noise):
        print(
            f"tenseg bench: error: --noise levels must be finite numbers > 0, got {args.noise}",
            file=sys.stderr,
        )
        return 2
    if getattr(args, "address", None) is not None and getattr(args, "backend", "local") != "ray":
        print("tenseg bench: error: --address needs --backend ray", file=sys.stderr)
        return 2
    try:  # every output path is checked before any work, so no finished run is lost
        if args.json:
            check_output_file(args.json, "--json")
        if args.csv:
            check_output_file(args.csv, "--csv")
        if args.plot:
            check_output_folder(args.plot, "--plot")
    except OutputPathError as exc:
        print(f"tenseg bench: error: {exc}", file=sys.stderr)
        return 2
    config = resolve_config(args)
    try:
        data = run_bench(config, progress=not getattr(args, "no_progress", False))
    except BackendError as exc:
        print(f"tenseg bench: error: {exc}", file=sys.stderr)
        return 2
    data["config"]["command"] = command_line(args)
    data["config"]["cpus"] = os.cpu_count()
    complete = data["config"]["complete"]
    wide = bool(getattr(args, "wide", False))
    console = Console()
    if not console.is_terminal:
        console = Console(width=200 if wide else 100)
    if data["rows"]:
        console.print(render_table(data["rows"], data["config"], wide=wide))
        for line in observability_lines(data["rows"]):
            print(line)
    if not complete:
        print(
            f"tenseg bench: interrupted: {data['config']['finished_runs']} runs had finished; "
            'writing them (marked "complete": false)',
            file=sys.stderr,
        )
    if args.json:
        write_json(Path(args.json), data)
        print(f"wrote {args.json}")
    if args.csv:
        write_csv(Path(args.csv), data["rows"])
        print(f"wrote {args.csv}")
    if args.plot:
        paths = write_plots(Path(args.plot), data)
        print(f"wrote {len(paths)} plots to {args.plot}")
    return 0 if complete else 130
