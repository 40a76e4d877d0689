"""Extended Kalman filter on filterpy's ``ExtendedKalmanFilter``.

filterpy's ``predict()`` is linear (x = F x + B u), so the prediction propagates the
nonlinear model here and stores the result on the filterpy object:

    x[k+1|k] = f(x[k|k], u),  F = df/dx (x[k|k], u),  P[k+1|k] = F P F^T + Q

The update is done here, in the same form as filterpy's ``update(z, HJacobian, Hx, R)``
(which the filterpy object would run), to skip its per-call overhead:
S = H P H^T + R, K = P H^T S^-1, x += K (y - h(x)) and the Joseph form
P = (I - K H) P (I - K H)^T + K R K^T, evaluated multiplied out with rank-k products
(``_kalman_kernels.joseph_update``, one compiled call); the filterpy object stays the
state holder (its ``x, P, y, S, SI, K, z, x_post, P_post`` are set as filterpy sets
them). P is symmetrised after every step.
Jacobians are the system's analytic ``F`` and ``H`` (no finite differences). A system
may offer ``f_and_F(x, u) -> (f, F)`` and ``h_and_H(x) -> (h, H)``, each evaluating the
model once; the EKF then uses them (the results must equal f, F, h, H). With NaN
dropouts the update uses only the finite rows: h(x)[rows], H(x)[rows], R[rows, rows].

``iterations=k > 1`` makes it the iterated EKF (``estimators.iterated``): the update
searches the posterior mode with up to k damped Gauss-Newton steps, relinearising h at each,
and linearises the Joseph update at the mode found; for a linear h it equals the EKF.

Robustness (``estimators.base``): readings beyond ``measurement_bound`` are dropped and
counted; P is checked positive definite once a step, inside the compiled update (or after a
predict that no update followed; round-off defects repaired and counted in ``repairs``,
anything worse a ValueError); an update in which some R[i, i]
vanishes in round-off against (H P H^T)[i, i] raises ValueError: the prior is too large
for a covariance-form filter in double precision (for the tensegrity X with 1 cm
readings, P0 up to ~1e12 I works, 1e200 I is refused at the first update).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, all_finite, as_covariance, as_matrix, as_vector
from ._kalman_kernels import covariance_predict, joseph_update, lost_noise_row, positive_definite
from ._linalg import is_positive_definite
from .base import Estimator
from .iterated import posterior_mode
from .systems import FusedDynamics, FusedMeasurement, NonlinearSystem

__all__ = ["EKF", "IEKF_ITERATIONS"]

#: the Gauss-Newton steps of the iterated EKF registered as ``"iekf"``
IEKF_ITERATIONS = 10


def _check_system(system: object) -> NonlinearSystem:
    if not isinstance(system, NonlinearSystem):
        raise ValueError(
            "expected a NonlinearSystem (dim_x, dim_u, dim_y, dt, Q, R, f, F, h, H), got "
            f"{type(system).__name__}; use as_nonlinear() for a LinearSystem"
        )
    return system


def _check_fused(
    value: Array, jac: Array, value_shape: tuple, jac_shape: tuple, name: str, x: Array
):
    """Shapes, dtype and finiteness of a system's fused (value, Jacobian) pair at the
    estimate x; the compiled update does no bounds checks, so a wrong shape must stop here."""
    for what, array, shape in (("value", value, value_shape), ("Jacobian", jac, jac_shape)):
        if not isinstance(array, np.ndarray) or array.shape != shape:
            got = getattr(array, "shape", type(array).__name__)
            raise ValueError(f"{name} returned a {what} of shape {got}, expected {shape}")
        if array.dtype != np.float64:
            raise ValueError(f"{name} returned a {what} of dtype {array.dtype}, expected float64")
    if not (all_finite(value) and all_finite(jac)):
        raise ValueError(f"{name} returned non-finite values{_at(x)}")


def _at(x: Array) -> str:
    """Where a system call was made, for its error message: the size of the estimate."""
    return f" at an estimate x with max|x| = {float(np.abs(x).max(initial=0.0)):.3g}"


def dynamics_and_jacobian(system: NonlinearSystem, x: Array, u: Array) -> tuple[Array, Array]:
    """(f(x, u) (dim_x,), F(x, u) (dim_x, dim_x)), checked: from the system's fused
    ``f_and_F`` when it offers one, else from ``f`` and ``F``; a wrong shape or a
    non-finite value raises ValueError naming the call and the estimate."""
    n = system.dim_x
    if isinstance(system, FusedDynamics):
        x_new, F = system.f_and_F(x, u)
        _check_fused(x_new, F, (n,), (n, n), "system.f_and_F(x, u)", x)
        return x_new, F
    try:
        F = as_matrix(system.F(x, u), n, n, "system.F(x, u)")
        x_new = as_vector(system.f(x, u), n, "system.f(x, u)")
    except ValueError as exc:
        raise ValueError(f"{exc}{_at(x)}") from None
    return x_new, F


class EKF(Estimator):
    """Extended Kalman filter (see the module docstring).

    Parameters
    ----------
    system : NonlinearSystem (discrete, analytic Jacobians).
    x0 : (dim_x,) initial prior mean, default zeros.
    P0 : (dim_x, dim_x) initial prior covariance, default identity.
    measurement_bound : scalar or (dim_y,) largest plausible |y_i| (units of y); readings
        beyond it are rejected as dropouts (``estimators.base``). Default: the system's
        ``measurement_bound`` attribute if it has one, else no bound.
    iterations : the Gauss-Newton steps of an update. 1 (default): the EKF, one full step
        linearised at the prior. k > 1: the iterated EKF (``estimators.iterated``): up to
        k steps on the MAP cost, each halved until the cost decreases, then x is the last
        iterate and P's Joseph update is linearised there (``y_res`` and ``S`` are that
        linearised update's: y - h(x_m) - H(x_m) (x^- - x_m) and H(x_m) P H(x_m)^T + R at
        the mode x_m); ``last_steps`` is how many steps the last update took (0 after a
        reset, and when it stopped at the prior mean). Registered
        as ``"iekf"`` (:data:`IEKF_ITERATIONS` steps). Needs R positive definite (the
        search weighs the readings by R^-1). Cost: one h and H a step and a line search
        trial, in Python.

    ``kf`` is the underlying filterpy object (its x is a column (dim_x, 1)).
    """

    name = "ekf"

    def __init__(
        self,
        system: NonlinearSystem,
        x0: ArrayLike | None = None,
        P0: ArrayLike | None = None,
        measurement_bound: ArrayLike | None = None,
        iterations: int = 1,
    ) -> None:
        self.system = _check_system(system)
        if (
            isinstance(iterations, bool)
            or not isinstance(iterations, int | np.integer)
            or iterations < 1
        ):
            raise ValueError(f"iterations must be a whole number >= 1, got {iterations!r}")
        self.iterations = int(iterations)
        if self.iterations > 1 and type(self) is EKF:
            self.name = "iekf"
        self.last_steps = 0
        super().__init__(system.dim_x, system.dim_u, system.dim_y, measurement_bound, system)
        self.Q = as_covariance(system.Q, self.dim_x, "system.Q")
        self.R = as_covariance(system.R, self.dim_y, "system.R")
        if self.iterations > 1 and self.dim_y and not is_positive_definite(self.R):
            raise ValueError(
                "system.R must be positive definite for the iterated EKF (its search weighs "
                "the readings by R^-1)"
            )
        # imported here, not at the top: filterpy loads scipy.stats (~0.4 s), which the
        # package and the tenseg CLI should not pay before a filter is built
        from filterpy.kalman import ExtendedKalmanFilter

        self.kf = ExtendedKalmanFilter(self.dim_x, self.dim_y, self.dim_u)
        self.kf.Q = self.Q
        self.kf.R = self.R
        # optional fused calls of a system: (f, F) and (h, H) in one evaluation each
        self._fused_h = isinstance(system, FusedMeasurement)
        self.reset(x0, P0)

    @property
    def x(self) -> Array:
        return self.kf.x[:, 0]

    @x.setter
    def x(self, value: ArrayLike) -> None:
        self.kf.x = self.check_x(value).reshape(-1, 1)

    @property
    def P(self) -> Array:
        return self.kf.P

    @P.setter
    def P(self, value: ArrayLike) -> None:
        self.kf.P = as_covariance(value, self.dim_x, "P")

    def _reset(self, x0: Array, P0: Array | None) -> None:
        self.kf.x = x0.reshape(-1, 1).copy()
        self.kf.P = np.eye(self.dim_x) if P0 is None else P0.copy()
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()
        self._checked_since_predict = False
        self._last_predict: tuple[Array, Array] | None = None
        self.last_steps = 0

    def _predict(self, u: Array) -> None:
        x_old = self.x  # a view: f and F must not change their input
        x_new, F = dynamics_and_jacobian(self.system, x_old, u)
        kf = self.kf
        self._last_predict = (kf.P, F)  # for predict_cross (the smoother), computed on demand
        P = covariance_predict(F, kf.P, self.Q)  # symmetrised by the kernel
        if not self._checked_since_predict:
            # P is checked once a step: by the update; here only when none came between
            P = self._healthy(P, "after the predict", symmetric=True)
        self._checked_since_predict = False
        kf.F = F
        kf.x = x_new.reshape(-1, 1)
        kf.P = P
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()

    @property
    def predict_cross(self) -> Array | None:
        """(dim_x, dim_x) Cov(x[k], x[k+1] | y[0..k]) = P[k|k] F^T of the last predict (what
        ``estimators.smooth`` needs); None before the first predict."""
        if self._last_predict is None:
            return None
        P, F = self._last_predict
        return P @ F.T

    def _measure(self, x: Array, rows: Array) -> tuple[Array, Array]:
        """(h(x)[rows], H(x)[rows]) at x (dim_x,): the estimate, or a trial point of the
        iterated update's search; checked (shapes, finite values: ValueError)."""
        sys_, n = self.system, self.dim_x
        if self._fused_h:
            hx, H = sys_.h_and_H(x)
            _check_fused(hx, H, (self.dim_y,), (self.dim_y, n), "system.h_and_H(x)", x)
        else:
            try:
                hx = as_vector(sys_.h(x), self.dim_y, "system.h(x)")
                H = as_matrix(sys_.H(x), self.dim_y, n, "system.H(x)")
            except ValueError as exc:
                raise ValueError(f"{exc}{_at(x)}") from None
        if rows.size == self.dim_y:
            return hx, H
        return hx[rows], H[rows]

    def _update(self, y: Array, rows: Array) -> None:
        kf = self.kf
        x = kf.x[:, 0]
        R = self.R if rows.size == self.dim_y else self.R[np.ix_(rows, rows)]
        if self.iterations == 1:
            hx, H = self._measure(x, rows)
            res = y - hx
            self.last_steps = 1
        else:
            # the search needs P's Cholesky factor: repaired (and counted) first where
            # only round-off made it indefinite, as the Joseph kernel's check would
            kf.P = self._healthy(kf.P, "before the update", symmetric=True)
            mode, hx, H, costs = posterior_mode(
                x, kf.P, y, R, lambda point: self._measure(point, rows), self.iterations
            )
            self.last_steps = len(costs) - 1
            res = y - hx - H @ (x - mode)  # the reading's residual linearised at the mode
        try:
            x_post, P_post, S, SI, K, lost, healthy = joseph_update(x, kf.P, res, H, R)
        except np.linalg.LinAlgError:
            _check_innovation_covariance(H @ kf.P @ H.T + R, R, rows, self.name)
            raise ValueError("innovation covariance H P H^T + R is singular") from None
        if lost >= 0:
            _check_innovation_covariance(S, R, rows, self.name)
        if not healthy:  # x+ non-finite, or the kernel's Cholesky of P+ failed
            if not all_finite(x_post):
                raise ValueError(
                    f"{self.name}: the update gave a non-finite estimate (largest |innovation| "
                    f"{float(np.abs(res).max()):.3g}); set measurement_bound to reject such "
                    "readings"
                )
            P_post = self._healthy(P_post, "after the update", symmetric=True)  # repair or raise
        self._checked_since_predict = True
        if self.iterations > 1:
            x_post = mode  # the last iterate (the Joseph form's mean is one step beyond)
        kf.x = x_post.reshape(-1, 1)
        kf.P = P_post
        kf.y, kf.S, kf.SI, kf.K = res.reshape(-1, 1), S, SI, K
        kf.z = y.reshape(-1, 1)  # y is the caller's validated copy
        kf.x_post, kf.P_post = kf.x.copy(), kf.P.copy()
        self.y_res, self.S = res.copy(), S.copy()  # not views of the filterpy attributes


def _check_innovation_covariance(S: Array, R: Array, rows: Array, name: str) -> None:
    """ValueError unless S (k, k) is positive definite and keeps every R[i, i] (k, k) of
    the used ``rows`` (k,): where adding R[i, i] to H P H^T changed nothing in double
    precision, the gain and posterior are round-off, not information."""
    lost = lost_noise_row(S, R)
    if lost >= 0:
        raise ValueError(
            f"{name}: the measurement noise of row {int(rows[lost])} (R = {R[lost, lost]:.3g}) "
            f"is lost in round-off against the predicted spread H P H^T = "
            f"{S[lost, lost]:.3g}: the prior covariance P is too large for double precision "
            "(H P H^T above ~1e16 times R); start from a smaller P0"
        )
    if not positive_definite(S):
        raise ValueError(f"{name}: the innovation covariance H P H^T + R is not positive definite")
