"""The largest stable explicit time step of a structure, and the check that uses it.

An explicit integrator is stable only while h |lambda| stays inside its stability region
for every eigenvalue lambda of the linearised dynamics. For a node-mass/spring/damper
structure the eigenvalues of [[0, I], [-H^-1 K, -H^-1 C]] satisfy

    |lambda| <= zeta + sqrt(zeta^2 + omega^2),   omega^2 >= lambda_max(H^-1 K),
                                                 zeta    >= lambda_max(H^-1 C) / 2,

with K the stiffness (axial k plus the geometric |T| / L of a member) and C the damping.
Both bounds come from Gershgorin's theorem on the symmetrically scaled
H^-1/2 K H^-1/2 (member by member: a member of stiffness c between nodes i and j adds
c / m_i to row i's diagonal and c / sqrt(m_i m_j) off it), so they cost O(members) and
never underestimate. With ground, each node also carries its contact springs (normal k,
tangential k_t: max(k, k_t) / m_i on its diagonal) and dampers (d_t, and the
Hunt-Crossley c p at a penetration p of up to PENETRATION_BOUND_LOADS times the whole
weight on one node), as if every node were touching. Stability limits of h |lambda|:
RK4 2.78 (where its stability region crosses the negative real axis; 2.83 on the
imaginary axis), symplectic Euler 2 (undamped oscillator: h omega < 2).
"""

from __future__ import annotations

import numpy as np

from .model import TensegrityModel

#: h |lambda| at the edge of each integrator's stability region (see the module docstring)
STABILITY_LIMIT = {"rk4": 2.78, "symplectic-euler": 2.0}
#: the contact damping c p is bounded at p = this many times (total weight / k)
PENETRATION_BOUND_LOADS = 4.0


def _gershgorin(model: TensegrityModel, per_member: np.ndarray) -> float:
    """Gershgorin bound of lambda_max(H^-1/2 B H^-1/2) for B = sum of per-member
    (dim x dim) blocks of norm ``per_member`` (m,) between their end nodes."""
    m_i, m_j = model.masses[model.pi], model.masses[model.pj]
    off = per_member / np.sqrt(m_i * m_j)
    rows = np.zeros(model.n_nodes)
    np.add.at(rows, model.pi, per_member / m_i + off)
    np.add.at(rows, model.pj, per_member / m_j + off)
    return float(rows.max(initial=0.0))


def fastest_rate(model: TensegrityModel, r: np.ndarray | None = None) -> float:
    """An upper bound of |lambda| (1/s) of the linearised dynamics at node positions r
    (n, dim) (default the structure's nodes): see the module docstring."""
    r = np.asarray(model.structure.nodes if r is None else r, dtype=float)
    length = np.linalg.norm(r[model.pj] - r[model.pi], axis=1)
    tension = model.stiffness * (length - model.rest_length)
    geometric = np.abs(tension) / np.where(length > 0, length, np.inf)
    omega2 = _gershgorin(model, model.stiffness + geometric)
    zeta = 0.5 * _gershgorin(model, model.damping_coefficient)  # gamma u u^T or gamma I
    ground = model.ground
    if ground is not None:
        weight = model.masses.sum() * float(np.linalg.norm(model.gravity))
        depth = PENETRATION_BOUND_LOADS * weight / ground.stiffness
        spring = max(ground.stiffness, ground.tangential_stiffness)
        damper = max(ground.damping * depth, ground.tangential_damping)
        omega2 = max(omega2, 0.0) + spring / model.masses.min()
        zeta += 0.5 * damper / model.masses.min()
    return float(zeta + np.sqrt(zeta**2 + omega2))


def max_stable_step(model: TensegrityModel, integrator: str = "rk4") -> float:
    """The largest explicit step (s) that :data:`STABILITY_LIMIT` allows, from
    :func:`fastest_rate` at the structure's nodes; inf for a structure with no member
    force."""
    if integrator not in STABILITY_LIMIT:
        raise ValueError(f"integrator must be one of {sorted(STABILITY_LIMIT)}, got {integrator!r}")
    rate = fastest_rate(model)
    return float("inf") if rate == 0 else STABILITY_LIMIT[integrator] / rate


def check_time_step(
    model: TensegrityModel, dt: float, integrator: str = "rk4", what: str = "the time step"
) -> None:
    """ValueError when ``dt`` (s) exceeds :func:`max_stable_step`, with the largest stable
    step in the message; an adaptive integrator is not checked."""
    if integrator not in STABILITY_LIMIT:
        return
    limit = max_stable_step(model, integrator)
    if dt > limit:
        raise ValueError(
            f"{what} {dt:.4g} s is beyond {integrator}'s stability limit for "
            f"'{model.structure.name}' (stiffest mode |lambda| <= {fastest_rate(model):.4g} "
            f"1/s): use at most {limit:.4g} s"
        )
