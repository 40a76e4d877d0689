"""Loading a run folder never runs code from it; writing one never loses a run."""

from __future__ import annotations

import base64
import json
import pickle
import signal
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from stable_baselines3 import PPO

from agents import SB3Policy, make_policy_and_env
from agents.run_folder import RunFolderError, read_config
from agents.train import train
from tenseg_gym.cli import main


class _CreatesAFile:
    """Unpickling this creates ``path``: the marker that code from the folder ran."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (Path.write_text, (Path(self.path), "code ran"))


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("runs") / "x-ekf"
    train("TensegGym/X-v0", out, steps=512, seed=1, estimator="ekf", n_envs=1,
          progress_bar=False, overrides={"n_steps": 256, "batch_size": 64})  # fmt: skip
    return out


def _copy(run: Path, to: Path) -> Path:
    to.mkdir()
    for item in run.iterdir():
        if item.is_file():
            (to / item.name).write_bytes(item.read_bytes())
    return to


def test_loaded_policy_acts_exactly_as_sb3_loads_it(run):
    _, env, _ = make_policy_and_env("TensegGym/X-v0", str(run))
    ours = SB3Policy.load(run, env)
    reference = PPO.load(run / "model.zip", device="cpu")  # SB3's own (unpickling) loader
    obs = np.random.default_rng(0).standard_normal((16, env.observation_space.shape[0]))
    normalised = ours.normalizer.normalize_obs(obs.astype(np.float32))
    a, _ = ours.model.predict(normalised, deterministic=True)
    b, _ = reference.predict(normalised, deterministic=True)
    np.testing.assert_array_equal(a, b)


def test_a_crafted_model_zip_cannot_run_code(run, tmp_path):
    folder = _copy(run, tmp_path / "crafted")
    marker = tmp_path / "pwned"
    payload = base64.b64encode(pickle.dumps(_CreatesAFile(marker))).decode()
    with zipfile.ZipFile(run / "model.zip") as source:
        entries = {name: source.read(name) for name in source.namelist()}
    data = json.loads(entries["data"])
    data["observation_space"] = {":type:": "<class 'object'>", ":serialized:": payload}
    data["lr_schedule"] = {":type:": "<class 'function'>", ":serialized:": payload}
    entries["data"] = json.dumps(data).encode()
    with zipfile.ZipFile(folder / "model.zip", "w") as target:
        for name, content in entries.items():
            target.writestr(name, content)
    # the payload is real: SB3's own loader runs it (and then fails on what it returned)
    with pytest.raises(ValueError, match="not a Gymnasium space"):
        PPO.load(folder / "model.zip", device="cpu")
    assert marker.read_text() == "code ran"
    marker.unlink()
    # tenseg eval does not
    out = tmp_path / "eval.json"
    code = main(["eval", "--env", "TensegGym/X-v0", "--policy", str(folder), "--episodes", "1",
                 "--json", str(out)])  # fmt: skip
    assert code == 0 and out.is_file()
    assert not marker.exists()


def test_a_crafted_vecnormalize_pickle_is_not_read(run, tmp_path, capsys):
    folder = _copy(run, tmp_path / "old")
    (folder / "normalization.json").unlink()
    marker = tmp_path / "pwned"
    (folder / "vecnormalize.pkl").write_bytes(pickle.dumps(_CreatesAFile(marker)))
    with pytest.raises(SystemExit) as stop:
        main(["eval", "--env", "TensegGym/X-v0", "--policy", str(folder), "--episodes", "1"])
    assert stop.value.code == 2
    assert "--trust-pickle" in capsys.readouterr().err
    assert not marker.exists()
    with pytest.raises(RunFolderError, match="runs any code"):
        make_policy_and_env("TensegGym/X-v0", str(folder))
    assert not marker.exists()


@pytest.mark.parametrize(
    "damage,message",
    [
        (lambda f: (f / "config.json").write_text("{not json"), "not valid JSON"),
        (lambda f: (f / "config.json").write_text("[1, 2]"), "JSON object"),
        (
            lambda f: (f / "model.zip").write_bytes((f / "model.zip").read_bytes()[:500]),
            "cannot be loaded",
        ),
        (lambda f: (f / "normalization.json").write_text('{"mean": [1]}'), "normalisation"),
        (lambda f: (f / "model.zip").unlink(), "no model.zip"),
    ],
)
def test_a_damaged_folder_gets_a_clear_error(run, tmp_path, capsys, damage, message):
    folder = _copy(run, tmp_path / "damaged")
    damage(folder)
    with pytest.raises(SystemExit) as stop:
        main(["eval", "--env", "TensegGym/X-v0", "--policy", str(folder), "--episodes", "1"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_train_refuses_a_used_folder_unless_overwrite(run, tmp_path, capsys):
    folder = _copy(run, tmp_path / "used")
    (folder / "monitor").mkdir()
    (folder / "monitor" / "old.monitor.csv").write_text("old")
    args = ["train", "--env", "TensegGym/X-v0", "--steps", "256", "--out", str(folder),
            "--n-envs", "1", "--no-progress", "--estimator", "none"]  # fmt: skip
    assert main(args) == 2
    assert "not empty" in capsys.readouterr().err
    assert read_config(folder) == read_config(run)  # untouched
    assert main([*args, "--overwrite"]) == 0
    assert not (folder / "monitor" / "old.monitor.csv").exists()
    replaced = read_config(folder)  # the new run's settings (raw readings), not the old
    assert read_config(run)["estimator"] == "ekf" and read_config(run)["observation"] == "estimate"
    assert replaced["observation"] == "measurement" and replaced["estimator"] is None
    assert replaced["env_kwargs"] == {"observation": "measurement"}


def test_eval_seed_must_be_non_negative(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["eval", "--env", "TensegGym/X-v0", "--policy", "zero", "--seed", "-1"])
    assert stop.value.code == 2
    assert ">= 0" in capsys.readouterr().err


@pytest.mark.slow
def test_ctrl_c_during_training_saves_a_checkpoint(tmp_path):
    out = tmp_path / "interrupted"
    process = subprocess.Popen(
        [sys.executable, "-m", "tenseg_gym.cli", "train", "--env", "TensegGym/X-v0",
         "--steps", "1000000", "--out", str(out), "--n-envs", "1", "--no-progress"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip

    def episodes_logged() -> int:  # Monitor writes a line per finished episode
        logs = list((out / "monitor").glob("*.monitor.csv"))
        return len(logs[0].read_text().splitlines()) - 2 if logs else 0

    deadline = time.time() + 180
    while episodes_logged() < 2 and time.time() < deadline:
        time.sleep(0.5)  # wait until training is under way
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "Traceback" not in err and "saved to" in err
    config = read_config(out)
    assert config["complete"] is False and 0 < config["steps_done"] < 1_000_000
    _, env, _ = make_policy_and_env("TensegGym/X-v0", str(out))
    assert SB3Policy.load(out, env).act(env.reset(seed=0)[0]).shape == (4,)
