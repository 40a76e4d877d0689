"""Compiled (numba) Kalman predict and update steps for dense covariances.

One call per step instead of a dozen NumPy calls: for small states the NumPy call
overhead, not the arithmetic, is the cost of a filter step. Large matrix products go to
BLAS, as NumPy's would; small ones (below ``SMALL_PRODUCT`` multiply-adds) are plain
loops, which skip BLAS's per-call cost.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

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
    x_post, P_post, S, SI, K, lost, healthy, factored = _joseph(x, P, residual, H, R)
    if not factored:
        raise np.linalg.LinAlgError("innovation covariance is not positive definite")
    return x_post, P_post, S, SI, K, lost, healthy


@njit(cache=True)
def _joseph(x, P, residual, H, R):
    """:func:`joseph_update` without raising: (x+, P+, S, S^-1, K, lost, healthy,
    factored), ``factored`` False (and the rest unset) when S is not positive definite."""
    PHT = product(P, H.T)
    S = product(H, PHT) + R
    S = 0.5 * (S + S.T)
    k = S.shape[0]
    L = np.empty((k, k))
    if not _cholesky_into(S, L):
        return x, P, S, S, PHT, -1, False, False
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
    return x_post, P_post, S, SI, K, lost, healthy and finite, True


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


# ---------------------------------------------------------------------------
# Linear filter steps (steady-state Kalman, Luenberger) as loops, so that a row of a
# batch gets exactly the numbers of the single filter, and their batched drivers.


@njit(cache=True)
def linear_predict(x, A, B, u, c, G, y):
    """A x + B u + c + G y as loops: x (n,), A (n, n), B (n, m), u (m,), c (n,), G (n, k),
    y (k,) (k = 0: no held reading). Returns (n,)."""
    n = A.shape[0]
    out = np.empty(n)
    for i in range(n):
        ax = 0.0
        for j in range(A.shape[1]):
            ax += A[i, j] * x[j]
        bu = 0.0
        for j in range(B.shape[1]):
            bu += B[i, j] * u[j]
        gy = 0.0
        for j in range(G.shape[1]):
            gy += G[i, j] * y[j]
        out[i] = ax + bu + c[i] + gy
    return out


@njit(cache=True)
def linear_correct(x, y, K, C, d):
    """(x + K (y - C x - d), y - C x - d) as loops: x (n,), y (k,), K (n, k), C (k, n),
    d (k,)."""
    k = C.shape[0]
    res = np.empty(k)
    for i in range(k):
        cx = 0.0
        for j in range(C.shape[1]):
            cx += C[i, j] * x[j]
        res[i] = y[i] - cx - d[i]
    out = np.empty(x.shape[0])
    for i in range(x.shape[0]):
        acc = 0.0
        for j in range(k):
            acc += K[i, j] * res[j]
        out[i] = x[i] + acc
    return out, res


@njit(cache=True, parallel=True)
def linear_predict_batch(X, A, B, U, c, G, Y):
    """:func:`linear_predict` of every row: X (b, n), U (b, m), Y (b, k); returns (b, n)."""
    out = np.empty(X.shape)
    for b in prange(X.shape[0]):
        out[b] = linear_predict(X[b], A, B, U[b], c, G, Y[b])
    return out


@njit(cache=True, parallel=True)
def linear_correct_batch(X, Y, K, C, d):
    """:func:`linear_correct` of every row: X (b, n), Y (b, k); returns (b, n) posteriors."""
    out = np.empty(X.shape)
    for b in prange(X.shape[0]):
        out[b] = linear_correct(X[b], Y[b], K, C, d)[0]
    return out


@njit(cache=True, parallel=True)
def covariance_predict_batch(F, P, Q):
    """:func:`covariance_predict` of every copy: F, P (b, n, n), Q (n, n); (b, n, n)."""
    out = np.empty(P.shape)
    for b in prange(P.shape[0]):
        out[b] = covariance_predict(F[b], P[b], Q)
    return out


@njit(cache=True, parallel=True)
def joseph_update_batch(X, P, residual, H, R):
    """:func:`joseph_update` of every copy: X (b, n), P (b, n, n), residual (b, k),
    H (b, k, n), R (k, k). Returns (x+ (b, n), P+ (b, n, n), ok (b,)): ok[b] is False when
    copy b's update was not clean (S not positive definite, a lost noise row, x+ not
    finite or P+ not positive definite); its x+, P+ are then meaningless and the caller
    redoes that copy with the single filter, which raises or repairs as it does alone."""
    batch = X.shape[0]
    x_post = np.empty(X.shape)
    P_post = np.empty(P.shape)
    ok = np.zeros(batch, dtype=np.bool_)
    for b in prange(batch):
        xb, Pb, _, _, _, lost, healthy, factored = _joseph(X[b], P[b], residual[b], H[b], R)
        if factored:
            x_post[b] = xb
            P_post[b] = Pb
            ok[b] = healthy and lost < 0
    return x_post, P_post, ok
