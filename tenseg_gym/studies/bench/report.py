"""``tenseg bench`` output: the terminal table, JSON, CSV and plots."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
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


def render_table(rows: Sequence[dict], config: dict):
    """A rich Table of the rows."""
    budget = config["budget"]
    title = (
        f"tenseg bench ({config['preset']}): M = {config['seeds']} seeds, T = {config['steps']} "
        f"steps, {budget['cells']} cells, {config.get('elapsed_s', '?')} s"
    )
    table = Table(title=title, show_lines=False)
    for name, justify in [
        ("structure", "left"),
        ("sensor", "left"),
        ("regime", "left"),
        ("noise", "right"),
        ("estimator", "left"),
        ("RMSE x", "right"),
        ("RMSE pos mm", "right"),
        ("RMSE tail", "right"),
        ("ANEES", "right"),
        ("band", "right"),
        ("in", "center"),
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
            _fmt(row["anees"], ".3g"),
            "-" if band is None else f"{band[0]:.2f}-{band[1]:.2f}",
            "-" if inside is None else ("yes" if inside else "no"),
            _fmt(nis, ".3g"),
            _fmt(row["diverged_fraction"], ".2f"),
            _fmt(row["slack_fraction"], ".2f"),
            _fmt(row["us_per_step"], ".0f"),
            _note(row["error"]),
        )
    return table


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


def write_plots(folder: Path, data: dict) -> list[Path]:
    """One PNG per scenario (error norm vs time, mean and 10-90% band) and rmse.png."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    estimators = data["config"]["estimators"]
    colours = {name: f"C{i}" for i, name in enumerate(estimators)}
    for label, curves in data["curves"].items():
        if not curves:
            continue
        fig = Figure(figsize=(6.4, 3.8))
        ax = fig.subplots()
        for name, (dt, runs) in curves.items():
            t = dt * np.arange(runs.shape[1])
            with np.errstate(all="ignore"):
                mean = np.nanmean(runs, axis=0)
                low, high = np.nanpercentile(runs, [10, 90], axis=0)
            ax.plot(t, mean, color=colours[name], label=name)
            ax.fill_between(t, low, high, color=colours[name], alpha=0.2, linewidth=0)
        ax.set_yscale("log")
        ax.set_xlabel("t, s")
        ax.set_ylabel("state estimation error norm")
        ax.set_title(label.replace("_", "  "))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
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
    ax.set_xticks(range(len(scenarios)), scenarios, fontsize=6)
    ax.set_yscale("log")
    ax.set_ylabel("node position RMSE, mm")
    ax.set_title("Estimator comparison (missing bar: not designable or all runs diverged)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = folder / "rmse.png"
    _save_figure(fig, path)
    written.append(path)
    return written
