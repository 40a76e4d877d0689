"""``tenseg train``: stable-baselines3 on a tenseg-gym env, on raw readings, the true
state or an estimator's estimate.

Writes into ``--out`` (see :mod:`agents.run_folder`): ``model.zip``,
``normalization.json`` (observation statistics as JSON, when the hyperparameters
normalise), ``config.json`` (everything needed to rebuild the run: env, the exact
``env_kwargs`` given to ``gym.make``, what the policy observes, estimator, frame,
algorithm, seed, steps, hyperparameters and their file, versions, and ``complete``) and
``monitor/*.monitor.csv`` (episode returns and lengths from SB3's Monitor). A folder
that already holds files is refused unless ``overwrite``; Ctrl-C saves what was
trained so far (``complete: false``, ``steps_done``) before stopping.

Hyperparameters: ``agents/hyperparams/{ppo,sac}.yaml``, in RL Zoo's own format (one full
entry per env ID with ``n_envs``, ``n_timesteps``, ``policy``, ``normalize``,
``env_kwargs`` and the algorithm's keyword arguments), the same file that ``python -m
rl_zoo3.train ... -conf agents/hyperparams/ppo.yaml`` reads: both train with the same
settings (the same vectorised env, VecNormalize with the algorithm's gamma, and model).
"""

from __future__ import annotations

import contextlib
import functools
import platform
import signal
import sys
import threading
from importlib import resources
from pathlib import Path
from typing import Any

import gymnasium as gym
import yaml

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs
from tenseg_gym.envs.registration import ROLL_ENV_IDS

from .action_hold import ActionHold, hold_steps_of, vec_action_hold
from .native_vec_env import can_use_native, native_vec_env
from .run_folder import (
    MONITOR,
    ZOO_KEYS,
    ObservationNormalizer,
    clear_run_files,
    observed,
    save_run,
)

ALGORITHMS = ("ppo", "sac")
#: observation settings, as gym.make keyword arguments: what the policy observes
OBSERVATION_KEYS = ("observation", "estimator", "frame")
#: frames of a state observation (``gym.make(..., frame=...)``; ``"goal"``: locomotion envs)
FRAMES = ("world", "body", "goal")


def hyperparameter_file(algo: str) -> str:
    """The packaged file of ``algo``'s hyperparameters, relative to the project root."""
    if algo not in ALGORITHMS:
        raise ValueError(f"algo must be one of {ALGORITHMS}, got {algo!r}")
    return f"agents/hyperparams/{algo}.yaml"


def load_entry(algo: str, env_id: str) -> dict[str, Any]:
    """The RL Zoo entry of ``env_id`` in ``algo``'s file, as RL Zoo reads it (no merging:
    each entry is complete). ValueError for an unknown env or an entry RL Zoo could not
    train from (no ``n_timesteps`` or ``policy``)."""
    hyperparameter_file(algo)  # validates algo
    text = (resources.files("agents") / "hyperparams" / f"{algo}.yaml").read_text()
    table = yaml.safe_load(text)
    if env_id not in table:
        raise ValueError(f"no {algo} hyperparameters for {env_id}; known: {sorted(table)}")
    entry = dict(table[env_id] or {})
    missing = [key for key in ("n_timesteps", "policy") if key not in entry]
    if missing:
        raise ValueError(f"{algo}.yaml, {env_id}: missing {', '.join(missing)} (RL Zoo needs them)")
    return entry


def load_hyperparameters(
    algo: str, env_id: str, overrides: dict[str, Any] | None = None
) -> dict[str, Any]:
    """The algorithm's keyword arguments for ``env_id`` (the entry without RL Zoo's own
    keys :data:`ZOO_KEYS`), then ``overrides`` (top-level keys replace)."""
    entry = load_entry(algo, env_id)
    hp = {key: value for key, value in entry.items() if key not in ZOO_KEYS}
    zoo = sorted(set(overrides or {}) & (set(ZOO_KEYS) - {"env_wrapper"}))
    if zoo:
        raise ValueError(
            f"overrides: {', '.join(zoo)} are RL Zoo keys, not hyperparameters (give them as "
            "train's own arguments: steps, n_envs, observation, estimator, frame)"
        )
    hp.update({k: v for k, v in (overrides or {}).items() if k != "env_wrapper"})
    return hp


def default_frame(observation: str, estimator: str | None, env_id: str | None = None) -> str:
    """``"body"`` for a state observation (true or estimated), ``"world"`` for readings;
    on the locomotion envs ``"goal"`` for a state (on the ground, which way is down
    matters: the body frame would hide it, the goal frame keeps it)."""
    state = observation == "state" or estimator is not None
    if env_id in ROLL_ENV_IDS:
        return "goal" if state else "world"
    return "body" if state else "world"


def env_kwargs(observation: str, estimator: str | None, frame: str = "world") -> dict[str, Any]:
    """gym.make keyword arguments for an observation mode, an optional estimator and the
    frame of a state observation (``"world"``, ``"body"``, or ``"goal"`` on the locomotion
    envs)."""
    if estimator is not None and observation != "measurement":
        raise ValueError("an estimator reads measurements: use observation='measurement'")
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    if frame == "goal" and default_frame(observation, estimator) != "body":
        raise ValueError("frame='goal' turns a state: use --observation state or --estimator")
    if frame == "body" and default_frame(observation, estimator) != "body":
        raise ValueError("frame='body' rotates a state: use --observation state or --estimator")
    out: dict[str, Any] = {"observation": observation}
    if estimator is not None:
        out["estimator"] = estimator
    if frame != "world":
        out["frame"] = frame
    return out


#: how the training copies are stepped (see :func:`train`)
VECTORIZATIONS = ("native", "sync")


def observation_settings(
    entry: dict[str, Any],
    observation: str | None = None,
    estimator: str | None = None,
    frame: str | None = None,
    env_id: str | None = None,
) -> tuple[str, str | None, str]:
    """(observation, estimator, frame) of a run: the entry's ``env_kwargs`` when none is
    given; otherwise the given ones, with ``"measurement"``, no estimator and
    :func:`default_frame` (of ``env_id``) for the rest."""
    if observation is None and estimator is None and frame is None:
        given = entry.get("env_kwargs") or {}
        unknown = sorted(set(given) - set(OBSERVATION_KEYS))
        if unknown:
            raise ValueError(f"env_kwargs: unknown keys {unknown}; known: {OBSERVATION_KEYS}")
        observation = given.get("observation", "measurement")
        estimator = given.get("estimator")
        frame = given.get("frame")
    observation = observation or "measurement"
    frame = frame or default_frame(observation, estimator, env_id)
    env_kwargs(observation, estimator, frame)  # validates
    if frame == "goal" and env_id is not None and env_id not in ROLL_ENV_IDS:
        raise ValueError(
            f"frame='goal' needs a locomotion env ({', '.join(ROLL_ENV_IDS)}), not {env_id}"
        )
    return observation, estimator, frame


def _normalize_settings(value: Any, gamma: float | None) -> dict[str, Any] | None:
    """VecNormalize keyword arguments of an RL Zoo ``normalize`` entry, as RL Zoo builds
    them (the algorithm's ``gamma`` replaces VecNormalize's when the entry has one), None
    for no normalisation."""
    if value is False or value is None:
        return None
    if value is True:
        settings: dict[str, Any] = {}
    elif isinstance(value, dict):
        settings = dict(value)
    else:
        raise ValueError(
            f"normalize must be true, false or a mapping (e.g. {{norm_obs: true}}), got "
            f"{value!r} (a string would have to be evaluated as Python)"
        )
    if gamma is not None:
        settings["gamma"] = gamma
    return settings


class _StopOnInterrupt:
    """Ctrl-C during training as a request, not an exception: the first SIGINT sets
    :attr:`requested` and the SB3 callback ends ``learn`` at the next env step (an
    exception raised inside a compiled numba call would surface as a SystemError and
    lose the run); a second SIGINT raises KeyboardInterrupt at once."""

    def __init__(self) -> None:
        from stable_baselines3.common.callbacks import BaseCallback

        self.requested = False
        owner = self

        class Callback(BaseCallback):
            def _on_step(self) -> bool:
                return not owner.requested

        self.callback = Callback()

    @contextlib.contextmanager
    def catching_sigint(self):
        if threading.current_thread() is not threading.main_thread():
            yield  # signal handlers belong to the main thread: Ctrl-C raises as before
            return

        def request(signum, frame) -> None:
            if self.requested:
                raise KeyboardInterrupt
            self.requested = True

        previous = signal.signal(signal.SIGINT, request)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)


def _env_step_counter():
    """An SB3 callback whose ``env_steps`` counts env steps: one per copy and agent step,
    or its ``info["held_steps"]`` under an action hold (:mod:`agents.action_hold`)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class EnvStepCounter(BaseCallback):
        env_steps = 0

        def _on_step(self) -> bool:
            self.env_steps += sum(int(info.get("held_steps", 1)) for info in self.locals["infos"])
            return True

    return EnvStepCounter()


class TrainingInterrupted(KeyboardInterrupt):
    """Ctrl-C during training, after the partial run was saved to ``folder``."""

    def __init__(self, folder: Path, steps_done: int) -> None:
        super().__init__(f"interrupted after {steps_done} steps; saved to {folder}")
        self.folder, self.steps_done = folder, steps_done


def train(
    env_id: str,
    out: str | Path,
    algo: str = "ppo",
    steps: int | None = None,
    seed: int = 0,
    observation: str | None = None,
    estimator: str | None = None,
    n_envs: int | None = None,
    progress_bar: bool = True,
    frame: str | None = None,
    overrides: dict[str, Any] | None = None,
    overwrite: bool = False,
    vectorization: str = "native",
) -> Path:
    """Train and save; returns the output folder.

    Every setting not given comes from the env's entry in
    ``agents/hyperparams/{algo}.yaml`` (:func:`load_entry`): ``steps`` (``n_timesteps``),
    ``n_envs``, the observation (``env_kwargs``: used when none of ``observation``,
    ``estimator``, ``frame`` is given; see :func:`observation_settings`).
    ``overrides``: hyperparameters that replace the file's (top-level keys, e.g.
    ``{"policy_kwargs": {...}}``), recorded in config.json like the rest.

    ``vectorization``: ``"native"`` (default) steps the copies in the env's native vector
    env (one compiled call for all, estimators included; :mod:`agents.native_vec_env`)
    when the ID has one, else falls back to ``"sync"``: one Python env per copy
    (SB3's ``make_vec_env``). The same seeds give copy i the seed ``seed + i`` either way.

    ``frame``: of a state observation, default :func:`default_frame` (the body frame
    for the true state and for an estimate, which makes the policy blind to the rigid
    rotation that the cost ignores and that actuation cannot undo; on the locomotion envs
    the goal frame).
    """
    import stable_baselines3
    import torch
    from stable_baselines3 import PPO, SAC
    from stable_baselines3.common.callbacks import CallbackList
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    if vectorization not in VECTORIZATIONS:
        raise ValueError(f"vectorization must be one of {VECTORIZATIONS}, got {vectorization!r}")
    entry = load_entry(algo, env_id)
    hp = load_hyperparameters(algo, env_id, overrides)
    observation, estimator, frame = observation_settings(
        entry, observation, estimator, frame, env_id=env_id
    )
    kwargs = env_kwargs(observation, estimator, frame)
    normalize = _normalize_settings(entry.get("normalize", False), hp.get("gamma"))
    policy = entry["policy"]
    if not isinstance(policy, str) or "." in policy:
        raise ValueError(
            f"{algo}.yaml, {env_id}: policy must be an SB3 policy name, got {policy!r}"
        )
    steps = int(entry["n_timesteps"] if steps is None else steps)
    count = int(n_envs or entry.get("n_envs", 1))
    env_wrapper = (overrides or {}).get("env_wrapper", entry.get("env_wrapper"))
    hold = hold_steps_of(env_wrapper)
    # everything above raises before anything is written
    out = outputs.check_output_folder(out, "--out", empty=not overwrite)
    torch.set_num_threads(1)
    clear_run_files(out)
    (out / MONITOR).mkdir(parents=True, exist_ok=True)
    if vectorization == "native" and not can_use_native(env_id):
        vectorization = "sync"
    if vectorization == "native":
        venv = VecMonitor(native_vec_env(env_id, count, kwargs), str(out / MONITOR / "native"))
        venv.seed(seed)
        venv = vec_action_hold(venv, hold)
    else:
        venv = make_vec_env(
            env_id,
            n_envs=count,
            seed=seed,
            env_kwargs=kwargs,
            monitor_dir=str(out / MONITOR),
            wrapper_class=None if hold == 1 else functools.partial(ActionHold, steps=hold),
        )
    if normalize is not None:
        venv = VecNormalize(venv, **normalize)
    algorithm = {"ppo": PPO, "sac": SAC}[algo]
    model = algorithm(policy, venv, seed=seed, device="cpu", verbose=0, **hp)
    stop = _StopOnInterrupt()
    counter = _env_step_counter()
    interrupted = False
    try:
        with stop.catching_sigint():
            model.learn(
                total_timesteps=steps,
                progress_bar=progress_bar,
                callback=CallbackList([stop.callback, counter]),
            )
    except KeyboardInterrupt:
        interrupted = True  # keep what was trained: saved below, marked incomplete
    interrupted = interrupted or stop.requested
    config = {
        "env": env_id,
        "env_kwargs": kwargs,
        "observation": observed(observation, estimator),
        "estimator": estimator,
        "frame": frame,
        "algo": algo,
        "policy": policy,
        "steps": steps,
        "action_hold": hold,
        "env_wrapper": env_wrapper,
        "seed": int(seed),
        "n_envs": count,
        "vectorization": vectorization,
        "normalize": normalize is not None,
        "normalize_kwargs": normalize,
        "hyperparameters": hp,
        "hyperparameter_file": hyperparameter_file(algo),
        "overrides": overrides or {},
        "versions": {
            "python": platform.python_version(),
            "stable_baselines3": stable_baselines3.__version__,
            "gymnasium": gym.__version__,
            "torch": torch.__version__,
        },
        "observation_shape": list(venv.observation_space.shape),
        "complete": not interrupted,
        "steps_done": int(model.num_timesteps),
        "env_steps_done": int(counter.env_steps),
    }
    normalizer = ObservationNormalizer.from_vec_normalize(venv) if normalize else None
    save_run(out, model, normalizer, config)
    venv.close()
    if interrupted:
        raise TrainingInterrupted(out, int(model.num_timesteps))
    return out


def _observation_flags(args) -> tuple[str | None, str | None, str | None]:
    """(observation, estimator, frame) of ``tenseg train``'s flags; all None when none
    is given (then the hyperparameter file's env_kwargs apply)."""
    estimator = args.estimator
    if estimator is None and args.observation is None and args.frame is None:
        return None, None, None
    if estimator == "none":
        estimator = None
    return args.observation or "measurement", estimator, args.frame


def run(args) -> int:
    """``tenseg train`` entry point."""
    observation, estimator, frame = _observation_flags(args)
    try:
        observation, estimator, frame = observation_settings(
            load_entry(args.algo, args.env), observation, estimator, frame, env_id=args.env
        )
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
            observation=observation,
            estimator=estimator,
            n_envs=args.n_envs,
            progress_bar=not args.no_progress,
            frame=frame,
            overwrite=args.overwrite,
            vectorization=getattr(args, "vectorization", "native"),
        )
    except TrainingInterrupted as stop:
        print(f"tenseg train: {stop}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("tenseg train: interrupted before training started; nothing saved", file=sys.stderr)
        return 130
    print(f"saved {args.algo} model, config and monitor logs to {folder}")
    return 0
