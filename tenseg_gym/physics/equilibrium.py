"""Static equilibria: the shape equilibrium of a free structure, and a structure resting
on the ground.

Free space: prestressed library structures are in equilibrium in their reference
geometry. The paper's X is not (its springs all have rest length 1 m), so environments
regulate around the stable equilibrium nearest to the given geometry, found by
minimising the elastic energy from there (scipy BFGS with the analytic gradient,
-D^T f).

Large structures (more than ``DENSE_BFGS_COORDINATES`` node coordinates, e.g. NTRT's
robots: dense BFGS needs minutes there and stalls near round-off) are settled by a
trust-region Newton-Krylov minimiser with the exact sparse stiffness (scipy
``trust-krylov``; the Hessian D^T K_member D from the kernel's member Jacobians), then
polished by Newton steps that are least-squares steps on the stiffness's eigenbasis:
the rigid motions and the mechanisms (zero-stiffness modes, e.g. of cables left
unstressed, as in ultra-spine's HorizontalSpine) are the modes below
``MECHANISM_CUTOFF`` x the largest stiffness eigenvalue, and the steps leave them alone
(each step is halved until the residual falls). Where the steps stall above the accepted
residual (cables switching between slack and taut on a mechanism make the curvature
jump), a damped dynamic relaxation (kinetic damping, as NTRT lets pretension settle a
structure dynamically) finishes. The zero modes leave a family of equilibria and where the
descent ends on it depends on round-off (the BLAS kernel), so the result is then moved
to the member of the family whose offset from r0 has no zero-mode part (locally the
nearest to r0; at most 3 rounds of a move and 4 polishing steps, skipped when those do
not re-settle it, as for NTRT's 428-node Centipede).
Such an equilibrium is accepted when no stiffness eigenvalue is negative beyond that
cutoff: the mechanisms make it neutrally (not strictly) stable to first order. The
library structures (at most 36 coordinates) keep the dense path, so their results are
unchanged.

Residual accepted: ``max(1e-8 N, 1e-12 x max_k mu_k L_k)`` (:func:`residual_tolerance`,
mu_k L_k the stiffest member's force at unit strain, L_k its length in r0): a member
force carries a round-off error of about eps mu_k L_k (eps = 2.2e-16), so for NTRT's
rods (2e5 N/m, ~10 m) no double-precision solution reaches an absolute 1e-8 N; 1e-12 is
about 4500 eps above that floor. For the library structures the bound is 1e-8 N except
superball's (1.7e-7 N), which settles far below either.

Uniform gravity and any external load are felt in the frame of the centre of
mass: a free structure under gravity falls without changing shape (N^T D H^-1 M g = 0),
so its shape equilibrium balances the member forces against m_i (a_C) only, a_C the
centre-of-mass acceleration; with gravity alone that is the gravity-free equilibrium.

On the ground (a model with a :class:`~tenseg_gym.physics.contact.Ground`): the
structure is turned so that its lowest face (the convex-hull facet whose outward normal
is closest to gravity) faces down, set on the plane, and the total potential (elastic +
gravitational + normal contact springs; friction plays no part in a static rest) is
minimised, then polished by Newton steps on the full force residual. At the result the
contact normal forces sum to the weight (every node's residual is below 1e-8 N).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse
from scipy.optimize import minimize

from .coordinates import pseudo_inverse
from .kernel import member_jacobians
from .model import TensegrityModel

#: free structures with more node coordinates (n * dim) than this are settled by the
#: sparse trust-region Newton path (module docstring), smaller ones by dense BFGS
DENSE_BFGS_COORDINATES = 60
#: stiffness eigenvalues below this fraction of the largest count as zero modes (rigid
#: motions, mechanisms): round-off puts them near 1e-16 of it, real soft modes of NTRT's
#: robots lie above 1e-9 of it while unconverged and vanish at the equilibrium
MECHANISM_CUTOFF = 1e-10
#: the round-off allowance of the accepted residual, relative to max_k mu_k L_k
RELATIVE_RESIDUAL = 1e-12


def force_residual(model: TensegrityModel, r: np.ndarray) -> float:
    """Largest unbalanced node force (N) at rest in configuration r (n, dim).

    Free space: m_i (a_i - a_C) (the shape's residual, a_C the centre-of-mass
    acceleration); on the ground: m_i a_i (everything must balance).
    """
    return float(np.abs(_node_residual(model, r)).max())


def _node_residual(model: TensegrityModel, r: np.ndarray) -> np.ndarray:
    forces = model.accelerations(r) * model.masses[:, None]
    if model.ground is None:
        forces = forces - model.masses[:, None] * (forces.sum(axis=0) / model.masses.sum())
    return forces


def find_equilibrium(model: TensegrityModel, r0: np.ndarray | None = None, tol: float = 1e-10):
    """Node positions (n, dim) of a stable equilibrium near r0 (default the reference).

    Free space: the shape equilibrium (module docstring); returns r0 itself when it
    already is one (residual <= tol N; for large structures <= the accepted residual of
    :func:`residual_tolerance`, with no negative stiffness). On the ground: the structure
    resting on its lowest face (module docstring). Raises RuntimeError when the minimiser
    does not reach the accepted residual (free space: :func:`residual_tolerance`, on the
    ground 1e-8 N), or (large structures) ends on a saddle. The centre of mass and the
    orientation are those of the energy descent from r0.
    """
    r0 = np.array(model.structure.nodes if r0 is None else r0, dtype=float)
    if model.ground is not None:
        return _resting(model, r0, tol)
    accept = residual_tolerance(model, r0)
    if r0.size > DENSE_BFGS_COORDINATES:
        return _settle_large(model, r0, tol, accept)
    if force_residual(model, r0) <= tol and _is_stable(model, r0):
        return r0
    shape = r0.shape
    elastic = _shape_model(model)
    # the energy is scaled by its start value; an unstressed start (0 J, e.g. cables at
    # their rest length) is scaled by 1 J instead of dividing by zero
    energy0 = elastic.energy(r0, np.zeros(shape)) or 1.0

    def energy(flat: np.ndarray) -> tuple[float, np.ndarray]:
        r = flat.reshape(shape)
        value = elastic.energy(r, np.zeros(shape)) / energy0
        grad = -(elastic.accelerations(r) * elastic.masses[:, None]).ravel() / energy0
        return value, grad

    result = minimize(energy, r0.ravel(), jac=True, method="BFGS", options={"gtol": 1e-14})
    r = result.x.reshape(shape)
    # polish with Newton steps on the minimal coordinates for a clean residual; the shape
    # stiffness is singular along the dim (dim - 1) / 2 rigid rotations, so its
    # pseudo-inverse takes that known rank (not a round-off cutoff)
    rotations = model.dim * (model.dim - 1) // 2
    for _ in range(20):
        if force_residual(model, r) <= tol:
            break
        lin = model.linearize(r)
        n_z = model.n_z
        stiffness = lin.A[n_z:, :n_z]
        step = pseudo_inverse(stiffness, n_z - rotations) @ (
            -lin.c[n_z:] - stiffness @ lin.x0[:n_z]
        )
        r = model.node_positions(lin.x0[:n_z] + step, model.com(r))
    if force_residual(model, r) > accept:
        raise RuntimeError(
            f"no equilibrium found: residual {force_residual(model, r):.3e} N > {accept:.1e} N"
        )
    return r


def residual_tolerance(model: TensegrityModel, r: np.ndarray) -> float:
    """The largest node force residual (N) find_equilibrium accepts for a free structure
    near r (n, dim): ``max(1e-8, RELATIVE_RESIDUAL * max_k mu_k L_k)`` (module docstring)."""
    lengths = np.linalg.norm(r[model.pj] - r[model.pi], axis=1)
    scale = float(np.max(model.stiffness * lengths, initial=0.0))
    return max(1e-8, RELATIVE_RESIDUAL * scale)


def stiffness_matrix(model: TensegrityModel, r: np.ndarray) -> scipy.sparse.csr_array:
    """Tangent stiffness (n*dim, n*dim) N/m at rest in r (n, dim), rows and columns in
    node-major order (r.ravel()): the Hessian of the elastic energy, D^T (-df/d delta) D
    assembled from the kernel's per-member Jacobians (slack cables add nothing)."""
    n, dim = r.shape
    delta = r[model.pj] - r[model.pi]
    jd, _, _ = member_jacobians(delta, np.zeros_like(delta), model.law, model.rest_lengths())
    axis = np.arange(dim)
    rows, cols, values = [], [], []
    for a, b, sign in (
        (model.pi, model.pi, -1.0),
        (model.pj, model.pj, -1.0),
        (model.pi, model.pj, 1.0),
        (model.pj, model.pi, 1.0),
    ):
        rows.append(np.broadcast_to((a[:, None] * dim + axis)[:, :, None], jd.shape).ravel())
        cols.append(np.broadcast_to((b[:, None] * dim + axis)[:, None, :], jd.shape).ravel())
        values.append((sign * jd).ravel())
    return scipy.sparse.csr_array(
        (np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))),
        shape=(n * dim, n * dim),
    )


def _settle_large(model: TensegrityModel, r0: np.ndarray, tol: float, accept: float):
    """The shape equilibrium of a large free structure (module docstring): trust-region
    Newton-Krylov on the elastic energy, then least-squares Newton polishing."""
    shape = r0.shape
    elastic = _shape_model(model)
    zero = np.zeros(shape)

    def gradient(r: np.ndarray) -> np.ndarray:
        return -(elastic.accelerations(r) * elastic.masses[:, None]).ravel()

    r = r0
    # r0 already settled (to the accepted residual): returned as it is, if stable
    target = accept
    if force_residual(model, r0) > accept:
        target = tol
        energy0 = elastic.energy(r0, zero) or 1.0

        def energy(flat: np.ndarray) -> tuple[float, np.ndarray]:
            ri = flat.reshape(shape)
            return elastic.energy(ri, zero) / energy0, gradient(ri) / energy0

        cached: dict[bytes, scipy.sparse.csr_array] = {}

        def hessp(flat: np.ndarray, p: np.ndarray) -> np.ndarray:
            # the Krylov solver asks for many products at one point: assemble once there
            key = flat.tobytes()
            if key not in cached:
                cached.clear()
                cached[key] = stiffness_matrix(elastic, flat.reshape(shape)) / energy0
            return cached[key] @ p

        # it stops once round-off spoils its model of the energy; the polish finishes
        result = minimize(
            energy,
            r0.ravel(),
            jac=True,
            hessp=hessp,
            method="trust-ncg",
            options={"gtol": 1e-14, "maxiter": 1000},
        )
        r = result.x.reshape(shape)
    r, residual, values, vectors = _polish(model, elastic, r, target, accept)
    if residual > accept:
        r = _dynamic_relaxation(model, elastic, r, 0.1 * accept, values[-1])
        residual = force_residual(model, r)
        values, vectors = np.linalg.eigh(stiffness_matrix(elastic, r).toarray())
    if residual > accept:
        raise RuntimeError(f"no equilibrium found: residual {residual:.3e} N > {accept:.1e} N")
    # the zero modes (rigid motions, mechanisms) leave a family of equilibria, and where
    # on it the descent ends depends on round-off (the BLAS kernel): move to the one
    # whose offset from r0 has no zero-mode part (locally the nearest to r0), re-polishing
    extent = float(np.ptp(r0, axis=0).max())
    previous = np.inf
    for _ in range(3):
        null = vectors[:, np.abs(values) <= MECHANISM_CUTOFF * max(values[-1], 0.0)]
        move = (null @ (null.T @ (r0 - r).ravel())).reshape(shape)
        size = float(np.abs(move).max())
        # done, or round-off (the polish's own zero-mode part) stops it from halving
        if size <= 1e-12 * extent or size > 0.5 * previous:
            break
        previous = size
        moved = _polish(model, elastic, r + move, tol, accept, steps=4)
        if moved[1] > accept:
            break
        r, residual, values, vectors = moved
    zero_mode = MECHANISM_CUTOFF * max(values[-1], 0.0)
    if values[0] < -zero_mode:
        raise RuntimeError(
            f"no stable equilibrium found: stiffness eigenvalue {values[0]:.3e} N/m < 0 "
            f"at residual {residual:.3e} N (a saddle)"
        )
    return r


def _polish(
    model: TensegrityModel,
    elastic: TensegrityModel,
    r: np.ndarray,
    target: float,
    accept: float,
    steps: int = 12,
) -> tuple[np.ndarray, float, np.ndarray, np.ndarray]:
    """Least-squares Newton steps from r (n, dim) on the non-zero stiffness modes, each
    halved until the residual falls, until the residual is <= target N (or round-off
    stops the steps from halving it below accept), at most ``steps`` steps. Returns (r,
    residual, the stiffness eigenvalues (n*dim,) and eigenvectors at r)."""
    shape = r.shape
    previous = np.inf
    residual = force_residual(model, r)
    for step_count in range(steps + 1):
        values, vectors = np.linalg.eigh(stiffness_matrix(elastic, r).toarray())
        if residual <= target or (residual <= accept and residual > 0.5 * previous):
            break
        if step_count == steps:
            break  # out of steps: the eigenvalues are r's
        previous = residual
        keep = np.abs(values) > MECHANISM_CUTOFF * max(values[-1], 0.0)
        modes = vectors[:, keep]
        gradient = -(elastic.accelerations(r) * elastic.masses[:, None]).ravel()
        step = -(modes @ ((modes.T @ gradient) / values[keep])).reshape(shape)
        # a cable that a full step turns from slack to taut (or back) makes the energy's
        # curvature jump: halve the step until the residual falls
        for _ in range(30):
            trial = r + step
            trial_residual = force_residual(model, trial)
            if trial_residual < residual:
                break
            step = 0.5 * step
        else:
            break  # no step lowers it: r is kept (and its eigenvalues)
        r, residual = trial, trial_residual
    return r, residual, values, vectors


def _dynamic_relaxation(
    model: TensegrityModel,
    elastic: TensegrityModel,
    r: np.ndarray,
    target: float,
    stiffest: float,
    max_steps: int = 200_000,
) -> np.ndarray:
    """r (n, dim) relaxed by kinetic damping (Barnes' dynamic relaxation, as used in
    tensegrity form finding) until the residual is <= target N or after max_steps.

    The fallback when Newton steps stall on a mechanism: cables switching between slack
    and taut make the energy's curvature jump, and the Newton model fails there. Each
    node gets the fictitious mass ``stiffest`` (the largest stiffness eigenvalue, N/m,
    so a unit time step is stable), the motion follows the forces and is stopped (all
    velocities zeroed) whenever the kinetic energy would fall, i.e. at each of its peaks.
    Returns the iterate with the smallest residual.
    """
    velocity = np.zeros_like(r)
    best, best_residual = r, force_residual(model, r)
    for _ in range(max_steps):
        force = elastic.accelerations(r) * elastic.masses[:, None]
        if np.sum(velocity * force) < 0.0:
            velocity[:] = 0.0  # past a peak of the kinetic energy
        velocity += force / stiffest
        r = r + velocity
        residual = force_residual(model, r)
        if residual < best_residual:
            best, best_residual = r, residual
            if residual <= target:
                break
    return best


def _shape_model(model: TensegrityModel) -> TensegrityModel:
    """The model whose elastic energy the shape equilibrium minimises: gravity and uniform
    loads do not change the shape, so a model with neither (the same members)."""
    if not np.any(model.gravity) and not np.any(model.external_forces):
        return model
    options = {**model._options, "gravity": None, "external_forces": None}
    if np.any(model.external_forces):
        # a non-uniform load does shape the structure: keep its part relative to a_C
        uniform = model.masses[:, None] * model.external_forces.sum(axis=0) / model.masses.sum()
        options["external_forces"] = model.external_forces - uniform
    return TensegrityModel(model.structure, **options)


def _lowest_face_down(model: TensegrityModel, r0: np.ndarray) -> np.ndarray:
    """r0 turned about its centre of mass so that the convex-hull facet whose outward
    normal is closest to gravity faces straight down, then set on the plane (its nodes'
    spheres just touching)."""
    from scipy.spatial import ConvexHull  # only resting equilibria need it (slow to import)

    dim = model.dim
    down = np.zeros(dim)
    down[-1] = -1.0
    com = model.com(r0)
    hull = ConvexHull(r0 - com)
    normals = hull.equations[:, :dim]  # outward unit normals
    gravity = model.gravity / np.linalg.norm(model.gravity)
    normal = normals[int(np.argmax(normals @ gravity))]
    rotation = _rotation_taking(normal, down)
    r = (r0 - com) @ rotation.T + com
    radius = model.structure.node_radius
    r[:, -1] += model.ground.height - np.min(r[:, -1] - radius)
    return r


def _rotation_taking(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation matrix (dim, dim) turning unit vector a onto unit vector b."""
    if a.shape[0] == 2:
        angle = np.arctan2(b[1], b[0]) - np.arctan2(a[1], a[0])
        c, s = np.cos(angle), np.sin(angle)
        return np.array([[c, -s], [s, c]])
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(a @ b)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        ortho = np.eye(3)[int(np.argmin(np.abs(a)))]
        axis = np.cross(a, ortho)
        axis /= np.linalg.norm(axis)
        return 2.0 * np.outer(axis, axis) - np.eye(3)  # half turn about axis
    k = axis / sin
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + sin * K + (1 - cos) * K @ K


def _resting(model: TensegrityModel, r0: np.ndarray, tol: float) -> np.ndarray:
    gravity = model.gravity
    if not np.any(gravity) or np.any(gravity[:-1]):
        raise ValueError(
            "find_equilibrium on the ground needs gravity straight down (normal to the "
            f"plane): got gravity {gravity}; on a slope only friction holds it (no unique rest)"
        )
    frictionless = model.with_ground(
        dataclasses.replace(model.ground, static_friction=0.0, kinetic_friction=0.0)
    )
    r = start = _lowest_face_down(model, r0)
    shape = r.shape
    zero = np.zeros(shape)
    scale = (
        model.masses.sum() * float(np.linalg.norm(gravity)) * max(np.ptp(r0, axis=0).max(), 1e-3)
    )

    def energy(flat: np.ndarray) -> tuple[float, np.ndarray]:
        ri = flat.reshape(shape)
        value = frictionless.energy(ri, zero) / scale
        grad = -(frictionless.accelerations(ri) * model.masses[:, None]).ravel() / scale
        return value, grad

    result = minimize(energy, r.ravel(), jac=True, method="BFGS", options={"gtol": 1e-13})
    r = result.x.reshape(shape)
    # Newton on the static force residual; the free directions (sliding along the
    # plane, dim - 1 of them, and in 3-D turning about its normal) make the stiffness
    # singular by that known rank
    size = r.size
    rank = size - (2 * model.dim - 3)
    eps = 1e-6

    def residual(flat: np.ndarray) -> np.ndarray:
        return (frictionless.accelerations(flat.reshape(shape)) * model.masses[:, None]).ravel()

    for _ in range(12):
        res = residual(r.ravel())
        if np.abs(res).max() <= tol:
            break
        J = np.empty((size, size))
        for c in range(size):
            d = np.zeros(size)
            d[c] = eps
            J[:, c] = (residual(r.ravel() + d) - residual(r.ravel() - d)) / (2 * eps)
        r = r - (pseudo_inverse(J, rank) @ res).reshape(shape)
    r = _pin_free_motion(model, r, start)
    left = float(np.abs(residual(r.ravel())).max())
    if left > 1e-8:
        raise RuntimeError(f"no resting equilibrium found: residual {left:.3e} N")
    return r


def _pin_free_motion(model: TensegrityModel, r: np.ndarray, start: np.ndarray) -> np.ndarray:
    """r slid along the plane (and in 3-D turned about its normal through the centre of
    mass) to best match ``start``: the motions a frictionless rest leaves free, which
    the minimiser's path (and so the BLAS kernel) would otherwise decide."""
    dim = model.dim
    com, com_start = model.com(r), model.com(start)
    out = r - com
    if dim == 3:
        a, b = out[:, :2], (start - com_start)[:, :2]
        m = model.masses
        angle = np.arctan2(
            np.sum(m * (a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0])),
            np.sum(m * (a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1])),
        )
        c, s = np.cos(angle), np.sin(angle)
        out[:, :2] = a @ np.array([[c, s], [-s, c]])
    out += com
    out[:, :-1] += com_start[:-1] - com[:-1]
    return out


def _is_stable(model: TensegrityModel, r: np.ndarray) -> bool:
    lin = model.linearize(r)
    # rigid rotations give a zero eigenvalue pair that round-off splits by ~1e-6
    return bool(np.linalg.eigvals(lin.A).real.max() <= 1e-5)
