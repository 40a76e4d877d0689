"""Small pure linear-algebra helpers for covariance handling."""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

from ._checks import Array

#: Eigenvalue floor of :func:`repair_covariance`, relative to the largest eigenvalue.
REL_EIG_FLOOR = 1e-12
#: Absolute eigenvalue floor of :func:`repair_covariance` (units of x**2).
ABS_EIG_FLOOR = 1e-15


def symmetrize(P: ArrayLike) -> Array:
    """Return (P + P^T) / 2 for a square matrix P (n, n)."""
    P = np.asarray(P, dtype=float)
    return 0.5 * (P + P.T)


def eig_floor(P: Array) -> float:
    """The eigenvalue floor used by :func:`repair_covariance` for P (n, n)."""
    scale = float(np.abs(P).max(initial=0.0))
    return max(ABS_EIG_FLOOR, REL_EIG_FLOOR * scale)


def is_positive_definite(P: Array) -> bool:
    """True when Cholesky of the symmetric (n, n) matrix P succeeds."""
    try:
        np.linalg.cholesky(P)
    except np.linalg.LinAlgError:
        return False
    return True


def repair_covariance(P: ArrayLike) -> Array:
    """Nearest-ish symmetric positive definite matrix to P (n, n).

    Rule: symmetrise; if Cholesky then succeeds, return it unchanged. Otherwise
    eigen-decompose and clip every eigenvalue to at least
    ``eps = max(ABS_EIG_FLOOR, REL_EIG_FLOOR * max|P_ij|)`` and rebuild. Raises
    ValueError if P contains NaN or inf (nothing sensible to repair).
    """
    P = symmetrize(P)
    if not np.isfinite(P).all():
        raise ValueError("covariance contains NaN or inf; the filter has diverged")
    if is_positive_definite(P):
        return P
    w, V = np.linalg.eigh(P)
    w = np.maximum(w, eig_floor(P))
    return symmetrize((V * w) @ V.T)


def robust_sqrt(P: ArrayLike) -> Array:
    """Upper factor U with U^T U = P (n, n), for sigma points (filterpy convention).

    Uses scipy's upper Cholesky factor; on ``LinAlgError`` the upper Cholesky factor of
    the repaired covariance (:func:`repair_covariance`), which is positive definite by
    construction. Both are unique, so the sigma points do not depend on the BLAS kernel
    (an eigenvector factor ``diag(sqrt(w)) V^T`` would: V is not unique for equal w).
    """
    P = symmetrize(P)
    try:
        return scipy.linalg.cholesky(P)
    except scipy.linalg.LinAlgError:
        return scipy.linalg.cholesky(repair_covariance(P))


def joseph(P: Array, K: Array, H: Array, R: Array) -> Array:
    """Joseph-form posterior (I - K H) P (I - K H)^T + K R K^T, symmetrised.

    P (n, n), K (n, k), H (k, n), R (k, k). Returns (n, n).
    """
    IKH = np.eye(P.shape[0]) - K @ H
    return symmetrize(IKH @ P @ IKH.T + K @ R @ K.T)


def gain(P: Array, H: Array, R: Array) -> tuple[Array, Array]:
    """Filter gain K = P H^T S^-1 and S = H P H^T + R.

    P (n, n), H (k, n), R (k, k). Returns K (n, k), S (k, k). Raises ValueError
    if S is singular.
    """
    S = symmetrize(H @ P @ H.T + R)
    try:
        K = np.linalg.solve(S, H @ P).T
    except np.linalg.LinAlgError:
        raise ValueError("innovation covariance S = H P H^T + R is singular") from None
    return K, S
