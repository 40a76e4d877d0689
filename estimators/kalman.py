"""Steady-state (constant-gain) Kalman filter for a linear system.

A continuous system is first discretised exactly (ZOH for A, B, c; Van Loan for Q).
python-control ``dlqe(Ad, I, C, Qd, R)`` returns the *predictor* gain
``L = A P C^T (C P C^T + R)^-1`` with P the steady-state prior covariance (DARE). This
filter uses the *filter* form

    update:  K = P C^T (C P C^T + R)^-1,  x[k|k] = x[k|k-1] + K (y - C x - d)
    predict: x[k+1|k] = A x[k|k] + B u + c

so L = A K and both recursions give the same x[k+1|k] (tested). ``P`` is not
propagated: after ``predict`` it is the steady-state prior, after ``update`` the
steady-state posterior in Joseph form (I - K C) P (I - K C)^T + K R K^T. Both are
checked once, at design: made positive definite if round-off left them indefinite (or
singular), a ValueError if they are indefinite beyond round-off (``estimators.base``).

Dropouts: when some rows of y are NaN, the gain for that row subset is the
steady-state gain of the reduced system (C[rows], R[rows, rows]) -- the filter one
would run if that sensor pattern were permanent -- computed on first use and
cached by the set of rows. If the reduced pair is not detectable (no DARE
solution), the one-step gain from the full steady-state prior is used instead:
K = P C_r^T (C_r P C_r^T + R_r)^-1.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_positive_float
from ._kalman_kernels import linear_correct, linear_predict
from ._linalg import gain, joseph
from .base import Estimator
from .design import design_matrix, discrete_observer_gain
from .systems import LinearSystem, discretize

__all__ = ["SteadyStateKalman", "filter_gain_from_prior"]

_NO_READING = np.zeros(0)


def filter_gain_from_prior(P: Array, C: Array, R: Array) -> tuple[Array, Array, Array]:
    """Filter-form gain and Joseph posterior from a prior covariance.

    P (n, n) prior, C (p, n), R (p, p). Returns K (n, p), S = C P C^T + R (p, p) and
    P_post (n, n).
    """
    K, S = gain(P, C, R)
    return K, S, joseph(P, K, C, R)


class SteadyStateKalman(Estimator):
    """Constant-gain Kalman filter (see the module docstring).

    Parameters
    ----------
    system : LinearSystem with Q and R; continuous (``dt`` s required) or discrete.
    dt : step in s for a continuous system; must match a discrete system's dt.
    x0 : (n,) initial prior estimate, default zeros. ``reset(x0, P0)`` ignores P0:
        the covariance is always the steady-state one.
    stability_margin : 1/s, >= 0; the gain is designed on exp(-margin dt) A (see
        ``Luenberger``) so that undetectable modes with |lambda| = 1 still admit a DARE
        solution; P_prior / P_posterior then belong to that shifted design.
    measurement_bound : scalar or (p,) largest plausible |y_i| (units of y); readings
        beyond it are rejected as dropouts and counted (``estimators.base``). Default none.

    Attributes: ``K`` (n, p) filter gain, ``L`` (n, p) predictor gain from dlqe,
    ``P_prior`` / ``P_posterior`` (n, n) steady-state covariances, ``discrete`` the
    discrete LinearSystem actually used.
    """

    name = "kalman"

    def __init__(
        self,
        system: LinearSystem,
        dt: float | None = None,
        x0: ArrayLike | None = None,
        stability_margin: float = 0.0,
        measurement_bound: ArrayLike | None = None,
    ) -> None:
        if not isinstance(system, LinearSystem):
            raise ValueError(f"SteadyStateKalman needs a LinearSystem, got {type(system).__name__}")
        if system.Q is None or system.R is None:
            raise ValueError("SteadyStateKalman needs Q (n, n) and R (p, p) on the LinearSystem")
        if system.is_discrete:
            if dt is not None and not np.isclose(dt, system.dt):
                raise ValueError(f"dt={dt} conflicts with the discrete system's dt={system.dt}")
            sysd = system
        else:
            if dt is None:
                raise ValueError("a continuous system needs dt (s) to be discretised")
            sysd = discretize(system, as_positive_float(dt, "dt"))
        super().__init__(sysd.dim_x, sysd.dim_u, sysd.dim_y, measurement_bound)
        self.discrete = sysd
        self.dt = float(sysd.dt)
        if not (np.isfinite(stability_margin) and stability_margin >= 0):
            raise ValueError(f"stability_margin must be >= 0 (1/s), got {stability_margin!r}")
        self._A_design = design_matrix(sysd, stability_margin)
        self.L, self.P_prior = discrete_observer_gain(self._A_design, sysd.C, sysd.Q, sysd.R)
        self.P_prior = self._healthy(self.P_prior, "of the design (the DARE solution)")
        self.K, self.S_steady, self.P_posterior = filter_gain_from_prior(
            self.P_prior, sysd.C, sysd.R
        )
        self.P_posterior = self._healthy(self.P_posterior, "of the design (posterior)")
        if stability_margin > 0:
            self.L = sysd.A @ self.K  # the predictor gain of the filter that runs on A
        self._cache: dict[tuple[int, ...], tuple[Array, Array, Array]] = {
            tuple(range(sysd.dim_y)): (self.K, self.S_steady, self.P_posterior)
        }
        self._x = np.zeros(self.dim_x)
        self._P = self.P_prior
        self._no_gain = np.zeros((self.dim_x, 0))  # the predict takes no reading
        self.reset(x0)

    @property
    def x(self) -> Array:
        return self._x

    @x.setter
    def x(self, value: ArrayLike) -> None:
        self._x = self.check_x(value)

    @property
    def P(self) -> Array:
        return self._P

    def _reset(self, x0: Array, P0: Array | None) -> None:
        self._x = x0.copy()
        self._P = self.P_prior

    def gain_for_rows(self, rows: ArrayLike) -> tuple[Array, Array, Array]:
        """Steady-state K (n, k), S (k, k), P_post (n, n) using only output ``rows`` (k,)."""
        key = tuple(int(r) for r in np.asarray(rows).ravel())
        if key not in self._cache:
            s = self.discrete
            idx = np.asarray(key, dtype=int)
            C, R = s.C[idx], s.R[np.ix_(idx, idx)]
            try:
                _, P = discrete_observer_gain(self._A_design, C, s.Q, R)
                P = self._healthy(P, f"of the design for rows {list(key)}")
            except ValueError:
                P = self.P_prior
            K, S, P_post = filter_gain_from_prior(P, C, R)
            self._cache[key] = (K, S, self._healthy(P_post, f"posterior for rows {list(key)}"))
        return self._cache[key]

    def _update(self, y: Array, rows: Array) -> None:
        s = self.discrete
        K, S, P_post = self.gain_for_rows(rows)
        full = rows.size == s.dim_y
        C, d = (s.C, s.d) if full else (s.C[rows], s.d[rows])
        self._x, self.y_res = linear_correct(self._x, y, K, C, d)  # compiled loops
        self.S = S
        self._P = P_post

    def _predict(self, u: Array) -> None:
        s = self.discrete
        self._x = linear_predict(self._x, s.A, s.B, u, s.c, self._no_gain, _NO_READING)
        self._P = self.P_prior
