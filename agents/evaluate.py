"""``tenseg eval``: mean and spread of return and final shape error of a policy.

Policies: ``lqg`` (LQR on the EKF estimate, or on ``--estimator``), ``lqr-state`` (LQR
on the true state), ``pd`` (PD shape control on the estimate), ``zero``, ``random``,
or a folder written by ``tenseg train`` (its env settings come from its config.json) or by
RL Zoo's ``rl_zoo3.train`` (from its config.yml and args.yml).
Episode i is reset with seed ``--seed + i``, so every policy meets the same episodes.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs

from .gait import RollGait
from .policies import LQRPolicy, PDShapePolicy, Policy, RandomPolicy, SB3Policy, ZeroPolicy
from .run_folder import read_config
from .train import env_kwargs

NAMED = ("lqg", "lqr-state", "pd", "zero", "random", "roll")


def run_settings(config: dict, estimator: str | None = None) -> dict[str, Any]:
    """gym.make keyword arguments of a run folder's config (its recorded ``env_kwargs``;
    a folder without them: its observation, estimator and frame), with ``estimator``
    replacing the run's estimator when given."""
    if "env_kwargs" in config:
        settings = dict(config["env_kwargs"])
        if estimator is not None:
            settings["estimator"] = estimator
        checked = env_kwargs(
            settings.get("observation", "measurement"),
            settings.get("estimator"),
            settings.get("frame", "world"),
        )
        return {**settings, **checked}
    return env_kwargs(
        config["observation"], estimator or config["estimator"], config.get("frame", "world")
    )


def make_policy_and_env(
    env_id: str,
    policy: str,
    estimator: str | None = None,
    render_mode: str | None = None,
    trust_pickle: bool = False,
) -> tuple[Policy, gym.Env, dict[str, Any]]:
    """The policy and the env it acts on, and the env's settings.

    ``policy`` is a scripted name (:data:`NAMED`), a ``tenseg train`` folder or an RL Zoo
    run folder (``logs/ppo/TensegGym-X-v0_1``), read without running code from it
    (``trust_pickle`` admits the pickled normalisation of an old or an RL Zoo folder).
    """
    if policy in ("lqg", "pd"):
        settings = env_kwargs("measurement", estimator or "ekf")
    elif policy == "lqr-state":
        if estimator is not None:
            raise ValueError("lqr-state acts on the true state: drop --estimator")
        settings = env_kwargs("state", None)
    elif policy in ("zero", "random"):
        settings = env_kwargs("measurement", estimator)
    elif policy == "roll":  # the gait plans from a world-frame state: true, or estimated
        settings = env_kwargs("state" if estimator is None else "measurement", estimator)
    else:
        folder = Path(policy)
        if not folder.is_dir():
            raise ValueError(
                f"unknown policy {policy!r}: use one of {NAMED} or a trained-model folder"
            )
        config = read_config(folder)
        if config["env"] != env_id:
            raise ValueError(f"{folder} was trained on {config['env']}, not {env_id}")
        settings = run_settings(config, estimator)
    env = gym.make(env_id, render_mode=render_mode, **settings)
    if policy in ("lqg", "lqr-state"):
        agent: Policy = LQRPolicy.for_env(env)
    elif policy == "pd":
        agent = PDShapePolicy.for_env(env)
    elif policy == "roll":
        agent = RollGait(env)
    elif policy == "zero":
        agent = ZeroPolicy.for_env(env)
    elif policy == "random":
        agent = RandomPolicy.for_env(env, seed=0)
    else:
        expected = tuple(config.get("observation_shape", env.observation_space.shape))
        if env.observation_space.shape != expected:
            raise ValueError(
                f"{policy} expects observations of shape {expected}, but this env gives "
                f"{env.observation_space.shape} (--estimator changes the observation)"
            )
        agent = SB3Policy.load(policy, env, trust_pickle=trust_pickle)
    return agent, env, settings


def evaluate(env: gym.Env, policy: Policy, episodes: int = 10, seed: int = 1000) -> dict:
    """Run ``episodes`` episodes; returns mean/std of return and final shape error, and on
    a locomotion env the mean speed of the centre of mass along the goal (m/s: its
    displacement along the goal over the episode's duration)."""
    returns, finals, lengths, speeds = [], [], [], []
    for episode in range(episodes):
        obs, info = env.reset(seed=seed + episode)
        start = info["com"].copy()
        policy.reset()
        total, done, steps = 0.0, False, 0
        while not done:
            obs, reward, terminated, truncated, info = env.step(policy.act(obs))
            total += float(reward)
            steps += 1
            done = terminated or truncated
        returns.append(total)
        finals.append(float(info["shape_error"]))
        lengths.append(steps)
        if "goal_direction" in info:
            duration = steps * env.unwrapped.task.dt
            speeds.append(float((info["com"] - start) @ info["goal_direction"]) / duration)
    speed = {}
    if speeds:
        speed = {
            "forward_speed_mean": float(np.mean(speeds)),
            "forward_speed_std": float(np.std(speeds)),
            "forward_speeds": speeds,
        }
    return {
        **speed,
        "episodes": episodes,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "final_shape_error_mean": float(np.mean(finals)),
        "final_shape_error_std": float(np.std(finals)),
        "episode_length_mean": float(np.mean(lengths)),
        "returns": returns,
    }


def run(args) -> int:
    """``tenseg eval`` entry point."""
    render_mode = "rgb_array" if args.video else None
    try:  # output paths first: a typo must not cost the evaluation
        if args.json:
            outputs.check_output_file(args.json, "--json")
        if args.video:
            outputs.check_output_folder(args.video, "--video")
        policy, env, settings = make_policy_and_env(
            args.env, args.policy, args.estimator, render_mode, args.trust_pickle
        )
    except (ValueError, FileNotFoundError) as exc:
        print(f"tenseg eval: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    if args.video:
        env = gym.wrappers.RecordVideo(env, args.video, episode_trigger=lambda e: True)
    result = evaluate(env, policy, args.episodes, args.seed)
    env.close()
    result.update({"env": args.env, "policy": args.policy, "settings": settings})
    mean, std = result["return_mean"], result["return_std"]
    error, spread = 1000 * result["final_shape_error_mean"], 1000 * result["final_shape_error_std"]
    print(
        f"{args.env} {args.policy}: return {mean:.2f} +- {std:.2f} over {args.episodes} "
        f"episodes; final shape error {error:.2f} +- {spread:.2f} mm"
    )
    if "forward_speed_mean" in result:
        print(
            f"forward speed along the goal {result['forward_speed_mean']:.3f} +- "
            f"{result['forward_speed_std']:.3f} m/s"
        )
    if args.json:
        outputs.write_json(args.json, result, indent=2)
    return 0
