"""``benchmarks/roll_results.py``: the rolling table over configurations x training seeds,
trained in pieces (separate invocations) and tabulated by a last run without --train."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--env", "TensegGym/PrismRoll-v0", "--steps", "64", "--episodes", "2"]


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "roll_results.py"), *TINY, *args],
        cwd=ROOT, check=True, capture_output=True, text=True, timeout=1200,
    )  # fmt: skip


@pytest.mark.slow
def test_pieces_trained_apart_are_tabulated_together(tmp_path):
    out = tmp_path / "roll"
    _run("--train", "--configs", "state", "--seeds", "0", "1", "--out", str(out))
    _run("--train", "--configs", "readings", "--overrides", '{"n_epochs": 1}', "--out", str(out))
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [
        "readings", "state", "state-seed1",
    ]  # fmt: skip
    readings = json.loads((out / "readings" / "config.json").read_text())
    assert readings["overrides"] == {"n_epochs": 1} and readings["hyperparameters"]["n_epochs"] == 1
    stamp = (out / "state" / "model.zip").stat().st_mtime_ns
    _run("--configs", "readings", "state", "--seeds", "0", "1", "--out", str(out))
    assert (out / "state" / "model.zip").stat().st_mtime_ns == stamp  # not trained again
    rows = {row["policy"]: row for row in json.loads((out / "results.json").read_text())["rows"]}
    state_label = "PPO, true state (world frame)"  # PrismRoll-v0's entry: the world frame
    assert list(rows) == ["scripted gait (true state)", "PPO, raw readings", state_label]
    state = rows[state_label]
    assert state["seeds"] == [0, 1] and state["episodes"] == 4
    # the row's mean is over every episode of both seeds: the mean of the seeds' means
    assert state["forward_speed_mean"] == pytest.approx(np.mean(state["forward_speed_per_seed"]))
    assert rows["PPO, raw readings"]["seeds"] == [0]  # seed 1 has no run: skipped
    config = json.loads((out / "state-seed1" / "config.json").read_text())
    done = config["env_steps_done"]
    assert done == config["steps_done"]  # no action hold: one env step per decision
    assert state["budget"] == f"{done:,} steps, seeds 0, 1"  # one rollout at least
    assert f"| {state_label} | {done:,} steps, seeds 0, 1 |" in (out / "results.md").read_text()


@pytest.mark.slow
def test_an_action_hold_counts_env_steps_and_the_goal_frame_is_recorded(tmp_path):
    out = tmp_path / "roll"
    hold = '{"env_wrapper": [{"agents.action_hold.ActionHold": {"steps": 4}}], "n_steps": 8}'
    _run("--train", "--configs", "state", "--frame", "goal", "--overrides", hold,
         "--out", str(out))  # fmt: skip
    config = json.loads((out / "state" / "config.json").read_text())
    assert config["action_hold"] == 4 and config["frame"] == "goal"
    assert config["steps"] == 16  # --steps 64 env steps: 16 decisions
    assert config["env_steps_done"] == 4 * config["steps_done"]  # no episode ended early
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert rows[1]["policy"] == "PPO, true state (goal frame)"
    assert "(decisions every 4)" in rows[1]["budget"]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[1]", "must be a JSON object"),
        ("{use_sde", "not JSON"),
        ('{"env_wrapper": ["rl_zoo3.wrappers.TimeFeatureWrapper"]}', "only agents.action"),
    ],
)
def test_bad_overrides_are_refused_before_any_work(tmp_path, text, message):
    run = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "roll_results.py"), "--overrides", text,
         "--train", "--out", str(tmp_path / "roll")],
        cwd=ROOT, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert run.returncode == 2
    assert "--overrides" in run.stderr and message in run.stderr
    assert not (tmp_path / "roll").exists()
