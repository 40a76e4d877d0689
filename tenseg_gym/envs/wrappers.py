"""Wrappers between a tensegrity env and the agent: a state estimator, and the body
frame for state observations."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from estimators import Estimator, OffsetAugmented

from ..sensing.anchors import ANCHORED_BASES, AnchoredFilter, anchored_name
from ..sensing.estimation import build_estimator, build_offset_estimator
from ..sensing.frames import body_frame_rotation, body_frame_state, goal_frame_state
from .shape_control import TensegrityShapeEnv
from .task import OBSERVATION_BOUND

#: the estimators ``contact_anchors=True`` and ``sensor_offsets=True`` run (by name, on
#: the augmented system)
ANCHORED_ESTIMATORS = ANCHORED_BASES


class EstimatorWrapper(gym.Wrapper):
    """Replace the observation by a state estimate built from the env's measurements.

    Args:
        env: a tensegrity env (``env.unwrapped`` a :class:`TensegrityShapeEnv`) with
            ``observation="measurement"``.
        estimator: a name (``"ekf"``, ``"ukf"``, ``"kalman"``, ``"luenberger"`` or any name
            registered with ``estimators.register_estimator``) or an ``Estimator``
            built for ``env.unwrapped.control_view().system``.
        include_covariance: append the diagonal of P to the observation (zeros for an
            estimator without covariance).
        contact_anchors: on the ground, run ``estimator`` + ``"+anchors"``
            (:class:`~tenseg_gym.sensing.anchors.AnchoredFilter`: the filter on a
            :class:`~tenseg_gym.sensing.ContactAnchorSystem`, the stuck end caps' anchors
            as extra states, their flags advanced along the estimate): the model an
            accelerometer on the ground needs. ``"ekf"``, ``"ukf"`` or ``"quotient-ekf"``
            by name; the same as ``estimator="ekf+anchors"`` etc. The observation,
            ``info["estimate"]`` and ``info["covariance"]`` stay those of the env's state
            (the anchors marginalised out); with an anchored filter (either way)
            ``info["contact_anchors"]`` adds the anchors' estimate (n, dim - 1), m.
        sensor_offsets: carry the sensor's constant per-episode offsets (a gyroscope's
            bias, ``Gyroscope(bias_std=...)``) as extra states
            (``estimators.OffsetAugmented`` on the readings whose ``offset_std`` is > 0,
            prior N(0, offset_std^2)); names as for ``contact_anchors``, not both. The
            observation and ``info["estimate"]``/``info["covariance"]`` stay the env's
            state; ``info["sensor_offsets"]`` adds the offsets' estimate (k,) in the
            readings' units.
        **options: passed to ``build_estimator`` / ``make_estimator``; ``P0`` replaces the
            initial covariance (default: the env's, that of its reset distribution) at
            every reset.

    Per step the estimator predicts with the rest-length command the env held over the
    step (the env's ``rest_length_change`` property) and updates with the new reading,
    ``info["measurement"]`` of the wrapped env, NaN (a dropout for the estimator) where
    ``info["sampled"]`` is False (a multi-rate suite's unsampled readings, contact
    pseudo-measurements of nodes off the ground).
    On reset it starts at the equilibrium state with the env's initial covariance and
    updates with the first reading. The estimator sees the same model, sample time,
    substeps and noise levels as the env: the filter's model is right, so its
    covariance can be honest. A quotient filter (``"quotient-ekf"``,
    ``"quotient-ekf-2"``) reports its estimate in the body frame (aligned with the
    equilibrium): compare it with ``info["state"]`` through the shape
    (``tenseg_gym.sensing.shape_nees``).

    Observation: ``Box(-1e6, 1e6, (dim_x,) or (2 dim_x,), float64)``, the posterior
    estimate x[k|k] (and diag P[k|k]), followed by the env's task entries (a locomotion
    env's goal direction) unchanged. ``info`` adds ``estimate`` and ``covariance``.

    Named estimators are built by :func:`tenseg_gym.sensing.build_estimator`.
    """

    def __init__(
        self,
        env: gym.Env,
        estimator: str | Estimator = "ekf",
        include_covariance: bool = False,
        contact_anchors: bool = False,
        sensor_offsets: bool = False,
        **options: Any,
    ) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, TensegrityShapeEnv):
            raise TypeError(f"EstimatorWrapper needs a tensegrity env, got {type(base).__name__}")
        if base.observation_mode != "measurement":
            raise ValueError("EstimatorWrapper needs observation='measurement'")
        self.base = base
        view = base.control_view()
        self.system = view.system
        self.x_eq = view.x_eq
        self.P0 = np.asarray(options.pop("P0", view.initial_covariance), dtype=float)
        self.offsets: OffsetAugmented | None = None
        self._prior = (self.x_eq, self.P0)  # (x0, P0) of every reset
        if contact_anchors and sensor_offsets:
            raise ValueError("contact_anchors and sensor_offsets do not combine yet")
        if contact_anchors:
            estimator = anchored_name(estimator, self.system)
        if sensor_offsets:
            self.estimator, self.offsets, *self._prior = build_offset_estimator(
                estimator, self.system, self.x_eq, self.P0, **options
            )
        elif isinstance(estimator, Estimator):
            if (estimator.dim_x, estimator.dim_y) != (self.system.dim_x, self.system.dim_y):
                raise ValueError(
                    f"estimator has dim_x={estimator.dim_x}, dim_y={estimator.dim_y}; the env "
                    f"needs dim_x={self.system.dim_x}, dim_y={self.system.dim_y}"
                )
            self.estimator = estimator
        else:
            self.estimator = build_estimator(
                str(estimator), self.system, self.x_eq, self.P0, **options
            )
        self.include_covariance = bool(include_covariance)
        self.n_features = base.task.n_features
        size = self.system.dim_x * (2 if self.include_covariance else 1) + self.n_features
        bound = OBSERVATION_BOUND
        self.observation_space = spaces.Box(-bound, bound, (size,), dtype=np.float64)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        observation, info = self.env.reset(seed=seed, options=options)
        self.estimator.reset(*self._prior)
        # the first reading is taken under no rest-length change (an accelerometer's h
        # reads the held control: not the last episode's)
        self.system.held_control = np.zeros(self.system.dim_u)
        self.estimator.update(self._reading(observation, info))
        return self._observe(observation, info)

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        self.estimator.predict(self.base.rest_length_change)
        self.estimator.update(self._reading(observation, info))
        obs, info = self._observe(observation, info)
        return obs, reward, terminated, truncated, info

    def _reading(self, observation: np.ndarray, info: dict) -> np.ndarray:
        """The sensor reading: ``info["measurement"]``, NaN where ``info["sampled"]`` is
        False (a dropout), else the observation without its task entries."""
        if "measurement" in info:
            y = np.asarray(info["measurement"], dtype=np.float64)
            if "sampled" in info:
                y = np.where(info["sampled"], y, np.nan)
            return y
        return observation[: observation.shape[0] - self.n_features]

    def _observe(self, observation: np.ndarray, info: dict) -> tuple[np.ndarray, dict]:
        x = np.array(self.estimator.x_post, dtype=np.float64)
        P = self.estimator.P_post
        info = dict(info)
        if self.offsets is not None:  # the env's state: the offsets marginalised out
            d = self.system.dim_x
            info["sensor_offsets"] = x[d:].copy()
            x, P = x[:d], None if P is None else np.asarray(P)[:d, :d]
        info["estimate"] = x.copy()
        info["covariance"] = None if P is None else np.array(P)
        if not np.all(np.isfinite(x)):
            raise RuntimeError(f"{self.estimator.name} produced a non-finite estimate")
        if isinstance(self.estimator, AnchoredFilter):
            info["contact_anchors"] = self.estimator.anchors
        if self.include_covariance:
            diag = np.zeros_like(x) if P is None else np.diag(P).copy()
            x = np.concatenate([x, diag])
        features = observation[observation.shape[0] - self.n_features :]
        return np.concatenate([x, features]), info


class BodyFrameObservation(gym.ObservationWrapper):
    """Give a state observation (the true state, or an :class:`EstimatorWrapper`'s
    estimate) in the body frame: rotated about the centre of mass so that its node
    positions best match the equilibrium (:func:`tenseg_gym.frames.body_frame_state`).

    The observation space is unchanged ((dim_x + c,) float64, c the task entries, which are
    turned into the same frame: a locomotion env's goal direction). A rigid rotation of the
    structure then no longer changes the observation, as it does not change the cost.
    ``info`` is left as is (``state``, ``estimate`` stay in the world frame).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, TensegrityShapeEnv):
            raise TypeError(
                f"BodyFrameObservation needs a tensegrity env, got {type(base).__name__}"
            )
        estimating = any(isinstance(e, EstimatorWrapper) for e in wrapper_chain(env))
        if not estimating and base.observation_mode != "state":
            raise ValueError(
                "frame='body' rotates a state: use observation='state' or an estimator "
                "(raw readings have no frame)"
            )
        if any(getattr(e, "include_covariance", False) for e in wrapper_chain(env)):
            raise ValueError("frame='body' does not rotate covariances: drop include_covariance")
        view = base.control_view()
        self.system, self.r_eq = view.system, view.r_eq
        self.task = base.task
        expected = (self.system.dim_x + self.task.n_features,)
        if env.observation_space.shape != expected:
            raise ValueError(
                f"expected a state observation of shape {expected}, "
                f"got {env.observation_space.shape}"
            )

    def observation(self, observation: np.ndarray) -> np.ndarray:
        dim_x = self.system.dim_x
        x = observation[:dim_x]
        if not self.task.n_features:
            return body_frame_state(self.system, x, self.r_eq)
        rotation = body_frame_rotation(self.system, x, self.r_eq)
        features = self.task.rotate_features(observation[dim_x:], rotation)
        return np.concatenate([body_frame_state(self.system, x, self.r_eq), features])


class GoalFrameObservation(gym.ObservationWrapper):
    """Give a locomotion env's state observation (the true state, or an
    :class:`EstimatorWrapper`'s estimate) in the goal frame: origin on the ground below
    the centre of mass, z up, x along the goal direction
    (:func:`tenseg_gym.sensing.frames.goal_frame_state`); the goal entries become
    (1, 0, 0). The observation space is unchanged ((dim_x + 3,) float64). The rolling task
    looks the same from every heading and place, so a policy sees one task instead of
    one per goal. ``info`` is left as is (world frame).
    """

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        base = env.unwrapped
        if not isinstance(base, TensegrityShapeEnv) or base.task.n_features != 3:
            raise ValueError(
                "frame='goal' needs a locomotion env (a goal direction in the observation: "
                "TensegGym/IcosahedronRoll-v0, PrismRoll-v0)"
            )
        if not estimates_state(env):
            raise ValueError(
                "frame='goal' turns a state: use observation='state' or an estimator "
                "(raw readings have no frame)"
            )
        if any(getattr(e, "include_covariance", False) for e in wrapper_chain(env)):
            raise ValueError("frame='goal' does not turn covariances: drop include_covariance")
        self.system = base.control_view().system

    def observation(self, observation: np.ndarray) -> np.ndarray:
        dim_x = self.system.dim_x
        x, goal = observation[:dim_x], observation[dim_x:]
        return np.concatenate([goal_frame_state(self.system, x, goal), [1.0, 0.0, 0.0]])


def wrapper_chain(env: gym.Env):
    """The wrappers of ``env``, outermost first."""
    while isinstance(env, gym.Wrapper):
        yield env
        env = env.env


def estimates_state(env: gym.Env) -> bool:
    """True when ``env``'s observation starts with a state: an :class:`EstimatorWrapper`
    in its chain, or a base env with ``observation="state"``."""
    if any(isinstance(e, EstimatorWrapper) for e in wrapper_chain(env)):
        return True
    return (
        isinstance(env.unwrapped, TensegrityShapeEnv) and env.unwrapped.observation_mode == "state"
    )
