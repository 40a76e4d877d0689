"""Compiled (numba) Kalman predict and update steps for dense covariances.

One call per step instead of a dozen NumPy calls: for small states the NumPy call
overhead, not the arithmetic, is the cost of a filter step. Matrix products inside go
to BLAS, as NumPy's would.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def covariance_predict(F, P, Q):
    """F P F^T + Q, symmetrised. F, P, Q (n, n); returns (n, n)."""
    out = np.dot(np.dot(F, P), F.T) + Q
    return 0.5 * (out + out.T)


@njit(cache=True)
def joseph_update(x, P, residual, H, R):
    """Kalman update in Joseph form; returns (x+, P+, S, S^-1, K).

    x (n,), P (n, n) prior; residual y - h(x) (k,); H (k, n); R (k, k).
    S = H P H^T + R, K = P H^T S^-1, x+ = x + K residual and

        P+ = (I - K H) P (I - K H)^T + K R K^T = M + (K R - M H^T) K^T,  M = P - K (H P)

    the right-hand side being the same expression multiplied out, so that it costs
    rank-k products (O(n^2 k)) instead of (n, n) ones. P+ is symmetrised. Raises
    ``numpy.linalg.LinAlgError`` if S is singular.
    """
    PHT = np.dot(P, H.T)
    S = np.dot(H, PHT) + R
    S = 0.5 * (S + S.T)
    SI = np.linalg.inv(S)
    K = np.dot(PHT, SI)
    x_post = x + np.dot(K, residual)
    M = P - np.dot(K, PHT.T)
    P_post = M + np.dot(np.dot(K, R) - np.dot(M, H.T), K.T)
    return x_post, 0.5 * (P_post + P_post.T), S, SI, K
