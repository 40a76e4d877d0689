"""Accuracy and consistency metrics for state estimators.

Consistency follows Bar-Shalom, Li & Kirubarajan (2001): for a consistent filter the
NEES e^T P^-1 e of an n-dimensional error is chi2(n) distributed, so the average
over M Monte Carlo runs (ANEES) times M is chi2(M n); the two-sided 95% band for
ANEES is [chi2.ppf(0.025, M n) / M, chi2.ppf(0.975, M n) / M]. NIS is the same
statistic for the innovation and its covariance S.

Errors are ``estimate - truth`` in state units; NEES and NIS are dimensionless.

Invariant-map NEES (:func:`invariant_nees`, :func:`mapped_nees`): where part of the state
cannot be seen (a rigid motion no sensor responds to), the world-coordinate NEES is
dominated by that part and says nothing of what the sensors do constrain. Map the state
through a function g that the unobservable motion leaves unchanged (with Jacobian G):
the error is e_g = g(x_hat) - g(x), its covariance to first order C = G(x_hat) P G(x_hat)^T,
generally singular (G annihilates the invariant directions). Its numerical rank r counts
the singular values of C above ``INVARIANT_RTOL`` (1e-9) times the largest; the NEES is
e_g^T C^+ e_g with the rank-r pseudo-inverse (the component of e_g outside the range of C,
second order in the error, is left out), chi2(r) distributed for a consistent filter, so
its band is ``anees_band(r, M)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array

__all__ = [
    "INVARIANT_RTOL",
    "anees",
    "anees_band",
    "invariant_nees",
    "is_diverged",
    "mapped_nees",
    "nees",
    "nis",
    "rmse",
]

#: relative tolerance of the rank of a mapped covariance (see the module docstring)
INVARIANT_RTOL = 1e-9


def _float(a: ArrayLike, name: str) -> Array:
    try:
        return np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be numeric") from None


def rmse(errors: ArrayLike, per_step: bool = False) -> float | Array:
    """Root mean squared error norm.

    ``errors`` (T, n) for one run or (M, T, n) for M runs. Returns
    sqrt(mean over steps (and runs) of ||e||^2), a float in state units; with
    ``per_step=True`` returns (T,) sqrt(mean over runs of ||e_k||^2).
    """
    e = _float(errors, "errors")
    if e.ndim == 2:
        e = e[None]
    if e.ndim != 3 or e.shape[1] == 0:
        raise ValueError(f"errors must have shape (T, n) or (M, T, n), got {np.shape(errors)}")
    sq = np.sum(e**2, axis=-1)
    return np.sqrt(sq.mean(axis=0)) if per_step else float(np.sqrt(sq.mean()))


def _quadratic(v: ArrayLike, S: ArrayLike, vname: str, sname: str) -> float | Array:
    v = _float(v, vname)
    S = _float(S, sname)
    single = v.ndim == 1
    if single:
        v, S = v[None], S[None] if S.ndim == 2 else S
    if v.ndim != 2 or S.shape != (v.shape[0], v.shape[1], v.shape[1]):
        k = v.shape[-1] if v.ndim >= 1 else "k"
        raise ValueError(
            f"{vname} must be (k,) with {sname} (k, k), or (T, k) with {sname} (T, k, k); "
            f"got {vname} {np.shape(v)} and {sname} {np.shape(S)} (k = {k})"
        )
    try:
        Lc = np.linalg.cholesky(S)
    except np.linalg.LinAlgError:
        raise ValueError(f"{sname} must be symmetric positive definite") from None
    z = np.linalg.solve(Lc, v[..., None])[..., 0]
    out = np.sum(z**2, axis=-1)
    return float(out[0]) if single else out


def nees(errors: ArrayLike, P: ArrayLike) -> float | Array:
    """Normalised estimation error squared e^T P^-1 e.

    ``errors`` (n,) with ``P`` (n, n) gives a float; (T, n) with (T, n, n) gives (T,).
    """
    return _quadratic(errors, P, "errors", "P")


def nis(innovation: ArrayLike, S: ArrayLike) -> float | Array:
    """Normalised innovation squared nu^T S^-1 nu.

    ``innovation`` (p,) with ``S`` (p, p) gives a float; (T, p) with (T, p, p) gives (T,).
    """
    return _quadratic(innovation, S, "innovation", "S")


def anees(nees_runs: ArrayLike) -> float | Array:
    """Average NEES over Monte Carlo runs.

    ``nees_runs`` (M, T) gives (T,) (per step); (M,) gives a float.
    """
    a = _float(nees_runs, "nees_runs")
    if a.ndim not in (1, 2) or a.shape[0] == 0:
        raise ValueError(f"nees_runs must have shape (M, T) or (M,), got {a.shape}")
    m = a.mean(axis=0)
    return float(m) if a.ndim == 1 else m


def anees_band(n: int, M: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided ANEES acceptance band for state dimension n and M runs.

    Returns (chi2.ppf(a/2, M n) / M, chi2.ppf(1 - a/2, M n) / M) with a = 1 - confidence.
    """
    if int(n) != n or n < 1 or int(M) != M or M < 1:
        raise ValueError(f"n and M must be positive integers, got n={n}, M={M}")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    a = 1.0 - confidence
    dof = int(n) * int(M)
    from scipy.stats import chi2  # here, not at the top: scipy.stats takes ~0.4 s to load

    return float(chi2.ppf(a / 2, dof) / M), float(chi2.ppf(1 - a / 2, dof) / M)


def is_diverged(values: ArrayLike, threshold: float) -> bool:
    """Divergence flag for a run.

    ``values`` is either NEES per step (T,) or errors (T, n). The run is diverged if any
    entry is NaN/inf, or if any NEES value (1-D) or error norm ||e_k|| (2-D) exceeds
    ``threshold`` (same units: dimensionless for NEES, state units for errors). A
    NEES threshold of e.g. 100 n is far outside any chi2(n) tail.
    """
    v = _float(values, "values")
    if v.ndim not in (1, 2):
        raise ValueError(f"values must be NEES (T,) or errors (T, n), got shape {v.shape}")
    if not np.isfinite(v).all():
        return True
    mag = v if v.ndim == 1 else np.linalg.norm(v, axis=1)
    return bool(np.any(mag > threshold))


def mapped_nees(
    error: ArrayLike, covariance: ArrayLike, rtol: float = INVARIANT_RTOL
) -> tuple[float, int]:
    """(e^T C^+ e, r) for an error e (m,) with a possibly singular covariance C (m, m).

    r is the numerical rank of C: its eigenvalues above ``rtol`` times the largest (C is
    symmetrised first; a negative eigenvalue beyond that tolerance is a ValueError, not a
    covariance). C^+ is the rank-r pseudo-inverse. r = 0 (C = 0) gives (0.0, 0).
    """
    e = _float(error, "error")
    C = _float(covariance, "covariance")
    if e.ndim != 1 or C.shape != (e.size, e.size):
        raise ValueError(
            f"error must be (m,) with covariance (m, m); got {np.shape(error)} and "
            f"{np.shape(covariance)}"
        )
    if not (np.isfinite(e).all() and np.isfinite(C).all()):
        raise ValueError("error and covariance must be finite")
    if not (isinstance(rtol, float | int) and 0 < rtol < 1):
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    w, V = np.linalg.eigh(0.5 * (C + C.T))
    top = float(np.abs(w).max(initial=0.0))
    if top == 0.0:
        return 0.0, 0
    if w[0] < -rtol * top:
        raise ValueError(
            f"covariance is not positive semi-definite (eigenvalue {w[0]:.3g}, largest {top:.3g})"
        )
    keep = w > rtol * top
    z = V[:, keep].T @ e
    return float(np.sum(z**2 / w[keep])), int(keep.sum())


def invariant_nees(
    g: Callable[[Array], ArrayLike],
    G: Callable[[Array], ArrayLike],
    estimate: ArrayLike,
    P: ArrayLike,
    truth: ArrayLike,
    rtol: float = INVARIANT_RTOL,
) -> tuple[float, int]:
    """NEES of an invariant map g (module docstring): (nees, dof).

    ``g(x) -> (m,)`` and its Jacobian ``G(x) -> (m, n)`` are the user's; ``estimate`` and
    ``truth`` (n,), ``P`` (n, n) the estimate's covariance. The error is
    g(estimate) - g(truth) with covariance G(estimate) P G(estimate)^T; dof is that
    covariance's numerical rank (``rtol``), the degrees of freedom of the chi-square.
    """
    x_hat = _float(estimate, "estimate")
    x = _float(truth, "truth")
    P = _float(P, "P")
    n = x_hat.size
    if x_hat.ndim != 1 or x.shape != (n,) or P.shape != (n, n):
        raise ValueError(
            f"estimate and truth must be (n,) with P (n, n); got {np.shape(estimate)}, "
            f"{np.shape(truth)} and {np.shape(P)}"
        )
    g_hat = _float(g(x_hat), "g(estimate)")
    J = _float(G(x_hat), "G(estimate)")
    if g_hat.ndim != 1 or J.shape != (g_hat.size, n):
        raise ValueError(f"g(x) must be (m,) and G(x) (m, {n}); got {g_hat.shape} and {J.shape}")
    e = g_hat - _float(g(x), "g(truth)")
    return mapped_nees(e, J @ P @ J.T, rtol)
