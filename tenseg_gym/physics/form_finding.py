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
import scipy.sparse

from .structure import StructureError


def equilibrium_matrix(nodes: np.ndarray, pairs: np.ndarray) -> scipy.sparse.csr_array:
    """(n*dim, m) sparse matrix mapping force densities q (m,) to net node forces (n*dim,), N.

    nodes: (n, dim) positions in metres; pairs: (m, 2) node indices (i, j). Column k holds
    delta_k at node i and -delta_k at node j: 2 m dim non-zeros, O(m) time and memory.
    """
    nodes = np.asarray(nodes, dtype=float)
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    n, dim = nodes.shape
    delta = nodes[pairs[:, 1]] - nodes[pairs[:, 0]]  # (m, dim)
    axes = np.arange(dim)
    row = np.concatenate([(pairs[:, :1] * dim + axes).ravel(), (pairs[:, 1:] * dim + axes).ravel()])
    col = np.tile(np.repeat(np.arange(len(pairs)), dim), 2)
    value = np.concatenate([delta.ravel(), -delta.ravel()])
    shape = (n * dim, len(pairs))
    return scipy.sparse.csr_array(scipy.sparse.coo_array((value, (row, col)), shape=shape))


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
    matrix = np.asarray(equilibrium_matrix(nodes, pairs) @ grouping)  # (n*dim, g), dense
    # thin SVD for the usual tall matrix (n*dim >= g): vt is (g, g) either way, and the
    # full U (n*dim, n*dim) would be quadratic in nodes
    _, singular, vt = np.linalg.svd(matrix, full_matrices=matrix.shape[0] < matrix.shape[1])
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
