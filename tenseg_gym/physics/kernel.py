"""The physics kernel: member forces, their Jacobians and time stepping, compiled by numba.

This is the one implementation of the physics. Everything that steps the dynamics
(``simulate``, the environments and their vector version, the discrete systems of the
estimators) calls these functions. Compiled once and cached on disk (``cache=True``).

Member law (eq. 4, with one-sided cables and a choice of damping), for a member from
node i to node j with delta = r_j - r_i, L = |delta|, u = delta / L:

    f = -mu (L - rho) u - gamma * (delta_dot)           (vector damping, the paper)
    f = -mu (L - rho) u - gamma * (u . delta_dot) u     (axial damping, physical)

f is the force on node j (node i gets -f). A cable with L <= rho is slack: f = 0.
A member whose nodes coincide (L = 0, only after a collapse) has no direction and no
force.

Shapes: n nodes, m members, dim 2 or 3; positions in m, velocities in m/s, forces in N.
Member parameter arrays are (m,): ``pi, pj`` int64 node indices, ``one_sided`` bool,
``stiffness`` N/m, ``rest`` m, ``damping`` N s/m; ``axial`` is a bool flag.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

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
    if (one_sided and stretch <= 0.0) or length == 0.0:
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


@njit(cache=True, inline="always")
def node_forces(r, v, pi, pj, stiffness, rest, damping, one_sided, axial, out):
    """Net elastic node forces D^T f into ``out`` (n, dim), overwriting it.

    The same law as :func:`_member_force`, written out with scalars (this is the hot
    loop of every simulation).
    """
    n, dim = r.shape
    for i in range(n):
        for a in range(dim):
            out[i, a] = 0.0
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        dx = r[j, 0] - r[i, 0]
        dy = r[j, 1] - r[i, 1]
        dz = r[j, 2] - r[i, 2] if dim == 3 else 0.0
        length = np.sqrt(dx * dx + dy * dy + dz * dz)
        stretch = length - rest[k]
        if (one_sided[k] and stretch <= 0.0) or length == 0.0:
            continue  # slack, or coincident nodes (no direction: no force)
        vx = v[j, 0] - v[i, 0]
        vy = v[j, 1] - v[i, 1]
        vz = v[j, 2] - v[i, 2] if dim == 3 else 0.0
        inv = 1.0 / length
        ux, uy, uz = dx * inv, dy * inv, dz * inv
        if axial:
            scale = -stiffness[k] * stretch - damping[k] * (ux * vx + uy * vy + uz * vz)
            fx, fy, fz = scale * ux, scale * uy, scale * uz
        else:
            spring = -stiffness[k] * stretch
            gamma = damping[k]
            fx = spring * ux - gamma * vx
            fy = spring * uy - gamma * vy
            fz = spring * uz - gamma * vz
        out[j, 0] += fx
        out[j, 1] += fy
        out[i, 0] -= fx
        out[i, 1] -= fy
        if dim == 3:
            out[j, 2] += fz
            out[i, 2] -= fz


@njit(cache=True, inline="always")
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
    n, dim = r.shape
    if method == SYMPLECTIC_EULER:
        acc = work[0]
        accelerations(
            r, v, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external,
            gravity, acc,
        )  # fmt: skip
        for i in range(n):
            for a in range(dim):
                v[i, a] += dt * acc[i, a]
                r[i, a] += dt * v[i, a]
        return
    k1, k2, k3, k4 = work[0], work[1], work[2], work[3]
    rt, vt, v2, v3 = work[4], work[5], work[6], work[7]
    half = 0.5 * dt
    accelerations(
        r, v, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity, k1
    )
    for i in range(n):
        for a in range(dim):
            v2[i, a] = v[i, a] + half * k1[i, a]
            rt[i, a] = r[i, a] + half * v[i, a]
    accelerations(
        rt, v2, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity,
        k2,
    )  # fmt: skip
    for i in range(n):
        for a in range(dim):
            rt[i, a] = r[i, a] + half * v2[i, a]
            v3[i, a] = v[i, a] + half * k2[i, a]
    accelerations(
        rt, v3, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity,
        k3,
    )  # fmt: skip
    for i in range(n):
        for a in range(dim):
            rt[i, a] = r[i, a] + dt * v3[i, a]
            vt[i, a] = v[i, a] + dt * k3[i, a]
    accelerations(
        rt, vt, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity,
        k4,
    )  # fmt: skip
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


@njit(cache=True, parallel=True)
def step_batch_parallel(
    r, v, n_substeps, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
    external, gravity,
):  # fmt: skip
    """:func:`step_batch` with the copies spread over threads (numba prange).

    Each copy runs exactly the same :func:`step` calls, so the numbers do not depend on
    which function or how many threads stepped it. Worth it for B >= ~16.
    """
    batch, n, dim = r.shape
    for b in prange(batch):
        work = np.empty((8, n, dim))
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
    jd = np.empty((m, dim, dim))
    jv = np.empty((m, dim, dim))
    jr = np.empty((m, dim))
    member_jacobians_into(delta, delta_dot, stiffness, rest, damping, one_sided, axial, jd, jv, jr)
    return jd, jv, jr


@njit(cache=True)
def member_jacobians_into(
    delta, delta_dot, stiffness, rest, damping, one_sided, axial, jd, jv, jr
):  # fmt: skip
    """:func:`member_jacobians` written into jd, jv (m, dim, dim) and jr (m, dim)."""
    m, dim = delta.shape
    jd[:, :, :] = 0.0
    jv[:, :, :] = 0.0
    jr[:, :] = 0.0
    u = np.empty(dim)
    for k in range(m):
        length = np.sqrt(np.sum(delta[k] ** 2))
        stretch = length - rest[k]
        if (one_sided[k] and stretch <= 0.0) or length == 0.0:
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


# ---------------------------------------------------------------------------
# Multi-step drivers for the sampled systems of the estimators (one numba call per
# sample instead of one per physics substep), with and without tangents.


@njit(cache=True)
def step_n(
    r, v, n_steps, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
    external, gravity, work,
):  # fmt: skip
    """``n_steps`` calls of :func:`step` in place (constant rest lengths and forces)."""
    for _ in range(n_steps):
        step(
            r, v, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
            external, gravity, work,
        )  # fmt: skip


@njit(cache=True)
def _tangent_forcing(
    r, v, dr, dv, n_param, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
    actuated, scratch, out,
):  # fmt: skip
    """out (n*dim, c) = da/dr dr + da/dv dv (+ da/du on the control columns), member by member.

    From :func:`member_jacobians`: f acts +f on node j and -f on node i, delta = r_j - r_i,
    so each member adds H^-1 D^T (J d delta); ``scratch`` holds the work arrays
    (delta, rate, jd, jv, jr, ddr, ddv, force) that step_tangent_n allocates once.
    """
    n, dim = r.shape
    m = pi.shape[0]
    cols = dr.shape[1]
    delta, rate, jd, jvel, jrest, ddr, ddv, force = scratch
    for k in range(m):
        for a in range(dim):
            delta[k, a] = r[pj[k], a] - r[pi[k], a]
            rate[k, a] = v[pj[k], a] - v[pi[k], a]
    member_jacobians_into(
        delta, rate, stiffness, rest, damping, one_sided, axial, jd, jvel, jrest
    )  # fmt: skip
    out[:, :] = 0.0
    for k in range(m):
        slack = True
        for a in range(dim):
            for b in range(dim):
                if jd[k, a, b] != 0.0 or jvel[k, a, b] != 0.0:
                    slack = False
        if slack:
            continue
        i = pi[k]
        j = pj[k]
        for b in range(dim):
            for c in range(cols):
                ddr[b, c] = dr[j * dim + b, c] - dr[i * dim + b, c]
                ddv[b, c] = dv[j * dim + b, c] - dv[i * dim + b, c]
        for a in range(dim):
            for c in range(cols):
                force[a, c] = 0.0
            for b in range(dim):
                cd = jd[k, a, b]
                cv = jvel[k, a, b]
                for c in range(cols):
                    force[a, c] += cd * ddr[b, c] + cv * ddv[b, c]
        wi = inv_mass[i]
        wj = inv_mass[j]
        for a in range(dim):
            row_i = i * dim + a
            row_j = j * dim + a
            for c in range(cols):
                out[row_j, c] += wj * force[a, c]
                out[row_i, c] -= wi * force[a, c]
    for c in range(actuated.shape[0]):
        k = actuated[c]
        for a in range(dim):
            out[pj[k] * dim + a, n_param + c] += inv_mass[pj[k]] * jrest[k, a]
            out[pi[k] * dim + a, n_param + c] -= inv_mass[pi[k]] * jrest[k, a]


@njit(cache=True)
def step_tangent_n(
    r, v, tr, tv, n_steps, n_param, dt, method, pi, pj, stiffness, rest, damping, one_sided,
    axial, inv_mass, external, gravity, actuated, work,
):  # fmt: skip
    """``n_steps`` steps of :func:`step` in place that also carry tangents.

    tr, tv (n*dim, c) are d r / d p and d v / d p for c parameters p: the first
    ``n_param`` columns are state directions (no direct forcing), the last k =
    len(actuated) columns the controls u, whose da/du forcing is added. This is the
    exact derivative of the discrete RK4 (or symplectic Euler) map (RK4 on the
    variational equation), with the member Jacobians applied member by member.
    """
    n, dim = r.shape
    size = n * dim
    cols = tr.shape[1]
    m = pi.shape[0]
    # delta, rate; member Jacobians; tangents of delta, delta_dot and of a member force
    scratch = (
        np.empty((m, dim)), np.empty((m, dim)), np.empty((m, dim, dim)),
        np.empty((m, dim, dim)), np.empty((m, dim)), np.empty((dim, cols)),
        np.empty((dim, cols)), np.empty((dim, cols)),
    )  # fmt: skip
    k1 = np.empty((size, cols))
    k2 = np.empty((size, cols))
    k3 = np.empty((size, cols))
    k4 = np.empty((size, cols))
    dr = np.empty((size, cols))
    dv = np.empty((size, cols))
    r0 = np.empty((n, dim))
    v0 = np.empty((n, dim))
    rs = np.empty((n, dim))
    vs = np.empty((n, dim))
    acc = np.empty((n, dim))
    half = 0.5 * dt
    sixth = dt / 6.0
    for _ in range(n_steps):
        if method == SYMPLECTIC_EULER:
            _tangent_forcing(
                r, v, tr, tv, n_param, pi, pj, stiffness, rest, damping, one_sided, axial,
                inv_mass, actuated, scratch, k1,
            )  # fmt: skip
            for s in range(size):
                for c in range(cols):
                    tv[s, c] += dt * k1[s, c]
                    tr[s, c] += dt * tv[s, c]
            step(
                r, v, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
                external, gravity, work,
            )  # fmt: skip
            continue
        r0[:, :] = r
        v0[:, :] = v
        # stage 1 at (r0, v0) with tangents (tr, tv)
        accelerations(
            r0, v0, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external,
            gravity, acc,
        )  # fmt: skip
        _tangent_forcing(
            r0, v0, tr, tv, n_param, pi, pj, stiffness, rest, damping, one_sided, axial,
            inv_mass, actuated, scratch, k1,
        )  # fmt: skip
        # stage 2 at (r0 + h/2 v0, v0 + h/2 a1); tangents (tr + h/2 tv, tv + h/2 k1)
        for i in range(n):
            for a in range(dim):
                rs[i, a] = r0[i, a] + half * v0[i, a]
                vs[i, a] = v0[i, a] + half * acc[i, a]
        for s in range(size):
            for c in range(cols):
                dr[s, c] = tr[s, c] + half * tv[s, c]
                dv[s, c] = tv[s, c] + half * k1[s, c]
        _tangent_forcing(
            rs, vs, dr, dv, n_param, pi, pj, stiffness, rest, damping, one_sided, axial,
            inv_mass, actuated, scratch, k2,
        )  # fmt: skip
        accelerations(
            rs, vs, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external,
            gravity, acc,
        )  # fmt: skip
        # stage 3 at (r0 + h/2 v2, v0 + h/2 a2), v2 = vs; tangents (tr + h/2 dv2, tv + h/2 k2)
        for i in range(n):
            for a in range(dim):
                rs[i, a] = r0[i, a] + half * vs[i, a]
                vs[i, a] = v0[i, a] + half * acc[i, a]
        for s in range(size):
            for c in range(cols):
                dr[s, c] = tr[s, c] + half * (tv[s, c] + half * k1[s, c])
                dv[s, c] = tv[s, c] + half * k2[s, c]
        _tangent_forcing(
            rs, vs, dr, dv, n_param, pi, pj, stiffness, rest, damping, one_sided, axial,
            inv_mass, actuated, scratch, k3,
        )  # fmt: skip
        accelerations(
            rs, vs, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external,
            gravity, acc,
        )  # fmt: skip
        # stage 4 at (r0 + h v3, v0 + h a3); tangents (tr + h dv3, tv + h k3)
        for i in range(n):
            for a in range(dim):
                rs[i, a] = r0[i, a] + dt * vs[i, a]
                vs[i, a] = v0[i, a] + dt * acc[i, a]
        for s in range(size):
            for c in range(cols):
                dr[s, c] = tr[s, c] + dt * (tv[s, c] + half * k2[s, c])
                dv[s, c] = tv[s, c] + dt * k3[s, c]
        _tangent_forcing(
            rs, vs, dr, dv, n_param, pi, pj, stiffness, rest, damping, one_sided, axial,
            inv_mass, actuated, scratch, k4,
        )  # fmt: skip
        # combine: the r tangents of the stages are tv, tv + h/2 k1, tv + h/2 k2, tv + h k3
        for s in range(size):
            for c in range(cols):
                k2r = tv[s, c] + half * k1[s, c]
                k3r = tv[s, c] + half * k2[s, c]
                k4r = tv[s, c] + dt * k3[s, c]
                tr[s, c] += sixth * (tv[s, c] + 2.0 * k2r + 2.0 * k3r + k4r)
                tv[s, c] += sixth * (k1[s, c] + 2.0 * k2[s, c] + 2.0 * k3[s, c] + k4[s, c])
        step(
            r, v, dt, method, pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass,
            external, gravity, work,
        )  # fmt: skip


# ---------------------------------------------------------------------------
# Fused sampled step for the EKF: state in, (next state, exact Jacobian) out, in one
# compiled call. The linear maps between the estimator's state x and node positions are
# passed in.


@njit(cache=True)
def sampled_step_jacobian(
    x, u, r_from_x, v_from_x, x_from_rv, n_steps, dt, method,
    pi, pj, stiffness, rest, damping, one_sided, axial, inv_mass, external, gravity,
    actuated, work, x_next, F,
):  # fmt: skip
    """x_next = f(x, u) and F = df/dx of ``n_steps`` steps with rest[actuated] += u held.

    x (d,), u (k,); r_from_x, v_from_x (n*dim, d) map x to node-major flat positions and
    velocities (and seed the tangents d r / d x, d v / d x); x_from_rv (d, 2 n*dim) maps
    the stacked flat [r, v] back to x. Writes x_next (d,) and F (d, d); returns nothing.
    """
    n, dim = work.shape[1], work.shape[2]
    size = n * dim
    d = x.shape[0]
    r = np.empty((n, dim))
    v = np.empty((n, dim))
    for s in range(size):
        acc_r = 0.0
        acc_v = 0.0
        for c in range(d):
            acc_r += r_from_x[s, c] * x[c]
            acc_v += v_from_x[s, c] * x[c]
        r[s // dim, s % dim] = acc_r
        v[s // dim, s % dim] = acc_v
    held = rest.copy()
    for c in range(actuated.shape[0]):
        held[actuated[c]] += u[c]
    tangents = np.empty((2 * size, d))  # [d r / d x; d v / d x], stacked for one product
    tr = tangents[:size]
    tv = tangents[size:]
    tr[:, :] = r_from_x
    tv[:, :] = v_from_x
    no_controls = np.empty(0, dtype=actuated.dtype)  # tangents of x only: no du columns
    step_tangent_n(
        r, v, tr, tv, n_steps, d, dt, method, pi, pj, stiffness, held, damping, one_sided,
        axial, inv_mass, external, gravity, no_controls, work,
    )  # fmt: skip
    F[:, :] = np.dot(x_from_rv, tangents)
    rv = np.empty(2 * size)
    for s in range(size):
        rv[s] = r[s // dim, s % dim]
        rv[size + s] = v[s // dim, s % dim]
    x_next[:] = np.dot(x_from_rv, rv)


@njit(cache=True)
def lengths_and_jacobian(x, difference_maps, y, H):
    """y_k = |D_k x| and H_k = (D_k x / y_k)^T D_k for difference_maps D (p, dim, d).

    Writes y (p,) and H (p, d); returns the index of the first zero length (no
    derivative), or -1.
    """
    p, dim, d = difference_maps.shape
    delta = np.empty(dim)
    for k in range(p):
        total = 0.0
        for a in range(dim):
            acc = 0.0
            for c in range(d):
                acc += difference_maps[k, a, c] * x[c]
            delta[a] = acc
            total += acc * acc
        length = np.sqrt(total)
        if length == 0.0:
            return k
        y[k] = length
        for c in range(d):
            acc = 0.0
            for a in range(dim):
                acc += delta[a] * difference_maps[k, a, c]
            H[k, c] = acc / length
    return -1
