"""``tenseg train``: stable-baselines3 on a tenseg-gym env, on raw readings, the true
state or an estimator's estimate.

Writes into ``--out`` (see :mod:`agents.run_folder`): ``model.zip``,
``normalization.json`` (observation statistics as JSON, when the hyperparameters
normalise), ``config.json`` (everything needed to rebuild the run: env, observation,
estimator, algorithm, seed, steps, hyperparameters, versions, and ``complete``) and
``monitor/*.monitor.csv`` (episode returns and lengths from SB3's Monitor). A folder
that already holds files is refused unless ``overwrite``; Ctrl-C saves what was
trained so far (``complete: false``, ``steps_done``) before stopping.
Hyperparameters: ``agents/hyperparams/{ppo,sac}.yaml``, ``default`` merged with the
env's entry, as RL Zoo does.
"""

from __future__ import annotations

import platform
import sys
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs
from tenseg_gym.envs.registration import ROLL_ENV_IDS

from .run_folder import MONITOR, ObservationNormalizer, clear_run_files, save_run


def load_hyperparameters(
    algo: str, env_id: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The merged hyperparameters of ``algo`` for ``env_id``: the YAML's ``default``,
    then the env's entry, then ``overrides`` (top-level keys replace)."""
    text = (resources.files("agents") / "hyperparams" / f"{algo}.yaml").read_text()
    table = yaml.safe_load(text)
    if env_id not in table:
        raise ValueError(f"no {algo} hyperparameters for {env_id}; known: {sorted(table)}")
    merged = dict(table.get("default", {}))
    merged.update(table[env_id] or {})
    merged.update(overrides or {})
    return merged


def default_frame(observation: str, estimator: str | None, env_id: str | None = None) -> str:
    """``"body"`` for a state observation (true or estimated), ``"world"`` for readings
    and for the locomotion envs (on the ground, which way is down matters: the body frame
    would hide it)."""
    if env_id in ROLL_ENV_IDS:
        return "world"
    return "body" if observation == "state" or estimator is not None else "world"


def env_kwargs(observation: str, estimator: str | None, frame: str = "world") -> dict[str, Any]:
    """gym.make keyword arguments for an observation mode, an optional estimator and the
    frame of a state observation (``"world"`` or ``"body"``)."""
    if estimator is not None and observation != "measurement":
        raise ValueError("an estimator reads measurements: use observation='measurement'")
    if frame not in ("world", "body"):
        raise ValueError(f"frame must be 'world' or 'body', got {frame!r}")
    if frame == "body" and default_frame(observation, estimator) != "body":
        raise ValueError("frame='body' rotates a state: use --observation state or --estimator")
    out: dict[str, Any] = {"observation": observation}
    if estimator is not None:
        out["estimator"] = estimator
    if frame != "world":
        out["frame"] = frame
    return out


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, after the partial run was saved to ``folder``."""

    def __init__(self, folder: Path, steps_done: int) -> None:
        super().__init__(f"interrupted after {steps_done} steps; saved to {folder}")
        self.folder, self.steps_done = folder, steps_done


def train(
    env_id: str,
    out: str | Path,
    algo: str = "ppo",
    steps: int = 100_000,
    seed: int = 0,
    observation: str = "measurement",
    estimator: str | None = None,
    n_envs: int | None = None,
    progress_bar: bool = True,
    frame: str | None = None,
    overrides: dict[str, Any] | None = None,
    overwrite: bool = False,
) -> Path:
    """Train and save; returns the output folder.

    ``overrides``: hyperparameters that replace the YAML's (top-level keys, e.g.
    ``{"policy_kwargs": {...}}``), recorded in config.json like the rest.

    ``frame``: of a state observation, default :func:`default_frame` (the body frame
    for the true state and for an estimate, which makes the policy blind to the rigid
    rotation that the cost ignores and that actuation cannot undo).
    """
    import stable_baselines3
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecNormalize

    torch.set_num_threads(1)
    hp = load_hyperparameters(algo, env_id, overrides)
    frame = default_frame(observation, estimator, env_id) if frame is None else frame
    kwargs = env_kwargs(observation, estimator, frame)  # both raise before anything is written
    out = outputs.check_output_folder(out, "--out", empty=not overwrite)
    clear_run_files(out)
    (out / MONITOR).mkdir(parents=True, exist_ok=True)
    count = int(n_envs or hp.pop("n_envs", 1))
    hp.pop("n_envs", None)
    normalize = bool(hp.pop("normalize", False))
    venv = make_vec_env(
        lambda: gym.make(env_id, **kwargs),
        n_envs=count,
        seed=seed,
        monitor_dir=str(out / MONITOR),
    )
    if normalize:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, gamma=hp.get("gamma", 0.99))
    algorithm = {"ppo": PPO, "sac": SAC}[algo]
    model = algorithm("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **hp)
    interrupted = False
    try:
        model.learn(total_timesteps=int(steps), progress_bar=progress_bar)
    except KeyboardInterrupt:
        interrupted = True  # keep what was trained: saved below, marked incomplete
    config = {
        "env": env_id,
        "observation": observation,
        "estimator": estimator,
        "frame": frame,
        "algo": algo,
        "steps": int(steps),
        "seed": int(seed),
        "n_envs": count,
        "normalize": normalize,
        "hyperparameters": hp,
        "versions": {
            "python": platform.python_version(),
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gym.__version__,
            "torch": torch.__version__,
        },
        "observation_shape": list(venv.observation_space.shape),
        "complete": not interrupted,
        "steps_done": int(model.num_timesteps),
    }
    normalizer = ObservationNormalizer.from_vec_normalize(venv) if normalize else None
    save_run(out, model, normalizer, config)
    venv.close()
    if interrupted:
        raise TrainingInterrupted(out, int(model.num_timesteps))
    return out


def run(args) -> int:
    """``tenseg train`` entry point."""
    frame = args.frame or default_frame(args.observation, args.estimator, args.env)
    try:
        env_kwargs(args.observation, args.estimator, frame)
    except ValueError as exc:
        print(f"tenseg train: {exc}", file=sys.stderr)
        raise SystemExit(2) from None
    try:
        outputs.check_output_folder(args.out, "--out", empty=not args.overwrite)
    except outputs.OutputPathError as exc:
        print(f"tenseg train: error: {exc}", file=sys.stderr)
        return 2
    try:
        folder = train(
            args.env,
            args.out,
            algo=args.algo,
            steps=args.steps,
            seed=args.seed,
            observation=args.observation,
            estimator=args.estimator,
            n_envs=args.n_envs,
            progress_bar=not args.no_progress,
            frame=frame,
            overwrite=args.overwrite,
        )
    except TrainingInterrupted as stop:
        print(f"tenseg train: {stop}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("tenseg train: interrupted before training started; nothing saved", file=sys.stderr)
        return 130
    print(f"saved {args.algo} model, config and monitor logs to {folder}")
    return 0
