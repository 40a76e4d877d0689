"""The body frame: a state rotated so that its shape lines up with a reference shape.

Internal actuation cannot undo a rigid rotation, and a cost on node distances does not
see one, yet a state in the world frame changes with it. Expressing a state in the
frame that best aligns its node positions with the equilibrium removes that nuisance:
a linear controller designed at the equilibrium (LQR) or a learned policy then sees
the shape error only.
"""

from __future__ import annotations

import numpy as np

from ..physics.model import centre_of_mass
from .rotation import best_rotation
from .system import TensegritySystem

__all__ = ["best_rotation", "body_frame_state"]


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
