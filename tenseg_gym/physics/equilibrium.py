"""Static equilibria: the shape equilibrium of a free structure, and a structure resting
on the ground.

Free space: prestressed library structures are in equilibrium in their reference
geometry. The paper's X is not (its springs all have rest length 1 m), so environments
regulate around the stable equilibrium nearest to the given geometry, found by
minimising the elastic energy from there (scipy BFGS with the analytic gradient,
-D^T f). Uniform gravity and any external load are felt in the frame of the centre of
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
from scipy.optimize import minimize

from .coordinates import pseudo_inverse
from .model import TensegrityModel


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
    already is one (residual <= tol N). On the ground: the structure resting on its lowest
    face (module docstring). Raises RuntimeError when the minimiser does not reach a
    residual below 1e-8 N. The centre of mass and the orientation are those of the energy
    descent from r0.
    """
    r0 = np.array(model.structure.nodes if r0 is None else r0, dtype=float)
    if model.ground is not None:
        return _resting(model, r0, tol)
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
    if force_residual(model, r) > 1e-8:
        raise RuntimeError(f"no equilibrium found: residual {force_residual(model, r):.3e} N")
    return r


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
