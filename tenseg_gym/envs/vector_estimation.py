"""The estimator and the frame of a native vector env: what
:class:`~tenseg_gym.envs.wrappers.EstimatorWrapper`,
:class:`~tenseg_gym.envs.wrappers.BodyFrameObservation` and
:class:`~tenseg_gym.envs.wrappers.GoalFrameObservation` do for one env, for all copies
at once (``estimators.batch``: the copies' filters advance in compiled batch calls)."""

from __future__ import annotations

from typing import Any

import numpy as np

from estimators import Estimator
from estimators.batch import BatchFilter, EstimatorArray, batch_filter

from ..sensing.anchors import AnchoredFilter, anchored_name
from ..sensing.estimation import build_estimator, build_offset_estimator
from ..sensing.frames import body_frame_state, goal_frame_state
from .task import ControlView

FRAMES = ("world", "body", "goal")


def check_observation_options(
    observation: str,
    estimator: Any,
    include_covariance: bool,
    estimator_options: dict | None,
    frame: str,
) -> None:
    """The errors ``make_shape_env`` and the wrappers give for these options, for the
    vector env (a ValueError or TypeError naming the option)."""
    if frame not in FRAMES:
        raise ValueError(f"frame must be one of {FRAMES}, got {frame!r}")
    if estimator is None:
        if include_covariance or estimator_options:
            raise ValueError("include_covariance and estimator_options need an estimator")
        if frame == "body" and observation != "state":
            raise ValueError(
                "frame='body' rotates a state: use observation='state' or an estimator "
                "(raw readings have no frame)"
            )
        if frame == "goal" and observation != "state":
            raise ValueError(
                "frame='goal' turns a state: use observation='state' or an estimator "
                "(raw readings have no frame)"
            )
        return
    if isinstance(estimator, Estimator):
        raise TypeError(
            "the native vector env builds one estimator per copy: pass its name "
            "(e.g. 'ekf'), not an Estimator instance"
        )
    if not isinstance(estimator, str):
        raise TypeError(f"estimator must be a name or None, got {estimator!r}")
    if observation != "measurement":
        raise ValueError("an estimator needs observation='measurement'")
    options = estimator_options or {}
    if options.get("contact_anchors") and options.get("sensor_offsets"):
        raise ValueError("contact_anchors and sensor_offsets do not combine yet")
    if frame == "body" and include_covariance:
        raise ValueError("frame='body' does not rotate covariances: drop include_covariance")
    if frame == "goal" and include_covariance:
        raise ValueError("frame='goal' does not turn covariances: drop include_covariance")


class VectorEstimation:
    """The estimates of ``num`` copies (``estimator`` by name, built as the single env's
    wrapper builds it, with ``estimator_options``; ``P0`` there replaces the initial
    covariance; ``contact_anchors=True`` runs the name's anchored filter, as the wrapper
    does) and the observations made of them.

    An anchored filter (``"ekf+anchors"``, or ``contact_anchors=True``) carries each copy's
    own stuck flags, so every copy runs its own single filter (``EstimatorArray``: a Python
    loop, the single env's cost times ``num``); :meth:`anchors` gives their anchors. With
    ``sensor_offsets=True`` each copy's filter carries the readings' constant offsets
    (:func:`~tenseg_gym.sensing.estimation.build_offset_estimator`, one filter per copy as
    well); the estimates and covariances are the env's state's (the offsets marginalised
    out) and :meth:`offsets` gives the offsets' estimates.

    Per env step: :meth:`reset` the copies that start an episode, :meth:`predict` the
    stepped ones with their held rest-length command, :meth:`update` all with their new
    readings; :meth:`observe` gives (obs (num, size), estimate, covariance).
    """

    def __init__(
        self,
        view: ControlView,
        num: int,
        estimator: str,
        include_covariance: bool = False,
        estimator_options: dict | None = None,
    ) -> None:
        options = dict(estimator_options or {})
        self.P0 = np.asarray(options.pop("P0", view.initial_covariance), dtype=float)
        system, x_eq, P0 = view.system, view.x_eq, self.P0
        self.name = str(estimator)
        if options.pop("contact_anchors", False):
            self.name = anchored_name(self.name, system)
        self.dim_x = system.dim_x
        #: the offsets' states carried by each copy's filter (``sensor_offsets=True``)
        self.n_offsets = 0
        if options.pop("sensor_offsets", False):
            probe, _, x0, P0 = build_offset_estimator(self.name, system, x_eq, P0, **options)
            self.n_offsets = probe.dim_x - self.dim_x

            def factory() -> Estimator:
                return build_offset_estimator(self.name, system, x_eq, self.P0, **options)[0]

        else:
            x0 = x_eq
            build_estimator(self.name, system, x_eq, P0, **dict(options))  # errors now, named

            def factory() -> Estimator:
                return build_estimator(self.name, system, x_eq, P0, **dict(options))

        self.filters: BatchFilter = batch_filter(factory, num, x0, P0)
        self.include_covariance = bool(include_covariance)
        self.has_covariance = self.filters.P_post is not None
        self.anchored = isinstance(self.filters.template, AnchoredFilter)

    @property
    def size(self) -> int:
        """Length of an observation."""
        return self.dim_x * (2 if self.include_covariance else 1)

    def reset(self, idx: np.ndarray) -> None:
        self.filters.reset(idx)

    def predict(self, idx: np.ndarray, U: np.ndarray) -> None:
        self.filters.predict(idx, U)

    def update(self, idx: np.ndarray, Y: np.ndarray) -> None:
        self.filters.update(idx, Y)

    def anchors(self) -> np.ndarray | None:
        """(num, n, dim - 1) m, each copy's estimate of its contact anchors (its filter's
        ``anchors``); None for a filter without them."""
        if not self.anchored:
            return None
        if not isinstance(self.filters, EstimatorArray):  # every copy its own filter
            raise TypeError(f"anchors need one filter per copy, got {type(self.filters).__name__}")
        return np.array([self.filters.slow[b].anchors for b in range(self.filters.num)])

    def offsets(self) -> np.ndarray | None:
        """(num, k) each copy's estimate of its readings' constant offsets, in the readings'
        units (``sensor_offsets=True``); None without them."""
        if not self.n_offsets:
            return None
        return self.filters.x_post[:, self.dim_x :].copy()

    def observe(self) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """(obs (num, size), estimates (num, dim_x), covariances (num, dim_x, dim_x) or
        None); RuntimeError for a non-finite estimate, as the single wrapper."""
        d = self.dim_x  # the env's state (offsets, if carried, marginalised out)
        x = self.filters.x_post[:, :d].copy()
        if not np.isfinite(x).all():
            b = int(np.flatnonzero(~np.isfinite(x).all(axis=1))[0])
            raise RuntimeError(f"copy {b}: {self.name} produced a non-finite estimate")
        P = None if self.filters.P_post is None else self.filters.P_post[:, :d, :d].copy()
        obs = x.copy()
        if self.include_covariance:
            diag = np.zeros_like(x) if P is None else np.diagonal(P, axis1=1, axis2=2)
            obs = np.concatenate([obs, diag], axis=1)
        return obs, x, P


def goal_frame_states(view: ControlView, X: np.ndarray, goals: np.ndarray) -> np.ndarray:
    """Each row of X (num, dim_x) in the goal frame of the same row of ``goals`` (num, 3),
    as ``GoalFrameObservation`` gives one (:func:`tenseg_gym.sensing.frames.goal_frame_state`)."""
    return np.array([goal_frame_state(view.system, x, g) for x, g in zip(X, goals, strict=True)])


def body_frame_states(view: ControlView, X: np.ndarray) -> np.ndarray:
    """Each row of X (num, dim_x) in the body frame, as ``BodyFrameObservation`` gives one
    (:func:`tenseg_gym.sensing.frames.body_frame_state`, row by row)."""
    return np.array([body_frame_state(view.system, x, view.r_eq) for x in X])
