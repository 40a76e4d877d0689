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
def joseph_update(x, P, residual, H, R):
    """Kalman update in Joseph form; returns (x+, P+, S, S^-1, K).

    x (n,), P (n, n) symmetric prior; residual y - h(x) (k,); H (k, n); R (k, k).
    S = H P H^T + R, K = P H^T S^-1 (by a solve), x+ = x + K residual and

        P+ = (I - K H) P (I - K H)^T + K R K^T = P - K (P H^T)^T + (K S - P H^T) K^T

    the right-hand side being the same expression multiplied out (it holds for any K;
    for the exact gain the last term vanishes, and it carries the Joseph form's
    correction of K's rounding). It costs two (n, k) by (k, n) products instead of
    (n, n) ones. What it gives up is some of the factored form's rounding-level positive
    semi-definiteness: on an ill-conditioned P with a tiny R, its smallest eigenvalue
    can come out a few orders of magnitude further below zero (relative to |P|) than
    the factored form's, still far above the plain P - K H P's. P+ is symmetrised.
    Raises ``numpy.linalg.LinAlgError`` if S is singular.

    Unchecked: the caller passes float64 arrays of the stated shapes.
    """
    PHT = product(P, H.T)
    S = product(H, PHT) + R
    S = 0.5 * (S + S.T)
    SI = np.linalg.inv(S)
    # K from a solve, not from SI: backward stable, so the gain error stays within the
    # stationary form's reach (second order) even when cond(S) ~ 1e10 (a diffuse prior)
    K = np.linalg.solve(S, np.ascontiguousarray(PHT.T)).T
    x_post = x + product(K, residual.reshape(-1, 1))[:, 0]
    P_post = P - product(K, PHT.T) + product(product(K, S) - PHT, K.T)
    return x_post, 0.5 * (P_post + P_post.T), S, SI, K


@njit(cache=True)
def positive_definite(P):
    """True when the symmetric (n, n) matrix P has a Cholesky factor (every pivot > 0 and
    finite): the positive-definiteness test of every filter step, without LAPACK's
    per-call cost and without raising. NaN or inf entries give False."""
    n = P.shape[0]
    L = np.zeros((n, n))
    for j in range(n):
        pivot = P[j, j]
        for k in range(j):
            pivot -= L[j, k] * L[j, k]
        if not pivot > 0.0 or not np.isfinite(pivot):  # also catches NaN
            return False
        d = np.sqrt(pivot)
        L[j, j] = d
        for i in range(j + 1, n):
            total = P[i, j]
            for k in range(j):
                total -= L[i, k] * L[j, k]
            L[i, j] = total / d
    return True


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
