"""Compiled (numba) Kalman predict and update steps for dense covariances.

One call per step instead of a dozen NumPy calls: for small states the NumPy call
overhead, not the arithmetic, is the cost of a filter step. Large matrix products go to
BLAS, as NumPy's would; small ones (below ``SMALL_PRODUCT`` multiply-adds) are plain
loops, which skip BLAS's per-call cost.
"""

from __future__ import annotations

import numpy as np
from numba import njit

#: multiply-adds below which :func:`product` loops instead of calling BLAS
SMALL_PRODUCT = 4096


@njit(cache=True)
def product(a, b):
    """a @ b for 2-D a (p, q), b (q, r): loops when small, BLAS otherwise."""
    p, q = a.shape
    r = b.shape[1]
    if p * q * r >= SMALL_PRODUCT:
        return np.dot(np.ascontiguousarray(a), np.ascontiguousarray(b))
    out = np.zeros((p, r))
    for i in range(p):
        for k in range(q):
            aik = a[i, k]
            for j in range(r):
                out[i, j] += aik * b[k, j]
    return out


@njit(cache=True)
def covariance_predict(F, P, Q):
    """F P F^T + Q, symmetrised. F, P, Q (n, n); returns (n, n)."""
    out = product(product(F, P), F.T) + Q
    return 0.5 * (out + out.T)


@njit(cache=True)
def _cholesky_into(A, L):
    """Lower Cholesky factor of the symmetric (n, n) A into L (n, n); False (L partly
    written) when a pivot is not positive and finite, i.e. A is not positive definite."""
    n = A.shape[0]
    for j in range(n):
        pivot = A[j, j]
        for k in range(j):
            pivot -= L[j, k] * L[j, k]
        if not pivot > 0.0 or not np.isfinite(pivot):  # also catches NaN
            return False
        d = np.sqrt(pivot)
        L[j, j] = d
        for i in range(j + 1, n):
            total = A[i, j]
            for k in range(j):
                total -= L[i, k] * L[j, k]
            L[i, j] = total / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True)
def _cholesky_solve(L, B):
    """X (k, m) with L L^T X = B (k, m), L lower triangular (k, k): two triangular
    solves, row by row (contiguous rows of X and B)."""
    k, m = B.shape
    X = B.copy()
    for i in range(k):  # forward: L Z = B
        for j in range(i):
            lij = L[i, j]
            for c in range(m):
                X[i, c] -= lij * X[j, c]
        inv = 1.0 / L[i, i]
        for c in range(m):
            X[i, c] *= inv
    for i in range(k - 1, -1, -1):  # backward: L^T X = Z
        for j in range(i + 1, k):
            lji = L[j, i]
            for c in range(m):
                X[i, c] -= lji * X[j, c]
        inv = 1.0 / L[i, i]
        for c in range(m):
            X[i, c] *= inv
    return X


@njit(cache=True)
def positive_definite(P):
    """True when the symmetric (n, n) matrix P has a Cholesky factor (every pivot > 0 and
    finite), without LAPACK's per-call cost and without raising. NaN or inf give False."""
    return _cholesky_into(P, np.empty(P.shape))


@njit(cache=True)
def joseph_update(x, P, residual, H, R):
    """Kalman update in Joseph form; returns (x+, P+, S, S^-1, K, lost, healthy).

    x (n,), P (n, n) symmetric prior; residual y - h(x) (k,); H (k, n); R (k, k).
    S = H P H^T + R, K = P H^T S^-1 (Cholesky solve: backward stable, so the gain error
    stays second order in the Joseph form even when cond(S) ~ 1e10, a diffuse prior),
    x+ = x + K residual and

        P+ = (I - K H) P (I - K H)^T + K R K^T = P - K (P H^T)^T + (K S - P H^T) K^T

    the right-hand side being the same expression multiplied out (it holds for any K;
    for the exact gain the last term vanishes, and it carries the Joseph form's
    correction of K's rounding). It costs two (n, k) by (k, n) products instead of
    (n, n) ones. What it gives up is some of the factored form's rounding-level positive
    semi-definiteness: on an ill-conditioned P with a tiny R, its smallest eigenvalue
    can come out a few orders of magnitude further below zero (relative to |P|) than
    the factored form's, still far above the plain P - K H P's. P+ is symmetrised.

    ``lost``: the first row whose R[i, i] vanished in round-off against S[i, i]
    (:func:`lost_noise_row`), or -1. ``healthy``: whether x+ is finite and P+ positive
    definite (its Cholesky factor exists). Raises ``numpy.linalg.LinAlgError`` if S is not positive
    definite. Unchecked: the caller passes float64 arrays of the stated shapes.
    """
    PHT = product(P, H.T)
    S = product(H, PHT) + R
    S = 0.5 * (S + S.T)
    k = S.shape[0]
    L = np.empty((k, k))
    if not _cholesky_into(S, L):
        raise np.linalg.LinAlgError("innovation covariance is not positive definite")
    K = _cholesky_solve(L, np.ascontiguousarray(PHT.T)).T
    SI = _cholesky_solve(L, np.eye(k))
    x_post = x + product(K, residual.reshape(-1, 1))[:, 0]
    P_post = P - product(K, PHT.T) + product(product(K, S) - PHT, K.T)
    P_post = 0.5 * (P_post + P_post.T)
    lost = lost_noise_row(S, R)
    healthy = _cholesky_into(P_post, np.empty(P_post.shape))
    finite = True
    for i in range(x_post.shape[0]):
        if not np.isfinite(x_post[i]):
            finite = False
    return x_post, P_post, S, SI, K, lost, healthy and finite


@njit(cache=True)
def count_beyond(y, bound):
    """How many finite entries of y (k,) exceed bound (k,) in absolute value (NaN counts
    as within: it is a dropout already)."""
    count = 0
    for i in range(y.shape[0]):
        if abs(y[i]) > bound[i]:
            count += 1
    return count


@njit(cache=True)
def lost_noise_row(S, R):
    """Index of the first row i whose measurement noise R[i, i] > 0 is below half an ulp
    of S[i, i] = (H P H^T)[i, i] + R[i, i] -- adding it changed nothing: the prior is too
    large for the update to be computed in double precision -- or -1 if there is none.
    S, R (k, k)."""
    half_eps = 0.5 * 2.220446049250313e-16
    for i in range(S.shape[0]):
        if R[i, i] > 0.0 and R[i, i] <= half_eps * abs(S[i, i]):
            return i
    return -1
