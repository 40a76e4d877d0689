"""Action hold (agents.action_hold): the Gymnasium wrapper, its SB3 VecEnv form on the
native vector env, the trained policy's hold at evaluation, and the entry parser."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from agents.action_hold import ActionHold, hold_steps_of, vec_action_hold
from agents.native_vec_env import native_vec_env
from agents.policies import SB3Policy

HOLD = {"agents.action_hold.ActionHold": {"steps": 3}}


def test_action_hold_repeats_sums_and_stops_at_the_episode_end():
    held = ActionHold(gym.make("TensegGym/X-v0", max_episode_steps=7), steps=3)
    plain = gym.make("TensegGym/X-v0", max_episode_steps=7)
    obs_h, _ = held.reset(seed=4)
    obs_p, _ = plain.reset(seed=4)
    np.testing.assert_array_equal(obs_h, obs_p)
    action = np.full(held.action_space.shape, 0.3, dtype=np.float32)
    lengths = []
    for _ in range(3):  # 3 + 3 + 1 steps: the time limit cuts the last hold short
        obs_h, reward_h, term_h, trunc_h, info_h = held.step(action)
        total = 0.0
        for _ in range(info_h["held_steps"]):
            obs_p, reward_p, term_p, trunc_p, _ = plain.step(action)
            total += float(reward_p)
        lengths.append(info_h["held_steps"])
        np.testing.assert_array_equal(obs_h, obs_p)
        assert reward_h == total and (term_h, trunc_h) == (term_p, trunc_p)
    assert lengths == [3, 3, 1] and trunc_h


def test_vec_action_hold_on_the_native_env_equals_single_envs_with_the_wrapper():
    """A time limit that is a multiple of the hold: every episode ends at a decision, and
    the native vector env with the hold gives what SB3's make_vec_env of ActionHold envs
    gives (rewards to float32 rounding: the native env rounds each step's)."""
    from stable_baselines3.common.env_util import make_vec_env

    kwargs = {"estimator": "ekf", "max_episode_steps": 6}
    native = native_vec_env("TensegGym/X-v0", 2, kwargs)
    native.seed(5)
    native = vec_action_hold(native, 3)
    dummy = make_vec_env(
        lambda: gym.make("TensegGym/X-v0", **kwargs), n_envs=2, seed=5,
        wrapper_class=ActionHold, wrapper_kwargs={"steps": 3},
    )  # fmt: skip
    np.testing.assert_array_equal(native.reset(), dummy.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(5):
        actions = rng.uniform(-1, 1, (2, native.action_space.shape[0])).astype(np.float32)
        a, b = native.step(actions), dummy.step(actions)
        np.testing.assert_array_equal(a[0], b[0])
        np.testing.assert_allclose(a[1], b[1], rtol=1e-6)
        np.testing.assert_array_equal(a[2], b[2])
        for info_a, info_b in zip(a[3], b[3], strict=True):
            assert info_a["held_steps"] == info_b["held_steps"] == 3
            if "terminal_observation" in info_b:
                ends += 1
                np.testing.assert_array_equal(
                    info_a["terminal_observation"], info_b["terminal_observation"]
                )
    assert ends == 4  # decisions 2 and 4 end an episode in both copies


def test_vec_action_hold_ends_the_hold_where_an_episode_ends():
    """An episode that ends inside a hold ends the hold for every copy: the copy reports
    its end and decides anew from its next episode's first observation, as the single
    env with the wrapper does, over several episodes (no drift out of step)."""
    kwargs = {"max_episode_steps": 5}
    native = native_vec_env("TensegGym/X-v0", 2, kwargs)
    native.seed(1)
    held = vec_action_hold(native, 3)
    single = ActionHold(gym.make("TensegGym/X-v0", **kwargs), steps=3)
    obs_v = held.reset()
    obs_s, _ = single.reset(seed=1)
    np.testing.assert_array_equal(obs_v[0], obs_s)
    actions = np.zeros((2, held.action_space.shape[0]), dtype=np.float32)
    lengths = []
    for _ in range(6):  # three episodes of 3 + 2 steps
        obs_v, rewards, dones, infos = held.step(actions)
        obs_s, reward, terminated, truncated, info = single.step(actions[0])
        lengths.append(infos[0]["held_steps"])
        assert infos[0]["held_steps"] == info["held_steps"]
        np.testing.assert_allclose(rewards[0], reward, rtol=1e-6)
        assert dones[0] == (terminated or truncated)
        if dones[0]:
            assert infos[0]["TimeLimit.truncated"]
            np.testing.assert_array_equal(infos[0]["terminal_observation"], obs_s)
            obs_s, _ = single.reset()
        np.testing.assert_array_equal(obs_v[0], obs_s)
    assert lengths == [3, 2] * 3


def test_hold_steps_of_an_env_wrapper_entry():
    assert hold_steps_of(None) == 1
    assert hold_steps_of([HOLD]) == 3
    assert hold_steps_of("agents.action_hold.ActionHold") == 10
    with pytest.raises(ValueError, match="only agents.action_hold.ActionHold"):
        hold_steps_of(["rl_zoo3.wrappers.TimeFeatureWrapper"])
    with pytest.raises(ValueError, match="whole number >= 1"):
        hold_steps_of({"agents.action_hold.ActionHold": {"steps": 0}})
    with pytest.raises(ValueError, match="takes only 'steps'"):
        hold_steps_of({"agents.action_hold.ActionHold": {"step": 2}})
    with pytest.raises(ValueError, match="whole number"):
        ActionHold(gym.make("TensegGym/X-v0"), steps=2.5)


def test_run_folders_with_a_bad_hold_are_refused(tmp_path):
    from agents.run_folder import RunFolderError, read_config

    folder = tmp_path / "run"
    folder.mkdir()
    config = {"env": "TensegGym/X-v0", "algo": "ppo", "observation": "state",
              "hyperparameters": {}, "action_hold": 0}  # fmt: skip
    (folder / "config.json").write_text(json.dumps(config))
    with pytest.raises(RunFolderError, match="whole number >= 1"):
        read_config(folder)
    zoo = tmp_path / "logs" / "ppo" / "TensegGym-X-v0_1" / "TensegGym-X-v0"
    zoo.mkdir(parents=True)
    (zoo / "args.yml").write_text("algo: ppo\nenv: TensegGym/X-v0\n")
    (zoo / "config.yml").write_text("env_wrapper: [rl_zoo3.wrappers.TimeFeatureWrapper]\n")
    with pytest.raises(RunFolderError, match="only agents.action_hold.ActionHold"):
        read_config(zoo.parent)
    (zoo / "config.yml").write_text(
        "env_wrapper: [{agents.action_hold.ActionHold: {steps: 5}}]\npolicy: MlpPolicy\n"
    )
    assert read_config(zoo.parent)["action_hold"] == 5


def test_overrides_refuse_rl_zoo_keys_other_than_the_wrapper():
    from agents.train import load_hyperparameters

    with pytest.raises(ValueError, match="n_envs are RL Zoo keys"):
        load_hyperparameters("ppo", "TensegGym/X-v0", {"n_envs": 2})
    hp = load_hyperparameters("ppo", "TensegGym/X-v0", {"env_wrapper": [HOLD], "gamma": 0.9})
    assert "env_wrapper" not in hp and hp["gamma"] == 0.9


class _CountingModel:
    """A stand-in SB3 model: its action is the number of predict calls so far."""

    def __init__(self) -> None:
        self.calls = 0

    def predict(self, obs, deterministic=True):
        self.calls += 1
        return np.full((1, 2), 0.1 * self.calls, dtype=np.float32), None


def test_sb3_policy_decides_every_hold_calls_from_reset():
    model = _CountingModel()
    policy = SB3Policy(model, hold=4)
    actions = [float(policy.act(np.zeros(3))[0]) for _ in range(6)]
    assert model.calls == 2
    np.testing.assert_allclose(actions, [0.1] * 4 + [0.2] * 2)
    policy.reset()
    assert float(policy.act(np.zeros(3))[0]) == pytest.approx(0.3)  # a new decision
    with pytest.raises(ValueError, match="whole number >= 1"):
        SB3Policy(model, hold=0)


@pytest.mark.slow
def test_training_with_a_hold_records_it_and_evaluation_uses_it(tmp_path):
    from agents.evaluate import evaluate, make_policy_and_env
    from agents.train import train

    out = train(
        "TensegGym/X-v0", tmp_path / "run", steps=64, n_envs=2, progress_bar=False,
        overrides={"env_wrapper": [HOLD], "n_steps": 32, "batch_size": 32},
    )  # fmt: skip
    config = json.loads((out / "config.json").read_text())
    assert config["action_hold"] == 3 and config["env_wrapper"] == [HOLD]
    assert "env_wrapper" not in config["hyperparameters"]
    assert config["env_steps_done"] == 3 * config["steps_done"] >= 3 * 64  # no early ends
    policy, env, _ = make_policy_and_env("TensegGym/X-v0", str(out))
    assert isinstance(policy, SB3Policy) and policy.hold == 3
    assert np.isfinite(evaluate(env, policy, episodes=1)["return_mean"])
