"""``tenseg bench``: the quick preset, EKF vs steady-state Kalman, --jobs, bad flags."""

from __future__ import annotations

import json

import pytest

from tenseg_gym.cli import main
from tenseg_gym.studies.bench import config as bench_config

REQUIRED = (
    "structure",
    "sensor",
    "regime",
    "estimator",
    "rmse",
    "rmse_position",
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
    return json.loads(path.read_text())


def test_quick_preset_json_has_every_field(quick):
    config, rows = quick["config"], quick["rows"]
    assert config["preset"] == "quick"
    assert (
        config["seeds"] == bench_config.QUICK["seeds"]
        and config["steps"] == bench_config.QUICK["steps"]
    )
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
