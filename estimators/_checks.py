"""Input validation helpers shared by the estimators package.

Every helper converts its input to a float ``numpy`` array and raises a
``ValueError`` that names the argument, the expected shape and the received
shape, so callers never see a deep numpy traceback or a silent NaN.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def _to_float(value: ArrayLike, name: str) -> Array:
    """value as a new float array; ValueError for non-numeric or complex input (a cast
    would silently drop the imaginary part)."""
    if np.iscomplexobj(value):
        raise ValueError(f"{name} must be real, got complex values")
    try:
        return np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric, got {type(value).__name__}: {exc}") from None


def all_finite(arr: Array) -> bool:
    """True when no entry of the float array arr is NaN or +-inf.

    One BLAS dot product on the common path: a finite sum of squares means finite
    entries; only a non-finite one (a bad entry, or entries beyond ~1e154 whose squares
    overflow) needs the entry-wise check. Such an overflow lets NumPy emit its
    "overflow encountered" RuntimeWarning; the answer is still exact.
    """
    flat = arr.ravel()
    return math.isfinite(np.dot(flat, flat)) or bool(np.isfinite(flat).all())


def as_measurement(value: ArrayLike, n: int, name: str = "y") -> tuple[Array, bool]:
    """``(y, complete)``: value as a float array (n,) in which NaN marks a dropout (inf
    raises), and whether it has no NaN at all."""
    arr = _to_float(value, name)
    if arr.ndim == 0 and n == 1:
        arr = arr.reshape(1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
    if all_finite(arr):
        return arr, True
    if np.isinf(arr).any():
        raise ValueError(f"{name} contains +-inf (NaN marks a missing entry, inf is invalid)")
    return arr, False


def as_vector(value: ArrayLike, n: int, name: str, *, allow_nan: bool = False) -> Array:
    """Return ``value`` as a float array of shape (n,).

    A scalar is accepted when ``n == 1``. Non-finite entries raise unless
    ``allow_nan`` is true, in which case NaN (but never +-inf) is accepted.
    """
    arr = _to_float(value, name)
    if arr.ndim == 0 and n == 1:
        arr = arr.reshape(1)
    if arr.shape != (n,):
        raise ValueError(f"{name} must have shape ({n},), got shape {arr.shape}")
    if allow_nan:
        return as_measurement(arr, n, name)[0]
    if not all_finite(arr):
        raise ValueError(f"{name} contains NaN or inf: {arr}")
    return arr


def as_matrix(value: ArrayLike, rows: int, cols: int, name: str) -> Array:
    """Return ``value`` as a finite float array of shape (rows, cols)."""
    arr = _to_float(value, name)
    if arr.shape != (rows, cols):
        raise ValueError(f"{name} must have shape ({rows}, {cols}), got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def as_square(value: ArrayLike, name: str) -> Array:
    """Return ``value`` as a finite square float matrix of any size."""
    arr = _to_float(value, name)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name} must be a square 2-D matrix, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or inf")
    return arr


def as_covariance(
    value: ArrayLike, n: int, name: str, *, definite: bool = False, rtol: float = 1e-8
) -> Array:
    """Return ``value`` as a symmetric positive (semi-)definite (n, n) matrix.

    The matrix must be symmetric to ``rtol`` relative to its largest entry; it
    is then symmetrised exactly. Eigenvalues below ``-rtol * max|eig|`` are
    rejected; with ``definite=True`` the matrix must also be non-singular
    (Cholesky succeeds).
    """
    arr = as_matrix(value, n, n, name)
    scale = max(float(np.abs(arr).max(initial=0.0)), 1e-300)
    if np.abs(arr - arr.T).max(initial=0.0) > rtol * scale:
        raise ValueError(f"{name} must be symmetric")
    arr = 0.5 * (arr + arr.T)
    if n == 0:
        return arr
    eig = np.linalg.eigvalsh(arr)
    if eig.min() < -rtol * max(float(np.abs(eig).max()), 1e-300):
        raise ValueError(f"{name} must be positive semi-definite, min eigenvalue {eig.min():.3g}")
    if definite:
        try:
            np.linalg.cholesky(arr)
        except np.linalg.LinAlgError:
            raise ValueError(f"{name} must be positive definite") from None
    return arr


def as_positive_float(value: Any, name: str) -> float:
    """Return ``value`` as a finite float > 0."""
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not np.isfinite(out) or out <= 0.0:
        raise ValueError(f"{name} must be a finite positive number, got {value!r}")
    return out
