"""RL Zoo as a client: its trainer reads agents/hyperparams unchanged and trains with the
settings of ``tenseg train``; ``tenseg eval`` reads its run folders without running code."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import yaml

from agents import make_policy_and_env
from agents.run_folder import RunFolderError, read_config
from agents.train import ZOO_KEYS, load_entry, train
from tenseg_gym.cli import main
from tenseg_gym.envs.registration import ENV_IDS, ROLL_ENV_IDS

ROOT = Path(__file__).resolve().parents[2]
ENV_ID = "TensegGym/X-v0"


@pytest.mark.parametrize("algo", ["ppo", "sac"])
def test_every_env_has_a_full_rl_zoo_entry(algo):
    table = yaml.safe_load((ROOT / "agents" / "hyperparams" / f"{algo}.yaml").read_text())
    assert set(ENV_IDS) <= set(table)
    for env_id in ENV_IDS:
        entry = table[env_id]
        # what RL Zoo needs (it reads only this entry) and the observation it was tuned for
        assert {"n_timesteps", "policy", "normalize", "policy_kwargs", "env_kwargs"} <= set(entry)
        assert entry["env_kwargs"] == {"observation": "measurement", "estimator": "ekf",
                                       "frame": "body"}  # fmt: skip
        assert isinstance(entry["policy_kwargs"], dict)  # a mapping, never Python to eval
        assert load_entry(algo, env_id) == entry


def test_locomotion_envs_have_ppo_entries_in_a_frame_that_keeps_down():
    table = yaml.safe_load((ROOT / "agents" / "hyperparams" / "ppo.yaml").read_text())
    for env_id in ROLL_ENV_IDS:
        entry = table[env_id]
        assert {"n_timesteps", "policy", "normalize", "policy_kwargs", "env_kwargs"} <= set(entry)
        # on the ground the body frame would hide which way is down; the goal frame keeps it
        assert entry["env_kwargs"]["frame"] in ("world", "goal")
        assert load_entry("ppo", env_id) == entry
        gym.make(env_id, **entry["env_kwargs"]).close()  # gym.make takes them as RL Zoo does
    assert table["TensegGym/IcosahedronRoll-v0"]["env_kwargs"]["frame"] == "goal"


def _zoo_train(log_folder: Path, steps: int, seed: int) -> subprocess.Popen:
    command = [
        sys.executable, "-m", "rl_zoo3.train", "--algo", "ppo", "--env", ENV_ID,
        "--gym-packages", "tenseg_gym", "-conf", str(ROOT / "agents/hyperparams/ppo.yaml"),
        "-n", str(steps), "--seed", str(seed), "-f", str(log_folder), "--eval-freq", "-1",
    ]  # fmt: skip
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen(
        command, cwd=log_folder, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True,
    )  # fmt: skip


@pytest.mark.slow
def test_rl_zoo_trains_with_the_settings_of_tenseg_train(tmp_path, capsys):
    logs = tmp_path / "logs"
    logs.mkdir()
    steps = 2048  # one PPO rollout (4 envs x n_steps 512)
    zoo = _zoo_train(logs, steps, seed=3)
    ours = train(ENV_ID, tmp_path / "ours", steps=steps, seed=3, progress_bar=False)
    output, _ = zoo.communicate(timeout=900)
    assert zoo.returncode == 0, output[-3000:]

    run = logs / "ppo" / "TensegGym-X-v0_1"
    params = run / "TensegGym-X-v0"
    for path in (run / "TensegGym-X-v0.zip", params / "config.yml", params / "args.yml",
                 params / "vecnormalize.pkl"):  # fmt: skip
        assert path.is_file(), path
    zoo_config = read_config(run)
    our_config = json.loads((ours / "config.json").read_text())
    entry = load_entry("ppo", ENV_ID)
    # the same algorithm keyword arguments, env settings, policy and normalisation
    assert zoo_config["hyperparameters"] == our_config["hyperparameters"]
    assert our_config["hyperparameters"] == {k: v for k, v in entry.items() if k not in ZOO_KEYS}
    assert zoo_config["env_kwargs"] == our_config["env_kwargs"] == entry["env_kwargs"]
    assert zoo_config["policy"] == our_config["policy"] == "MlpPolicy"
    assert zoo_config["normalize"] and our_config["normalize_kwargs"] == {"gamma": 0.98}
    assert "Normalization activated: {'gamma': 0.98}" in output  # RL Zoo's VecNormalize
    assert our_config["n_envs"] == entry["n_envs"] and "Using 4 environments" in output
    assert our_config["observation"] == "estimate" and our_config["estimator"] == "ekf"

    # tenseg eval reads the RL Zoo folder: the normalisation only with --trust-pickle
    with pytest.raises(RunFolderError, match="pickle"):
        make_policy_and_env(ENV_ID, str(run))
    policy, env, settings = make_policy_and_env(ENV_ID, str(run), trust_pickle=True)
    assert settings == entry["env_kwargs"]
    _, ours_env, _ = make_policy_and_env(ENV_ID, str(ours))
    assert env.observation_space.shape == ours_env.observation_space.shape
    code = main(["eval", "--env", ENV_ID, "--policy", str(run), "--episodes", "1",
                 "--trust-pickle"])  # fmt: skip
    assert code == 0 and "return" in capsys.readouterr().out


def _fake_zoo_folder(root: Path, config_text: str) -> Path:
    run = root / "ppo" / "TensegGym-X-v0_1"
    params = run / "TensegGym-X-v0"
    params.mkdir(parents=True)
    (params / "config.yml").write_text(config_text)
    (params / "args.yml").write_text(
        "!!python/object/apply:collections.OrderedDict\n"
        "- - - algo\n    - ppo\n  - - env\n    - TensegGym/X-v0\n  - - seed\n    - 3\n"
    )
    return run


def test_rl_zoo_settings_are_read_as_data(tmp_path):
    run = _fake_zoo_folder(
        tmp_path,
        "!!python/object/apply:collections.OrderedDict\n"
        "- - - env_kwargs\n    - {observation: measurement, estimator: ekf, frame: body}\n"
        "  - - gamma\n    - 0.9\n  - - n_timesteps\n    - 100\n  - - policy\n    - MlpPolicy\n",
    )
    config = read_config(run)
    assert config["layout"] == "rl-zoo" and config["env"] == ENV_ID and config["algo"] == "ppo"
    assert config["hyperparameters"] == {"gamma": 0.9}
    assert config["observation"] == "estimate" and config["frame"] == "body"


@pytest.mark.parametrize(
    "text, message",
    [
        ("!!python/object/apply:os.system [\"touch {marker}\"]\n", "not readable as data"),
        ("policy_kwargs: \"dict(net_arch=[__import__('os').system('touch {marker}')])\"\n",
         "Python expression"),
    ],
)  # fmt: skip
def test_rl_zoo_files_that_would_run_code_are_refused(tmp_path, text, message):
    marker = tmp_path / "pwned"
    run = _fake_zoo_folder(tmp_path / "logs", text.format(marker=marker))
    with pytest.raises(RunFolderError, match=message):
        read_config(run)
    assert not marker.exists()


def test_locomotion_defaults_turn_states_into_the_goal_frame():
    from agents.train import env_kwargs, observation_settings

    roll = "TensegGym/IcosahedronRoll-v0"
    entry = load_entry("ppo", roll)
    assert observation_settings(entry, env_id=roll) == ("measurement", "ekf", "goal")
    assert observation_settings(entry, observation="state", env_id=roll) == (
        "state", None, "goal",
    )  # fmt: skip
    assert observation_settings(entry, observation="measurement", env_id=roll) == (
        "measurement", None, "world",
    )  # fmt: skip
    with pytest.raises(ValueError, match="frame='goal' turns a state"):
        env_kwargs("measurement", None, "goal")


def test_train_flags_override_the_files_observation(tmp_path, capsys):
    """No observation flag: the file's env_kwargs (the EKF's estimate, body frame); any
    flag: that choice, the rest from the defaults; config.json records what was used."""
    from agents.train import observation_settings

    entry = load_entry("ppo", ENV_ID)
    assert observation_settings(entry) == ("measurement", "ekf", "body")
    assert observation_settings(entry, observation="state") == ("state", None, "body")
    assert observation_settings(entry, observation="measurement") == ("measurement", None, "world")
    assert observation_settings(entry, estimator="ukf") == ("measurement", "ukf", "body")
    out = tmp_path / "run"
    args = ["train", "--env", ENV_ID, "--estimator", "kalman", "--steps", "64", "--n-envs", "1",
            "--out", str(out), "--no-progress"]  # fmt: skip
    assert main(args) == 0
    config = json.loads((out / "config.json").read_text())
    assert config["observation"] == "estimate" and config["estimator"] == "kalman"
    assert config["env_kwargs"] == {"observation": "measurement", "estimator": "kalman",
                                    "frame": "body"}  # fmt: skip
    assert config["frame"] == "body" and config["steps"] == 64 and config["n_envs"] == 1
    assert config["hyperparameter_file"] == "agents/hyperparams/ppo.yaml"
