"""The physics kernel: member forces, their Jacobians and time stepping, compiled by numba.

This is the one implementation of the physics. Everything that steps the dynamics
(``simulate``, the environments and their vector version, the discrete systems of the
estimators) calls these functions. Compiled once and cached on disk (``cache=True``).

Member law (eq. 4, with one-sided cables and a choice of damping), for a member from
node i to node j with delta = r_j - r_i, L = |delta|, u = delta / L:

    f = -mu (L - rho) u - gamma * (delta_dot)           (vector damping, the paper)
    f = -mu (L - rho) u - gamma * (u . delta_dot) u     (axial damping, physical)

f is the force on node j (node i gets -f). A cable with L <= rho is slack: f = 0.

Shapes: n nodes, m members, dim 2 or 3; positions in m, velocities in m/s, forces in N.
Member parameter arrays are (m,): ``pi, pj`` int64 node indices, ``one_sided`` bool,
``stiffness`` N/m, ``rest`` m, ``damping`` N s/m; ``axial`` is a bool flag.
"""

from __future__ import annotations

import numpy as np
from numba import njit

RK4 = 0
SYMPLECTIC_EULER = 1


@njit(cache=True, inline="always")
def _member_force(dl, dv, mu, rho, gamma, one_sided, axial, out):
    """Force on the j end of one member into ``out`` (dim,); returns False when slack."""
    dim = dl.shape[0]
    length2 = 0.0
    for a in range(dim):
        length2 += dl[a] * dl[a]
    length = np.sqrt(length2)
    stretch = length - rho
    if one_sided and stretch <= 0.0:
        for a in range(dim):
            out[a] = 0.0
        return False
    rate = 0.0
    for a in range(dim):
        rate += dl[a] * dv[a]
    rate /= length
    for a in range(dim):
        u = dl[a] / length
        if axial:
            out[a] = -mu * stretch * u - gamma * rate * u
        else:
            out[a] = -mu * stretch * u - gamma * dv[a]
    return True


@njit(cache=True)
def member_forces(delta, delta_dot, stiffness, rest, damping, one_sided, axial):
    """(m, dim) member forces f from member vectors delta (m, dim) and rates (m, dim)."""
    m, dim = delta.shape
    out = np.zeros((m, dim))
    for k in range(m):
        _member_force(
            delta[k], delta_dot[k], stiffness[k], rest[k], damping[k], one_sided[k], axial, out[k]
        )
    return out


@njit(cache=True)
def node_forces(r, v, pi, pj, stiffness, rest, damping, one_sided, axial, out):
    """Net elastic node forces D^T f into ``out`` (n, dim), overwriting it."""
    n, dim = r.shape
    dl = np.empty(dim)
    dv = np.empty(dim)
    f = np.empty(dim)
    for i in range(n):
        for a in range(dim):
            out[i, a] = 0.0
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        for a in range(dim):
            dl[a] = r[j, a] - r[i, a]
            dv[a] = v[j, a] - v[i, a]
        if _member_force(dl, dv, stiffness[k], rest[k], damping[k], one_sided[k], axial, f):
            for a in range(dim):
                out[j, a] += f[a]
                out[i, a] -= f[a]


@njit(cache=True)
def accelerations(
    r, v, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity, out
):
    """Node accelerations (n, dim) into ``out``: H^-1 (D^T f + external) + gravity.

    inv_mass (n,) 1/kg; external (n, dim) N; gravity (dim,) m/s^2.
    """
    node_forces(r, v, pi, pj, stiffness, rest, damping, one_sided, axial, out)
    n, dim = r.shape
    for i in range(n):
        for a in range(dim):
            out[i, a] = (out[i, a] + external[i, a]) * inv_mass[i] + gravity[a]


@njit(cache=True)
def step(
    r, v, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external,
    gravity, work,
):  # fmt: skip
    """Advance (r, v) in place by one step of ``dt`` s with ``method`` (RK4 or SYMPLECTIC_EULER).

    ``work`` is an (8, n, dim) scratch array. Rest lengths and external forces are held
    constant over the step.
    """
    args = (pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity)
    n, dim = r.shape
    if method == SYMPLECTIC_EULER:
        acc = work[0]
        accelerations(r, v, *args, acc)
        for i in range(n):
            for a in range(dim):
                v[i, a] += dt * acc[i, a]
                r[i, a] += dt * v[i, a]
        return
    k1, k2, k3, k4 = work[0], work[1], work[2], work[3]
    rt, vt = work[4], work[5]
    accelerations(r, v, *args, k1)
    half = 0.5 * dt
    for i in range(n):
        for a in range(dim):
            rt[i, a] = r[i, a] + half * v[i, a]
            vt[i, a] = v[i, a] + half * k1[i, a]
    accelerations(rt, vt, *args, k2)
    v2 = work[6]
    v2[:, :] = vt
    for i in range(n):
        for a in range(dim):
            rt[i, a] = r[i, a] + half * v2[i, a]
            vt[i, a] = v[i, a] + half * k2[i, a]
    accelerations(rt, vt, *args, k3)
    v3 = work[7]
    v3[:, :] = vt
    for i in range(n):
        for a in range(dim):
            rt[i, a] = r[i, a] + dt * v3[i, a]
            vt[i, a] = v[i, a] + dt * k3[i, a]
    accelerations(rt, vt, *args, k4)
    sixth = dt / 6.0
    for i in range(n):
        for a in range(dim):
            r[i, a] += sixth * (v[i, a] + 2.0 * v2[i, a] + 2.0 * v3[i, a] + vt[i, a])
            v[i, a] += sixth * (k1[i, a] + 2.0 * k2[i, a] + 2.0 * k3[i, a] + k4[i, a])


@njit(cache=True)
def integrate(
    r0, v0, n_steps, dt, method, pi, pj, stiffness, rest0, damping, one_sided, axial, inv_mass,
    external, gravity, actuated, controls, record_every,
):  # fmt: skip
    """Integrate one system for ``n_steps`` steps; return (r_hist, v_hist).

    controls (rows, k) are rest-length changes (m) of the ``actuated`` members (k,);
    step s uses row min(s, rows - 1), so one row means a constant control. States are
    recorded at step 0 and every ``record_every`` steps: (n_steps // record_every + 1, n, dim).
    """
    n, dim = r0.shape
    n_rec = n_steps // record_every + 1
    r_hist = np.empty((n_rec, n, dim))
    v_hist = np.empty((n_rec, n, dim))
    r = r0.copy()
    v = v0.copy()
    rest = rest0.copy()
    work = np.empty((8, n, dim))
    r_hist[0] = r
    v_hist[0] = v
    rows = controls.shape[0]
    last_row = -1
    for s in range(n_steps):
        row = min(s, rows - 1)
        if row != last_row:
            for c in range(actuated.shape[0]):
                rest[actuated[c]] = rest0[actuated[c]] + controls[row, c]
            last_row = row
        step(
            r, v, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
            external, gravity, work,
        )  # fmt: skip
        if (s + 1) % record_every == 0:
            idx = (s + 1) // record_every
            r_hist[idx] = r
            v_hist[idx] = v
    return r_hist, v_hist


@njit(cache=True)
def step_batch(
    r, v, n_substeps, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
    external, gravity,
):  # fmt: skip
    """Advance B systems in place by ``n_substeps`` steps each (the vector env's step).

    r, v (B, n, dim); rest (B, m) per-copy rest lengths; external (B, n_substeps, n, dim)
    node forces held over each substep (process noise, pushes). Returns nothing.
    """
    batch, n, dim = r.shape
    work = np.empty((8, n, dim))
    for b in range(batch):
        for s in range(n_substeps):
            step(
                r[b], v[b], dt, method, pi, pj, stiffness, rest[b], damping, one_sided, axial,
                inv_mass, external[b, s], gravity, work,
            )  # fmt: skip


@njit(cache=True)
def member_jacobians(delta, delta_dot, stiffness, rest, damping, one_sided, axial):
    """Per-member Jacobians of the force law.

    Returns (J_delta (m, dim, dim), J_rate (m, dim, dim), J_rest (m, dim)):
    df/d delta, df/d delta_dot and df/d rho. Slack cables give zeros.

        df/d delta (spring) = -mu [(1 - rho/L) I + (rho/L) u u^T]
        df/d delta (axial damping) = -gamma/L [u dv^T (I - u u^T) + (u.dv) (I - u u^T)]
        df/d delta_dot = -gamma I (vector) or -gamma u u^T (axial);  df/d rho = mu u
    """
    m, dim = delta.shape
    jd = np.zeros((m, dim, dim))
    jv = np.zeros((m, dim, dim))
    jr = np.zeros((m, dim))
    u = np.empty(dim)
    for k in range(m):
        length = np.sqrt(np.sum(delta[k] ** 2))
        stretch = length - rest[k]
        if one_sided[k] and stretch <= 0.0:
            continue
        mu = stiffness[k]
        gamma = damping[k]
        for a in range(dim):
            u[a] = delta[k, a] / length
        ratio = rest[k] / length
        rate = 0.0
        for a in range(dim):
            rate += u[a] * delta_dot[k, a]
        for a in range(dim):
            jr[k, a] = mu * u[a]
            for b in range(dim):
                eye = 1.0 if a == b else 0.0
                jd[k, a, b] = -mu * ((1.0 - ratio) * eye + ratio * u[a] * u[b])
                if axial:
                    jv[k, a, b] = -gamma * u[a] * u[b]
                else:
                    jv[k, a, b] = -gamma * eye
        if axial:
            # projector P = I - u u^T; d(rate u)/d delta = u (P dv)^T / L + rate P / L
            for a in range(dim):
                for b in range(dim):
                    pdv_b = delta_dot[k, b] - rate * u[b]
                    proj = (1.0 if a == b else 0.0) - u[a] * u[b]
                    jd[k, a, b] -= gamma / length * (u[a] * pdv_b + rate * proj)
    return jd, jv, jr
