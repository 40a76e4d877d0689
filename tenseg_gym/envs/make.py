"""The entry point of the registered IDs: a shape env, wrapped as its arguments ask."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from .locomotion import TensegrityRollEnv
from .shape_control import TensegrityShapeEnv
from .vector_estimation import FRAMES
from .wrappers import BodyFrameObservation, EstimatorWrapper, GoalFrameObservation


def make_shape_env(
    estimator: Any = None,
    include_covariance: bool = False,
    estimator_options: dict | None = None,
    frame: str = "world",
    **kwargs: Any,
) -> gym.Env:
    """Entry point of the registered IDs: the env, wrapped in an
    :class:`~tenseg_gym.envs.wrappers.EstimatorWrapper` when ``estimator`` is given, then in a
    :class:`~tenseg_gym.envs.wrappers.BodyFrameObservation` when ``frame="body"`` (a state
    observation, true or estimated, in the equilibrium-aligned frame), or in a
    :class:`~tenseg_gym.envs.wrappers.GoalFrameObservation` when ``frame="goal"``
    (locomotion envs: below the centre of mass, x along the goal)."""
    return _wrapped(
        TensegrityShapeEnv, estimator, include_covariance, estimator_options, frame, kwargs
    )


def make_roll_env(
    estimator: Any = None,
    include_covariance: bool = False,
    estimator_options: dict | None = None,
    frame: str = "world",
    **kwargs: Any,
) -> gym.Env:
    """Entry point of the locomotion IDs: a :class:`~tenseg_gym.envs.locomotion.TensegrityRollEnv`
    wrapped as :func:`make_shape_env` wraps a shape env."""
    return _wrapped(
        TensegrityRollEnv, estimator, include_covariance, estimator_options, frame, kwargs
    )


def _wrapped(
    env_class: type[TensegrityShapeEnv],
    estimator: Any,
    include_covariance: bool,
    estimator_options: dict | None,
    frame: str,
    kwargs: dict[str, Any],
) -> gym.Env:
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    env: gym.Env = env_class(**kwargs)
    if estimator is None:
        if include_covariance or estimator_options:
            raise ValueError("include_covariance and estimator_options need an estimator")
    else:
        env = EstimatorWrapper(
            env, estimator, include_covariance=include_covariance, **(estimator_options or {})
        )
    if frame == "goal":
        return GoalFrameObservation(env)
    return BodyFrameObservation(env) if frame == "body" else env
