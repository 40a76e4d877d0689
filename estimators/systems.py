"""System models the estimators run on.

Two kinds of model:

* :class:`LinearSystem` -- ``x' = A x + B u + c + w`` (continuous, ``dt is None``) or
  ``x[k+1] = A x[k] + B u[k] + c + w[k]`` (discrete, sample time ``dt`` in seconds),
  measured by ``y = C x + d + v``. ``Q`` is the process-noise spectral density
  (continuous, units of x**2 / s) or covariance (discrete), ``R`` the measurement
  noise covariance (units of y**2) in both cases.
* :class:`NonlinearSystem` -- a protocol for a *discrete* nonlinear model with analytic
  Jacobians: ``x[k+1] = f(x[k], u[k]) + w[k]``, ``y[k] = h(x[k]) + v[k]``.
  :class:`CallableSystem` implements it from plain callables and
  :class:`LinearModel` (from :func:`as_nonlinear`) views a discrete LinearSystem
  through it, so the EKF and UKF run on linear systems too.

:func:`discretize` turns a continuous LinearSystem into the exact zero-order-hold
discrete system, including the affine term and the process noise (Van Loan).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import expm

from ._checks import Array, as_covariance, as_matrix, as_positive_float, as_vector

__all__ = [
    "BatchedDynamics",
    "BatchedMeasurement",
    "BoundedMeasurement",
    "CallableSystem",
    "FusedDynamics",
    "FusedMeasurement",
    "LinearModel",
    "LinearSystem",
    "LinearizableSystem",
    "NonlinearSystem",
    "as_nonlinear",
    "discretize",
    "van_loan",
    "zoh",
]


@dataclass(frozen=True, eq=False)
class LinearSystem:
    """Linear (affine) state-space model with Gaussian noise.

    Attributes
    ----------
    A : (n, n) state matrix.
    B : (n, m) input matrix; ``None`` means no input, shape (n, 0).
    C : (p, n) output matrix.
    c : (n,) affine term of the dynamics (default zeros).
    d : (p,) affine term of the output, ``y = C x + d`` (default zeros).
    dt : sample time in s, or ``None`` for continuous time.
    Q : (n, n) process noise, spectral density if continuous, covariance if
        discrete. ``None`` when unknown (observers that take their own weights).
    R : (p, p) measurement noise covariance, or ``None`` when unknown.
    """

    A: Array
    B: Array | None
    C: Array
    c: Array | None = None
    dt: float | None = None
    Q: Array | None = None
    R: Array | None = None
    d: Array | None = None

    def __post_init__(self) -> None:
        A = np.asarray(self.A, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be a square (n, n) matrix, got shape {A.shape}")
        n = A.shape[0]
        A = as_matrix(A, n, n, "A")
        if self.B is None:
            B = np.zeros((n, 0))
        else:
            B = np.asarray(self.B, dtype=float)
            if B.ndim != 2:
                raise ValueError(f"B must be a 2-D ({n}, m) matrix, got shape {B.shape}")
            B = as_matrix(B, n, B.shape[1], "B")
        C = np.asarray(self.C, dtype=float)
        if C.ndim != 2:
            raise ValueError(f"C must be a 2-D (p, {n}) matrix, got shape {C.shape}")
        C = as_matrix(C, C.shape[0], n, "C")
        p = C.shape[0]
        c = np.zeros(n) if self.c is None else as_vector(self.c, n, "c")
        d = np.zeros(p) if self.d is None else as_vector(self.d, p, "d")
        dt = None if self.dt is None else as_positive_float(self.dt, "dt")
        Q = None if self.Q is None else as_covariance(self.Q, n, "Q")
        R = None if self.R is None else as_covariance(self.R, p, "R")
        for name, value in (("A", A), ("B", B), ("C", C), ("c", c), ("d", d), ("Q", Q), ("R", R)):
            if value is not None:
                value.setflags(write=False)
            object.__setattr__(self, name, value)
        object.__setattr__(self, "dt", dt)

    @property
    def dim_x(self) -> int:
        """State dimension n."""
        return self.A.shape[0]

    @property
    def dim_u(self) -> int:
        """Input dimension m."""
        return self.B.shape[1]

    @property
    def dim_y(self) -> int:
        """Output dimension p."""
        return self.C.shape[0]

    @property
    def is_discrete(self) -> bool:
        """True when ``dt`` is set (difference equation)."""
        return self.dt is not None


def zoh(A: ArrayLike, B: ArrayLike, c: ArrayLike, dt: float) -> tuple[Array, Array, Array]:
    """Exact zero-order-hold discretisation of ``x' = A x + B u + c``.

    ``expm(dt * [[A, B, c], [0, 0, 0]])`` gives ``[[Ad, Bd, cd], [0, I, 0], [0, 0, 1]]``.

    Parameters: A (n, n), B (n, m), c (n,), dt in s. Returns Ad (n, n), Bd (n, m), cd (n,).
    """
    A = np.asarray(A, dtype=float)
    B = np.asarray(B, dtype=float)
    c = np.asarray(c, dtype=float).reshape(-1, 1)
    n, m = B.shape
    M = np.zeros((n + m + 1, n + m + 1))
    M[:n, :n] = A
    M[:n, n : n + m] = B
    M[:n, n + m :] = c
    E = expm(M * dt)
    return E[:n, :n], E[:n, n : n + m], E[:n, n + m]


def van_loan(A: ArrayLike, Q: ArrayLike, dt: float) -> Array:
    """Discrete process noise covariance by Van Loan's method.

    ``Qd = integral_0^dt expm(A s) Q expm(A s)^T ds`` for white noise of spectral
    density Q (n, n) driving ``x' = A x + w``. Computed from
    ``expm(dt * [[-A, Q], [0, A^T]]) = [[., G12], [0, G22]]`` as ``Qd = G22^T G12``,
    then symmetrised. Returns (n, n).
    """
    A = np.asarray(A, dtype=float)
    Q = np.asarray(Q, dtype=float)
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Q
    M[n:, n:] = A.T
    G = expm(M * dt)
    Qd = G[n:, n:].T @ G[:n, n:]
    return 0.5 * (Qd + Qd.T)


def discretize(system: LinearSystem, dt: float) -> LinearSystem:
    """Exact ZOH discretisation of a continuous :class:`LinearSystem`.

    A, B and c by :func:`zoh` (inputs held over each interval of ``dt`` seconds),
    Q by :func:`van_loan`; C, d and R are unchanged. Raises ValueError if
    ``system`` is already discrete.
    """
    if system.is_discrete:
        raise ValueError(f"system is already discrete (dt={system.dt}); discretize needs dt=None")
    dt = as_positive_float(dt, "dt")
    Ad, Bd, cd = zoh(system.A, system.B, system.c, dt)
    Qd = None if system.Q is None else van_loan(system.A, system.Q, dt)
    return LinearSystem(A=Ad, B=Bd, C=system.C, c=cd, dt=dt, Q=Qd, R=system.R, d=system.d)


@runtime_checkable
class NonlinearSystem(Protocol):
    """Discrete nonlinear model ``x[k+1] = f(x, u) + w``, ``y = h(x) + v``.

    Shapes: x (dim_x,), u (dim_u,), y (dim_y,); ``F(x, u)`` is df/dx (dim_x, dim_x),
    ``H(x)`` is dh/dx (dim_y, dim_x); ``Q`` (dim_x, dim_x) is the covariance of w,
    ``R`` (dim_y, dim_y) of v; ``dt`` is the sample time in s.

    Optional extras, each a protocol of its own that the estimators check with
    ``isinstance``: :class:`LinearizableSystem` (``linearize``, for the steady-state
    designs), :class:`FusedDynamics` / :class:`FusedMeasurement` (value and Jacobian in
    one call, used by the EKF), :class:`BatchedDynamics` / :class:`BatchedMeasurement`
    (many states in one call, used by the UKF for its sigma points).
    """

    dim_x: int
    dim_u: int
    dim_y: int
    dt: float
    Q: Array
    R: Array

    def f(self, x: Array, u: Array) -> Array: ...

    def F(self, x: Array, u: Array) -> Array: ...

    def h(self, x: Array) -> Array: ...

    def H(self, x: Array) -> Array: ...


@runtime_checkable
class LinearizableSystem(NonlinearSystem, Protocol):
    """A :class:`NonlinearSystem` that also gives its discrete linearisation
    ``linearize(x (dim_x,), u (dim_u,)) -> LinearSystem`` (A = F, B = df/du, c, C = H, d,
    with Q, R and dt)."""

    def linearize(self, x: Array, u: Array | None = None) -> LinearSystem: ...


@runtime_checkable
class BoundedMeasurement(Protocol):
    """A system that declares ``measurement_bound`` (dim_y,): the largest plausible |y_i|
    of each reading, in the units of y (inf: no bound). Estimators built on it drop a
    finite reading beyond it like a dropout and count it (``estimators.base``)."""

    measurement_bound: Array


@runtime_checkable
class FusedDynamics(Protocol):
    """``f_and_F(x, u) -> (f (dim_x,), F (dim_x, dim_x))`` in one evaluation.

    Called with inputs the estimator has already validated; it must return the same
    values as ``f`` and ``F`` (to rounding). The EKF checks shape and finiteness.
    """

    def f_and_F(self, x: Array, u: Array) -> tuple[Array, Array]: ...


@runtime_checkable
class FusedMeasurement(Protocol):
    """``h_and_H(x) -> (h (dim_y,), H (dim_y, dim_x))`` in one evaluation (as
    :class:`FusedDynamics`)."""

    def h_and_H(self, x: Array) -> tuple[Array, Array]: ...


@runtime_checkable
class BatchedDynamics(Protocol):
    """``f_batch(X (s, dim_x), u (dim_u,)) -> (s, dim_x)``: f of every row of X."""

    def f_batch(self, X: Array, u: Array) -> Array: ...


@runtime_checkable
class BatchedMeasurement(Protocol):
    """``h_batch(X (s, dim_x)) -> (s, dim_y)``: h of every row of X."""

    def h_batch(self, X: Array) -> Array: ...


Fx = Callable[[Array, Array], Array]
Hx = Callable[[Array], Array]


@dataclass(frozen=True, eq=False)
class CallableSystem:
    """A :class:`NonlinearSystem` built from callables.

    ``f(x, u) -> (dim_x,)``, ``F(x, u) -> (dim_x, dim_x)``, ``h(x) -> (dim_y,)``,
    ``H(x) -> (dim_y, dim_x)``; ``Q`` (dim_x, dim_x) and ``R`` (dim_y, dim_y)
    covariances; ``dt`` sample time in s. Optional ``G(x, u) -> (dim_x, dim_u)``,
    the input Jacobian df/du, enables :meth:`linearize` when ``dim_u > 0``.
    """

    dim_x: int
    dim_u: int
    dim_y: int
    f: Fx
    F: Fx
    h: Hx
    H: Hx
    Q: Array
    R: Array
    dt: float
    G: Fx | None = field(default=None)

    def __post_init__(self) -> None:
        for name in ("dim_x", "dim_u", "dim_y"):
            value = getattr(self, name)
            if not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"{name} must be a non-negative int, got {value!r}")
        if self.dim_x == 0:
            raise ValueError("dim_x must be >= 1")
        for name in ("f", "F", "h", "H"):
            if not callable(getattr(self, name)):
                raise ValueError(f"{name} must be callable")
        object.__setattr__(self, "Q", as_covariance(self.Q, self.dim_x, "Q"))
        object.__setattr__(self, "R", as_covariance(self.R, self.dim_y, "R"))
        object.__setattr__(self, "dt", as_positive_float(self.dt, "dt"))

    def linearize(self, x: ArrayLike, u: ArrayLike | None = None) -> LinearSystem:
        """Discrete linearisation at (x (dim_x,), u (dim_u,)).

        ``A = F(x, u)``, ``B = G(x, u)``, ``c = f(x, u) - A x - B u``, ``C = H(x)``,
        ``d = h(x) - C x``; Q, R and dt are copied. Exact for an affine model.
        """
        x = as_vector(x, self.dim_x, "x")
        u = np.zeros(self.dim_u) if u is None else as_vector(u, self.dim_u, "u")
        A = as_matrix(self.F(x, u), self.dim_x, self.dim_x, "F(x, u)")
        if self.dim_u == 0:
            B = np.zeros((self.dim_x, 0))
        elif self.G is None:
            raise ValueError("linearize needs the input Jacobian G(x, u) when dim_u > 0")
        else:
            B = as_matrix(self.G(x, u), self.dim_x, self.dim_u, "G(x, u)")
        C = as_matrix(self.H(x), self.dim_y, self.dim_x, "H(x)")
        fx = as_vector(self.f(x, u), self.dim_x, "f(x, u)")
        hx = as_vector(self.h(x), self.dim_y, "h(x)")
        return LinearSystem(
            A=A, B=B, C=C, c=fx - A @ x - B @ u, d=hx - C @ x, dt=self.dt, Q=self.Q, R=self.R
        )


class LinearModel:
    """A discrete :class:`LinearSystem` seen as a :class:`NonlinearSystem`.

    ``f(x, u) = A x + B u + c``, ``F = A``, ``h(x) = C x + d``, ``H = C``. The
    system must be discrete and carry Q and R.
    """

    def __init__(self, system: LinearSystem) -> None:
        if not system.is_discrete:
            raise ValueError("LinearModel needs a discrete LinearSystem; call discretize first")
        if system.Q is None or system.R is None:
            raise ValueError("LinearModel needs Q and R on the LinearSystem")
        self.system = system
        self.dim_x, self.dim_u, self.dim_y = system.dim_x, system.dim_u, system.dim_y
        self.dt: float = system.dt
        self.Q: Array = system.Q
        self.R: Array = system.R

    def f(self, x: Array, u: Array) -> Array:
        """Next state (dim_x,)."""
        s = self.system
        return s.A @ x + s.B @ u + s.c

    def F(self, x: Array, u: Array) -> Array:
        """State Jacobian A (dim_x, dim_x)."""
        return np.array(self.system.A)

    def h(self, x: Array) -> Array:
        """Measurement (dim_y,)."""
        return self.system.C @ x + self.system.d

    def H(self, x: Array) -> Array:
        """Measurement Jacobian C (dim_y, dim_x)."""
        return np.array(self.system.C)

    def G(self, x: Array, u: Array) -> Array:
        """Input Jacobian B (dim_x, dim_u)."""
        return np.array(self.system.B)

    def linearize(self, x: ArrayLike | None = None, u: ArrayLike | None = None) -> LinearSystem:
        """The underlying LinearSystem (exact at every point)."""
        return self.system


def as_nonlinear(
    system: LinearSystem | NonlinearSystem, dt: float | None = None
) -> NonlinearSystem:
    """View ``system`` as a :class:`NonlinearSystem`.

    A NonlinearSystem is returned unchanged. A continuous LinearSystem is first
    discretised with ``dt`` (s, required); a discrete one must not get a
    different ``dt``.
    """
    if not isinstance(system, LinearSystem):
        if isinstance(system, NonlinearSystem):
            if dt is not None and not np.isclose(dt, system.dt):
                raise ValueError(f"dt={dt} conflicts with the system's dt={system.dt}")
            return system
        raise ValueError(f"expected a LinearSystem or NonlinearSystem, got {type(system).__name__}")
    if not system.is_discrete:
        if dt is None:
            raise ValueError("a continuous LinearSystem needs dt (s) to be discretised")
        system = discretize(system, dt)
    elif dt is not None and not np.isclose(dt, system.dt):
        raise ValueError(f"dt={dt} conflicts with the discrete system's dt={system.dt}")
    return LinearModel(system)
