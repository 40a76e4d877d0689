"""Name -> estimator factory registry.

``make_estimator(name, system, **kwargs)`` builds an estimator from whatever model the
caller has. A *factory* is any callable ``factory(system, **kwargs) -> Estimator``.
Every built-in factory accepts ``x0`` (dim_x,) and ``P0`` (dim_x, dim_x), used to
``reset`` the estimator (P0 is ignored by estimators without a propagated covariance).

Built-ins and what they need:

``"luenberger"`` -> :class:`~estimators.luenberger.Luenberger`
    * a continuous LinearSystem plus ``dt`` (s): the paper's continuous Riccati
      observer (``lqe``), ZOH-discretised; or
    * a discrete LinearSystem: discrete predictor observer (``dlqe`` gain); or
    * a NonlinearSystem with ``linearize(x, u)``: linearised at ``x_lin`` (default
      ``x0``) and ``u_lin`` (default zeros), then as a discrete LinearSystem.
    Optional ``Q``, ``R`` (design weights, default the system's), ``L`` (gain),
    ``stability_margin`` (1/s, gain designed on a shifted A; see Luenberger).
``"kalman"`` -> :class:`~estimators.kalman.SteadyStateKalman`
    Same three kinds of ``system`` as "luenberger" (continuous needs ``dt``); the
    system's Q and R are used; optional ``stability_margin`` as for "luenberger".
``"ekf"`` -> :class:`~estimators.ekf.EKF`
    A NonlinearSystem, or a LinearSystem (continuous needs ``dt``) viewed through
    :func:`~estimators.systems.as_nonlinear`.
``"iekf"`` -> :class:`~estimators.ekf.EKF` with ``iterations`` (default
    :data:`~estimators.ekf.IEKF_ITERATIONS`): the iterated EKF (``estimators.iterated``).
    ``"ekf"`` takes ``iterations`` too (default 1).
``"quotient-ekf"`` -> :class:`~estimators.quotient_ekf.QuotientEKF`
    A NonlinearSystem that also implements
    :class:`~estimators.quotient_ekf.Symmetry` (``canonical(x)``).
``"quotient-ekf-2"`` -> :class:`~estimators.second_order_quotient.SecondOrderQuotientEKF`
    As "quotient-ekf", the system also implementing
    :class:`~estimators.second_order_quotient.InvariantMoments`.
``"ukf"`` -> :class:`~estimators.ukf.UKF`
    As "ekf"; optional ``alpha``, ``beta``, ``kappa`` (default 1, 2, 0).

Every built-in factory also accepts ``measurement_bound`` (a scalar or (dim_y,), the
largest plausible |y_i|; readings beyond it are rejected as dropouts and counted in
``est.rejected``, see ``estimators.base``); by default the ``system``'s own
``measurement_bound`` attribute, if it has one.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .base import Estimator
from .ekf import EKF, IEKF_ITERATIONS
from .kalman import SteadyStateKalman
from .luenberger import Luenberger
from .quotient_ekf import QuotientEKF
from .second_order_quotient import SecondOrderQuotientEKF
from .systems import LinearizableSystem, LinearSystem, NonlinearSystem, as_nonlinear
from .ukf import UKF

__all__ = ["available_estimators", "make_estimator", "register_estimator"]

Factory = Callable[..., Estimator]
_REGISTRY: dict[str, Factory] = {}


def register_estimator(name: str, factory: Factory, *, overwrite: bool = False) -> None:
    """Register ``factory(system, **kwargs) -> Estimator`` under ``name``.

    Raises ValueError if the name is taken (unless ``overwrite``) or not a string.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"estimator name must be a non-empty string, got {name!r}")
    if not callable(factory):
        raise ValueError(f"factory for {name!r} must be callable")
    if name in _REGISTRY and not overwrite:
        raise ValueError(f"estimator {name!r} is already registered (pass overwrite=True)")
    _REGISTRY[name] = factory


def available_estimators() -> list[str]:
    """Sorted names accepted by :func:`make_estimator`."""
    return sorted(_REGISTRY)


def make_estimator(name: str, system: Any, **kwargs: Any) -> Estimator:
    """Build the estimator registered as ``name`` for ``system`` (see module docstring)."""
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown estimator {name!r}; choose one of: {', '.join(available_estimators())}"
        )
    return _REGISTRY[name](system, **kwargs)


def _linear(
    system: Any, x0: ArrayLike | None, x_lin: ArrayLike | None, u_lin: ArrayLike | None
) -> LinearSystem:
    """A LinearSystem from a LinearSystem or a linearisable NonlinearSystem."""
    if isinstance(system, LinearSystem):
        if x_lin is not None or u_lin is not None:
            raise ValueError("x_lin/u_lin only apply to a NonlinearSystem")
        return system
    if not isinstance(system, LinearizableSystem):
        raise ValueError(
            "expected a LinearSystem or a NonlinearSystem with linearize(x, u), got "
            f"{type(system).__name__}"
        )
    point = x_lin if x_lin is not None else x0
    if point is None:
        raise ValueError("linearising a NonlinearSystem needs x_lin (or x0)")
    u = np.zeros(system.dim_u) if u_lin is None else u_lin
    return system.linearize(np.asarray(point, dtype=float), np.asarray(u, dtype=float))


def _reset(est: Estimator, x0: ArrayLike | None, P0: ArrayLike | None) -> Estimator:
    est.reset(x0, P0)
    return est


def _bound(system: Any, measurement_bound: ArrayLike | None) -> ArrayLike | None:
    """The bound given, else the system's ``measurement_bound`` attribute (or None)."""
    if measurement_bound is not None:
        return measurement_bound
    return getattr(system, "measurement_bound", None)


def _make_luenberger(
    system: Any,
    *,
    dt: float | None = None,
    Q: ArrayLike | None = None,
    R: ArrayLike | None = None,
    L: ArrayLike | None = None,
    x0: ArrayLike | None = None,
    P0: ArrayLike | None = None,
    x_lin: ArrayLike | None = None,
    u_lin: ArrayLike | None = None,
    stability_margin: float = 0.0,
    measurement_bound: ArrayLike | None = None,
) -> Estimator:
    lin = _linear(system, x0, x_lin, u_lin)
    observer = Luenberger(
        lin, Q=Q, R=R, dt=dt, L=L, stability_margin=stability_margin,
        measurement_bound=_bound(system, measurement_bound),
    )  # fmt: skip
    return _reset(observer, x0, P0)


def _make_kalman(
    system: Any,
    *,
    dt: float | None = None,
    x0: ArrayLike | None = None,
    P0: ArrayLike | None = None,
    x_lin: ArrayLike | None = None,
    u_lin: ArrayLike | None = None,
    stability_margin: float = 0.0,
    measurement_bound: ArrayLike | None = None,
) -> Estimator:
    lin = _linear(system, x0, x_lin, u_lin)
    bound = _bound(system, measurement_bound)
    kalman = SteadyStateKalman(
        lin, dt=dt, stability_margin=stability_margin, measurement_bound=bound
    )
    return _reset(kalman, x0, P0)


def _nonlinear(system: Any, dt: float | None) -> NonlinearSystem:
    return as_nonlinear(system, dt) if isinstance(system, LinearSystem) else system


def _extended_kalman_factory(cls: type, iterations: int | None = None) -> Factory:
    """The factory of an EKF-family filter ``cls(system, x0=, P0=, measurement_bound=)``
    (EKF, QuotientEKF, SecondOrderQuotientEKF): a LinearSystem is wrapped with
    :func:`as_nonlinear` (``dt``), the bound defaults to the system's. With
    ``iterations`` (the EKF's), the factory takes ``iterations=`` too, that by default."""
    default_iterations = iterations

    def make(
        system: Any,
        *,
        dt: float | None = None,
        x0: ArrayLike | None = None,
        P0: ArrayLike | None = None,
        measurement_bound: ArrayLike | None = None,
        iterations: int | None = None,
    ) -> Estimator:
        bound = _bound(system, measurement_bound)
        extra = {}
        if default_iterations is not None:
            extra["iterations"] = default_iterations if iterations is None else iterations
        elif iterations is not None:
            raise ValueError(
                f"{cls.name} takes no iterations (the iterated update is the EKF's: 'ekf' "
                "or 'iekf')"
            )
        return cls(_nonlinear(system, dt), x0=x0, P0=P0, measurement_bound=bound, **extra)

    return make


def _make_ukf(
    system: Any,
    *,
    dt: float | None = None,
    x0: ArrayLike | None = None,
    P0: ArrayLike | None = None,
    alpha: float = 1.0,
    beta: float = 2.0,
    kappa: float = 0.0,
    measurement_bound: ArrayLike | None = None,
) -> Estimator:
    return UKF(
        _nonlinear(system, dt), alpha=alpha, beta=beta, kappa=kappa, x0=x0, P0=P0,
        measurement_bound=_bound(system, measurement_bound),
    )  # fmt: skip


register_estimator("luenberger", _make_luenberger)
register_estimator("kalman", _make_kalman)
register_estimator("ekf", _extended_kalman_factory(EKF, iterations=1))
register_estimator("iekf", _extended_kalman_factory(EKF, iterations=IEKF_ITERATIONS))
register_estimator("quotient-ekf", _extended_kalman_factory(QuotientEKF))
register_estimator("quotient-ekf-2", _extended_kalman_factory(SecondOrderQuotientEKF))
register_estimator("ukf", _make_ukf)
