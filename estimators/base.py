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
"""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_measurement, as_vector

__all__ = ["Estimator"]


class Estimator(ABC):
    """Abstract recursive state estimator (see module docstring for conventions)."""

    name: str = "estimator"

    def __init__(self, dim_x: int, dim_u: int, dim_y: int) -> None:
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
        """Correct the estimate with measurement ``y`` (dim_y,); NaN rows are dropped."""
        y, complete = self._measurement(y)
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

    def _skip_update(self) -> None:
        """Called instead of :meth:`_update` when every entry of y is NaN (default: no-op)."""
        return None

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(name={self.name!r}, dim_x={self.dim_x}, "
            f"dim_u={self.dim_u}, dim_y={self.dim_y})"
        )
