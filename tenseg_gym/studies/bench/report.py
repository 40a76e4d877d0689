"""``tenseg bench`` output: the terminal table, JSON, CSV and plots."""

from __future__ import annotations

import csv
import io
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rich import box
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from ... import outputs
from .config import ANEES_INSIDE_RULE, ROW_FIELDS, SAMPLE_TIME


def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return "-"
    return format(value, spec)


def _note(error: str | None, limit: int = 48) -> str:
    """A table note for a row's error, at most ``limit`` characters (the JSON keeps the
    full text)."""
    if not error:
        return ""
    prefix = error.split(":")[0] + ": " if error[0].isdigit() else ""
    if "Riccati" in error or "detectable" in error:
        return prefix + "no stabilising Riccati gain (undetectable)"
    return error if len(error) <= limit else error[: limit - 3] + "..."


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


#: the table's columns: (key, header with unit, justify, wide only); numeric columns
#: (right-justified) never wrap, so rich narrows the label columns instead
COLUMNS: tuple[tuple[str, str, str, bool], ...] = (
    ("scenario", "structure\nsensor", "left", False),
    ("regime", "regime", "left", False),
    ("noise", "noise\nm", "right", True),  # else in the title (one level) or shown (more)
    ("estimator", "estimator", "left", False),
    ("rmse", "RMSE x\nm, m/s", "right", True),
    ("position", "RMSE pos\nmm", "right", False),
    ("world", "RMSE world\nmm", "right", True),
    ("tail", "RMSE tail\nm, m/s", "right", True),
    ("efficiency", "eff\nratio", "right", False),
    ("anees", "ANEES\nratio", "right", False),
    ("band", "95% band\nratio", "right", False),
    ("inside", "in band\nfrac", "right", False),
    ("shape_anees", "ANEES s\nratio", "right", True),
    ("shape_band", "band s\nratio", "right", True),
    ("shape_inside", "in band s\nfrac", "right", True),
    ("smoothed", "RMSE RTS\nm, m/s", "right", True),
    ("nis", "NIS/p\nratio", "right", True),
    ("diverged", "div\nfrac", "right", False),
    ("slack", "slack\nfrac", "right", True),
    ("us", "time\nµs/step", "right", False),
    ("note", "note", "left", True),
)


def compact_ratio(value: float | None) -> str:
    """A ratio in at most 5 characters: 3 significant digits below 1000, else 8e+06."""
    if value is None:
        return "-"
    return format(value, ".3g") if abs(value) < 999.5 else format(value, ".0e")


LEGEND = (
    "RMSE pos: node positions relative to the centre of mass, mm. eff: PCRB / RMSE of "
    "the state x (1 = at the bound) ± its Monte Carlo standard error; * = of the shape "
    "(node-pair distances and rates), where the orientation is unobservable. ANEES: mean "
    "over steps of the runs' average NEES (consistent: about dim x); 95% band: of one "
    "step's ANEES (chi-square, dim x, M runs); in band: fraction of steps whose ANEES "
    "lies in that band (a consistent filter: ~0.95; 'low' marks < {rule:g}); world ANEES "
    "means something only where the sensor sees the pose (see the observability lines; "
    "--wide adds the shape ANEES, meaningful everywhere). div: "
    "fraction of runs that diverged. us/step: estimator update + predict, µs, compiled "
    "kernels warmed first. --json/--csv hold every metric."
)
WIDE_LEGEND = (
    " RMSE x, RMSE tail (second half of the run): minimal state x = [z, z_dot], m and m/s. "
    "NIS/p: mean NIS over its degrees of freedom (consistent: 1). slack: fraction of "
    "steps with a slack cable. ANEES s, band s, in band s: the same for the shape NEES "
    "(node-pair distances and rates: rigid-motion invariant). RMSE RTS: of x, the "
    "fixed-interval RTS smoother (--smooth; EKF and UKF)."
)


def _band_text(band: Sequence[float] | None) -> str:
    return "-" if band is None else f"{compact_ratio(band[0])}-{compact_ratio(band[1])}"


def _inside_text(row: dict) -> str:
    """The in-band fraction of the steps, marked 'low' when it misses the rule."""
    fraction = row.get("anees_inside_fraction")
    if fraction is None:
        return "-"
    return f"{fraction:.2f}" + ("" if row.get("anees_inside") else " low")


def table_title(config: dict) -> str:
    """The table's title: the preset (named only when it ran unchanged), M, T, cells,
    the noise level when there is one, and the elapsed time."""
    budget = config["budget"]
    noise = config.get("noise_m") or []
    parts = [
        f"tenseg bench ({config['preset']})",
        f"M = {config['seeds']} runs",
        f"T = {config['steps']} steps",
        f"{budget['cells']} cells",
    ]
    if len(noise) == 1:
        parts.append(f"noise {noise[0]:g} m")
    parts.append(f"{config.get('elapsed_s', '?')} s")
    return ", ".join(parts)


def _cells(row: dict, note: str) -> dict[str, str]:
    nis = row["nis"] / row["nis_dof"] if row["nis"] is not None and row["nis_dof"] else None
    return {
        "scenario": f"{row['structure']} {row['sensor']}",
        "regime": row["regime"],
        "noise": _fmt(row["noise_m"], "g"),
        "estimator": row["estimator"],
        "rmse": _fmt(row["rmse"], ".4f"),
        "position": _fmt(row["rmse_position_mm"], ".2f"),
        "world": _fmt(row.get("rmse_world_position_mm"), ".2f"),
        "tail": _fmt(row["rmse_tail"], ".4f"),
        "efficiency": efficiency_text(row),
        "anees": compact_ratio(row["anees"]),
        "band": _band_text(row["anees_band"]),
        "inside": _inside_text(row),
        "shape_anees": compact_ratio(row.get("shape_anees")),
        "shape_band": _band_text(row.get("shape_anees_band")),
        "shape_inside": _fmt(row.get("shape_anees_inside_fraction"), ".2f"),
        "smoothed": _fmt(row.get("rmse_smoothed"), ".4f"),
        "nis": compact_ratio(nis),
        "diverged": _fmt(row["diverged_fraction"], ".2f"),
        "slack": _fmt(row["slack_fraction"], ".2f"),
        "us": _fmt(row["us_per_step"], ".0f"),
        "note": note,
    }


def render_table(rows: Sequence[dict], config: dict, wide: bool = False) -> Table:
    """A rich Table of the rows: by default the columns that fit a 100-column terminal
    (numbers never wrap or get cut; long notes become numbered footnotes), with a legend
    below; ``wide``: every column. Units are in the headers and are those of the JSON
    and CSV fields."""
    several_noises = len(config.get("noise_m") or []) > 1
    columns = [
        (key, header, justify)
        for key, header, justify, wide_only in COLUMNS
        if wide or not wide_only or (key == "noise" and several_noises)
    ]
    cells = []
    notes: list[str] = []
    previous = None
    for row in rows:
        note = _note(row["error"])
        values = _cells(row, escape(note))
        if note and not wide:
            notes.append(_note(row["error"], limit=160))
            values["estimator"] += f" [{len(notes)}]"
        section = (row["structure"], row["sensor"])
        cells.append((section != previous and previous is not None, values))
        if section == previous:
            values["scenario"] = ""  # named once per section
        previous = section
    caption = LEGEND.format(rule=ANEES_INSIDE_RULE) + (WIDE_LEGEND if wide else "")
    caption += "".join(f"  [{i}] {text.rstrip('.')}." for i, text in enumerate(notes, start=1))
    table = Table(
        title=table_title(config),
        caption=Text(caption),
        caption_justify="left",
        box=box.SIMPLE_HEAD,
        show_edge=False,
        pad_edge=False,
        collapse_padding=True,
    )
    for key, header, justify in columns:
        # exact widths: a number's full text, a label's longest word (labels wrap at spaces)
        texts = [values[key] for _, values in cells]
        if justify == "right" or key == "note":  # (notes: only in --wide)
            width = max(len(text) for text in [*texts, *header.split("\n")])
        else:
            width = max(len(word) for text in [*texts, header] for word in text.split())
        table.add_column(
            header, justify=justify, no_wrap=justify == "right", overflow="fold", width=width
        )
    for new_section, values in cells:
        if new_section:
            table.add_section()
        table.add_row(*(values[key] for key, _, _ in columns))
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


def scenario_title(cell: Any) -> str:
    """A plot title that says what each number is, e.g. "x, sensor cable-lengths,
    regime large, noise 0.005 m, dt 0.02 s"."""
    return (
        f"{cell.structure}, sensor {cell.sensor}, regime {cell.regime}, noise {cell.noise:g} m, "
        f"dt {SAMPLE_TIME[cell.structure]:g} s"
    )


def _scenario_key(row: dict, several_noises: bool) -> str:
    key = f"{row['structure']}\n{row['sensor']}\n{row['regime']}"
    return key + (f"\n{row['noise_m']:g} m" if several_noises else "")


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
            (axes[0], "state", "state error ||x_hat - x||, m and m/s"),
            (axes[1], "shape", "shape error per node pair, m and m/s"),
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
        fig.suptitle(scenario_title(curves["cell"]) + "  (lines: RMS over runs; band: 10-90%)")
        fig.tight_layout()
        path = folder / f"error_{label}.png"
        _save_figure(fig, path)
        written.append(path)
    rows = data["rows"]
    several = len(data["config"]["noise_m"]) > 1
    scenarios = []
    for row in rows:
        key = _scenario_key(row, several)
        if key not in scenarios:
            scenarios.append(key)
    fig = Figure(figsize=(max(6.0, 0.55 * len(scenarios) * len(estimators) / 2), 4.2))
    ax = fig.subplots()
    width = 0.8 / max(len(estimators), 1)
    index = {key: i for i, key in enumerate(scenarios)}
    for j, name in enumerate(estimators):
        xs, hs = [], []
        for row in rows:
            if row["estimator"] != name or row["rmse_position_mm"] is None:
                continue
            xs.append(index[_scenario_key(row, several)] + (j - (len(estimators) - 1) / 2) * width)
            hs.append(row["rmse_position_mm"])
        ax.bar(xs, hs, width=width, color=colours[name], label=name)
    bounds: dict[str, float] = {}
    # the bound over the most runs (a row's bound covers that estimator's non-diverged runs)
    for row in sorted(rows, key=lambda r: r["diverged_fraction"] or 0.0):
        if row["rmse_position_bound_mm"] is None:
            continue
        bounds.setdefault(_scenario_key(row, several), row["rmse_position_bound_mm"])
    for key, value in bounds.items():
        ax.hlines(value, index[key] - 0.45, index[key] + 0.45, color="black", linewidth=1.5)
    if bounds:
        ax.plot([], [], color="black", linewidth=1.5, label="PCRB")
    ax.set_xticks(range(len(scenarios)), scenarios, fontsize=6)
    ax.set_yscale("log")
    ax.set_ylabel("node position RMSE, mm")
    noise = ", ".join(f"{v:g}" for v in data["config"]["noise_m"])
    ax.set_title(
        f"Node position RMSE, M = {data['config']['seeds']} runs of {data['config']['steps']} "
        f"steps, noise {noise} m\n(missing bar: not designable or all runs diverged; no "
        "black bar: bound infinite)",
        fontsize=9,
    )
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = folder / "rmse.png"
    _save_figure(fig, path)
    written.append(path)
    return written
