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

Batched systems: if the system also offers ``f_batch(X (s, dim_x), u) -> (s, dim_x)``
(and/or ``h_batch(X (s, dim_x)) -> (s, dim_y)``), all sigma points are propagated (read)
in one call instead of one ``f`` (``h``) call per point; the filterpy object's
``compute_process_sigmas`` hook is overridden for f, and the update does filterpy's
steps itself for h (same formulas: S and x from the unscented transform, K = Pxz S^-1,
P -= K S K^T). The results equal the per-point path up to round-off.
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter, unscented_transform
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_vector
from ._linalg import repair_covariance, robust_sqrt
from .base import Estimator
from .ekf import _check_system
from .systems import BatchedDynamics, BatchedMeasurement, NonlinearSystem

__all__ = ["UKF"]


class _BatchUKF(UnscentedKalmanFilter):
    """filterpy's UKF with optional batched f (``fx_batch(sigmas, **fx_args)``)."""

    fx_batch = None

    def compute_process_sigmas(self, dt, fx=None, **fx_args):
        if self.fx_batch is None or fx is not None:
            return super().compute_process_sigmas(dt, fx, **fx_args)
        sigmas = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = self.fx_batch(sigmas, **fx_args)
        return None

    def cross_variance(self, x, z, sigmas_f, sigmas_h):
        if self.residual_x is np.subtract and self.residual_z is np.subtract:
            return (self.Wc[:, None] * (sigmas_f - x)).T @ (sigmas_h - z)
        return super().cross_variance(x, z, sigmas_f, sigmas_h)

    def update_with_sigmas(self, z, R, sigmas_h):
        """filterpy's ``update`` with the measurement sigma points already computed."""
        self.sigmas_h = sigmas_h
        zp, self.S = unscented_transform(
            sigmas_h, self.Wm, self.Wc, R, self.z_mean, self.residual_z
        )
        self.SI = self.inv(self.S)
        Pxz = self.cross_variance(self.x, zp, self.sigmas_f, sigmas_h)
        self.K = Pxz @ self.SI
        self.y = self.residual_z(z, zp)
        self.x = self.state_add(self.x, self.K @ self.y)
        self.P = self.P - self.K @ (self.S @ self.K.T)
        self.z = np.array(z, copy=True)
        self.x_post = self.x.copy()
        self.P_post = self.P.copy()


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
        self.kf = _BatchUKF(n, p, float(system.dt), hx, fx, self.points, sqrt_fn=robust_sqrt)
        if isinstance(system, BatchedDynamics):
            f_batch = system.f_batch

            def fx_batch(X: Array, u: Array) -> Array:
                out = np.asarray(f_batch(X, u), dtype=float)
                if out.shape != X.shape or not np.isfinite(out).all():
                    raise ValueError(
                        f"system.f_batch(X, u) must return finite values of shape {X.shape}"
                    )
                return out

            self.kf.fx_batch = fx_batch
        self._h_batch = system.h_batch if isinstance(system, BatchedMeasurement) else None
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
        R = kf.R if rows.size == self.dim_y else kf.R[np.ix_(rows, rows)]
        try:
            if self._h_batch is not None:
                sigmas_h = np.asarray(self._h_batch(kf.sigmas_f), dtype=float)
                shape = (kf.sigmas_f.shape[0], self.dim_y)
                if sigmas_h.shape != shape or not np.isfinite(sigmas_h).all():
                    raise ValueError(
                        f"system.h_batch(X) must return finite values of shape {shape}"
                    )
                kf.update_with_sigmas(y, R, sigmas_h[:, rows])
            else:

                def hx_rows(x: Array) -> Array:
                    return self._hx(x)[rows]

                kf.update(y, R=R, hx=hx_rows)
        except np.linalg.LinAlgError:
            raise ValueError("innovation covariance of the UKF update is singular") from None
        kf.P = repair_covariance(kf.P)
        self.y_res = np.array(kf.y)
        self.S = np.array(kf.S)
