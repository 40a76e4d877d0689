"""The rotation that best aligns node positions with a reference (mass-weighted Kabsch),
about every axis or about one axis only."""

from __future__ import annotations

import numpy as np

from ..physics.model import centre_of_mass


def best_rotation(
    positions: np.ndarray,
    reference: np.ndarray,
    masses: np.ndarray,
    axis: np.ndarray | None = None,
) -> np.ndarray:
    """Rotation R (dim, dim), det R = +1, minimising sum_i m_i |R p_i - q_i|^2.

    Mass-weighted Kabsch on positions (n, dim) and reference (n, dim) (m), both taken
    about their own mass-weighted centre; masses (n,) in kg. With ``axis`` (3,) (3-D
    only) R is restricted to rotations about that axis (the best planar rotation of the
    components normal to it).
    """
    w = masses / masses.sum()
    p = positions - centre_of_mass(positions, masses)
    q = reference - centre_of_mass(reference, masses)
    if axis is not None:
        a = np.asarray(axis, dtype=float)
        a = a / np.linalg.norm(a)
        # sum_i m_i (q_i . R p_i) for R about a: maximised at angle atan2(s, c) with
        # c = sum m (p_perp . q_perp), s = sum m a . (p x q)
        p_perp = p - np.outer(p @ a, a)
        q_perp = q - np.outer(q @ a, a)
        c = float(np.sum(w[:, None] * p_perp * q_perp))
        s = float(np.sum(w * (np.cross(p, q) @ a)))
        angle = np.arctan2(s, c)
        K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
        return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)
    u, _, vt = np.linalg.svd(p.T @ (w[:, None] * q))
    fix = np.eye(positions.shape[1])
    fix[-1, -1] = np.sign(np.linalg.det(vt.T @ u.T))
    return vt.T @ fix @ u.T
