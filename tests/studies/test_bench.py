"""``tenseg bench``: the quick preset, EKF vs steady-state Kalman, the PCRB and the
efficiencies, --jobs, bad flags."""

from __future__ import annotations

import csv
import json
import math
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from rich.console import Console

from tenseg_gym.cli import build_parser, main
from tenseg_gym.studies.bench import Cell, Task, aggregate, render_table, run_task
from tenseg_gym.studies.bench import config as bench_config
from tenseg_gym.studies.bench.report import efficiency_text
from tenseg_gym.studies.bench.run import _setup, rolling_command
from tests.studies.test_backends import ray_probe
from tests.tensegrity_helpers import load_benchmark_script

REQUIRED = (
    "structure",
    "sensor",
    "regime",
    "estimator",
    "rmse",
    "rmse_position_mm",
    "rmse_shape",
    "rmse_bound",
    "rmse_position_bound_mm",
    "rmse_shape_bound",
    "efficiency",
    "efficiency_position",
    "efficiency_shape",
    "efficiency_se",
    "unobservable_dim",
    "anees",
    "anees_band",
    "nis",
    "diverged_fraction",
    "us_per_step",
    "runs",
)


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> dict:
    folder = tmp_path_factory.mktemp("bench")
    path = folder / "quick.json"
    code = main(
        ["bench", "--quick", "--jobs", "2", "--json", str(path), "--csv", str(folder / "q.csv")]
    )
    assert code == 0
    data = json.loads(path.read_text())
    with open(folder / "q.csv", newline="") as handle:
        data["csv"] = list(csv.DictReader(handle))
    return data


def test_quick_preset_json_has_every_field(quick):
    config, rows = quick["config"], quick["rows"]
    assert config["preset"] == "quick"
    assert config["seeds"] == bench_config.QUICK["seeds"]
    assert config["steps"] == bench_config.QUICK["steps"]
    assert "budget" in config and "anees_rule" in config
    expected = (
        len(bench_config.QUICK["structures"])
        * len(bench_config.QUICK["sensors"])
        * len(bench_config.REGIMES)
        * len(bench_config.BUILTIN_ESTIMATORS)
    )
    assert len(rows) == expected
    for row in rows:
        for key in REQUIRED:
            assert key in row, key
        assert row["runs"] == config["seeds"]
        if row["error"] is None:
            assert row["rmse"] is not None and row["rmse"] >= 0
            assert row["us_per_step"] > 0
        if row["estimator"] == "luenberger":
            assert row["anees"] is None and row["anees_inside"] is None and row["nis"] is None
        elif row["error"] is None:
            low, high = row["anees_band"]
            assert 0 < low < high
            assert isinstance(row["anees_inside"], bool)


def test_ekf_beats_steady_state_kalman_in_large_regime(quick):
    rows = {(r["structure"], r["sensor"], r["regime"], r["estimator"]): r for r in quick["rows"]}
    compared = 0
    for (structure, sensor, regime, name), row in rows.items():
        if regime != "large" or name != "ekf":
            continue
        kalman = rows[(structure, sensor, regime, "kalman")]
        if kalman["rmse"] is None or row["rmse"] is None:
            continue
        assert row["rmse"] < kalman["rmse"], (structure, sensor)
        compared += 1
    assert compared >= 2


def test_quick_preset_reports_the_bound_and_every_efficiency(quick):
    rows = quick["rows"]
    by_cell: dict[tuple, list[dict]] = {}
    for row in rows:
        if row["error"] is not None:
            continue
        by_cell.setdefault((row["structure"], row["sensor"], row["regime"]), []).append(row)
        assert row["unobservable_dim"] == 0  # delta12 and all-distances see the pose
        for metric, unit in (("", ""), ("_position", "_mm"), ("_shape", "")):
            bound, error = row[f"rmse{metric}_bound{unit}"], row[f"rmse{metric}{unit}"]
            assert bound is not None and bound > 0, (row["estimator"], metric)
            assert row[f"efficiency{metric}"] == pytest.approx(bound / error, rel=1e-12)
        assert row["efficiency_se"] > 0
        assert efficiency_text(row) == f"{row['efficiency']:.2f} ±{row['efficiency_se']:.2f}"
    assert len(by_cell) == len(rows) // len(bench_config.BUILTIN_ESTIMATORS)
    for cell_rows in by_cell.values():  # one truth per cell: one bound (no run diverged)
        bounds = {row["rmse_bound"] for row in cell_rows if row["diverged_fraction"] == 0}
        assert len(bounds) == 1
    # the CSV carries the same numbers
    assert len(quick["csv"]) == len(rows)
    for line, row in zip(quick["csv"], rows, strict=True):
        for key in ("rmse_bound", "rmse_position_bound_mm", "efficiency"):
            value = row[key]
            assert line[key] == ("" if value is None else str(value)), key


def test_table_has_one_efficiency_column_filled_for_every_row(quick):
    table = render_table(quick["rows"], quick["config"])
    headers = [str(column.header) for column in table.columns]
    assert headers.count("eff\nratio") == 1
    cells = list(table.columns[headers.index("eff\nratio")].cells)
    assert len(cells) == len(quick["rows"])
    assert all(cell != "-" for cell in cells)


def test_orientation_unobservable_bench_rows_have_no_finite_world_bound(tmp_path):
    path = tmp_path / "lengths.json"
    argv = [
        "bench", "--structures", "x", "--sensors", "cable-lengths", "--regimes", "linear,near",
        "--estimators", "kalman,ekf", "--seeds", "2", "--steps", "40", "--jobs", "1",
        "--json", str(path), "--plot", str(tmp_path / "plots"),
    ]  # fmt: skip
    assert main(argv) == 0
    rows = json.loads(path.read_text())["rows"]
    assert len(rows) == 4
    for row in rows:
        assert row["unobservable_dim"] >= 1
        assert row["rmse_bound"] is None and row["efficiency"] is None
        assert row["rmse_position_bound_mm"] is None and row["efficiency_position"] is None
        assert row["rmse_shape_bound"] > 0 and row["efficiency_shape"] > 0
        assert efficiency_text(row).startswith(f"{row['efficiency_shape']:.2f}* ±")
    console = Console(width=250, record=True)
    console.print(render_table(rows, json.loads(path.read_text())["config"]))
    assert "orientation is unobservable" in console.export_text()
    plots = sorted(p.name for p in (tmp_path / "plots").iterdir())
    assert plots == [
        "error_x_cable-lengths_linear_0.005.png",
        "error_x_cable-lengths_near_0.005.png",
        "rmse.png",
    ]


def _kalman_mse_distribution(setup, steps: int) -> tuple[float, float]:
    """(E s, Var s) of one run's s = mean over k = 0..T of ||e_k||^2 for the time-varying
    Kalman filter on the linear plant (exact: e_k is Gaussian with covariance B_k and
    E[e_k e_j^T] = Psi_kj B_j, Psi_kj = prod_(i = j+1..k) (I - K_i C) A), so that
    Var s = 2 / (T+1)^2 sum_(j, k) ||E[e_k e_j^T]||_F^2."""
    lin = setup.linear
    A, C, Q, R = lin.A, lin.C, lin.Q, lin.R
    n = A.shape[0]
    P = setup.P0.copy()
    covariances, closed_loop = [], []
    for k in range(steps):
        if k:
            P = A @ P @ A.T + Q
        K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
        IKC = np.eye(n) - K @ C
        P = IKC @ P @ IKC.T + K @ R @ K.T
        covariances.append(P)
        closed_loop.append(IKC @ A)
    total = 0.0
    for j in range(steps):
        cross = covariances[j]
        total += np.sum(cross**2)
        for k in range(j + 1, steps):
            cross = closed_loop[k] @ cross
            total += 2.0 * np.sum(cross**2)
    mean = float(np.mean([np.trace(B) for B in covariances]))
    return mean, 2.0 * total / steps**2


@pytest.mark.slow
@pytest.mark.parametrize(
    ("structure", "sensor"), [("x-paper", "delta12"), ("prism", "all-distances")]
)
def test_linear_regime_ekf_efficiency_is_one_within_the_monte_carlo_error(structure, sensor):
    """In ``linear`` the EKF is the time-varying Kalman filter of the true model, so its
    efficiency is 1 up to the Monte Carlo error of M = 200 runs. The interval: the
    sample mean of the per-run mean square errors s_m has mean b^2 = rmse_bound^2 and
    variance Var(s) / M, both exact here (see ``_kalman_mse_distribution``); the test
    accepts |mean s - b^2| <= 3.29 sd, i.e. efficiency in [b / sqrt(b^2 + 3.29 sd),
    b / sqrt(b^2 - 3.29 sd)]. 3.29: the two-sided 99.9% point of the normal
    approximation to a mean of M independent runs, so that a correct filter passes for
    almost any choice of seeds (the per-run errors are skewed); M is large enough that
    the interval lies within +-10% (asserted), so a filter 10% off the bound fails."""
    M, T = 200, 60
    cell = Cell(structure, sensor, "linear", 0.005, T)
    results = [run_task(Task(0, cell, seed, ("ekf",))) for seed in range(M)]
    row = aggregate(cell, "ekf", results)
    b2, var = _kalman_mse_distribution(_setup(cell), T + 1)
    assert row["rmse_bound"] ** 2 == pytest.approx(b2, rel=1e-10)  # the bound is exact
    half = 3.29 * math.sqrt(var / M)
    low, high = math.sqrt(b2 / (b2 + half)), math.sqrt(b2 / (b2 - half))
    assert 0.9 < low and high < 1.1
    assert row["diverged_fraction"] == 0
    assert low <= row["efficiency"] <= high
    # the row's standard error, from the runs' spread, estimates the exact one
    exact = 0.5 * row["efficiency"] * math.sqrt(var / M) / b2
    assert row["efficiency_se"] == pytest.approx(exact, rel=0.3)


def _small(tmp_path, jobs: int) -> list[dict]:
    path = tmp_path / f"jobs{jobs}.json"
    argv = [
        "bench", "--structures", "x", "--sensors", "all-distances,cable-lengths",
        "--regimes", "near,large", "--estimators", "kalman,ekf", "--seeds", "3",
        "--steps", "25", "--jobs", str(jobs), "--json", str(path),
    ]  # fmt: skip
    assert main(argv) == 0
    rows = json.loads(path.read_text())["rows"]
    for row in rows:
        row.pop("us_per_step")
    return rows


#: what may differ between two runs of the same bench: where and how fast it ran
RUN_METADATA = ("jobs", "backend", "address", "elapsed_s", "command", "cpus")


def _results(data: dict) -> dict:
    """The JSON without the run metadata and the timings (``us_per_step``)."""
    data = json.loads(json.dumps(data))
    data.pop("csv", None)
    for key in RUN_METADATA:
        data["config"].pop(key)
    for row in data["rows"]:
        row.pop("us_per_step")
    return data


def test_ray_backend_quick_json_equals_local(quick, tmp_path):
    """``tenseg bench --quick --backend ray`` on a local Ray of 2 CPUs writes the JSON of
    the local process pool (the ``quick`` fixture), timings and run metadata aside."""
    path = tmp_path / "ray.json"
    out = ray_probe("cli", "bench", "--quick", "--backend", "ray", "--json", str(path))
    assert out["code"] == 0 and out["ray_still_running"] is True
    data = json.loads(path.read_text())
    assert data["config"]["backend"] == "ray" and quick["config"]["backend"] == "local"
    assert data["config"]["complete"] is True
    assert _results(data) == _results(quick)
    assert len(data["rows"]) == len(quick["rows"]) > 0


def test_jobs_2_equals_jobs_1(tmp_path):
    one, two = _small(tmp_path, 1), _small(tmp_path, 2)
    assert one == two
    assert any(row["rmse"] is not None for row in one)


@pytest.mark.parametrize(
    ("argv", "listed"),
    [
        (["bench", "--estimators", "ekf,nope"], "luenberger"),
        (["bench", "--structures", "cube"], "icosahedron"),
        (["bench", "--sensors", "gps"], "all-distances"),
    ],
)
def test_bad_choices_exit_2_and_list_choices(argv, listed, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert listed in err


@pytest.mark.parametrize("flag", ["--seeds", "--steps", "--jobs"])
def test_non_positive_counts_exit_2(flag, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["bench", flag, "0"])
    assert exit_info.value.code == 2
    assert ">= 1" in capsys.readouterr().err


def test_bad_noise_exits_2(capsys):
    assert main(["bench", "--noise", "-1"]) == 2
    assert "--noise" in capsys.readouterr().err


#: a bench of 20000 runs of about 10 ms each (about 3 minutes on 2 cores), for the Ctrl-C
#: tests: some runs are sure to have finished when the signal comes, however loaded the
#: machine, and not all, however quiet
MANY_SHORT_RUNS = ["--structures", "x", "--sensors", "cable-lengths", "--regimes", "near",
                   "--estimators", "kalman", "--noise", "0.005", "--seeds", "20000",
                   "--steps", "20"]  # fmt: skip
MANY_SHORT_RUNS_TOTAL = 20000


def _interrupted_bench(path, options: list[str], wait: float, timeout: float) -> tuple[dict, str]:
    """Start ``tenseg bench OPTIONS --json PATH`` on :data:`MANY_SHORT_RUNS`, send SIGINT
    after ``wait`` s; assert it was still running, exited 130 with an "interrupted"
    message and no traceback. Returns (the JSON it left, its stderr)."""
    command = [sys.executable, "-m", "tenseg_gym.cli", "bench", *options, *MANY_SHORT_RUNS,
               "--json", str(path)]  # fmt: skip
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(wait)
    assert process.poll() is None, "the run ended before the signal"
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=timeout)
    assert process.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err
    data = json.loads(path.read_text())
    assert data["config"]["complete"] is False
    assert 0 < data["config"]["finished_runs"] < MANY_SHORT_RUNS_TOTAL
    return data, err


@pytest.mark.slow
def test_ctrl_c_with_the_ray_backend_keeps_the_finished_runs(tmp_path):
    """SIGINT to ``tenseg bench --backend ray`` (its own local Ray instance): Ray shut
    down with the tasks still queued, exit 130, no traceback, finished runs kept."""
    pytest.importorskip("ray", reason="the ray extra (pip install -e '.[ray]') is not installed")
    # wait: Ray's start-up (~10 s here) and some of the short runs
    data, _ = _interrupted_bench(tmp_path / "partial.json", ["--backend", "ray"], 40.0, 120)
    assert data["config"]["backend"] == "ray"


@pytest.mark.slow
def test_ctrl_c_keeps_the_finished_runs(tmp_path, quick):
    """SIGINT to a running ``tenseg bench --jobs 2``: exit 130 at once, no traceback, and
    the JSON holds the runs that had finished, marked incomplete. (The ``quick`` fixture
    has compiled the kernels, so the run is under way when the signal comes.)"""
    # wait: start-up, then many of the short runs (each well under a second)
    data, _ = _interrupted_bench(tmp_path / "partial.json", ["--jobs", "2"], 20.0, 60)
    assert data["rows"] and all(1 <= row["runs"] < MANY_SHORT_RUNS_TOTAL for row in data["rows"])


def _worst_case_rows(config: bench_config.BenchConfig, template: dict) -> list[dict]:
    """Rows for every cell and estimator of ``config`` with the widest values a run gives:
    a diverged-size RMSE, a far-off ANEES, a 5-digit time, a shape-only efficiency, and
    errors (long notes)."""
    rows = []
    for i, cell in enumerate(config.cells()):
        for j, name in enumerate(config.estimators):
            row = dict(template, structure=cell.structure, sensor=cell.sensor,
                       regime=cell.regime, noise_m=cell.noise, estimator=name)  # fmt: skip
            row.update(rmse_position_mm=12345.678, anees=7.88e6, us_per_step=64490.0,
                       anees_band=[7.6912, 17.345], anees_inside_fraction=0.8947,
                       anees_inside=False, diverged_fraction=1.0)  # fmt: skip
            if j == 1:
                row.update(efficiency=None, efficiency_se=None, efficiency_shape=1.2345,
                           efficiency_shape_se=0.123)  # fmt: skip
            if (i + j) % 7 == 0:
                row["error"] = "3 runs failed: " + "a long reason that goes on " * 4
            rows.append(row)
    return rows


@pytest.mark.parametrize("flags", [[], ["--quick"]])
def test_table_fits_100_columns_without_cutting_a_number(quick, flags):
    args = build_parser().parse_args(["bench", *flags])
    config = bench_config.resolve_config(args)
    rows = _worst_case_rows(config, quick["rows"][1])
    data = {**quick["config"], **config.to_json(), "elapsed_s": 75.1}
    console = Console(width=100, record=True)
    console.print(render_table(rows, data))
    text = console.export_text()
    assert "…" not in text  # rich's mark of a cut cell
    assert max(len(line) for line in text.splitlines()) <= 100
    for number in ("12345.68", "8e+06", "64490", "7.69-17.3", "0.89 low", "1.23* ±0.12", "1.00"):
        assert number in text, number
    words = text.split()
    for structure, sensor in config.scenarios:
        assert structure in words and sensor in words, (structure, sensor)
    assert f"tenseg bench ({config.preset})" in text
    # the real quick run too, as printed
    console = Console(width=100, record=True)
    console.print(render_table(quick["rows"], quick["config"]))
    assert "…" not in console.export_text()


def test_table_units_match_the_json_and_csv_fields(quick):
    table = render_table(quick["rows"], quick["config"])
    headers = [str(column.header) for column in table.columns]
    assert "RMSE pos\nmm" in headers
    row, line = quick["rows"][0], quick["csv"][0]
    assert float(line["rmse_position_mm"]) == pytest.approx(row["rmse_position_mm"])
    cells = list(table.columns[headers.index("RMSE pos\nmm")].cells)
    assert cells[0] == f"{row['rmse_position_mm']:.2f}"
    assert "rmse_position" not in row and "noise" not in row and row["noise_m"] == 0.005
    assert quick["config"]["noise_m"] == [0.005]
    for column in table.columns:  # every header names a unit, or is a label
        header = str(column.header)
        assert column.justify == "left" or "\n" in header, header
    wide = render_table(quick["rows"], quick["config"], wide=True)
    assert len(wide.columns) > len(table.columns)


def test_in_band_column_is_the_fraction_the_flag_is_computed_from(quick):
    table = render_table(quick["rows"], quick["config"])
    headers = [str(column.header) for column in table.columns]
    cells = list(table.columns[headers.index("in band\nfrac")].cells)
    for row, cell in zip(quick["rows"], cells, strict=True):
        if row["anees_inside"] is None:
            assert cell == "-"
            continue
        shown = float(cell.split()[0])
        assert shown == pytest.approx(row["anees_inside_fraction"], abs=0.005)
        assert cell.endswith("low") == (not row["anees_inside"])
        # the flag's rule, applied to the printed fraction, agrees with the flag (the
        # fraction is a multiple of 1/(T+1): never within 0.005 of the 0.9 threshold)
        assert (shown >= bench_config.ANEES_INSIDE_RULE) == row["anees_inside"]


@pytest.mark.parametrize(
    "flags, preset",
    [([], "default"), (["--quick"], "quick"), (["--seeds", "2"], "custom"),
     (["--quick", "--estimators", "ekf"], "quick, modified")],
)  # fmt: skip
def test_title_says_default_only_when_nothing_was_changed(flags, preset):
    config = bench_config.resolve_config(build_parser().parse_args(["bench", *flags]))
    assert config.preset == preset


def test_plot_titles_say_what_the_numbers_are():
    from tenseg_gym.studies.bench.report import scenario_title

    title = scenario_title(Cell("x", "delta12", "large", 0.005, 200))
    assert title == "x, sensor delta12, regime large, noise 0.005 m, dt 0.02 s"


def test_ground_scenarios_report_the_world_position_and_their_observability(tmp_path):
    # a robot on the ground, resting and under the open-loop rolling command: the state
    # holds the centre of mass, so the world position RMSE is reported; the tilt and the
    # height are observable with an IMU on the ground, the heading and the horizontal
    # position are not; the free-structure regimes do not apply to it
    path = tmp_path / "ground.json"
    argv = [
        "bench", "--structures", "prism-robot", "--sensors", "imu,imu+uwb",
        "--estimators", "ekf", "--seeds", "1", "--steps", "6", "--jobs", "1",
        "--json", str(path),
    ]  # fmt: skip
    assert main(argv) == 0
    rows = json.loads(path.read_text())["rows"]
    assert [(r["sensor"], r["regime"]) for r in rows] == [
        ("imu", "near"), ("imu", "rolling"), ("imu+uwb", "near"), ("imu+uwb", "rolling"),
    ]  # fmt: skip
    for row in rows:
        assert row["error"] is None and row["rmse_world_position_mm"] > 0
        assert row["dim_x"] == 2 * 15 + 6  # with the centre of mass
    motions = {r["sensor"]: r["unobservable_motions"] for r in rows}
    assert motions == {"imu": "rotation z, translation x, translation y", "imu+uwb": ""}


def test_rolling_command_moves_superball_and_the_superball_preset():
    model = _setup(Cell("superball", "imu+uwb", "rolling", 0.005, 2)).model
    u = rolling_command(model, 100, 0.02)
    rho = model.rest_length[model.actuated]
    assert u.shape == (100, 24) and np.all(u <= 0) and np.all(u >= -0.5 * rho - 1e-12)
    args = build_parser().parse_args(["bench", "--superball"])
    config = bench_config.resolve_config(args)
    assert config.preset == "superball"
    assert [(c.structure, c.sensor, c.regime) for c in config.cells()] == [
        ("superball", "imu+uwb", "rolling")
    ]
    assert config.estimators[0] == "ukf"


def test_readme_table_script_puts_each_cell_on_one_line_in_its_anees_sense(quick, tmp_path):
    """``benchmarks/bench_markdown.py`` (the README's table): one line per cell with each
    estimator's RMSE as the JSON has it, and the EKF's ANEES in world coordinates where
    the sensor sees the pose, of the shape (marked ``s``) where it does not."""
    module = load_benchmark_script("bench_markdown")
    rows = [dict(row) for row in quick["rows"]]
    cell_of = lambda row: (row["structure"], row["sensor"], row["regime"])  # noqa: E731
    shape_cell = cell_of(rows[0])
    for row in rows:  # one cell as a shape-only sensor reports it
        if cell_of(row) == shape_cell:
            row.update(anees_sense="shape", shape_anees=1234.5, shape_anees_band=[7.4, 13.0])
            row.update(shape_anees_inside_fraction=0.25)
    names = ["luenberger", "kalman", "ekf", "ukf"]
    lines = module.markdown_table(rows, names).splitlines()
    assert len(lines) == 2 + len({cell_of(row) for row in rows})
    table = {}
    for line in lines[2:]:
        parts = [part.strip() for part in line.strip("|").split("|")]
        table[tuple(parts[:3])] = parts
    for row in rows:
        parts = table[cell_of(row)]
        assert parts[3 + names.index(row["estimator"])] == f"{row['rmse_position_mm']:.2f}"
        if row["estimator"] != "ekf":
            continue
        if cell_of(row) == shape_cell:
            assert parts[-1] == "1e+03 s (7.4-13), 25 %"
        else:
            assert parts[-1].startswith(f"{row['anees']:.3g} (")
            assert parts[-1].endswith(f"), {100 * row['anees_inside_fraction']:.0f} %")
    bad = tmp_path / "not.json"
    bad.write_text("{}")
    assert module.main([str(bad)]) == 2
