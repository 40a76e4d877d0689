"""Observability analysis of a linear pair (A, C).

Two tests:

* Kalman rank test: rank of O = [C; C A; ...; C A^(n-1)] (python-control ``obsv``).
* PBH (Popov-Belevitch-Hautus) test per eigenvalue lambda of A: the mode is
  unobservable iff rank [lambda I - A; C] < n; its right null vector is the mode
  (eigenvector) that C cannot see.

Numerical rank: singular values below ``rtol * s_max`` count as zero, with
``rtol = 1e-9`` by default and s_max the largest singular value of the tested matrix.
The PBH test is the better conditioned of the two for larger systems (powers of A in
O spread its singular values); ``observable`` reports the rank test and
``pbh_observable`` whether every mode passed PBH.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_matrix, as_square
from .systems import LinearSystem

__all__ = ["ModeObservability", "ObservabilityResult", "numerical_rank", "observability"]

DEFAULT_RTOL = 1e-9


@dataclass(frozen=True)
class ModeObservability:
    """PBH result for one eigenvalue: ``vector`` (n,) is a unit null vector of
    [lambda I - A; C] if unobservable, else the eigenvector of A."""

    eigenvalue: complex
    observable: bool
    vector: Array


@dataclass(frozen=True)
class ObservabilityResult:
    """Rank test and PBH test of (A, C). ``matrix`` is O (n p, n)."""

    rank: int
    n: int
    observable: bool
    matrix: Array
    modes: list[ModeObservability]

    @property
    def pbh_observable(self) -> bool:
        """True when every eigenvalue passes the PBH test."""
        return all(m.observable for m in self.modes)

    @property
    def unobservable_eigenvalues(self) -> list[complex]:
        """Eigenvalues of the modes that fail the PBH test."""
        return [m.eigenvalue for m in self.modes if not m.observable]


def numerical_rank(M: ArrayLike, rtol: float = DEFAULT_RTOL) -> int:
    """Number of singular values of M above ``rtol`` times the largest one."""
    s = np.linalg.svd(np.asarray(M), compute_uv=False)
    if s.size == 0 or s[0] == 0:
        return 0
    return int(np.sum(s > rtol * s[0]))


def observability(
    A: ArrayLike | LinearSystem, C: ArrayLike | None = None, rtol: float = DEFAULT_RTOL
) -> ObservabilityResult:
    """Observability of (A (n, n), C (p, n)), or of a LinearSystem's (A, C).

    Continuous and discrete systems are treated alike (both tests are algebraic).
    """
    if isinstance(A, LinearSystem):
        if C is not None:
            raise ValueError("pass either a LinearSystem or (A, C), not both")
        A, C = A.A, A.C
    elif C is None:
        raise ValueError("C (p, n) is required when A is a matrix")
    A = as_square(A, "A")
    n = A.shape[0]
    C = np.asarray(C, dtype=float)
    if C.ndim != 2:
        raise ValueError(f"C must be a 2-D (p, {n}) matrix, got shape {C.shape}")
    C = as_matrix(C, C.shape[0], n, "C")
    import control  # here, not at the top: python-control (and matplotlib) load in ~1 s

    O = np.asarray(control.obsv(A, C), dtype=float)
    rank = numerical_rank(O, rtol)
    eigvals, eigvecs = np.linalg.eig(A)
    modes = []
    for i, lam in enumerate(eigvals):
        M = np.vstack([lam * np.eye(n) - A, C.astype(complex)])
        _, s, Vh = np.linalg.svd(M)
        ok = bool(s[-1] > rtol * s[0]) if s[0] > 0 else False
        vec = eigvecs[:, i] if ok else Vh[-1].conj()
        modes.append(ModeObservability(complex(lam), ok, vec / np.linalg.norm(vec)))
    return ObservabilityResult(rank=rank, n=n, observable=rank == n, matrix=O, modes=modes)
