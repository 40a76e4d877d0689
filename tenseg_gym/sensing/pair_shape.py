"""The pairwise shape map of node-distance states and its moments, from the pair maps.

For x = [z, z_dot, ...] (dim_x,) and the maps D_p (dim, n_z) from z to delta_p = r_j - r_i
of every node pair p = (i, j), i < j (:func:`pair_difference_maps`), the shape is
s(x) = [d_p, d_dot_p] (2P,) with d_p = |delta_p| (m), d_dot_p = delta_p . delta_dot_p / d_p
(m/s). :func:`pair_shape` gives s and ds/dx (:func:`tenseg_gym.sensing.shape_map` is it on
a system); :func:`pair_shape_moments` the second-order moments of s(x) for a Gaussian
x ~ N(x_hat, P): the mean's offset b_p = 1/2 tr(h_p C_pp) and the covariance's
second-order term T_pq = 1/2 tr(h_p C_pq h_q C_qp), with w_p = (delta_p, delta_dot_p),
C_pq = Cov(w_p, w_q) (2 dim, 2 dim) from P, and h_p the Hessian of s_p in w_p:

    d_p:      [[(I - u u^T) / d, 0], [0, 0]]
    d_dot_p:  [[-(u g^T + g u^T) / d - d_dot (I - u u^T) / d^2, (I - u u^T) / d],
               [(I - u u^T) / d, 0]],     u = delta / d, g = (delta_dot - d_dot u) / d

(exact for the quadratic part of s; the odd moments of a Gaussian vanish, so E[s] =
s(x_hat) + b and Cov[s] = J P J^T + T to second order).
"""

from __future__ import annotations

import numpy as np

from ..physics.coordinates import flat_index
from ..physics.model import TensegrityModel

__all__ = ["pair_difference_maps", "pair_shape", "pair_shape_moments"]


def pair_difference_maps(model: TensegrityModel) -> np.ndarray:
    """(P, dim, n_z) the maps D_p from z to r_j - r_i for every node pair i < j
    (``np.triu_indices`` order), from the model's ``position_map``."""
    index = flat_index(model.n_nodes, model.dim, model.ordering)
    nodes = model.position_map[index]  # (n, dim, n_z)
    i, j = np.triu_indices(model.n_nodes, k=1)
    return nodes[j] - nodes[i]


def _pair_vectors(D: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n_z = D.shape[-1]
    delta = np.einsum("pan,...n->...pa", D, x[..., :n_z])
    rate = np.einsum("pan,...n->...pa", D, x[..., n_z : 2 * n_z])
    return delta, rate


def pair_shape(
    D: np.ndarray, dim_x: int, x: np.ndarray, jacobian: bool = True
) -> tuple[np.ndarray, np.ndarray | None]:
    """(s (..., 2P), ds/dx (..., 2P, dim_x) or None) of states x (..., dim_x) (module
    docstring; unchecked x). Raises ValueError for two coincident nodes."""
    n_z = D.shape[-1]
    delta, rate = _pair_vectors(D, x)
    d = np.linalg.norm(delta, axis=-1)  # (..., P)
    if np.any(d == 0.0):
        i, j = np.triu_indices(int(round((1 + np.sqrt(1 + 8 * D.shape[0])) / 2)), k=1)
        p = int(np.argwhere(d == 0.0)[0][-1])
        raise ValueError(f"nodes {int(i[p])} and {int(j[p])} coincide: the shape has no derivative")
    unit = delta / d[..., None]
    d_dot = np.einsum("...pa,...pa->...p", unit, rate)
    s = np.concatenate([d, d_dot], axis=-1)
    if not jacobian:
        return s, None
    P = d.shape[-1]
    J = np.zeros((*x.shape[:-1], 2 * P, dim_x))
    along = np.einsum("...pa,pan->...pn", unit, D)  # (delta / d)^T D_p
    bend = (rate - d_dot[..., None] * unit) / d[..., None]
    J[..., :P, :n_z] = along
    J[..., P:, :n_z] = np.einsum("...pa,pan->...pn", bend, D)
    J[..., P:, n_z : 2 * n_z] = along
    return s, J


def pair_shape_moments(
    D: np.ndarray, dim_x: int, x: np.ndarray, P: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(b (2P,), T (2P, 2P)): the second-order offset of the mean and term of the
    covariance of s(x) for x ~ N(x (dim_x,), P (dim_x, dim_x)) (module docstring)."""
    pairs, dim, n_z = D.shape
    delta, rate = _pair_vectors(D, x)
    d = np.linalg.norm(delta, axis=-1)
    u = delta / d[:, None]
    d_dot = np.sum(u * rate, axis=-1)
    proj = (np.eye(dim) - u[:, :, None] * u[:, None, :]) / d[:, None, None]  # (P, dim, dim)
    g = (rate - d_dot[:, None] * u) / d[:, None]
    h = np.zeros((2 * pairs, 2 * dim, 2 * dim))
    h[:pairs, :dim, :dim] = proj
    h[pairs:, :dim, :dim] = (
        -(u[:, :, None] * g[:, None, :] + g[:, :, None] * u[:, None, :]) / d[:, None, None]
        - d_dot[:, None, None] * proj / d[:, None, None]
    )
    h[pairs:, :dim, dim:] = proj
    h[pairs:, dim:, :dim] = proj
    # W (2P * 2 dim, dim_x): the rows mapping x to w_p, for the distance and the rate rows
    W = np.zeros((pairs, 2 * dim, dim_x))
    W[:, :dim, :n_z] = D
    W[:, dim:, n_z : 2 * n_z] = D
    W = np.concatenate([W, W]).reshape(4 * pairs * dim, dim_x)
    C = (W @ P @ W.T).reshape(2 * pairs, 2 * dim, 2 * pairs, 2 * dim).transpose(0, 2, 1, 3)
    b = 0.5 * np.einsum("pab,pba->p", h, C[np.arange(2 * pairs), np.arange(2 * pairs)])
    HC = np.matmul(h[:, None], C)  # (2P, 2P, 2 dim, 2 dim): h_p C_pq
    T = 0.5 * np.sum(HC * HC.transpose(1, 0, 3, 2), axis=(2, 3))  # tr(h_p C_pq h_q C_qp)
    return b, 0.5 * (T + T.T)
