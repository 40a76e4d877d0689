"""The :class:`Estimator` interface shared by every estimator in the package.

Habits follow filterpy: an estimator holds a state estimate ``x`` (dim_x,) and its
covariance ``P`` (dim_x, dim_x) -- ``None`` for an observer without one -- and is
driven by ``predict(u)`` and ``update(y)``.

Time convention of :meth:`Estimator.step`: at time k the estimate is the prior
``x[k|k-1]``; ``step(u_k, y_k)`` first corrects it with the measurement ``y_k`` to the
posterior ``x[k|k]`` (kept in ``x_post`` / ``P_post``), then propagates with the
control ``u_k`` to the next prior ``x[k+1|k]`` (left in ``x`` / ``P``). After
``reset(x0, P0)`` the estimate is the prior at k = 0.

Input rules (all estimators):

* ``u`` must have shape (dim_u,); a scalar is fine when dim_u == 1 and ``None`` when
  dim_u == 0. NaN or inf in ``u`` raises ValueError.
* ``y`` must have shape (dim_y,) (scalar when dim_y == 1). NaN entries are dropouts:
  only the finite rows of ``y`` (with the matching rows of H/C and rows and columns
  of R) are used. An all-NaN ``y`` skips the update. inf raises ValueError.
* After an update that used measurements, ``y_res`` is the innovation of the used
  rows and ``S`` its covariance (None where the estimator has none), ``rows`` the
  indices used; after a skipped update all three are ``None``.

Out-of-range readings: an estimator may carry a ``measurement_bound`` (dim_y,), the
largest plausible |y_i| in the units of y (constructor option ``measurement_bound=``, a
scalar or one value per row, inf for no bound; by default the system's own
``measurement_bound`` attribute, if it has one, else none). A finite reading with
|y_i| > bound_i is rejected: treated exactly like a NaN dropout of that row, and counted
in ``rejected`` (rows rejected since the last ``reset``); ``rejected_rows`` holds the
rows rejected by the last update. So an absurd reading (1e6 m from a 1 m structure, a
1e300 glitch) neither moves the estimate nor poisons the covariance.

Covariance health (estimators with a propagated P: EKF, UKF): after every predict and
update, P must be symmetric positive definite. A P that is not, but only by round-off
(smallest eigenvalue >= -``INDEFINITE_RTOL`` times the largest |eigenvalue|), is repaired
by :func:`estimators._linalg.repair_covariance` (eigenvalues clipped to a small floor)
and counted in ``repairs`` (since the last reset). A P that is indefinite beyond
round-off, or not finite, raises ValueError naming the estimator and the step: it is
never kept. An update whose measurement noise is lost in round-off against H P H^T (a
prior covariance too large for double precision) raises ValueError too. The steady-state
Kalman filter's constant covariances are checked the same way, once, at design.
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_measurement, as_vector
from ._kalman_kernels import count_beyond, positive_definite
from ._linalg import repair_covariance, symmetrize
from .systems import BoundedMeasurement

__all__ = ["INDEFINITE_RTOL", "Estimator"]

#: A covariance whose smallest eigenvalue is below -INDEFINITE_RTOL * max|eigenvalue| is
#: indefinite beyond round-off: an error, not a repair (the rule of ``as_covariance``).
INDEFINITE_RTOL = 1e-8


class Estimator(ABC):
    """Abstract recursive state estimator (see module docstring for conventions)."""

    name: str = "estimator"
    _bound: Array | None = None  # measurement_bound (see the property)

    def __init__(
        self,
        dim_x: int,
        dim_u: int,
        dim_y: int,
        measurement_bound: ArrayLike | None = None,
        system: object | None = None,
    ) -> None:
        """``measurement_bound``: see the module docstring; None takes the ``system``'s
        ``measurement_bound`` attribute when it has one (else no bound)."""
        self.dim_x = int(dim_x)
        self.dim_u = int(dim_u)
        self.dim_y = int(dim_y)
        self.x_post: Array = np.zeros(self.dim_x)
        self.P_post: Array | None = None
        self.y_res: Array | None = None
        self.S: Array | None = None
        self.rows: Array | None = None
        self._all_rows = np.arange(self.dim_y)
        self._all_rows.setflags(write=False)  # shared by every full update as ``rows``
        if measurement_bound is None and isinstance(system, BoundedMeasurement):
            measurement_bound = system.measurement_bound
        self.measurement_bound = measurement_bound
        self.rejected = 0
        self.rejected_rows: Array = np.zeros(0, dtype=int)
        self.repairs = 0

    # -- measurement bound ------------------------------------------------------
    @property
    def measurement_bound(self) -> Array | None:
        """(dim_y,) largest plausible |y_i|, or None (no bound); see the module docstring."""
        return self._bound

    @measurement_bound.setter
    def measurement_bound(self, value: ArrayLike | None) -> None:
        if value is None:
            self._bound = None
            return
        try:
            bound = np.array(value, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(f"measurement_bound must be numeric, got {value!r}") from None
        if bound.ndim == 0:
            bound = np.full(self.dim_y, float(bound))
        if bound.shape != (self.dim_y,):
            raise ValueError(
                f"measurement_bound must be a scalar or have shape ({self.dim_y},), "
                f"got shape {bound.shape}"
            )
        if np.isnan(bound).any() or (bound <= 0).any():
            raise ValueError(f"measurement_bound must be > 0 (inf: no bound), got {bound}")
        bound.setflags(write=False)
        self._bound = None if np.isinf(bound).all() else bound

    # -- state ------------------------------------------------------------------
    @property
    @abstractmethod
    def x(self) -> Array:
        """Current state estimate (dim_x,); subclasses also allow assignment."""

    @property
    @abstractmethod
    def P(self) -> Array | None:
        """Current covariance (dim_x, dim_x), or None for an observer."""

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        """Restart from the prior ``x0`` (dim_x,) (default zeros) and ``P0`` (dim_x, dim_x).

        ``P0`` defaults to the estimator's own choice (see the subclass).
        """
        x0 = np.zeros(self.dim_x) if x0 is None else self.check_x(x0, "x0")
        P0 = None if P0 is None else as_covariance(P0, self.dim_x, "P0")
        self._reset(x0, P0)
        self.x_post = self.x.copy()
        self.P_post = None if self.P is None else self.P.copy()
        self.y_res = self.S = self.rows = None
        self.rejected = 0
        self.rejected_rows = np.zeros(0, dtype=int)
        self.repairs = 0

    # -- validation -------------------------------------------------------------
    def check_x(self, x: ArrayLike, name: str = "x") -> Array:
        """Validate a state vector: shape (dim_x,), finite."""
        return as_vector(x, self.dim_x, name)

    def check_u(self, u: ArrayLike | None) -> Array:
        """Validate a control input; returns shape (dim_u,)."""
        if u is None:
            if self.dim_u == 0:
                return np.zeros(0)
            raise ValueError(f"u is required: expected shape ({self.dim_u},), got None")
        if self.dim_u == 0 and np.size(u) == 0:
            return np.zeros(0)
        return as_vector(u, self.dim_u, "u")

    def check_y(self, y: ArrayLike) -> Array:
        """Validate a measurement; returns shape (dim_y,), NaN allowed (dropouts)."""
        return self._measurement(y)[0]

    def _measurement(self, y: ArrayLike) -> tuple[Array, bool]:
        """(validated y (dim_y,), True when it has no NaN entry)."""
        if y is None:
            raise ValueError(
                f"y is required: expected shape ({self.dim_y},); use NaN entries for dropouts"
            )
        return as_measurement(y, self.dim_y)

    # -- recursion --------------------------------------------------------------
    def predict(self, u: ArrayLike | None = None) -> None:
        """Propagate the estimate one step with control ``u`` (dim_u,)."""
        self._predict(self.check_u(u))

    def update(self, y: ArrayLike) -> None:
        """Correct the estimate with measurement ``y`` (dim_y,); NaN rows are dropped, and
        so are rows beyond ``measurement_bound`` (counted in ``rejected``)."""
        y, complete = self._measurement(y)
        bound = self._bound
        if bound is not None and count_beyond(y, bound):  # compiled: cheap when none is
            out = np.abs(y) > bound  # False for NaN
            self.rejected_rows = np.flatnonzero(out)
            self.rejected += self.rejected_rows.size
            y = np.where(out, np.nan, y)
            complete = False
        elif self.rejected_rows.size:
            self.rejected_rows = np.zeros(0, dtype=int)
        missing = None if complete else np.isnan(y)
        if missing is None:
            self._update(y, self._all_rows)
            self.rows = self._all_rows
        elif missing.all():
            self._skip_update()
            self.y_res = self.S = self.rows = None
        else:
            rows = np.flatnonzero(~missing)
            self._update(y[rows], rows)
            self.rows = rows
        self.x_post = self.x.copy()
        self.P_post = None if self.P is None else self.P.copy()

    def step(self, u: ArrayLike | None, y: ArrayLike) -> None:
        """``update(y)`` then ``predict(u)``: x[k|k-1] -> x[k|k] -> x[k+1|k]."""
        self.update(y)
        self.predict(u)

    # -- subclass hooks ---------------------------------------------------------
    @abstractmethod
    def _reset(self, x0: Array, P0: Array | None) -> None:
        """Set the prior from validated x0 (dim_x,) and P0 (dim_x, dim_x) or None."""

    @abstractmethod
    def _predict(self, u: Array) -> None:
        """Propagate with validated u (dim_u,)."""

    @abstractmethod
    def _update(self, y: Array, rows: Array) -> None:
        """Correct with the finite entries ``y`` (k,) found at indices ``rows`` (k,).

        Must set ``self.y_res`` (k,) and ``self.S`` ((k, k) or None).
        """

    def _healthy(self, P: Array, where: str, symmetric: bool = False) -> Array:
        """P symmetrised, checked positive definite; repaired (and counted in ``repairs``)
        when only round-off made it indefinite; ValueError otherwise (module docstring).

        ``where`` names the step for the message, e.g. ``"after the update"``;
        ``symmetric=True`` skips the symmetrisation of a P that is exactly symmetric.
        """
        if not symmetric:
            P = symmetrize(P)
        if positive_definite(P):
            return P
        P = symmetrize(P)
        if not np.isfinite(P).all():
            raise ValueError(
                f"{self.name}: the covariance P {where} contains NaN or inf: the filter diverged"
            )
        eig = np.linalg.eigvalsh(P)
        scale = max(float(np.abs(eig).max()), 1e-300)
        if eig[0] < -INDEFINITE_RTOL * scale:
            raise ValueError(
                f"{self.name}: the covariance P {where} is indefinite beyond round-off "
                f"(smallest eigenvalue {eig[0]:.3g}, largest |eigenvalue| {scale:.3g}): the "
                "step lost its precision; was P or the measurement/process noise extreme?"
            )
        self.repairs += 1
        return repair_covariance(P)

    def _skip_update(self) -> None:
        """Called instead of :meth:`_update` when every entry of y is NaN (default: no-op)."""
        return None

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, dim_x={self.dim_x}, "
            f"dim_u={self.dim_u}, dim_y={self.dim_y})"
        )
