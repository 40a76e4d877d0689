"""A constant reading offset (a sensor bias) as estimator states.

A sensor whose readings carry an unknown bias that is constant over a run (a gyroscope's
per-episode bias) breaks a filter that does not know it: the filter explains the bias as
state (a spin that is not there), and its innovations are no longer zero-mean. The usual
remedy augments the state with the biases (Bar-Shalom, Li & Kirubarajan 2001, sec. 8.2;
the "bias state" of inertial navigation):

    x_a = [x, b],  x[k+1] = f(x[k], u[k]) + w[k],  b[k+1] = b[k] + w_b[k],
    y[k] = h(x[k]) + E b[k] + v[k]

with E (dim_y, k) selecting the biased reading rows (E[rows[i], i] = 1). Jacobians:
F_a = blockdiag(F, I), H_a = [H, E]; Q_a = blockdiag(Q, drift_std^2 I + floor I) (drift
0: a constant bias; the floor keeps Q_a definite), R unchanged. The prior of b is N(0,
offset_std^2) per bias (:meth:`OffsetAugmented.initial_covariance`).

:class:`OffsetAugmented` wraps any ``NonlinearSystem`` this way and is one itself, so
every filter (EKF, UKF, ...) carries the biases unchanged. When the wrapped system has a
symmetry (``canonical``, for the quotient EKF) the wrapper has it too, with the biases
left as they are (a rigid motion does not change a bias).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance
from .systems import NonlinearSystem

__all__ = ["OffsetAugmented"]

#: units of y^2 per step: the process noise floor of a constant bias (keeps Q_a definite)
OFFSET_Q_FLOOR = 1e-14


class OffsetAugmented:
    """``system`` with constant offsets on reading rows ``rows`` as extra states.

    Parameters
    ----------
    system : NonlinearSystem.
    rows : (k,) distinct indices of the biased readings, in 0..dim_y-1.
    drift_std : units of y per step, standard deviation of the bias's random walk
        (default 0: constant).

    The state is x_a = [x (system.dim_x,), b (k,)], b in the units of the readings;
    ``dim_x = system.dim_x + k``. :meth:`split` and :meth:`join` convert.
    """

    def __init__(self, system: NonlinearSystem, rows: ArrayLike, drift_std: float = 0.0) -> None:
        if not isinstance(system, NonlinearSystem):
            raise TypeError(f"OffsetAugmented needs a NonlinearSystem, got {type(system).__name__}")
        rows_arr = np.asarray(rows)
        if rows_arr.ndim != 1 or rows_arr.size == 0 or rows_arr.dtype.kind not in "iu":
            raise ValueError(f"rows must be a non-empty 1-D array of integers, got {rows!r}")
        if np.unique(rows_arr).size != rows_arr.size:
            raise ValueError(f"rows must be distinct, got {rows_arr.tolist()}")
        if rows_arr.min() < 0 or rows_arr.max() >= system.dim_y:
            raise ValueError(f"rows must lie in 0..{system.dim_y - 1}, got {rows_arr.tolist()}")
        if not (isinstance(drift_std, int | float) and np.isfinite(drift_std) and drift_std >= 0):
            raise ValueError(f"drift_std must be a finite number >= 0, got {drift_std!r}")
        self.system = system
        self.rows = rows_arr.astype(np.int64)
        self.n_base = int(system.dim_x)
        self.n_offsets = int(self.rows.size)
        self.dim_x = self.n_base + self.n_offsets
        self.dim_u = int(system.dim_u)
        self.dim_y = int(system.dim_y)
        self.dt = system.dt
        self.R = np.asarray(system.R, dtype=float)
        self.E = np.zeros((self.dim_y, self.n_offsets))
        self.E[self.rows, np.arange(self.n_offsets)] = 1.0
        self.Q = np.zeros((self.dim_x, self.dim_x))
        self.Q[: self.n_base, : self.n_base] = as_covariance(system.Q, self.n_base, "system.Q")
        drift = float(drift_std) ** 2 + OFFSET_Q_FLOOR
        self.Q[self.n_base :, self.n_base :] = drift * np.eye(self.n_offsets)
        bound = getattr(system, "measurement_bound", None)
        if bound is not None:
            #: the wrapped system's bound (``estimators.BoundedMeasurement``)
            self.measurement_bound = bound

    # ------------------------------------------- the wrapped system's held control
    @property
    def held_control(self) -> Array:
        """(dim_u,) the control the wrapped system's ``h`` reads under, when it reads one
        (``estimators.batch.ControlledMeasurement``: a batch of filters sets each copy's
        before its update); AttributeError when the wrapped system has none."""
        return self.system.held_control

    @held_control.setter
    def held_control(self, u: Array) -> None:
        if not hasattr(self.system, "held_control"):
            raise AttributeError(f"{type(self.system).__name__} holds no control")
        self.system.held_control = u

    @property
    def measurement_uses_control(self) -> bool:
        """Whether the wrapped system's ``h`` reads its held control (AttributeError when
        it has no such flag)."""
        return self.system.measurement_uses_control

    # ----------------------------------------------------------- conversions
    def split(self, x_a: ArrayLike) -> tuple[Array, Array]:
        """(x (dim_x of the system,), b (k,)) of an augmented state x_a (dim_x,)."""
        x_a = np.asarray(x_a, dtype=float)
        if x_a.shape != (self.dim_x,):
            raise ValueError(f"x_a must have shape ({self.dim_x},), got {x_a.shape}")
        return x_a[: self.n_base], x_a[self.n_base :]

    def join(self, x: ArrayLike, b: ArrayLike | None = None) -> Array:
        """x_a (dim_x,) = [x, b] (b default zeros)."""
        x = np.asarray(x, dtype=float)
        b = np.zeros(self.n_offsets) if b is None else np.asarray(b, dtype=float)
        if x.shape != (self.n_base,) or b.shape != (self.n_offsets,):
            raise ValueError(
                f"x must have shape ({self.n_base},) and b ({self.n_offsets},), got "
                f"{x.shape} and {b.shape}"
            )
        return np.concatenate([x, b])

    def initial_covariance(self, P0: ArrayLike, offset_std: ArrayLike) -> Array:
        """(dim_x, dim_x) blockdiag(P0, diag(offset_std^2)): the prior of x_a, the biases
        independent of x with standard deviations ``offset_std`` (scalar or (k,), units
        of y, > 0)."""
        P0 = as_covariance(P0, self.n_base, "P0")
        std = np.broadcast_to(np.asarray(offset_std, dtype=float), (self.n_offsets,))
        if not (np.isfinite(std).all() and np.all(std > 0)):
            raise ValueError(f"offset_std must be finite and > 0, got {offset_std!r}")
        P = np.zeros((self.dim_x, self.dim_x))
        P[: self.n_base, : self.n_base] = P0
        P[self.n_base :, self.n_base :] = np.diag(std**2)
        return P

    # -------------------------------------------------------------- the model
    def f(self, x_a: Array, u: Array) -> Array:
        x, b = self.split(x_a)
        return np.concatenate([self.system.f(x, u), b])

    def F(self, x_a: Array, u: Array) -> Array:
        x, _ = self.split(x_a)
        out = np.eye(self.dim_x)
        out[: self.n_base, : self.n_base] = self.system.F(x, u)
        return out

    def h(self, x_a: Array) -> Array:
        x, b = self.split(x_a)
        return np.asarray(self.system.h(x), dtype=float) + self.E @ b

    def H(self, x_a: Array) -> Array:
        x, _ = self.split(x_a)
        return np.hstack([np.asarray(self.system.H(x), dtype=float), self.E])

    def canonical(self, x_a: Array) -> tuple[Array, Array, Array]:
        """The wrapped system's ``canonical`` (``estimators.Symmetry``) with the biases
        unchanged: (x_c padded with b, N padded with zero rows, A padded with zero
        columns). AttributeError when the wrapped system has no symmetry."""
        canonical = getattr(self.system, "canonical", None)
        if canonical is None:
            raise AttributeError(f"{type(self.system).__name__} has no canonical(x)")
        x, b = self.split(x_a)
        x_c, N, A = canonical(x)
        k = np.asarray(N).shape[1]
        N_a = np.zeros((self.dim_x, k))
        N_a[: self.n_base] = N
        A_a = np.zeros((k, self.dim_x))
        A_a[:, : self.n_base] = A
        return np.concatenate([x_c, b]), N_a, A_a

    def __repr__(self) -> str:
        return f"OffsetAugmented({self.system!r}, rows={self.rows.tolist()})"
