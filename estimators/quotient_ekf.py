"""An EKF on the quotient by a symmetry: the state is kept on a slice (a canonical
representative of its orbit), and the covariance never learns the orbit coordinate.

Where no reading can tell a motion of the whole system (a rigid rotation for length
readings), a plain EKF linearised at drifting estimates gains information along it that
it does not have (the inconsistency of EKF-SLAM and visual-inertial odometry), and
through the correlations it then holds, becomes overconfident in everything else. The
quotient filter removes the motion from the estimate instead of estimating it:

* the system supplies ``canonical(x) -> (x_c, N, A)``: the representative x_c of the
  orbit of x (e.g. x rotated into the frame that best aligns it with a reference), the
  tangents N (dim_x, k) of the symmetry at x_c, and a read-out A (k, dim_x) of the orbit
  coordinate with A N = I whose null space is the slice's tangent (the first-order
  change of the orbit coordinate: A dx);
* after every predict and update the estimate is moved to x_c, and the covariance to
  P <- Pi P Pi^T + N Sigma N^T with Pi = I - N A (the linearised map onto the slice)
  and Sigma (k, k) the orbit coordinate's variance: A P A^T after a predict (it grows
  with the process noise and any drift of the motion's rate), unchanged by an update
  (no reading informs it). So along N the updated covariance is never smaller than the
  predicted one, and the orbit coordinate carries no correlation with the rest.

The estimate is therefore the shape (whatever the symmetry leaves unchanged) in a fixed
gauge, not the pose: compare it with the truth through invariants (``invariant_nees``),
not in world coordinates. With k = 0 (a sensor that sees the motion) it is the plain EKF
apart from the canonical representative.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array
from ._linalg import symmetrize
from .ekf import EKF
from .systems import NonlinearSystem

__all__ = ["QuotientEKF", "Symmetry"]


@runtime_checkable
class Symmetry(Protocol):
    """``canonical(x) -> (x_c (dim_x,), N (dim_x, k), A (k, dim_x))``: see the module
    docstring; A N = I (k may be 0)."""

    def canonical(self, x: Array) -> tuple[Array, Array, Array]: ...


class QuotientEKF(EKF):
    """EKF on the quotient by a symmetry (module docstring).

    Parameters
    ----------
    system : NonlinearSystem that also implements :class:`Symmetry` (``canonical``).
    x0, P0, measurement_bound : as for :class:`~estimators.ekf.EKF`; x0 is moved to its
        canonical representative.

    ``orbit_covariance`` (k, k) is Sigma, the variance of the orbit coordinate.
    """

    name = "quotient-ekf"

    def __init__(
        self,
        system: NonlinearSystem,
        x0: ArrayLike | None = None,
        P0: ArrayLike | None = None,
        measurement_bound: ArrayLike | None = None,
    ) -> None:
        if not isinstance(system, Symmetry):
            raise TypeError(
                f"quotient-ekf needs a system with canonical(x) -> (x_c, N, A), got "
                f"{type(system).__name__}"
            )
        self.orbit_covariance: Array = np.zeros((0, 0))
        super().__init__(system, x0=x0, P0=P0, measurement_bound=measurement_bound)

    def _canonical(self, x: Array) -> tuple[Array, Array, Array]:
        x_c, N, A = self.system.canonical(x)
        x_c = np.asarray(x_c, dtype=float)
        N = np.asarray(N, dtype=float).reshape(self.dim_x, -1)
        A = np.asarray(A, dtype=float).reshape(-1, self.dim_x)
        k = N.shape[1]
        if x_c.shape != (self.dim_x,) or A.shape != (k, self.dim_x):
            raise ValueError(
                f"canonical(x) must return x_c ({self.dim_x},), N ({self.dim_x}, k), "
                f"A (k, {self.dim_x}); got {x_c.shape}, {N.shape}, {A.shape}"
            )
        if not (np.isfinite(x_c).all() and np.isfinite(N).all() and np.isfinite(A).all()):
            raise ValueError("canonical(x) returned non-finite values")
        if k and not np.allclose(A @ N, np.eye(k), atol=1e-8):
            raise ValueError("canonical(x): the read-out A must satisfy A N = I")
        return x_c, N, A

    def _to_slice(self, sigma: Array | None) -> None:
        """Move the estimate to the slice; Sigma = A P A^T when ``sigma`` is None."""
        kf = self.kf
        x_c, N, A = self._canonical(kf.x[:, 0])
        P = kf.P
        if N.shape[1]:
            sigma = A @ P @ A.T if sigma is None else sigma
            Pi = np.eye(self.dim_x) - N @ A
            P = symmetrize(Pi @ P @ Pi.T + N @ sigma @ N.T)
            P = self._healthy(P, "on the slice", symmetric=True)
        self.orbit_covariance = np.zeros((0, 0)) if sigma is None else symmetrize(sigma)
        kf.x = x_c.reshape(-1, 1)
        kf.P = P

    def _reset(self, x0: Array, P0: Array | None) -> None:
        super()._reset(x0, P0)
        self._to_slice(None)
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def _predict(self, u: Array) -> None:
        super()._predict(u)
        self._to_slice(None)
        self.kf.x_prior, self.kf.P_prior = self.kf.x.copy(), self.kf.P.copy()

    def _update(self, y: Array, rows: Array) -> None:
        sigma = self.orbit_covariance
        super()._update(y, rows)
        self._to_slice(sigma if sigma.size else None)
        self.kf.x_post, self.kf.P_post = self.kf.x.copy(), self.kf.P.copy()
