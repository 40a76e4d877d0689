"""The named estimators for a :class:`~tenseg_gym.sensing.system.TensegritySystem`:
how ``"ekf"``, ``"ukf"``, ``"kalman"``, ``"luenberger"`` (or any registered name) are
built on a tensegrity's sampled system, used alike by the estimator wrapper of the envs
and by ``tenseg bench``."""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from estimators import (
    BoundedMeasurement,
    Estimator,
    LinearizableSystem,
    LinearSystem,
    OffsetAugmented,
    make_estimator,
)

from .anchors import ANCHORED_BASES

#: the filters that carry a sensor's constant offsets as states (``sensor_offsets``), by
#: name: those that run on an augmented system
OFFSET_ESTIMATORS = ANCHORED_BASES


@runtime_checkable
class EstimationPlant(LinearizableSystem, Protocol):
    """What :func:`build_estimator` needs of a plant: the ``estimators`` protocols
    (f, F, h, H, Q, R, dt, ``linearize``) plus ``continuous_linearization(x, u) ->
    LinearSystem``, the continuous linearisation with Q as a spectral density (for the
    paper's Luenberger observer). :class:`~tenseg_gym.sensing.TensegritySystem`
    implements it."""

    def continuous_linearization(
        self, x: np.ndarray | None = None, u: np.ndarray | None = None
    ) -> LinearSystem: ...


#: 1/s. Internal sensors cannot see the rigid rotation, a mode that does not decay, so
#: the steady-state gains of "kalman" and "luenberger" are designed with this margin
#: (estimators' ``stability_margin``); their covariance/gain for that mode is then finite.
DESIGN_MARGIN = 0.05


def measurement_bound(system: object) -> np.ndarray | None:
    """(dim_y,) largest plausible |reading| of ``system``'s sensor, in its units: the
    bound a :class:`~estimators.BoundedMeasurement` declares (a TensegritySystem: its
    sensor's ``reading_bound``, a multiple of the structure's size); None otherwise."""
    return system.measurement_bound if isinstance(system, BoundedMeasurement) else None


def build_estimator(
    name: str, system: EstimationPlant, x_eq: np.ndarray, P0: np.ndarray, **options: Any
) -> Estimator:
    """The estimator called ``name`` for ``system``, started at x_eq (dim_x,) with P0.

    ``"ekf"``/``"ukf"`` (and any other registered name) run on the sampled system itself;
    ``"kalman"`` is linearised at x_eq; ``"luenberger"`` is the paper's continuous
    observer on the continuous linearisation at x_eq, with the system's noise
    intensities as Riccati weights (override with ``Q=``, ``R=``). Both steady-state
    designs use ``stability_margin=DESIGN_MARGIN`` (1/s) because the rigid rotation,
    which internal sensors cannot see, does not decay. Readings beyond the sensor's
    physical range (:func:`measurement_bound`) are rejected as dropouts and counted in
    ``est.rejected`` (override with ``measurement_bound=``; None: the default, inf: no
    bound). ``options`` go to ``estimators.make_estimator``.
    """
    if not isinstance(system, EstimationPlant):
        raise TypeError(
            f"build_estimator needs an EstimationPlant (a TensegritySystem), got "
            f"{type(system).__name__}"
        )
    if name in ("luenberger", "kalman"):
        options.setdefault("stability_margin", DESIGN_MARGIN)
    if name == "luenberger":
        linear = system.continuous_linearization(x_eq)
        options.setdefault("Q", linear.Q)
        options.setdefault("R", linear.R)
        est = make_estimator(name, linear, dt=system.dt, x0=x_eq, **options)
    elif name == "kalman":
        est = make_estimator(name, system, x0=x_eq, x_lin=x_eq, **options)
    else:
        est = make_estimator(name, system, x0=x_eq, P0=P0, **options)
    if options.get("measurement_bound") is None:  # set here: any registered factory works
        est.measurement_bound = measurement_bound(system)
    return est


def build_offset_estimator(
    name: str, system: Any, x_eq: np.ndarray, P0: np.ndarray, **options: Any
) -> tuple[Estimator, OffsetAugmented, np.ndarray, np.ndarray]:
    """The estimator ``name`` (one of :data:`OFFSET_ESTIMATORS`) carrying the constant
    offsets of ``system``'s readings (a gyroscope's bias, ``Gyroscope(bias_std=...)``) as
    extra states: ``estimators.OffsetAugmented`` on the reading rows whose ``offset_std``
    is > 0, started at [x_eq, 0] with blockdiag(P0, diag(offset_std^2)) (what
    ``sensor_offsets=True`` runs). Returns (estimator, augmented system, x0 (dim_x + k,),
    P0 (dim_x + k, dim_x + k)). Readings beyond the sensor's range are rejected as in
    :func:`build_estimator`. ValueError for another name or a sensor without offsets."""
    if name not in OFFSET_ESTIMATORS:
        raise ValueError(f"sensor_offsets runs {OFFSET_ESTIMATORS} (by name), got {name!r}")
    std = system.sensor.offset_std(system.model)
    rows = np.flatnonzero(std > 0)
    if rows.size == 0:
        raise ValueError(
            f"sensor_offsets: {system.sensor.name} has no offsets (every offset_std "
            "is 0: give a Gyroscope a bias_std)"
        )
    offsets = OffsetAugmented(system, rows)
    x0, P0_offsets = offsets.join(x_eq), offsets.initial_covariance(P0, std[rows])
    est = make_estimator(name, offsets, x0=x0, P0=P0_offsets, **options)
    if options.get("measurement_bound") is None:
        est.measurement_bound = measurement_bound(system)
    return est, offsets, x0, P0_offsets
