"""Riccati gain design shared by the observers: the continuous observer gain (the
paper's Luenberger design, python-control ``lqe``), the discrete predictor gain
(python-control ``dlqe``, used by the steady-state Kalman filter) and the design-margin
shift of A."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._checks import Array
from .systems import LinearSystem

__all__ = ["STABILITY_MARGIN", "design_matrix", "discrete_observer_gain", "observer_gain"]

#: Closed-loop eigenvalues must satisfy Re < -margin (continuous) or |z| < 1 - margin.
STABILITY_MARGIN = 1e-9


def observer_gain(A: ArrayLike, C: ArrayLike, Q: ArrayLike, R: ArrayLike) -> tuple[Array, Array]:
    """Continuous Riccati observer gain.

    A (n, n), C (p, n), Q (n, n) PSD, R (p, p) PD. Returns L (n, p) and P (n, n), the
    stabilising solution of A P + P A^T - P C^T R^-1 C P + Q = 0, with L = P C^T R^-1
    (python-control ``lqe(A, I, C, Q, R)``). Raises ValueError when the solution is
    not stabilising (some eigenvalue of A - L C has Re >= -STABILITY_MARGIN), e.g.
    when (A, C) is not detectable.
    """
    import control  # here, not at the top: python-control (and matplotlib) load in ~1 s

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    C = np.asarray(C, float)
    try:
        L, P, E = control.lqe(A, np.eye(n), C, Q, R)
    except Exception as exc:  # python-control raises several types here
        # python-control balances the Hamiltonian pencil, which fails on stiff systems
        # (eigenvalues from 1e-3 to 1e2 rad/s); scipy without balancing often succeeds
        try:
            P = scipy.linalg.solve_continuous_are(A.T, C.T, Q, R, balanced=False)
        except Exception:
            raise ValueError(f"no stabilising continuous Riccati solution: {exc}") from None
        L = P @ C.T @ np.linalg.inv(np.asarray(R, float))
        E = np.linalg.eigvals(A - L @ C)
    if np.max(np.real(E), initial=-np.inf) >= -STABILITY_MARGIN:
        raise ValueError(
            "no stabilising continuous Riccati solution: A - L C has eigenvalues with "
            "Re >= 0 ((A, C) not detectable?)"
        )
    return np.asarray(L, dtype=float), np.asarray(P, dtype=float)


def discrete_observer_gain(
    A: ArrayLike, C: ArrayLike, Q: ArrayLike, R: ArrayLike
) -> tuple[Array, Array]:
    """Discrete Riccati predictor gain.

    A (n, n), C (p, n), Q (n, n), R (p, p). Returns the predictor gain
    L = A P C^T (C P C^T + R)^-1 (n, p) and P (n, n), the steady-state prior
    covariance solving the DARE (python-control ``dlqe(A, I, C, Q, R)``). Raises
    ValueError when the solution is not stabilising (some eigenvalue of A - L C has
    |z| >= 1 - STABILITY_MARGIN); python-control itself can return such a solution.
    """
    import control  # here, not at the top (see observer_gain)

    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    C = np.asarray(C, float)
    try:
        L, P, E = control.dlqe(A, np.eye(n), C, Q, R)
    except Exception as exc:  # python-control raises several types here
        # as in observer_gain: retry without balancing (stiff systems)
        try:
            P = scipy.linalg.solve_discrete_are(A.T, C.T, Q, R, balanced=False)
        except Exception:
            raise ValueError(f"no stabilising discrete Riccati solution: {exc}") from None
        L = A @ P @ C.T @ np.linalg.inv(C @ P @ C.T + np.asarray(R, float))
        E = np.linalg.eigvals(A - L @ C)
    if np.max(np.abs(E), initial=0.0) >= 1.0 - STABILITY_MARGIN:
        raise ValueError(
            "no stabilising discrete Riccati solution: A - L C has eigenvalues with "
            "|z| >= 1 ((A, C) not detectable?)"
        )
    return np.asarray(L, dtype=float), np.asarray(P, dtype=float)


def design_matrix(system: LinearSystem, stability_margin: float) -> Array:
    """A shifted by a stability margin (1/s) for gain design (see :class:`Luenberger`)."""
    A = np.asarray(system.A, dtype=float)
    if stability_margin == 0:
        return A
    if system.is_discrete:
        return np.exp(-stability_margin * system.dt) * A
    return A - stability_margin * np.eye(A.shape[0])
