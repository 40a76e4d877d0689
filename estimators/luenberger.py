"""Luenberger observer with a Riccati-designed gain (the paper's observer).

Continuous design (system.dt is None): the observer ODE is

    x^' = A x^ + B u + L (y - C x^ - d) + c

(the paper's eq. 22 with its slip corrected: the affine term c is added and the
innovation is taken against C x^ + d), with L from the dual continuous
Riccati equation, python-control ``lqe(A, I, C, Q, R)``: L = P C^T R^-1 where
A P + P A^T - P C^T R^-1 C P + Q = 0. The paper uses Q = 100 I, R = 2 I as design
weights. The ODE is run in discrete time, ``dt`` seconds per step, by exact
zero-order hold of the whole observer with u, y and 1 as held inputs:
``x^[k+1] = Phi x^[k] + Gu u[k] + Gy y[k] + g``.

Discrete design (system.dt set): the predictor-form observer
``x^[k+1] = A x^ + B u + c + L (y - C x^ - d)`` with L the predictor gain of
python-control ``dlqe(A, I, C, Q, R)``, L = A P C^T (C P C^T + R)^-1.

Timing: ``update(y)`` only stores y_k (the continuous observer has no jump, so
``x_post`` equals the prior); ``predict(u)`` integrates over [k dt, (k+1) dt] with
u_k and the stored y_k held. Holding y is exact for a plant at rest; for a moving
plant it leaves an O(dt) estimation error (y changes within the interval). No
stored y (skipped update) means the interval is open loop. With NaN dropouts only
the finite rows are fed back, i.e. the columns ``L[:, rows]`` with ``C[rows]``; the
discretisation for each row subset is computed on first use and cached. The
observer carries no covariance: ``P`` is None and P0 is ignored by ``reset``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_matrix, as_positive_float
from ._kalman_kernels import linear_predict
from .base import Estimator
from .design import design_matrix, discrete_observer_gain, observer_gain
from .systems import LinearSystem, zoh

__all__ = ["Luenberger"]

_NO_READING = np.zeros(0)


def _weights(system: LinearSystem, Q: ArrayLike | None, R: ArrayLike | None) -> tuple[Array, Array]:
    Q = system.Q if Q is None else Q
    R = system.R if R is None else R
    if Q is None or R is None:
        raise ValueError(
            "observer design needs Q (n, n) and R (p, p): pass them or set them on the system"
        )
    return (
        as_covariance(Q, system.dim_x, "Q"),
        as_covariance(R, system.dim_y, "R", definite=True),
    )


def _observer_zoh(
    A: Array, B: Array, C: Array, c: Array, d: Array, L: Array, dt: float
) -> tuple[Array, Array, Array, Array]:
    """ZOH of x' = (A - L C) x + B u + L y + (c - L d) over dt; returns Phi, Gu, Gy, g."""
    m = B.shape[1]
    Ad, G, g = zoh(A - L @ C, np.hstack([B, L]), c - L @ d, dt)
    return Ad, G[:, :m], G[:, m:], g


class Luenberger(Estimator):
    """Riccati-gain Luenberger observer (see the module docstring).

    Parameters
    ----------
    system : LinearSystem, continuous (then ``dt`` is required) or discrete.
    Q : (n, n) design weight on the state, default ``system.Q``.
    R : (p, p) design weight on the output, default ``system.R``.
    dt : step in s for a continuous system; for a discrete one it must match.
    L : (n, p) gain to use instead of the Riccati design.
    x0 : (n,) initial estimate, default zeros.
    stability_margin : 1/s, >= 0; the gain is designed for A - margin I (continuous) or
        exp(-margin dt) A (discrete), so that modes the output cannot see and that do
        not decay (|lambda| = 1, Re = 0) still admit a Riccati solution. The observer
        itself runs on the true A. 0 (default) is the plain design.
    measurement_bound : scalar or (p,) largest plausible |y_i| (units of y); readings
        beyond it are rejected as dropouts and counted (``estimators.base``). Default none.
    """

    name = "luenberger"

    def __init__(
        self,
        system: LinearSystem,
        Q: ArrayLike | None = None,
        R: ArrayLike | None = None,
        dt: float | None = None,
        L: ArrayLike | None = None,
        x0: ArrayLike | None = None,
        stability_margin: float = 0.0,
        measurement_bound: ArrayLike | None = None,
    ) -> None:
        if not isinstance(system, LinearSystem):
            raise ValueError(f"Luenberger needs a LinearSystem, got {type(system).__name__}")
        if not (np.isfinite(stability_margin) and stability_margin >= 0):
            raise ValueError(f"stability_margin must be >= 0 (1/s), got {stability_margin!r}")
        super().__init__(system.dim_x, system.dim_u, system.dim_y, measurement_bound)
        self.system = system
        self.continuous = not system.is_discrete
        if self.continuous:
            if dt is None:
                raise ValueError("a continuous system needs dt (s) to run the observer")
            self.dt = as_positive_float(dt, "dt")
        else:
            if dt is not None and not np.isclose(dt, system.dt):
                raise ValueError(f"dt={dt} conflicts with the discrete system's dt={system.dt}")
            self.dt = float(system.dt)
        n, p = system.dim_x, system.dim_y
        if L is None:
            Qw, Rw = _weights(system, Q, R)
            design = observer_gain if self.continuous else discrete_observer_gain
            A_design = design_matrix(system, stability_margin)
            L, self.P_riccati = design(A_design, system.C, Qw, Rw)
        else:
            L = as_matrix(L, n, p, "L")
            self.P_riccati = None
        self.L: Array = L
        self._cache: dict[tuple[int, ...], tuple[Array, Array, Array, Array]] = {}
        self._y_held: Array | None = None
        self._rows_held: Array | None = None
        self._x = np.zeros(n)
        self._no_gain = np.zeros((n, 0))  # a predict without a held reading
        self.reset(x0)

    @property
    def closed_loop_eigenvalues(self) -> Array:
        """Eigenvalues of A - L C (n,): continuous (want Re < 0) or discrete (|.| < 1)."""
        s = self.system
        return np.linalg.eigvals(s.A - self.L @ s.C)

    @property
    def x(self) -> Array:
        return self._x

    @x.setter
    def x(self, value: ArrayLike) -> None:
        self._x = self.check_x(value)

    @property
    def P(self) -> None:
        return None

    def _reset(self, x0: Array, P0: Array | None) -> None:
        self._x = x0.copy()
        self._y_held = self._rows_held = None

    def _maps(self, rows: Array | None) -> tuple[Array, Array, Array, Array]:
        key = () if rows is None else tuple(int(r) for r in rows)
        if key not in self._cache:
            s = self.system
            idx = np.asarray(key, dtype=int)
            L, C, d = self.L[:, idx], s.C[idx], s.d[idx]
            if self.continuous:
                self._cache[key] = _observer_zoh(s.A, s.B, C, s.c, d, L, self.dt)
            else:
                self._cache[key] = (s.A - L @ C, s.B, L, s.c - L @ d)
        return self._cache[key]

    def _update(self, y: Array, rows: Array) -> None:
        s = self.system
        self._y_held, self._rows_held = y, rows
        self.y_res = y - s.C[rows] @ self._x - s.d[rows]
        self.S = None

    def _skip_update(self) -> None:
        self._y_held = self._rows_held = None

    def _predict(self, u: Array) -> None:
        Phi, Gu, Gy, g = self._maps(self._rows_held)
        if self._y_held is None:
            Gy, y = self._no_gain, _NO_READING
        else:
            y = self._y_held
        self._x = linear_predict(self._x, Phi, Gu, u, g, Gy, y)  # compiled loops
        self._y_held = self._rows_held = None
