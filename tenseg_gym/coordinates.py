"""Node-distance coordinates: the map D (eq. 1, 7, 10), orderings and minimal coordinates.

Node-position vector r stacks the n node positions, node-distance vector delta = D r
stacks the pair vectors delta_ij = r_j - r_i. Two orderings:

* ``"node-major"`` (eq. 5-7): r = [r1x r1y r1z r2x ...], delta = [d12x d12y d12z d13x ...];
* ``"axis-major"`` (eq. 8-10): r = [r1x r2x ... r1z r2z ...], delta = [d12x d13x ... d12z ...],
  D = blockdiag(D0, ..., D0) (the paper's eq. 10 prints an I in the middle block row;
  the correct block row is [0 D0 0]).

Pairs: ``"all"`` takes every pair (i < j) in the order (1,2), (1,3), ..., (n-1,n) as the
paper does; ``"members"`` only the member pairs, in member order (sparse node-distance
coordinates, Savin & Khusainov 2022).
"""

from __future__ import annotations

import itertools
from typing import Literal

import numpy as np
import scipy.linalg

Ordering = Literal["node-major", "axis-major"]
Pairs = Literal["all", "members"]


def pair_list(n_nodes: int, member_pairs: np.ndarray, pairs: Pairs) -> np.ndarray:
    """(P, 2) node index pairs that make up delta."""
    if pairs == "all":
        return np.array(list(itertools.combinations(range(n_nodes), 2)), dtype=np.int64)
    if pairs == "members":
        return np.asarray(member_pairs, dtype=np.int64).reshape(-1, 2)
    raise ValueError(f"pairs must be 'all' or 'members', got {pairs!r}")


def node_distance_matrix(
    n_nodes: int, dim: int, pairs: np.ndarray, ordering: Ordering
) -> np.ndarray:
    """D (P*dim, n*dim) with delta = D r in the given ordering (eq. 7 or the corrected eq. 10)."""
    d0 = np.zeros((len(pairs), n_nodes))
    d0[np.arange(len(pairs)), pairs[:, 0]] = -1.0
    d0[np.arange(len(pairs)), pairs[:, 1]] = 1.0
    eye = np.eye(dim)
    if ordering == "node-major":
        return np.kron(d0, eye)
    if ordering == "axis-major":
        return np.kron(eye, d0)
    raise ValueError(f"ordering must be 'node-major' or 'axis-major', got {ordering!r}")


def flat_index(count: int, dim: int, ordering: Ordering) -> np.ndarray:
    """(count, dim) positions of entry (k, a) in a flat vector of the given ordering."""
    k, a = np.meshgrid(np.arange(count), np.arange(dim), indexing="ij")
    if ordering == "node-major":
        return k * dim + a
    return a * count + k


def flatten(array: np.ndarray, ordering: Ordering) -> np.ndarray:
    """(count, dim) -> (count*dim,) in the ordering; leading batch axes are kept."""
    if ordering == "node-major":
        return array.reshape(*array.shape[:-2], -1)
    return np.swapaxes(array, -1, -2).reshape(*array.shape[:-2], -1)


def unflatten(vector: np.ndarray, dim: int, ordering: Ordering) -> np.ndarray:
    """(count*dim,) -> (count, dim); the inverse of :func:`flatten`."""
    vector = np.asarray(vector)
    if ordering == "node-major":
        return vector.reshape(*vector.shape[:-1], -1, dim)
    return np.swapaxes(vector.reshape(*vector.shape[:-1], dim, -1), -1, -2)


def column_space_basis(matrix: np.ndarray, expected_rank: int) -> np.ndarray:
    """Orthonormal basis N of col(matrix), (rows, expected_rank), by ``scipy.linalg.orth``.

    The rank is known from the graph ((n-1)*dim for a connected structure); a mismatch
    means D is wrong.
    """
    basis = scipy.linalg.orth(matrix)
    if basis.shape[1] != expected_rank:
        raise ValueError(f"rank of D is {basis.shape[1]}, expected {expected_rank}")
    return basis
