"""The README's `tenseg bench` table from a bench JSON: one row per (structure, sensor,
regime), the estimators' node-position RMSE side by side.

    tenseg bench --json out/bench/bench.json
    python benchmarks/bench_markdown.py out/bench/bench.json [--estimators NAMES]

Columns: each estimator's RMSE of node positions relative to the centre of mass (mm), the
PCRB of the same (mm; ``inf`` where the orientation is unobservable), the EKF's and the
UKF's efficiency (``tenseg_gym.studies.bench.report.efficiency_text``: of the state, or
``*`` of the shape) and the EKF's ANEES with its 95 % band and in-band fraction in the
sense the sensor makes meaningful (``anees_sense``): in world coordinates where the
sensor sees the pose, of the shape (marked ``s``) where it does not.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from tenseg_gym.studies.bench.report import compact_ratio, efficiency_text


def _anees_text(row: dict | None) -> str:
    """ANEES (band) in-band fraction, in the row's meaningful sense."""
    if row is None:
        return "-"
    shape = row.get("anees_sense") == "shape" or row.get("anees") is None
    prefix, mark = ("shape_", " s") if shape else ("", "")
    value, band = row.get(f"{prefix}anees"), row.get(f"{prefix}anees_band")
    inside = row.get(f"{prefix}anees_inside_fraction")
    if value is None or band is None:
        return "-"
    text = f"{compact_ratio(value)}{mark} ({compact_ratio(band[0])}-{compact_ratio(band[1])})"
    return text + ("" if inside is None else f", {100 * inside:.0f} %")


def _mm(value: float | None) -> str:
    if value is None:
        return "inf"
    return f"{value:.4g}" if value >= 1000 else f"{value:.2f}"


def markdown_table(rows: list[dict], estimators: list[str]) -> str:
    """The table as markdown text (one line per (structure, sensor, regime), in the JSON's
    order)."""
    cells: dict[tuple, dict[str, dict]] = {}
    for row in rows:
        key = (row["structure"], row["sensor"], row["regime"], row["noise_m"])
        cells.setdefault(key, {})[row["estimator"]] = row
    noises = {key[3] for key in cells}
    head = ["structure", "sensor", "regime"] + (["noise m"] if len(noises) > 1 else [])
    head += estimators + ["PCRB", "EKF eff", "UKF eff", "EKF ANEES (95% band), in band"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (structure, sensor, regime, noise), by_name in cells.items():
        first = next(iter(by_name.values()))
        values = [structure, sensor, regime] + ([f"{noise:g}"] if len(noises) > 1 else [])
        for name in estimators:
            row = by_name.get(name)
            values.append("-" if row is None or row["error"] else _mm(row["rmse_position_mm"]))
        values.append(_mm(first["rmse_position_bound_mm"]))
        for name in ("ekf", "ukf"):
            row = by_name.get(name)
            values.append("-" if row is None else efficiency_text(row).replace(" ±", " ± "))
        values.append(_anees_text(by_name.get("ekf")))
        lines.append("| " + " | ".join(values) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("json", type=Path, help="a `tenseg bench --json` file")
    parser.add_argument(
        "--estimators", default="luenberger,kalman,ekf,ukf", help="columns, comma-separated"
    )
    args = parser.parse_args(argv)
    try:
        data = json.loads(args.json.read_text())
        rows = data["rows"]
    except (OSError, ValueError, KeyError) as error:
        print(f"error: {args.json} is not a tenseg bench JSON ({error})", file=sys.stderr)
        return 2
    print(markdown_table(rows, [name for name in args.estimators.split(",") if name]))
    config = data.get("config", {})
    print(f"\n(command: {config.get('command', '?')}; {config.get('elapsed_s', '?')} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
