"""Unscented Kalman filter, with filterpy's ``UnscentedKalmanFilter`` as the state holder.

Sigma points: ``MerweScaledSigmaPoints(n, alpha, beta, kappa)``: the centre x and
x +- sqrt(n + lambda) (rows of the upper Cholesky factor of P), lambda = alpha^2 (n + kappa)
- n, each outer point with weight W = 1 / (2 (n + lambda)). Default alpha = 1, beta = 2,
kappa = 0 (lambda = 0): the points sit at +- sqrt(n) standard deviations, so the transform
averages the model over the whole uncertainty (one-sided cables included) instead of
differentiating it at the mean.

Transform, centred on the centre point. With D_i = Y_i - Y_0 the deviations of the
transformed points from the transformed centre and m = W sum_i D_i,

    mean = Y_0 + m,    cov = W sum_i D_i D_i^T + (beta - alpha^2) m m^T (+ noise)

which is filterpy's ``unscented_transform`` with the Merwe weights rearranged exactly, but
a sum of positive semi-definite terms for any alpha <= sqrt(beta): no negative centre
weight (small alpha is safe), no cancellation of large terms. The cross-covariance is
W sum_i Dx_i Dz_i^T + (beta - alpha^2) m_x m_z^T in the same way.

Update. S and Pxz from the transform, K = Pxz S^-1 by a Cholesky solve, and

    P+ = P - K Pxz^T - Pxz K^T + K S K^T

which equals filterpy's P - K S K^T for the exact gain but is stationary in K: a gain
error dK changes P+ only by dK S dK^T (the Joseph form's property; the EKF uses the same
expression with Pxz = P H^T).

Diffuse start. An update that shrinks some state variance by more than
``DIFFUSE_SHRINK`` (1e4: the prior was 100 times less certain than the data in that
direction, e.g. P0 = 1e6 I, or a long dropout) means the prior was diffuse; the directions
the data have not reached yet (velocities, after a first position reading) are still
diffuse, and sigma points drawn there lie at absurd states. The predict right after such
an update is therefore linearised -- x = f(x, u), P = F P F^T + Q with the system's F, as
the EKF does -- and counted in ``diffuse_steps``; the unscented predict resumes after the
first update that shrinks no variance that much (after two updates on a diffuse start).

Why (the diffuse-start failure before this design: P - K S K^T with filterpy's explicit
inverse, and unscented predicts throughout): from P0 = 1e6 I on the X tensegrity with
every node-distance vector read at 1 cm (dt 0.02 s, 10 substeps, no process noise), S =
H P H^T + R has a condition number ~1e10; the inverse and P - K S K^T then lost the first
posterior in round-off (position variances ~0.25 m^2 instead of 1e-4, indefinite in
other directions, clipped to 1e-6: falsely certain from the first step). And the first
predict drew the velocity sigma points at +- sqrt(12) * 1000 m/s: metres away after one
step, a statistical linearisation of the dynamics over a region far larger than the
structure, unlike the model near the estimate; the next updates put the velocities
hundreds of m/s off with a covariance claiming a few m/s, and with no process noise the
filter never recovered. After 500 steps 10 of 16 seeds ended more than 1 cm off (up to
0.96 m, state error ~100) with an S as tight as the EKF's; with the update fixed alone,
4 of 16 still did. Now all 16 end within 0.8 mm, as the EKF does.

Robustness (``estimators.base``): readings beyond ``measurement_bound`` are dropped and
counted; P is checked positive definite before sigma points are drawn and after every
step (round-off defects repaired and counted in ``repairs``, anything worse a
ValueError); an update whose R is lost in round-off against H P H^T raises ValueError.

The control u reaches f(x, u). Dropouts: the update uses the rows ``rows`` of h and
R[rows, rows]. The sigma points of an update are drawn from the current (x, P), so an
update may come first (``step`` order) or follow a manual change of x or P.

Batched systems: if the system also offers ``f_batch(X (s, dim_x), u) -> (s, dim_x)``
(and/or ``h_batch(X (s, dim_x)) -> (s, dim_y)``), all sigma points are propagated (read)
in one call instead of one ``f`` (``h``) call per point; ``f_and_F`` (FusedDynamics), if
offered, serves the linearised predict. The results equal the per-point path up to
round-off.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_vector
from ._kalman_kernels import covariance_predict
from ._linalg import repair_covariance, robust_sqrt, symmetrize
from .base import Estimator
from .ekf import (
    _at,
    _check_innovation_covariance,
    _check_system,
    dynamics_and_jacobian,
)
from .systems import BatchedDynamics, BatchedMeasurement, NonlinearSystem

__all__ = ["DIFFUSE_SHRINK", "UKF", "centred_transform"]

#: An update that divides some state variance by more than this found the prior diffuse:
#: the next predict is linearised (module docstring).
DIFFUSE_SHRINK = 1e4


def centred_transform(
    points: Array, weight: float, shift_weight: float, noise: Array | None = None
) -> tuple[Array, Array, Array, Array]:
    """Unscented transform of transformed sigma points, centred on the centre point.

    points (2n+1, d): Y_0 (the transformed centre) first, then the 2n outer points, each
    of weight ``weight`` W > 0; ``shift_weight`` is beta - alpha^2; ``noise`` (d, d) is
    added to the covariance. Returns (mean (d,), cov (d, d), D (2n, d), m (d,)) with
    D = Y_i - Y_0 and m = W sum D_i, mean = Y_0 + m, cov = W D^T D + shift_weight m m^T
    + noise (symmetrised): filterpy's ``unscented_transform`` with Merwe weights,
    rearranged without negative weights.
    """
    D = points[1:] - points[0]
    m = weight * D.sum(axis=0)
    cov = weight * (D.T @ D) + shift_weight * np.outer(m, m)
    if noise is not None:
        cov = cov + noise
    return points[0] + m, symmetrize(cov), D, m


class UKF(Estimator):
    """Unscented Kalman filter (see the module docstring).

    Parameters
    ----------
    system : NonlinearSystem (f and h; F only for the linearised predicts of a diffuse
        start).
    alpha, beta, kappa : Merwe scaled sigma point parameters (default 1, 2, 0);
        0 < alpha <= sqrt(beta) and n + kappa > 0.
    x0 : (dim_x,) initial prior mean, default zeros.
    P0 : (dim_x, dim_x) initial prior covariance, default identity; a singular or
        slightly indefinite P0 is repaired, not rejected.
    measurement_bound : scalar or (dim_y,) largest plausible |y_i| (units of y); readings
        beyond it are rejected as dropouts (``estimators.base``). Default: the system's
        ``measurement_bound`` attribute if it has one, else no bound.

    ``kf`` is the underlying filterpy object: it holds x, P, Q, R, the sigma points
    (``sigmas_f``, ``sigmas_h``), K, S, SI, y, z and the priors and posteriors, as
    filterpy's own predict and update would set them. ``diffuse_steps`` counts the
    linearised predicts since the last reset.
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
        measurement_bound: ArrayLike | None = None,
    ) -> None:
        self.system = _check_system(system)
        super().__init__(system.dim_x, system.dim_u, system.dim_y, measurement_bound, system)
        n, p = self.dim_x, self.dim_y
        if not (np.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha must be > 0, got {alpha}")
        if not (np.isfinite(beta) and beta >= alpha**2):
            raise ValueError(
                f"beta must be >= alpha^2 = {alpha**2:.3g} (the covariance weight of the mean "
                f"shift, beta - alpha^2, must not be negative), got {beta}"
            )
        if not (np.isfinite(kappa) and n + kappa > 0):
            raise ValueError(f"kappa must be > -dim_x = {-n}, got {kappa}")
        # imported here, not at the top: filterpy loads scipy.stats (see estimators.ekf)
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        self.points = MerweScaledSigmaPoints(
            n, alpha=alpha, beta=beta, kappa=kappa, sqrt_method=robust_sqrt
        )
        self._weight = float(self.points.Wm[1])  # every outer point; > 0
        self._shift_weight = float(beta - alpha**2)

        def fx(x: Array, dt: float, u: Array) -> Array:
            return as_vector(self.system.f(x, u), n, "system.f(x, u)")

        def hx(x: Array) -> Array:
            return as_vector(self.system.h(x), p, "system.h(x)")

        self._fx, self._hx = fx, hx
        self.kf = UnscentedKalmanFilter(
            n, p, float(system.dt), hx, fx, self.points, sqrt_fn=robust_sqrt
        )
        self._f_batch = system.f_batch if isinstance(system, BatchedDynamics) else None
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
        self._diffuse = False  # set by an update that found the prior diffuse
        self.diffuse_steps = 0
        self._last_predict: tuple[str, Array, Array] | None = None

    def _sigma_points(self, where: str) -> Array:
        """(2n+1, n) sigma points of the current (x, P); P checked (and kept) first."""
        kf = self.kf
        kf.P = self._healthy(kf.P, where)
        return self.points.sigma_points(kf.x, kf.P)

    def _predict(self, u: Array) -> None:
        if self._diffuse:
            self._linearised_predict(u)
            return
        kf = self.kf
        sigmas = self._sigma_points("before the predict")
        if self._f_batch is not None:
            out = np.asarray(self._f_batch(sigmas, u), dtype=float)
            if out.shape != sigmas.shape or not np.isfinite(out).all():
                raise ValueError(
                    f"system.f_batch(X, u) must return finite values of shape {sigmas.shape}"
                    f"{_at(sigmas)} (the sigma points)"
                )
        else:
            try:
                out = np.array([self._fx(s, kf._dt, u) for s in sigmas])
            except ValueError as exc:
                raise ValueError(f"{exc}{_at(sigmas)} (the sigma points)") from None
        x, P, _, _ = centred_transform(out, self._weight, self._shift_weight, kf.Q)
        self._last_predict = ("sigma", sigmas, out)  # for predict_cross (the smoother)
        kf.sigmas_f = out
        kf.x = x
        kf.P = self._healthy(P, "after the predict")
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()

    def _linearised_predict(self, u: Array) -> None:
        """x = f(x, u), P = F P F^T + Q (the EKF's predict), for a diffuse prior."""
        kf = self.kf
        x_new, F = dynamics_and_jacobian(self.system, kf.x, u)
        P_before = self._healthy(kf.P, "before the predict")
        self._last_predict = ("linear", P_before, F)
        P = covariance_predict(F, P_before, kf.Q)
        kf.x = np.array(x_new, dtype=float)
        kf.P = self._healthy(P, "after the (linearised) predict")
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()
        self._diffuse = False
        self.diffuse_steps += 1

    @property
    def predict_cross(self) -> Array | None:
        """(dim_x, dim_x) Cov(x[k], x[k+1] | y[0..k]) of the last predict, from its sigma
        points X_i and their images Y_i (centred as the transform: W sum Dx_i Dy_i^T +
        (beta - alpha^2) m_x m_y^T), or P F^T after a linearised predict; None before the
        first predict (what ``estimators.smooth`` needs)."""
        if self._last_predict is None:
            return None
        kind, first, second = self._last_predict
        if kind == "sigma":
            Dx, Dy = first[1:] - first[0], second[1:] - second[0]
            mx, my = self._weight * Dx.sum(axis=0), self._weight * Dy.sum(axis=0)
            return self._weight * (Dx.T @ Dy) + self._shift_weight * np.outer(mx, my)
        return first @ second.T  # (P, F) of a linearised predict

    def _update(self, y: Array, rows: Array) -> None:
        kf = self.kf
        sigmas = self._sigma_points("before the update")
        kf.sigmas_f = sigmas
        full = rows.size == self.dim_y
        R = kf.R if full else kf.R[np.ix_(rows, rows)]
        if self._h_batch is not None:
            readings = np.asarray(self._h_batch(sigmas), dtype=float)
            shape = (sigmas.shape[0], self.dim_y)
            if readings.shape != shape or not np.isfinite(readings).all():
                raise ValueError(
                    f"system.h_batch(X) must return finite values of shape {shape}"
                    f"{_at(sigmas)} (the sigma points)"
                )
        else:
            try:
                readings = np.array([self._hx(s) for s in sigmas])
            except ValueError as exc:
                raise ValueError(f"{exc}{_at(sigmas)} (the sigma points)") from None
        if not full:
            readings = readings[:, rows]
        w, c = self._weight, self._shift_weight
        zp, S, Dz, mz = centred_transform(readings, w, c, R)
        Dx = sigmas[1:] - sigmas[0]
        mx = w * Dx.sum(axis=0)
        Pxz = w * (Dx.T @ Dz) + c * np.outer(mx, mz)
        _check_innovation_covariance(S, R, rows, self.name)
        try:
            factor = scipy.linalg.cho_factor(S)
        except scipy.linalg.LinAlgError:
            raise ValueError(
                f"{self.name}: the innovation covariance of the update is not positive definite"
            ) from None
        K = scipy.linalg.cho_solve(factor, Pxz.T).T
        res = y - zp
        x = kf.x + K @ res
        if not np.isfinite(x).all():
            raise ValueError(
                f"{self.name}: the update gave a non-finite estimate (largest |innovation| "
                f"{float(np.abs(res).max()):.3g}); set measurement_bound to reject such readings"
            )
        prior = kf.P
        P = self._healthy(prior - K @ Pxz.T - Pxz @ K.T + (K @ S) @ K.T, "after the update")
        # the prior was diffuse if the data shrank some variance by more than DIFFUSE_SHRINK
        self._diffuse = bool(np.any(np.diagonal(prior) > DIFFUSE_SHRINK * np.diagonal(P)))
        kf.sigmas_h = readings
        kf.K, kf.S, kf.y = K, S, res
        kf.SI = scipy.linalg.cho_solve(factor, np.eye(S.shape[0]))
        kf.x = x
        kf.P = P
        kf.z = y.copy()
        kf.x_post, kf.P_post = kf.x.copy(), kf.P.copy()
        self.y_res = res.copy()
        self.S = S.copy()
