"""Agents: scripted controllers, LQG, and a short stable-baselines3 training run."""

import json

import gymnasium as gym
import numpy as np
import pytest

from agents import LQRPolicy, Policy, SB3Policy, ZeroPolicy, evaluate, make_policy_and_env
from agents.native_vec_env import native_vec_env
from tenseg_gym.cli import main
from tenseg_gym.envs.wrappers import EstimatorWrapper
from tenseg_gym.sensing.frames import body_frame_state


@pytest.mark.parametrize("env_id", ["TensegGym/X-v0", "TensegGym/Prism-v0"])
def test_lqg_beats_zero_policy(env_id):
    lqg, env, settings = make_policy_and_env(env_id, "lqg")
    assert settings["estimator"] == "ekf" and isinstance(lqg, LQRPolicy)
    zero, zero_env, _ = make_policy_and_env(env_id, "zero")
    assert isinstance(zero, ZeroPolicy)
    a = evaluate(env, lqg, episodes=6, seed=50)
    b = evaluate(zero_env, zero, episodes=6, seed=50)
    # the same episodes, episode by episode: LQG does better on average
    assert a["return_mean"] > b["return_mean"]
    assert np.mean(np.array(a["returns"]) > np.array(b["returns"])) >= 0.5


class Spy(Policy):
    """Records what it is shown."""

    def __init__(self, inner: Policy) -> None:
        self.inner, self.seen = inner, []

    def act(self, obs):
        self.seen.append(np.array(obs))
        return self.inner.act(obs)


def test_policy_under_estimator_sees_the_estimate():
    policy, env, _ = make_policy_and_env("TensegGym/X-v0", "lqg", estimator="ekf")
    layers, layer = [], env
    while hasattr(layer, "env"):
        layers.append(layer)
        layer = layer.env
    assert any(isinstance(w, EstimatorWrapper) for w in layers)
    spy = Spy(policy)
    obs, info = env.reset(seed=0)
    for _ in range(20):
        action = spy.act(obs)
        np.testing.assert_array_equal(spy.seen[-1], info["estimate"])
        assert not np.allclose(spy.seen[-1], info["state"], atol=1e-9)
        obs, _, _, _, info = env.step(action)


def test_body_frame_removes_rigid_rotation():
    policy, env, _ = make_policy_and_env("TensegGym/Prism-v0", "lqr-state")
    task = env.unwrapped.task
    angle = 0.9
    c, s = np.cos(angle), np.sin(angle)
    rotation = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    rotated = task.system.state(task.r_eq @ rotation.T, np.zeros_like(task.r_eq))
    assert np.abs(rotated - task.x_eq).max() > 0.1
    np.testing.assert_allclose(
        body_frame_state(task.system, rotated, task.r_eq), task.x_eq, atol=1e-12
    )
    np.testing.assert_allclose(policy.act(rotated), 0.0, atol=1e-9)


@pytest.mark.slow
def test_short_training_run_saves_reloads_and_evaluates(tmp_path):
    out = tmp_path / "run"
    code = main(
        [
            "train", "--env", "TensegGym/X-v0", "--estimator", "ekf", "--algo", "ppo",
            "--steps", "1024", "--seed", "3", "--out", str(out), "--n-envs", "1",
            "--no-progress",
        ]
    )  # fmt: skip
    assert code == 0
    for name in ["model.zip", "config.json", "normalization.json"]:
        assert (out / name).is_file()
    assert not (out / "vecnormalize.pkl").exists()  # no pickle is written
    monitor = list((out / "monitor").glob("*.monitor.csv"))
    assert monitor and len(monitor[0].read_text().splitlines()) >= 3  # header + an episode
    config = json.loads((out / "config.json").read_text())
    assert config["estimator"] == "ekf" and config["hyperparameters"]["n_steps"] == 512
    assert config["frame"] == "body"  # the default for an estimate
    assert config["complete"] and config["steps_done"] >= 1024
    _, env, settings = make_policy_and_env("TensegGym/X-v0", str(out))
    policy = SB3Policy.load(out, env)
    assert settings["frame"] == "body"  # eval rebuilds the observation it was trained on
    result = evaluate(env, policy, episodes=1)
    assert np.isfinite(result["return_mean"])
    json_path = tmp_path / "eval.json"
    code = main(
        ["eval", "--env", "TensegGym/X-v0", "--policy", str(out), "--episodes", "2",
         "--json", str(json_path)]
    )  # fmt: skip
    assert code == 0
    assert json.loads(json_path.read_text())["episodes"] == 2


def test_eval_rejects_bad_policies(capsys):
    with pytest.raises(SystemExit) as info:
        main(["eval", "--env", "TensegGym/X-v0", "--policy", "nonsense", "--episodes", "1"])
    assert info.value.code == 2 and "unknown policy" in capsys.readouterr().err
    with pytest.raises(SystemExit) as info:
        main(["eval", "--env", "TensegGym/Nope-v0", "--policy", "zero"])
    assert info.value.code == 2


def test_train_rejects_a_body_frame_for_raw_readings(capsys, tmp_path):
    with pytest.raises(SystemExit) as info:
        main(
            ["train", "--env", "TensegGym/X-v0", "--frame", "body", "--steps", "64",
             "--out", str(tmp_path / "never")]
        )  # fmt: skip
    assert info.value.code == 2 and "rotates a state" in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_hyperparameters_of_an_env_entry_and_overrides():
    from agents.train import load_hyperparameters

    hp = load_hyperparameters("ppo", "TensegGym/X-v0")
    assert hp["policy_kwargs"]["net_arch"] == {"pi": [], "vf": [64, 64]}  # linear policy
    assert hp["policy_kwargs"]["log_std_init"] == -2.0
    ico = load_hyperparameters("ppo", "TensegGym/Icosahedron-v0")
    assert ico["policy_kwargs"]["net_arch"]["vf"] == [128, 128] and ico["n_steps"] == 512
    wide = load_hyperparameters("ppo", "TensegGym/X-v0", {"policy_kwargs": {"net_arch": [8]}})
    assert wide["policy_kwargs"] == {"net_arch": [8]} and wide["gamma"] == hp["gamma"]
    with pytest.raises(ValueError, match="no ppo hyperparameters"):
        load_hyperparameters("ppo", "TensegGym/Nope-v0")


def test_native_vec_env_equals_sb3_dummy_vec_env_of_single_envs():
    """``tenseg train``'s default: the native vector env seen as an SB3 VecEnv gives what
    SB3's make_vec_env of single envs gives: observations, rewards, dones, terminal
    observations and time-limit flags, across episode ends."""
    from stable_baselines3.common.env_util import make_vec_env

    kwargs = {"estimator": "ekf", "max_episode_steps": 6}
    native = native_vec_env("TensegGym/X-v0", 3, kwargs)
    dummy = make_vec_env(
        lambda: gym.make("TensegGym/X-v0", **kwargs), n_envs=3, seed=9
    )  # fmt: skip
    native.seed(9)
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(2)
    ends = 0
    for _ in range(14):
        actions = rng.uniform(-1, 1, (3, native.action_space.shape[0])).astype(np.float32)
        a = native.step(actions)
        b = dummy.step(actions)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_array_equal(a[1], b[1])
        np.testing.assert_array_equal(a[2], b[2])
        for info_a, info_b in zip(a[3], b[3], strict=True):
            if "terminal_observation" in info_b:
                ends += 1
                np.testing.assert_array_equal(
                    info_a["terminal_observation"], info_b["terminal_observation"]
                )
                assert info_a["TimeLimit.truncated"] == info_b["TimeLimit.truncated"]
    assert ends == 6  # two episode ends per copy
