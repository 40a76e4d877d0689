"""Unscented Kalman filter on filterpy's ``UnscentedKalmanFilter``.

Sigma points: ``MerweScaledSigmaPoints(n, alpha, beta, kappa)``. Default
alpha = 1, beta = 2, kappa = 0: then lambda = alpha^2 (n + kappa) - n = 0, the mean
weight of the centre point is 0 and every covariance weight is non-negative, so the
predicted covariance is a sum of PSD terms plus Q and cannot turn indefinite. (Small
alpha such as 1e-3 gives a centre weight near -1e6 and loses definiteness easily.)

Robustness rule: before sigma points are drawn (every predict and update) P is
symmetrised, and if its Cholesky fails its eigenvalues are clipped to at least
``eps = max(1e-15, 1e-12 * max|P_ij|)`` (see ``_linalg.repair_covariance``); the
square root handed to filterpy also falls back to this repair on ``LinAlgError``.
P is symmetrised (and repaired the same way) after every step, so it stays
symmetric positive definite.

The control u reaches ``fx(x, dt, u=u)`` through filterpy's ``predict(**fx_args)``.
Dropouts: filterpy's UKF has a fixed dim_z, so the update passes a reduced
measurement function ``hx(x)[rows]`` and ``R[rows, rows]`` for the finite rows of y
(filterpy's update rebuilds its measurement sigma points per call, so this is
exact). The sigma points for the update are redrawn from the current (x, P), so an
update may come first (``step`` order) or follow a manual change of x or P.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_vector
from ._linalg import repair_covariance, robust_sqrt
from .base import Estimator
from .ekf import _check_system
from .systems import NonlinearSystem

__all__ = ["UKF"]


class UKF(Estimator):
    """Unscented Kalman filter (see the module docstring).

    Parameters
    ----------
    system : NonlinearSystem (only f and h are used).
    alpha, beta, kappa : Merwe scaled sigma point parameters (default 1, 2, 0).
    x0 : (dim_x,) initial prior mean, default zeros.
    P0 : (dim_x, dim_x) initial prior covariance, default identity; a singular or
        slightly indefinite P0 is repaired, not rejected.

    ``kf`` is the underlying filterpy object.
    """

    name = "ukf"

    def __init__(
        self,
        system: NonlinearSystem,
        alpha: float = 1.0,
        beta: float = 2.0,
        kappa: float = 0.0,
        x0: ArrayLike | None = None,
        P0: ArrayLike | None = None,
    ) -> None:
        self.system = _check_system(system)
        super().__init__(system.dim_x, system.dim_u, system.dim_y)
        if not alpha > 0:
            raise ValueError(f"alpha must be > 0, got {alpha}")
        self.points = MerweScaledSigmaPoints(
            self.dim_x, alpha=alpha, beta=beta, kappa=kappa, sqrt_method=robust_sqrt
        )
        n, p = self.dim_x, self.dim_y

        def fx(x: Array, dt: float, u: Array) -> Array:
            return as_vector(self.system.f(x, u), n, "system.f(x, u)")

        def hx(x: Array) -> Array:
            return as_vector(self.system.h(x), p, "system.h(x)")

        self._hx = hx
        self.kf = UnscentedKalmanFilter(
            n, p, float(system.dt), hx, fx, self.points, sqrt_fn=robust_sqrt
        )
        self.kf.Q = as_covariance(system.Q, n, "system.Q")
        self.kf.R = as_covariance(system.R, p, "system.R")
        self.reset(x0, P0)

    @property
    def x(self) -> Array:
        return self.kf.x

    @x.setter
    def x(self, value: ArrayLike) -> None:
        self.kf.x = self.check_x(value)

    @property
    def P(self) -> Array:
        return self.kf.P

    @P.setter
    def P(self, value: ArrayLike) -> None:
        self.kf.P = repair_covariance(as_covariance(value, self.dim_x, "P"))

    def _reset(self, x0: Array, P0: Array | None) -> None:
        self.kf.x = x0.copy()
        self.kf.P = np.eye(self.dim_x) if P0 is None else repair_covariance(P0)
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def _predict(self, u: Array) -> None:
        kf = self.kf
        kf.P = repair_covariance(kf.P)
        kf.predict(u=u)
        kf.P = repair_covariance(kf.P)
        kf.P_prior = kf.P.copy()

    def _update(self, y: Array, rows: Array) -> None:
        kf = self.kf
        kf.P = repair_covariance(kf.P)
        kf.sigmas_f = self.points.sigma_points(kf.x, kf.P)
        R = kf.R[np.ix_(rows, rows)]

        def hx_rows(x: Array) -> Array:
            return self._hx(x)[rows]

        try:
            kf.update(y, R=R, hx=hx_rows)
        except np.linalg.LinAlgError:
            raise ValueError("innovation covariance of the UKF update is singular") from None
        kf.P = repair_covariance(kf.P)
        self.y_res = np.array(kf.y)
        self.S = np.array(kf.S)
