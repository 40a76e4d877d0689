"""The quotient EKF reporting its posterior through an invariant map to second order.

A filter's Gaussian N(x_hat, P) in state coordinates says, through a curved invariant map
g (the shape of a tensegrity: pair distances and rates), E[g] = g(x_hat) + b and
Cov[g] = G P G^T + T to second order, with b_p = 1/2 tr(nabla^2 g_p P) and
T_pq = 1/2 tr(nabla^2 g_p P nabla^2 g_q P). Where P is wide along directions in which g
bends (a weakly observable, undamped mechanism of a prism, centimetres wide) and narrow
in others that g also measures (a bar's length, known to tens of micrometres), the
first-order moments g(x_hat), G P G^T misstate the invariant: a state drawn from the
filter's own Gaussian scores above the chi-square band of ``invariant_nees``.

:class:`SecondOrderQuotientEKF` runs the :class:`~estimators.quotient_ekf.QuotientEKF`
unchanged and reports, as its posterior ``x_post``, ``P_post``, the state whose first-order
invariant moments are those second-order ones: x_r with g(x_r) = g(x_hat) + b (Gauss-Newton
on the range of G, from x_hat, then moved to the slice) and P_r = P + G_r^+ T G_r^+^T
(G_r^+ the pseudo-inverse of G at x_r), so that G_r P_r G_r^T = G P G^T + T on that range.
b and T are taken over the slice covariance Pi P Pi^T (Pi = I - N A): the orbit
coordinate changes no invariant at any order. The filter's own moments stay in ``x``,
``P`` (and ``kf``); use those to smooth or to chain.

The system supplies ``invariant(x) -> (g, G)`` and ``invariant_moments(x, P) -> (g, G, b,
T)`` (:class:`InvariantMoments`) besides the quotient EKF's ``canonical``.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array
from ._linalg import symmetrize
from .quotient_ekf import QuotientEKF
from .systems import NonlinearSystem

__all__ = ["InvariantMoments", "SecondOrderQuotientEKF"]

#: Gauss-Newton iterations placing g(x_r) on its second-order mean
REPORT_ITERATIONS = 3
#: relative singular-value cut of the invariant's Jacobian (its null space: the symmetry)
PINV_RCOND = 1e-9


@runtime_checkable
class InvariantMoments(Protocol):
    """An invariant map g with its Jacobian and second-order moments: ``invariant(x) ->
    (g (m,), G (m, dim_x))``; ``invariant_moments(x, P) -> (g, G, b (m,), T (m, m))`` for
    x ~ N(x, P) (module docstring)."""

    def invariant(self, x: Array) -> tuple[Array, Array]: ...

    def invariant_moments(self, x: Array, P: Array) -> tuple[Array, Array, Array, Array]: ...


class SecondOrderQuotientEKF(QuotientEKF):
    """Quotient EKF whose reported posterior carries the invariant's second-order moments
    (module docstring). Parameters as :class:`~estimators.quotient_ekf.QuotientEKF`; the
    system must also implement :class:`InvariantMoments`."""

    name = "quotient-ekf-2"

    def __init__(
        self,
        system: NonlinearSystem,
        x0: ArrayLike | None = None,
        P0: ArrayLike | None = None,
        measurement_bound: ArrayLike | None = None,
    ) -> None:
        if not isinstance(system, InvariantMoments):
            raise TypeError(
                f"quotient-ekf-2 needs a system with invariant(x) and invariant_moments(x, P), "
                f"got {type(system).__name__}"
            )
        super().__init__(system, x0=x0, P0=P0, measurement_bound=measurement_bound)

    def reset(self, x0: ArrayLike | None = None, P0: ArrayLike | None = None) -> None:
        super().reset(x0, P0)
        self.x_post, self.P_post = self._report()

    def update(self, y: ArrayLike) -> None:
        super().update(y)
        self.x_post, self.P_post = self._report()

    def _report(self) -> tuple[Array, Array]:
        """(x_r (dim_x,), P_r (dim_x, dim_x)): the reported posterior (module docstring)."""
        x, P = self.x.copy(), self.P
        _, N, A = self._canonical(x)
        Pi = np.eye(self.dim_x) - N @ A
        g, _, b, T = self.system.invariant_moments(x, Pi @ P @ Pi.T)
        target = np.asarray(g, dtype=float) + np.asarray(b, dtype=float)
        x_r = x
        for _ in range(REPORT_ITERATIONS):
            g_r, G_r = self.system.invariant(x_r)
            x_r = x_r + np.linalg.pinv(G_r, rcond=PINV_RCOND) @ (target - g_r)
        x_r = self._canonical(x_r)[0]
        G_plus = np.linalg.pinv(self.system.invariant(x_r)[1], rcond=PINV_RCOND)
        P_r = symmetrize(P + G_plus @ np.asarray(T, dtype=float) @ G_plus.T)
        if not (np.isfinite(x_r).all() and np.isfinite(P_r).all()):
            raise ValueError(f"{self.name}: the second-order report is not finite")
        return x_r, P_r
