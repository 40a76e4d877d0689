"""The posterior Cramér-Rao bound (PCRB) of a filter, along true trajectories.

For ``x[k+1] = f(x[k], u[k]) + w[k]``, ``y[k] = h(x[k]) + v[k]`` with w ~ N(0, Q),
v ~ N(0, R) and x[0] ~ N(., P0), Tichavský, Muravchik and Nehorai (IEEE TSP 46(5),
1998) bound the mean-square error of *any* estimator x_hat[k] of x[k] from
y[0..k] by the inverse of the information matrix J[k] of their recursion. With
additive Gaussian noise and the Jacobians F = df/dx, H = dh/dx taken along the
trajectory it reads

    J[k+1] = (Q + F J[k]^-1 F^T)^-1 + H^T R^-1 H,        J[0] = P0^-1 + H^T R^-1 H.

The form computed here
----------------------
The covariance form of the same recursion, B = J^-1, which is the Kalman filter's
Riccati recursion with the Jacobians evaluated at the *true* states:

    B[k+1|k] = F B[k] F^T + Q
    B[k+1]   = B[k+1|k] - B[k+1|k] H^T (H B[k+1|k] H^T + R)^-1 H B[k+1|k],

the second line evaluated in Joseph form, (I - K H) B (I - K H)^T + K R K^T with
K = B H^T (H B H^T + R)^-1 (symmetric and positive semi-definite to rounding).
Why this form: it never inverts Q, P0, B or F -- only S = H B H^T + R, which R keeps
well conditioned -- so a singular Q (a static parameter, noise-free directions), a
singular P0 and the very ill-conditioned Q of a lightly forced mechanical system are
all fine. The information form needs J^-1 and (Q + F J^-1 F^T)^-1 at every step (and
Tichavský's general form Q^-1 itself): with a singular Q and P0 they do not exist, and
with a Q whose eigenvalues span many decades (a tensegrity's: 1e3-1e5 with node-force
noise, a 1e-12 floor without) the inverses lose the digits the bound is made of. On a
linear-Gaussian model the recursion *is* the time-varying Kalman
filter's covariance (tested to 1e-10). Dropouts: NaN entries of a measurement drop
their rows of H (and rows and columns of R) at that step, as in the filters.

Averaging over Monte Carlo runs
-------------------------------
Each run m gets its own bound B_m[k], the recursion above along its own true states;
the result is the mean over runs, B[k] = mean_m B_m[k] (and its trace, the bound on
E ||x_hat[k] - x[k]||^2). This is *not* Tichavský's exact PCRB, which puts the
expectations inside the recursion: D11 = E[F^T Q^-1 F], D12 = -E[F]^T Q^-1,
D22 = Q^-1 + E[H^T R^-1 H]. Written in covariance form, that recursion is the one above
with the mean Jacobian E[F] applied to (J[k] + V[k])^-1, V[k] = E[(F - E F)^T Q^-1
(F - E F)]: the spread of F over the prior counts as extra information, weighted by
Q^-1. It needs Q^-1 (see above), and for nearly deterministic dynamics V makes that
bound very optimistic (loose). The per-run bound is exact for a linear-Gaussian model
(F, H do not depend on the state, both forms coincide), is Taylor's (IEEE TAC 1979)
recursion for a deterministic system when Q = 0 (plus the prior information P0^-1), and
is the covariance of a Kalman filter linearised at the truth; for a nonlinear model
it is a first-order (small-error) bound, so an estimator can come out slightly below it
by chance or by exploiting the nonlinearity.

Unobservable directions
-----------------------
With a proper prior P0 the recursion stays finite, but along a direction that no
reading ever informs (a rigid rotation seen by length readings) it is only the prior
carried forward: not a property of the sensors, and infinite in the limit of an
uninformative prior. Such directions are reported, not bounded: a quantity whose
Jacobian L sees them (||L U|| > ``MAP_RTOL`` ||L|| for an orthonormal basis U of them
at that step) gets the bound +inf, the state itself included (``mse`` +inf and ``B``
None); a quantity that does not see them (a rigid-motion-invariant shape, whose
Jacobian annihilates the rotation) keeps its finite bound. Two sources of directions:

* found: the noise-free linearised pair along each run. The subspace of initial
  directions whose images Y stay in the null space of every H[k] (numerical rank:
  singular values of H Y at most ``rtol`` ||H||), carried by F. Of those, a direction
  whose image the dynamics shrink below ``detect_tol`` of its initial size over the run
  has forgotten its prior (a damped unobservable mode: its bound is set by Q, finite,
  and kept); the others are *undetectable*. This is exact for a linear model and for
  noise-free runs. Along a noisy nonlinear trajectory it does not see a continuous
  symmetry: F(x[k]) carries the symmetry's direction at x[k] to its direction at
  f(x[k]), not at x[k+1] = f(x[k]) + w[k], so H[k+1] sees it weakly, through the
  process noise (an artefact of linearising along a noisy path; the linearised bound
  then gains information on the symmetry at second order).
* given: ``unobservable(x) -> (n, d)``, directions known not to be informed at the
  state x (the generators of a symmetry of f and h, the same d columns at every state),
  evaluated at every true state. They are also carried exactly from one true state to
  the next: F[k] is replaced by F[k] + (U[k+1] - F[k] U[k]) U[k]^+ (U^+ the
  pseudo-inverse), which maps U[k] onto U[k+1] and differs from F[k] by O(w[k]) -- the
  linearisation in coordinates adapted to the symmetry. Without it the artefact above
  would also give the bound information on the symmetry direction and leak its (prior
  level) uncertainty into quantities that do not see it; with it the bound of such a
  quantity does not depend on the prior along the symmetry (tested).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from ._checks import Array, as_covariance, as_matrix
from ._linalg import gain, joseph
from .systems import FusedDynamics, FusedMeasurement, LinearSystem, NonlinearSystem, as_nonlinear

__all__ = ["MAP_RTOL", "PCRBResult", "pcrb"]

#: a mapped quantity L sees an undetectable direction basis U when ||L U|| > MAP_RTOL ||L||
MAP_RTOL = 1e-6
#: growth factor below which an unobservable direction is dropped from tracking for good
_PRUNE = 1e-8

JacobianMap = ArrayLike | Callable[[Array], ArrayLike]


@dataclass(frozen=True)
class PCRBResult:
    """The bound of :func:`pcrb` at steps k = 0..T (after the reading y[k]).

    Attributes
    ----------
    B : (T+1, n, n) mean over runs of the per-run bound on the error covariance
        E[(x_hat[k] - x[k])(x_hat[k] - x[k])^T], units of x**2; ``None`` when some run
        has an undetectable direction (the bound is infinite there).
    mse : (T+1,) bound on E ||x_hat[k] - x[k]||^2 (mean over runs of trace B_m[k]),
        units of x**2; +inf at every step when some run has an undetectable direction.
    maps : name -> (T+1,) bound on E ||L[k] (x_hat[k] - x[k])||^2 for each Jacobian
        map L given to :func:`pcrb` (mean over runs of trace L B_m L^T), units of the
        mapped quantity squared; +inf at the steps where L sees an undetectable direction.
    undetectable : (M,) per run, the largest dimension over its steps of the subspace
        its readings never inform and whose prior the dynamics do not forget, found or
        given (0: every bound of that run is finite).
    """

    B: Array | None
    mse: Array
    maps: dict[str, Array] = field(default_factory=dict)
    undetectable: Array = field(default_factory=lambda: np.zeros(0, dtype=int))

    @property
    def observable(self) -> bool:
        """True when no run has an undetectable direction (``B`` and ``mse`` finite)."""
        return not bool(np.any(self.undetectable))

    @property
    def runs(self) -> int:
        """Number of Monte Carlo runs M."""
        return int(self.undetectable.size)


def _as_runs(value: ArrayLike, name: str, steps: int | None, width: int, runs: int | None):
    """value (steps, width) or (M, steps, width) as a float array (M, steps, width)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} must be numeric: {exc}") from None
    if arr.ndim == 2:
        arr = arr[None]
    want = f"({'T+1' if steps is None else steps}, {width})"
    if arr.ndim != 3 or arr.shape[2] != width or (steps is not None and arr.shape[1] != steps):
        raise ValueError(
            f"{name} must have shape {want} or (M, {want[1:-1]}), got {np.shape(value)}"
        )
    if runs is not None and arr.shape[0] not in (1, runs):
        raise ValueError(f"{name} has {arr.shape[0]} runs, the trajectories {runs}")
    return arr


def _first_bad(arr: Array) -> tuple[int, int]:
    m, k = np.argwhere(~np.isfinite(arr).all(axis=2))[0]
    return int(m), int(k)


def _jacobian(value: JacobianMap, x: Array, q: int | None, n: int, name: str) -> Array:
    L = value(x) if callable(value) else value
    L = np.asarray(L, dtype=float)
    if L.ndim != 2 or L.shape[1] != n or (q is not None and L.shape[0] != q):
        rows = "q" if q is None else q
        raise ValueError(f"map {name!r} must give a ({rows}, {n}) Jacobian, got shape {L.shape}")
    if not np.isfinite(L).all():
        raise ValueError(f"map {name!r} gave a Jacobian with NaN or inf")
    return L


class _Model:
    """F and H of a system along given states, checked; fused calls when offered."""

    def __init__(self, system: NonlinearSystem) -> None:
        self.system = system
        self.n, self.p = system.dim_x, system.dim_y
        self.fused_f = isinstance(system, FusedDynamics)
        self.fused_h = isinstance(system, FusedMeasurement)

    def F(self, x: Array, u: Array) -> Array:
        if self.fused_f:
            F = self.system.f_and_F(x, u)[1]
        else:
            F = self.system.F(x, u)
        return as_matrix(F, self.n, self.n, "system.F(x, u)")

    def H(self, x: Array) -> Array:
        H = self.system.h_and_H(x)[1] if self.fused_h else self.system.H(x)
        return as_matrix(H, self.p, self.n, "system.H(x)")


def _null_directions(H: Array, Y: Array, rtol: float) -> Array:
    """Orthonormal coefficients N (d, d') with H Y N = 0 to ``rtol`` ||H||."""
    d = Y.shape[1]
    scale = float(np.linalg.norm(H, 2)) if H.size else 0.0
    if d == 0 or scale == 0.0:
        return np.eye(d)
    _, sv, Vt = np.linalg.svd(H @ Y, full_matrices=True)
    rank = int(np.sum(sv > rtol * scale))
    return Vt[rank:].T


def _orthonormal(M: Array) -> Array:
    """Orthonormal basis (n, r) of the span of the columns of M (n, d): columns scaled to
    unit length, singular values above ``MAP_RTOL`` (directions closer than that are one;
    found and given directions are the same direction to rounding, not to 1e-12)."""
    norms = np.linalg.norm(M, axis=0)
    M = M[:, norms > 0] / norms[norms > 0]
    if M.shape[1] == 0:
        return M
    U, sig, _ = np.linalg.svd(M, full_matrices=False)
    return U[:, sig > MAP_RTOL * sig[0]]


def _given_directions(given, x: Array) -> list[Array]:
    """``given(x[k])`` (n, d) for every step, checked: finite, the same d at every step."""
    n = x.shape[1]
    out = []
    for k in range(x.shape[0]):
        U = np.asarray(given(x[k]), dtype=float)
        if U.ndim != 2 or U.shape[0] != n or not np.isfinite(U).all():
            raise ValueError(
                f"unobservable(x) must give a finite ({n}, d) array, got shape {U.shape}"
            )
        if out and U.shape[1] != out[0].shape[1]:
            raise ValueError(
                f"unobservable(x) must give the same number of directions at every state "
                f"(step 0: {out[0].shape[1]}, step {k}: {U.shape[1]})"
            )
        out.append(U)
    return out


def _one_run(model, Q, R, P0, x, u, y, maps, qs, given, rtol, detect_tol):
    """Bound of one run: B (T+1, n, n), the map Jacobians per step, and per step an
    orthonormal basis (n, d) of the undetectable directions (d may be 0)."""
    steps, n = x.shape
    known = None if given is None else _given_directions(given, x)
    B_all = np.empty((steps, n, n))
    Ls: dict[str, list[Array]] = {name: [] for name in maps}
    B = P0
    Y = np.eye(n)  # images of an orthonormal basis of the initial directions not yet seen
    transforms = []  # coefficient maps c[k-1] = T[k] c[k]
    images = []
    for k in range(steps):
        if k > 0:
            F = model.F(x[k - 1], u[k - 1])
            if known is not None and known[k].shape[1]:  # carry U[k-1] onto U[k] exactly
                F = F + (known[k] - F @ known[k - 1]) @ np.linalg.pinv(known[k - 1])
            B = F @ B @ F.T + Q
            B = 0.5 * (B + B.T)
            Y = F @ Y
        H = model.H(x[k])
        Rk = R
        if y is not None:
            rows = np.flatnonzero(np.isfinite(y[k]))
            if rows.size < H.shape[0]:
                H, Rk = H[rows], R[np.ix_(rows, rows)]
        if H.shape[0]:
            try:
                K, _ = gain(B, H, Rk)
            except ValueError:
                raise ValueError(
                    f"step {k}: H B H^T + R is singular (R must be positive definite "
                    "on the rows that are read)"
                ) from None
            B = joseph(B, K, H, Rk)
        B_all[k] = B
        # the noise-free directions not seen so far, with their growth
        N = _null_directions(H, Y, rtol)
        Y = Y @ N
        if Y.shape[1]:
            U, sig, Wt = np.linalg.svd(Y, full_matrices=False)
            keep = sig >= _PRUNE
            Y = U[:, keep] * sig[keep]
            N = N @ Wt[keep].T
        transforms.append(N)
        images.append(Y)
        for name, value in maps.items():
            Ls[name].append(_jacobian(value, x[k], qs[name], n, name))
    # the directions still unseen at the end whose prior is not forgotten, at every step
    final = images[-1]
    growth = np.linalg.norm(final, axis=0)
    C = np.eye(final.shape[1])[:, growth >= detect_tol]
    bases = []
    for k in range(steps - 1, -1, -1):
        found = images[k] @ C
        C = transforms[k] @ C
        if known is not None:
            found = np.hstack([found, known[k]])
        bases.append(_orthonormal(found))
    return B_all, Ls, bases[::-1]


def pcrb(
    system: NonlinearSystem | LinearSystem,
    trajectories: ArrayLike,
    P0: ArrayLike,
    controls: ArrayLike | None = None,
    measurements: ArrayLike | None = None,
    maps: Mapping[str, JacobianMap] | None = None,
    unobservable: Callable[[Array], ArrayLike] | None = None,
    rtol: float = 1e-9,
    detect_tol: float = 0.1,
) -> PCRBResult:
    """Posterior Cramér-Rao bound of the filter x_hat[k|k] along true trajectories.

    The covariance (Riccati/Joseph) form of Tichavský's recursion with the system's
    Jacobians at the true states, one bound per run, averaged over runs; undetectable
    directions give +inf (see the module docstring for the form, the averaging and the
    unobservability rule). Step k is the bound after the reading y[k]; the first step
    updates the prior P0 with y[0], as the filters do after ``reset``.

    Parameters
    ----------
    system : NonlinearSystem (f, F, h, H, Q, R, dt; additive Gaussian noise) or a
        discrete LinearSystem with Q and R. Only F, H, Q and R are used.
    trajectories : (T+1, n) true states x[0..T] of one run, or (M, T+1, n) of M runs,
        in the system's state units; must be finite.
    P0 : (n, n) covariance of x[0] (positive semi-definite; may be singular).
    controls : (T, m) or (M, T, m) inputs u[0..T-1] (u[k] takes x[k] to x[k+1]);
        default zeros. A single (T, m) array is used for every run.
    measurements : (T+1, p) or (M, T+1, p) readings; only their NaN pattern is used
        (NaN = dropout: that row of H is not used at that step; +-inf raises).
        Default: every reading at every step.
    maps : name -> Jacobian L (q, n) of a quantity g(x) whose error bound is wanted,
        a constant array or a callable ``x (n,) -> (q, n)`` evaluated at the true
        state of each run and step; the bound on E ||g(x_hat) - g(x)||^2 is then, to
        first order, trace L B L^T (``PCRBResult.maps[name]``).
    unobservable : optional callable ``x (n,) -> (n, d)``: directions known not to be
        informed by any reading at x (a symmetry's generators), added to those found.
    rtol : numerical rank tolerance of the unobservability test (relative to ||H[k]||).
    detect_tol : an unobservable direction whose image the dynamics shrink below this
        factor of its initial size over the run counts as detectable (finite bound).

    Returns a :class:`PCRBResult`. Raises ValueError naming the bad argument for wrong
    shapes, non-finite trajectories, controls or Jacobians, a P0, Q or R that is not a
    covariance, or a singular H B H^T + R.
    """
    if isinstance(system, LinearSystem):
        system = as_nonlinear(system)
    if not isinstance(system, NonlinearSystem):
        raise ValueError(
            f"pcrb needs a NonlinearSystem or a discrete LinearSystem, got {type(system).__name__}"
        )
    n, m_u, p = int(system.dim_x), int(system.dim_u), int(system.dim_y)
    x = _as_runs(trajectories, "trajectories", None, n, None)
    runs, steps = x.shape[0], x.shape[1]
    if steps == 0:
        raise ValueError("trajectories must have at least one step (T+1 >= 1)")
    if not np.isfinite(x).all():
        m, k = _first_bad(x)
        raise ValueError(f"trajectories contain NaN or inf (run {m}, step {k})")
    P0 = as_covariance(P0, n, "P0")
    Q = as_covariance(system.Q, n, "system.Q")
    R = as_covariance(system.R, p, "system.R")
    if controls is None:
        u = np.zeros((1, steps - 1, m_u))
    else:
        u = _as_runs(controls, "controls", steps - 1, m_u, runs)
        if not np.isfinite(u).all():
            m, k = _first_bad(u)
            raise ValueError(f"controls contain NaN or inf (run {m}, step {k})")
    y = None
    if measurements is not None:
        y = _as_runs(measurements, "measurements", steps, p, runs)
        if np.isinf(y).any():
            raise ValueError("measurements contain +-inf (NaN marks a dropout, inf is invalid)")
    if not (0.0 < rtol < 1.0):
        raise ValueError(f"rtol must be in (0, 1), got {rtol!r}")
    if not (np.isfinite(detect_tol) and detect_tol > 0):
        raise ValueError(f"detect_tol must be a positive number, got {detect_tol!r}")
    if unobservable is not None and not callable(unobservable):
        raise ValueError("unobservable must be a callable x (n,) -> (n, d)")
    maps = dict(maps or {})
    qs: dict[str, int | None] = {}
    for name, value in maps.items():
        if not isinstance(name, str):
            raise ValueError(f"map names must be strings, got {name!r}")
        qs[name] = None if callable(value) else _jacobian(value, x[0, 0], None, n, name).shape[0]
    model = _Model(system)
    B_sum = np.zeros((steps, n, n))
    mse = np.zeros(steps)
    mapped = {name: np.zeros(steps) for name in maps}
    undetectable = np.zeros(runs, dtype=int)
    for m in range(runs):
        um = u[m if u.shape[0] > 1 else 0]
        ym = None if y is None else y[m if y.shape[0] > 1 else 0]
        B_m, Ls, bases = _one_run(
            model, Q, R, P0, x[m], um, ym, maps, qs, unobservable, rtol, detect_tol
        )
        undetectable[m] = max(U.shape[1] for U in bases)
        B_sum += B_m
        traces = np.trace(B_m, axis1=1, axis2=2)
        mse += np.where([U.shape[1] > 0 for U in bases], np.inf, traces)
        for name in maps:
            for k, L in enumerate(Ls[name]):
                U = bases[k]
                if U.shape[1] and np.linalg.norm(L @ U, 2) > MAP_RTOL * np.linalg.norm(L, 2):
                    mapped[name][k] = np.inf
                else:
                    mapped[name][k] += float(np.sum((L @ B_m[k]) * L))
    mse /= runs
    for name in maps:
        mapped[name] /= runs
    B = None if undetectable.any() else B_sum / runs
    return PCRBResult(B, mse, mapped, undetectable)
