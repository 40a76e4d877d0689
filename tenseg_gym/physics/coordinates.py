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
import scipy.sparse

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


def sparse_node_distance_matrix(
    n_nodes: int, dim: int, pairs: np.ndarray, ordering: Ordering
) -> scipy.sparse.csr_array:
    """D of :func:`node_distance_matrix` as a sparse (CSR) matrix: 2 P dim non-zeros,
    built in O(P dim) time and memory (the dense D is O(P n dim^2))."""
    pairs = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    count = len(pairs)
    rows = flat_index(count, dim, ordering)  # (P, dim) row of component a of pair p
    node = flat_index(n_nodes, dim, ordering)  # (n, dim) column of node k, axis a
    row = np.concatenate([rows.ravel(), rows.ravel()])
    col = np.concatenate([node[pairs[:, 1]].ravel(), node[pairs[:, 0]].ravel()])
    value = np.concatenate([np.ones(count * dim), -np.ones(count * dim)])
    shape = (count * dim, n_nodes * dim)
    return scipy.sparse.csr_array(scipy.sparse.coo_array((value, (row, col)), shape=shape))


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


Basis = Literal["canonical", "orth"]


def relative_coordinates(n_nodes: int, dim: int, ordering: Ordering) -> np.ndarray:
    """T (n*dim, (n-1)*dim): node positions with node 0 at the origin from s = r_i - r_0.

    Column (i-1, a) of T (in the given ordering of the (n-1, dim) array s) is 1 at node i,
    axis a. Every r is ``T s`` plus a translation, and ``D T`` has full column rank
    (n-1)*dim for a connected structure.
    """
    index = flat_index(n_nodes, dim, ordering)
    columns = flat_index(n_nodes - 1, dim, ordering)
    T = np.zeros((n_nodes * dim, (n_nodes - 1) * dim))
    T[index[1:].ravel(), columns.ravel()] = 1.0
    return T


def inverse_sqrt_spd(matrix: np.ndarray, what: str = "matrix") -> np.ndarray:
    """The unique symmetric positive-definite S^(-1/2) of a symmetric positive-definite S.

    Computed as V diag(w^-1/2) V^T from ``eigh``: the eigenvectors inside a group of
    equal eigenvalues are not unique (they change with the BLAS kernel), but the product
    is, to rounding. Raises ValueError if S is not positive definite.
    """
    w, V = np.linalg.eigh(matrix)
    if not (w[0] > 1e-12 * max(w[-1], 0.0)):
        raise ValueError(f"{what} is not positive definite (smallest eigenvalue {w[0]:.3e})")
    return (V / np.sqrt(w)) @ V.T


def column_space_basis(
    D: np.ndarray, relative: np.ndarray, basis: Basis = "canonical"
) -> np.ndarray:
    """Orthonormal basis N (P*dim, n_z) of col(D), n_z = relative.shape[1] = (n-1)*dim.

    ``"canonical"``: the symmetric (Loewdin) orthonormalisation of the relative
    coordinates, N = D T (T^T D^T D T)^(-1/2) with T from :func:`relative_coordinates`:
    the orthonormal matrix closest to D T (its polar factor), unique as mathematics, so
    equal to rounding on any BLAS/LAPACK. ``"orth"``: ``scipy.linalg.orth(D)``, the
    paper's MATLAB ``orth``; unique only up to a rotation inside each group of equal
    singular values, which symmetric structures have: it changes with the BLAS kernel
    (a result computed with it is not reproducible across machines).

    The rank is known from the graph; a structure that is not connected raises ValueError.
    """
    expected_rank = relative.shape[1]
    if basis == "canonical":
        DT = D @ relative
        gram = DT.T @ DT
        try:
            return DT @ inverse_sqrt_spd(gram, "T^T D^T D T")
        except ValueError:
            rank = np.linalg.matrix_rank(DT)
            raise ValueError(
                f"rank of D T is {rank}, expected {expected_rank}: is the structure connected?"
            ) from None
    if basis == "orth":
        N = scipy.linalg.orth(D)
        if N.shape[1] != expected_rank:
            raise ValueError(
                f"rank of D is {N.shape[1]}, expected {expected_rank}: is the structure connected?"
            )
        return N
    raise ValueError(f"basis must be 'canonical' or 'orth', got {basis!r}")


def pseudo_inverse(matrix: np.ndarray, rank: int) -> np.ndarray:
    """Moore-Penrose pseudo-inverse of a matrix whose rank is known, (cols, rows).

    Keeps exactly the ``rank`` largest singular values instead of a tolerance cutoff
    (``np.linalg.pinv``'s default keeps a round-off singular value that lands just above
    its cutoff on one BLAS kernel and below it on another).
    """
    if not 0 <= rank <= min(matrix.shape):
        raise ValueError(f"rank must lie in [0, {min(matrix.shape)}], got {rank}")
    U, s, Vt = np.linalg.svd(matrix, full_matrices=False)
    return (Vt[:rank].T / s[:rank]) @ U[:, :rank].T
