"""``tenseg bench`` output: the terminal table, JSON, CSV and plots."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich.table import Table

from ... import outputs
from .config import ROW_FIELDS


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return "-"
    return format(value, spec)


def _note(error: str | None) -> str:
    """A short table note for a row's error (the JSON keeps the full text)."""
    if not error:
        return ""
    prefix = error.split(":")[0] + ": " if error[0].isdigit() else ""
    if "Riccati" in error or "detectable" in error:
        return prefix + "no stabilising Riccati gain (undetectable)"
    return error if len(error) <= 48 else error[:45] + "..."


def efficiency_text(row: dict) -> str:
    """The table's efficiency: ``efficiency`` (state bound / rmse), or where the state
    bound is infinite (orientation unobservable) ``efficiency_shape`` marked ``*``; with
    its Monte Carlo standard error when there is one."""
    for key, mark in (("efficiency", ""), ("efficiency_shape", "*")):
        value = row.get(key)
        if value is not None:
            se = row.get(f"{key}_se")
            return f"{value:.2f}{mark}" + ("" if se is None else f" ±{se:.2f}")
    return "-"


def render_table(rows: Sequence[dict], config: dict):
    """A rich Table of the rows."""
    budget = config["budget"]
    title = (
        f"tenseg bench ({config['preset']}): M = {config['seeds']} seeds, T = {config['steps']} "
        f"steps, {budget['cells']} cells, {config.get('elapsed_s', '?')} s"
    )
    caption = (
        "eff = PCRB / RMSE of x (1: at the limit) ± its Monte Carlo standard error; * = of "
        "the shape (pair distances and rates), where the orientation is unobservable and the "
        "bound of x infinite; ANEES (world) is shown only where the sensor sees the pose, "
        "ANEES shape (pair distances and rates) everywhere, 'in s' its fraction of steps in band"
    )
    table = Table(title=title, caption=caption, show_lines=False)
    for name, justify in [
        ("structure", "left"),
        ("sensor", "left"),
        ("regime", "left"),
        ("noise", "right"),
        ("estimator", "left"),
        ("RMSE x", "right"),
        ("RMSE pos mm", "right"),
        ("RMSE tail", "right"),
        ("eff", "right"),
        ("ANEES", "right"),
        ("band", "right"),
        ("in", "center"),
        ("ANEES shape", "right"),
        ("band s", "right"),
        ("in s", "center"),
        ("NIS/p", "right"),
        ("div", "right"),
        ("slack", "right"),
        ("us/step", "right"),
        ("note", "left"),
    ]:
        table.add_column(name, justify=justify)
    previous = None
    for row in rows:
        scenario = (row["structure"], row["sensor"], row["regime"], row["noise"])
        if previous is not None and scenario[:2] != previous[:2]:
            table.add_section()
        previous = scenario
        band = row["anees_band"]
        inside = row["anees_inside"]
        if row.get("anees_sense") == "shape":  # world ANEES means nothing: pose unobservable
            band = inside = None
        shape_band = row.get("shape_anees_band")
        shape_in = row.get("shape_anees_inside_fraction")
        nis = row["nis"] / row["nis_dof"] if row["nis"] is not None and row["nis_dof"] else None
        pos = row["rmse_position"] * 1e3 if row["rmse_position"] is not None else None
        table.add_row(
            row["structure"],
            row["sensor"],
            row["regime"],
            _fmt(row["noise"], "g"),
            row["estimator"],
            _fmt(row["rmse"], ".4f"),
            _fmt(pos, ".2f"),
            _fmt(row["rmse_tail"], ".4f"),
            efficiency_text(row),
            _fmt(row["anees"], ".3g") if band is not None or inside is not None else "-",
            "-" if band is None else f"{band[0]:.2f}-{band[1]:.2f}",
            "-" if inside is None else ("yes" if inside else "no"),
            _fmt(row.get("shape_anees"), ".3g"),
            "-" if shape_band is None else f"{shape_band[0]:.2f}-{shape_band[1]:.2f}",
            "-" if shape_in is None else f"{shape_in:.2f}",
            _fmt(nis, ".3g"),
            _fmt(row["diverged_fraction"], ".2f"),
            _fmt(row["slack_fraction"], ".2f"),
            _fmt(row["us_per_step"], ".0f"),
            _note(row["error"]),
        )
    return table


def observability_lines(rows: Sequence[dict]) -> list[str]:
    """One line per (structure, sensor): the rigid motions its readings cannot see."""
    seen: dict[tuple[str, str], str | None] = {}
    for row in rows:
        seen.setdefault((row["structure"], row["sensor"]), row.get("unobservable_motions"))
    lines = []
    for (structure, sensor), motions in seen.items():
        if motions is None:
            continue
        what = f"unobservable {motions}" if motions else "every rigid motion observable"
        sense = "shape ANEES" if motions else "world and shape ANEES"
        lines.append(f"observability {structure} / {sensor}: {what} ({sense})")
    return lines


def write_json(path: Path, data: dict) -> None:
    """``{"config", "rows"}`` as JSON, written atomically."""
    outputs.write_json(path, {"config": data["config"], "rows": data["rows"]})


def write_csv(path: Path, rows: Iterable[dict]) -> None:
    """One line per row; ``anees_band`` as two columns ``anees_band_low/high``; atomic."""
    fields = [f for f in ROW_FIELDS if f != "anees_band"]
    fields.insert(fields.index("anees") + 1, "anees_band_low")
    fields.insert(fields.index("anees_band_low") + 1, "anees_band_high")
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    for row in rows:
        flat = {k: row.get(k) for k in fields if k in row}
        band = row.get("anees_band")
        flat["anees_band_low"] = None if band is None else band[0]
        flat["anees_band_high"] = None if band is None else band[1]
        writer.writerow({k: "" if v is None else v for k, v in flat.items()})
    outputs.write_text(path, text.getvalue())


def _save_figure(fig, path: Path) -> None:
    """Save a figure as PNG atomically (dpi 110)."""
    with outputs.atomic_path(path) as temporary:
        fig.savefig(temporary, dpi=110, format="png")


def _rms_band(runs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RMS over runs (M, T+1) and the 10-90% band, NaN (failed steps) left out."""
    with np.errstate(all="ignore"):
        rms = np.sqrt(np.nanmean(runs**2, axis=0))
        low, high = np.nanpercentile(runs, [10, 90], axis=0)
    return rms, low, high


def write_plots(folder: Path, data: dict) -> list[Path]:
    """One PNG per scenario and rmse.png.

    Per scenario, against time: the state error norm ||x_hat - x|| (left) and the RMS
    shape error per node pair (right) of every estimator, RMS over the runs with the
    10-90% band of the runs, and under them the PCRB of the same quantity (dashed
    black; on the left only where the orientation is observable). rmse.png: node
    position RMSE per scenario and estimator, with the bound as a black bar.
    """
    from matplotlib.figure import Figure  # here: matplotlib loads in ~0.3 s, plots are rare

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    estimators = data["config"]["estimators"]
    colours = {name: f"C{i}" for i, name in enumerate(estimators)}
    for label, curves in data["curves"].items():
        if not curves.get("state"):
            continue
        fig = Figure(figsize=(10.5, 3.8))
        axes = fig.subplots(1, 2)
        for ax, kind, ylabel in (
            (axes[0], "state", "state error norm (x units)"),
            (axes[1], "shape", "shape error per pair (m, m/s)"),
        ):
            steps = 0
            for name, runs in curves[kind].items():
                t = curves["dt"] * np.arange(runs.shape[1])
                steps = runs.shape[1]
                rms, low, high = _rms_band(runs)
                ax.plot(t, rms, color=colours[name], label=name)
                ax.fill_between(t, low, high, color=colours[name], alpha=0.2, linewidth=0)
            bound = curves.get(f"bound_{kind}")
            if bound is not None:
                t = curves["dt"] * np.arange(bound.size)
                ax.plot(t, bound, color="black", linestyle="--", label="PCRB")
            elif kind == "state" and steps:
                ax.text(
                    0.5, 0.04, "PCRB infinite: orientation unobservable",
                    transform=ax.transAxes, ha="center", fontsize=8,
                )  # fmt: skip
            ax.set_yscale("log")
            ax.set_xlabel("t, s")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.suptitle(label.replace("_", "  ") + "  (lines: RMS over runs; band: 10-90%)")
        fig.tight_layout()
        path = folder / f"error_{label}.png"
        _save_figure(fig, path)
        written.append(path)
    rows = data["rows"]
    scenarios = []
    for row in rows:
        key = f"{row['structure']}\n{row['sensor']}\n{row['regime']}"
        if len(data["config"]["noise"]) > 1:
            key += f"\n{row['noise']:g}"
        if key not in scenarios:
            scenarios.append(key)
    fig = Figure(figsize=(max(6.0, 0.55 * len(scenarios) * len(estimators) / 2), 4.2))
    ax = fig.subplots()
    width = 0.8 / max(len(estimators), 1)
    index = {key: i for i, key in enumerate(scenarios)}
    for j, name in enumerate(estimators):
        xs, hs = [], []
        for row in rows:
            if row["estimator"] != name or row["rmse_position"] is None:
                continue
            key = f"{row['structure']}\n{row['sensor']}\n{row['regime']}"
            if len(data["config"]["noise"]) > 1:
                key += f"\n{row['noise']:g}"
            xs.append(index[key] + (j - (len(estimators) - 1) / 2) * width)
            hs.append(row["rmse_position"] * 1e3)
        ax.bar(xs, hs, width=width, color=colours[name], label=name)
    bounds: dict[str, float] = {}
    # the bound over the most runs (a row's bound covers that estimator's non-diverged runs)
    for row in sorted(rows, key=lambda r: r["diverged_fraction"] or 0.0):
        if row["rmse_position_bound"] is None:
            continue
        key = f"{row['structure']}\n{row['sensor']}\n{row['regime']}"
        if len(data["config"]["noise"]) > 1:
            key += f"\n{row['noise']:g}"
        bounds.setdefault(key, row["rmse_position_bound"] * 1e3)
    for key, value in bounds.items():
        ax.hlines(value, index[key] - 0.45, index[key] + 0.45, color="black", linewidth=1.5)
    if bounds:
        ax.plot([], [], color="black", linewidth=1.5, label="PCRB")
    ax.set_xticks(range(len(scenarios)), scenarios, fontsize=6)
    ax.set_yscale("log")
    ax.set_ylabel("node position RMSE, mm")
    ax.set_title(
        "Estimator comparison (missing bar: not designable or all runs diverged; no black "
        "bar: bound infinite)",
        fontsize=9,
    )
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = folder / "rmse.png"
    _save_figure(fig, path)
    written.append(path)
    return written
