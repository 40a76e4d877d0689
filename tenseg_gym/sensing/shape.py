"""The shape of a tensegrity state: quantities a rigid motion does not change.

``shape_map`` gives s(x) = [d_ij, d_ij_dot for every node pair i < j], the distances
|r_j - r_i| (m) and their rates (m/s), and its Jacobian ds/dx (rows: distances, then
rates, pairs in ``node_pairs`` order). A rigid rotation or translation of the whole
structure (positions and velocities alike) leaves s unchanged, so ds/dx annihilates the
directions of ``rotation_directions``: estimation errors and bounds in s are what a sensor
that cannot see the pose (cable lengths) still constrains.

Both read x = [z, z_dot] (or [z, z_dot, r_C, v_C]) through the model's ``position_map``
(node positions relative to the centre of mass from z); the centre of mass drops out.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from estimators import INVARIANT_RTOL, mapped_nees

from .pair_shape import pair_shape
from .system import TensegritySystem

__all__ = [
    "node_pairs",
    "rotation_directions",
    "sees_rotation",
    "shape_map",
    "shape_nees",
]


def node_pairs(n_nodes: int) -> tuple[np.ndarray, np.ndarray]:
    """(i, j) index arrays (P,) of every node pair i < j, P = n (n - 1) / 2, row-major."""
    i, j = np.triu_indices(int(n_nodes), k=1)
    return i, j


def _check_states(system: TensegritySystem, x: ArrayLike) -> np.ndarray:
    arr = np.asarray(x, dtype=float)
    if arr.ndim == 0 or arr.shape[-1] != system.dim_x:
        raise ValueError(f"x must have shape (..., {system.dim_x}), got {np.shape(x)}")
    if not np.isfinite(arr).all():
        raise ValueError("x contains NaN or inf")
    return arr


def shape_map(
    system: TensegritySystem, x: ArrayLike, jacobian: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """(s (..., 2P), ds/dx (..., 2P, dim_x) or None) of states x (..., dim_x).

    s = [d_p for p in pairs, d_dot_p for p in pairs] with delta_p = r_j - r_i,
    d_p = |delta_p| (m) and d_dot_p = delta_p . delta_dot_p / d_p (m/s). The Jacobian:
    dd/dz = (delta/d)^T D_p, dd_dot/dz = (delta_dot / d - d_dot delta / d^2)^T D_p,
    dd_dot/dz_dot = (delta/d)^T D_p, with D_p (dim, n_z) the map from z to delta_p; zero
    columns for the centre of mass. Raises ValueError for a wrong shape, a non-finite x
    or two coincident nodes (no derivative).
    """
    x = _check_states(system, x)
    return pair_shape(system.pair_maps, system.dim_x, x, jacobian)


def rotation_directions(system: TensegritySystem, x: ArrayLike) -> np.ndarray:
    """(dim_x, k) the tangents at x (dim_x,) of the rigid rotations about the centre of
    mass: positions and velocities both turned (k = 1 in 2-D, 3 in 3-D), in x units per
    radian. A sensor whose readings do not change under them (lengths) cannot see the
    orientation; :func:`shape_map`'s Jacobian annihilates them. (The rotation columns of
    ``TensegritySystem.rigid_motion_directions``.)"""
    x = _check_states(system, x)
    if x.ndim != 1:
        raise ValueError(f"x must have shape ({system.dim_x},), got {x.shape}")
    D, _, names = system.rigid_motion_directions(x)
    return D[:, [k for k, name in enumerate(names) if name.startswith("rotation")]]


def sees_rotation(system: TensegritySystem, x: ArrayLike, rtol: float = 1e-9) -> bool:
    """Whether the sensor's Jacobian H(x) responds to a rigid rotation at x (dim_x,):
    ||H U|| > rtol ||H|| ||U|| for U = :func:`rotation_directions` (lengths: False;
    node-distance vectors, node positions: True)."""
    U = rotation_directions(system, x)
    H = system.H(x)
    return bool(np.linalg.norm(H @ U) > rtol * np.linalg.norm(H) * np.linalg.norm(U))


def shape_nees(
    system: TensegritySystem,
    estimate: ArrayLike,
    P: ArrayLike,
    truth: ArrayLike,
    rtol: float = INVARIANT_RTOL,
) -> tuple[float, int]:
    """(NEES, dof) of the shape (:func:`shape_map`: every node-pair distance and its rate)
    of ``estimate`` (dim_x,) with covariance ``P`` (dim_x, dim_x) against ``truth``
    (dim_x,): ``estimators.invariant_nees`` with g = s, G = ds/dx (computed here with
    one evaluation of s and ds/dx at the estimate, through ``estimators.mapped_nees``).
    A rigid motion of the estimate changes neither its value nor its dof. dof is the
    rank of ds/dx P ds/dx^T:
    2 (3 n - 6) for a 3-D structure of n >= 3 nodes not on a line (2 (2 n - 3) in 2-D),
    when P does not vanish along a shape direction; the band is ``anees_band(dof, M)``.
    """

    s_hat, J = shape_map(system, estimate)  # one evaluation for the value and Jacobian
    s_true = shape_map(system, truth, jacobian=False)[0]
    P = np.asarray(P, dtype=float)
    if P.shape != (system.dim_x, system.dim_x):
        raise ValueError(f"P must have shape ({system.dim_x}, {system.dim_x}), got {P.shape}")
    return mapped_nees(s_hat - s_true, J @ P @ J.T, rtol)
