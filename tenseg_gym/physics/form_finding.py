"""Prestress by the force-density (self-stress) method.

A tensegrity in its reference geometry is in equilibrium when the member force
densities q (tension per unit length, N/m; q > 0 in tension) satisfy

    sum over members at node k of q_ij (r_other - r_k) = 0   for every node k,

i.e. ``equilibrium_matrix(nodes, pairs) @ q = 0``. Members of one symmetry group share
a force density, so we look for q = G w in the null space of the grouped equilibrium
matrix. From q the rest length follows from the member law
``tension = stiffness * (length - rest_length)``: ``rest_length = length * (1 - q / stiffness)``.
"""

from __future__ import annotations

import numpy as np

from .structure import StructureError


def equilibrium_matrix(nodes: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """(n*dim, m) matrix mapping force densities q (m,) to net node forces (n*dim,), N.

    nodes: (n, dim) positions in metres; pairs: (m, 2) node indices (i, j).
    """
    nodes = np.asarray(nodes, dtype=float)
    n, dim = nodes.shape
    out = np.zeros((n * dim, len(pairs)))
    for k, (i, j) in enumerate(pairs):
        d = nodes[j] - nodes[i]
        out[i * dim : (i + 1) * dim, k] += d
        out[j * dim : (j + 1) * dim, k] -= d
    return out


def self_stress(
    nodes: np.ndarray,
    pairs: np.ndarray,
    group_of_member: np.ndarray,
    *,
    tolerance: float = 1e-8,
) -> np.ndarray:
    """Group force densities w (g,) of a self-stress, scaled to unit norm.

    group_of_member: (m,) integer group index of each member. Raises StructureError
    when the grouped equilibrium matrix has no null space (the geometry admits no
    self-stress of that symmetry) or a null space of more than one dimension (the
    self-stress is then not unique: SVD would return an arbitrary, BLAS-dependent
    combination). The sign is not fixed here.
    """
    group_of_member = np.asarray(group_of_member, dtype=int)
    n_groups = int(group_of_member.max()) + 1
    grouping = np.zeros((len(pairs), n_groups))
    grouping[np.arange(len(pairs)), group_of_member] = 1.0
    matrix = equilibrium_matrix(nodes, pairs) @ grouping
    _, singular, vt = np.linalg.svd(matrix)
    scale = singular[0] if singular.size else 1.0
    smallest = singular[-1] if len(singular) == n_groups else 0.0
    if smallest > tolerance * scale:
        raise StructureError(
            f"geometry admits no self-stress: smallest singular value of the grouped "
            f"equilibrium matrix is {smallest:.3e} (relative {smallest / scale:.3e})"
        )
    if n_groups >= 2 and len(singular) == n_groups and singular[-2] <= tolerance * scale:
        raise StructureError(
            "the self-stress of this grouping is not unique: the grouped equilibrium matrix "
            f"has a null space of dimension >= 2 (singular values {singular[-2]:.3e}, "
            f"{smallest:.3e}); split or merge member groups so that one state remains"
        )
    return vt[-1]


def structure_residual(structure) -> float:
    """:func:`equilibrium_residual` of a Structure in its reference geometry (N)."""
    pairs = np.array([[m.i, m.j] for m in structure.members])
    return equilibrium_residual(
        structure.nodes,
        pairs,
        structure.member_array("stiffness"),
        structure.member_array("rest_length"),
        structure.member_array("kind") == "cable",
    )


def equilibrium_residual(
    nodes: np.ndarray,
    pairs: np.ndarray,
    stiffness: np.ndarray,
    rest_length: np.ndarray,
    one_sided: np.ndarray,
) -> float:
    """Largest net node force (N) of the elastic members at rest in the geometry ``nodes``."""
    nodes = np.asarray(nodes, dtype=float)
    delta = nodes[pairs[:, 1]] - nodes[pairs[:, 0]]
    length = np.linalg.norm(delta, axis=1)
    tension = stiffness * (length - rest_length)
    tension = np.where(one_sided & (tension < 0), 0.0, tension)
    q = tension / length
    return float(np.max(np.abs(equilibrium_matrix(nodes, pairs) @ q)))
