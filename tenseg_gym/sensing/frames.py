"""Frames for state observations: the body frame and, on the ground, the goal frame.

The body frame: a state rotated so that its shape lines up with a reference shape.

Internal actuation cannot undo a rigid rotation, and a cost on node distances does not
see one, yet a state in the world frame changes with it. Expressing a state in the
frame that best aligns its node positions with the equilibrium removes that nuisance:
a linear controller designed at the equilibrium (LQR) or a learned policy then sees
the shape error only.

The goal frame (a robot rolling on flat ground towards a goal direction): origin on the
ground plane below the centre of mass, z up, x along the goal. Flat ground with
isotropic friction looks the same from every heading and every place, so a rolling
policy that sees its state in this frame learns one task (roll along +x) instead of one
per goal direction and per position; unlike the body frame it keeps which way is down.
"""

from __future__ import annotations

import numpy as np

from ..physics.model import centre_of_mass
from .rotation import best_rotation
from .system import TensegritySystem

__all__ = ["best_rotation", "body_frame_state", "goal_frame_rotation", "goal_frame_state"]


def body_frame_rotation(
    system: TensegritySystem, x: np.ndarray, reference: np.ndarray
) -> np.ndarray:
    """(dim, dim) the rotation :func:`body_frame_state` applies to x (dim_x,): the
    :func:`best_rotation` of its node positions onto ``reference`` (n, dim), m."""
    r, _ = system.positions(x)
    return best_rotation(r, reference, system.model.masses)


def body_frame_state(system: TensegritySystem, x: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """x (dim_x,) rotated about the centre of mass into the frame of ``reference``.

    The rotation is :func:`best_rotation` of the node positions of x onto ``reference``
    (n, dim), node positions in m; it is applied to positions and velocities, so the
    returned state (dim_x,) has the same shape and speeds as x. A state already in the
    body frame comes back unchanged (to rounding).
    """
    masses = system.model.masses
    r, v = system.positions(x)
    R = best_rotation(r, reference, masses)
    com = centre_of_mass(r, masses)
    return system.state((r - com) @ R.T + com, v @ R.T)


def goal_frame_rotation(goal: np.ndarray) -> np.ndarray:
    """(3, 3) the rotation about z that takes the horizontal unit vector ``goal``
    (g_x, g_y, 0) to (1, 0, 0): rows (g_x, g_y, 0), (-g_y, g_x, 0), (0, 0, 1)."""
    g = np.asarray(goal, dtype=float)
    if g.shape != (3,) or abs(g[2]) > 1e-12 or abs(np.hypot(g[0], g[1]) - 1.0) > 1e-9:
        raise ValueError(f"goal must be a horizontal unit vector (3,), got {g.tolist()}")
    return np.array([[g[0], g[1], 0.0], [-g[1], g[0], 0.0], [0.0, 0.0, 1.0]])


def goal_frame_state(system: TensegritySystem, x: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """x (dim_x,) of a 3D structure in the goal frame of ``goal`` (3,) (module docstring):
    node positions shifted by the centre of mass's horizontal position and turned by
    :func:`goal_frame_rotation` about z, velocities turned. The result (dim_x,) has the
    centre of mass at (0, 0, height), its velocity along the goal first."""
    if system.model.dim != 3:
        raise ValueError("the goal frame is for 3D structures on the ground")
    rotation = goal_frame_rotation(goal)
    r, v = system.positions(x)
    com = centre_of_mass(r, system.model.masses)
    shift = np.array([com[0], com[1], 0.0])
    return system.state((r - shift) @ rotation.T, v @ rotation.T)
