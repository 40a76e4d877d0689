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

Shapes and units: n nodes, m members, dim 2 or 3; positions r (n, dim) in m, velocities
v (n, dim) in m/s, forces in N, accelerations in m/s^2, times in s. The member
parameters that do not change during a run travel as one :class:`MemberLaw`; the rest
lengths ``rest`` (m,) in m are a separate argument because controls change them (per
call, and per copy in the batched steppers). Node arguments: ``inv_mass`` (n,) 1/kg,
``external`` (n, dim) N (held over a step), ``gravity`` (dim,) m/s^2. ``method`` is
:data:`RK4` or :data:`SYMPLECTIC_EULER`; ``work`` is an (8, n, dim) scratch array.

Ground contact (:class:`ContactLaw`, built by :class:`tenseg_gym.physics.contact.Ground`):
a plane normal to the last axis (z in 3-D, y in 2-D) at ``height``; node i is a sphere of
radius R_i. With penetration p = height + R_i - r_i[up] > 0 and its rate p' = -v_i[up]:

    N = max(0, p (k + c p'))                 (Hunt-Crossley, linear spring: never pulls)
    T = -k_t (r_t - a_t) - d_t v_t           (tangential anchor spring-damper, trial)
    F_t = T if |T| <= mu N, else mu N T / |T|,   mu = mu_s when stuck, mu_k when slipping

r_t, v_t the tangential components, a_t the node's anchor. **Contact state**, one
(n, dim + 1) float array per system (``cstate``; (B, n, dim + 1) for the batched
steppers), updated in place at the end of every step (held fixed inside a step, so a
step is a smooth map of (r, v) between switches): columns 0..dim-2 the tangential anchor
a_t (m; the normal column dim-1 is unused), column dim the stuck flag (1.0 stuck, 0.0
slipping or free). End-of-step update per node, with T and N at the new state and the
old anchor: out of contact -> a_t = r_t, slipping; stuck and |T| > mu_s N -> slipping;
slipping and |T| <= mu_k N -> stuck; a slipping node's anchor is then dragged to
a_t = r_t + (mu_k N T/|T| + d_t v_t) / k_t, so that its trial force is exactly mu_k N.
A stuck node is held by its spring: no creep. A model without ground passes
``contact=None`` (and any cstate array): numba compiles that specialisation with every
contact branch removed (``contact is None`` is decided by the argument's type), so the
free structure runs the same code it ran before contact existed.

RK4 is written once, as stages of the second-order system x' = y, y' = a(x, y)
(:func:`_stage_point`, :func:`_rk4_combine`): the plain step applies it to (r, v) and
the tangent step to (r, v) and to their tangents with the same helpers and the same
arithmetic, so both advance the state to the same bits.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

RK4 = 0
SYMPLECTIC_EULER = 1
#: integrator name -> ``method`` code of the steppers
METHODS = {"rk4": RK4, "symplectic-euler": SYMPLECTIC_EULER}


class MemberLaw(NamedTuple):
    """The member parameters of the force law, in member order (all but the rest lengths).

    ``pi``, ``pj`` (m,) int64 node indices of the two ends (f acts on node pj, -f on pi);
    ``stiffness`` (m,) mu in N/m; ``damping`` (m,) gamma in N s/m; ``one_sided`` (m,) bool
    (cables: no force when slack); ``axial``: True for axial damping, False for the
    paper's vector damping. numba takes it as one argument.
    """

    pi: np.ndarray
    pj: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    one_sided: np.ndarray
    axial: bool


class ContactLaw(NamedTuple):
    """The ground contact parameters of the kernel (see the module docstring).

    (A model without ground passes None instead.) ``height`` m (plane at
    r[up] = height, up = the last axis); ``radius`` (n,) m node sphere radii;
    ``stiffness`` k N/m; ``damping`` c N s/m^2 (Hunt-Crossley); ``static_friction`` mu_s,
    ``kinetic_friction`` mu_k; ``tangential_stiffness`` k_t N/m;
    ``tangential_damping`` d_t N s/m.
    """

    height: float
    radius: np.ndarray
    stiffness: float
    damping: float
    static_friction: float
    kinetic_friction: float
    tangential_stiffness: float
    tangential_damping: float


# ---------------------------------------------------------------------------
# The member law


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
def member_forces(
    delta: np.ndarray, delta_dot: np.ndarray, law: MemberLaw, rest: np.ndarray
) -> np.ndarray:
    """(m, dim) member forces f in N (on the j ends) from member vectors delta (m, dim) m,
    their rates delta_dot (m, dim) m/s and rest lengths rest (m,) m.

    Only the law's stiffness, damping, one_sided and axial are used (delta is given).
    """
    m, dim = delta.shape
    out = np.zeros((m, dim))
    for k in range(m):
        _member_force(
            delta[k], delta_dot[k], law.stiffness[k], rest[k], law.damping[k],
            law.one_sided[k], law.axial, out[k],
        )  # fmt: skip
    return out


@njit(cache=True, inline="always")
def node_forces(r, v, law, rest, out):
    """Net elastic node forces D^T f (n, dim) in N into ``out``, overwriting it.

    The same law as :func:`_member_force`, written out with scalars (this is the hot
    loop of every simulation).
    """
    pi, pj = law.pi, law.pj
    stiffness, damping = law.stiffness, law.damping
    one_sided, axial = law.one_sided, law.axial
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


# ---------------------------------------------------------------------------
# The contact law (module docstring); one implementation, used by every stepper


@njit(cache=True, inline="always")
def _normal_force(r, v, contact, i, up):
    """(p, p', N) of node i: penetration m, its rate m/s, normal force N (>= 0)."""
    p = contact.height + contact.radius[i] - r[i, up]
    if p <= 0.0:
        return p, 0.0, 0.0
    rate = -v[i, up]
    normal = p * (contact.stiffness + contact.damping * rate)
    return p, rate, normal if normal > 0.0 else 0.0


@njit(cache=True, inline="always")
def _trial_force(r, v, contact, cstate, i):
    """The tangential trial force T = -k_t (r_t - a_t) - d_t v_t of node i: (tx, ty) N
    (ty = 0 in 2-D)."""
    up = r.shape[1] - 1
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    tx = -kt * (r[i, 0] - cstate[i, 0]) - dt_ * v[i, 0]
    ty = 0.0
    if up == 2:
        ty = -kt * (r[i, 1] - cstate[i, 1]) - dt_ * v[i, 1]
    return tx, ty


@njit(cache=True)
def add_contact_forces(r, v, contact, cstate, out):
    """Add the ground's node forces (n, dim) N at (r, v) with contact state ``cstate``
    (n, dim + 1) into ``out``."""
    n, dim = r.shape
    up = dim - 1
    for i in range(n):
        p, rate, normal = _normal_force(r, v, contact, i, up)
        if normal <= 0.0:
            continue
        out[i, up] += normal
        stuck = cstate[i, dim] > 0.5
        mu = contact.static_friction if stuck else contact.kinetic_friction
        cap = mu * normal
        tx, ty = _trial_force(r, v, contact, cstate, i)
        size = np.sqrt(tx * tx + ty * ty)
        if size > cap:
            scale = cap / size
            tx *= scale
            ty *= scale
        out[i, 0] += tx
        if up == 2:
            out[i, 1] += ty


@njit(cache=True)
def contact_forces(
    r: np.ndarray, v: np.ndarray, contact: ContactLaw, cstate: np.ndarray
) -> np.ndarray:
    """(n, dim) ground forces on the nodes in N (normal along the last axis)."""
    out = np.zeros(r.shape)
    if contact is not None:
        add_contact_forces(r, v, contact, cstate, out)
    return out


@njit(cache=True)
def contact_state_at(r: np.ndarray, contact: ContactLaw, cstate: np.ndarray) -> None:
    """The fresh contact state of positions r (n, dim) into cstate (n, dim + 1): every
    anchor at its node, the touching nodes (penetration > 0) stuck, the others free."""
    n, dim = r.shape
    up = dim - 1
    for i in range(n):
        for a in range(dim + 1):
            cstate[i, a] = 0.0
        for a in range(up):
            cstate[i, a] = r[i, a]
        if contact.height + contact.radius[i] - r[i, up] > 0.0:
            cstate[i, dim] = 1.0


@njit(cache=True)
def update_contact_state(
    r: np.ndarray, v: np.ndarray, contact: ContactLaw, cstate: np.ndarray
) -> None:
    """The end-of-step update of the anchors and stuck flags (module docstring), in place."""
    n, dim = r.shape
    up = dim - 1
    for i in range(n):
        p, rate, normal = _normal_force(r, v, contact, i, up)
        if p <= 0.0:
            for a in range(up):
                cstate[i, a] = r[i, a]
            cstate[i, dim] = 0.0
            continue
        tx, ty = _trial_force(r, v, contact, cstate, i)
        size = np.sqrt(tx * tx + ty * ty)
        stuck = cstate[i, dim] > 0.5
        if stuck:
            stuck = size <= contact.static_friction * normal
        else:
            stuck = size <= contact.kinetic_friction * normal
        if stuck:
            cstate[i, dim] = 1.0
            continue
        cstate[i, dim] = 0.0
        kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
        scale = contact.kinetic_friction * normal / size
        cstate[i, 0] = r[i, 0] + (scale * tx + dt_ * v[i, 0]) / kt
        if up == 2:
            cstate[i, 1] = r[i, 1] + (scale * ty + dt_ * v[i, 1]) / kt


@njit(cache=True)
def _contact_tangent_forcing(r, v, dr, dv, contact, cstate, ta, inv_mass, out):
    """Add the contact part of da/dr dr + da/dv dv + da/d anchor ta to out (n*dim, c):
    the exact derivative of :func:`add_contact_forces` / m with the flags held."""
    n, dim = r.shape
    up = dim - 1
    cols = dr.shape[1]
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    for i in range(n):
        p, rate, normal = _normal_force(r, v, contact, i, up)
        if normal <= 0.0:
            continue
        w = inv_mass[i]
        stuck = cstate[i, dim] > 0.5
        mu = contact.static_friction if stuck else contact.kinetic_friction
        cap = mu * normal
        tx, ty = _trial_force(r, v, contact, cstate, i)
        size = np.sqrt(tx * tx + ty * ty)
        row = i * dim
        dn_dp = contact.stiffness + contact.damping * rate
        dn_drate = contact.damping * p
        for c in range(cols):
            d_normal = -dn_dp * dr[row + up, c] - dn_drate * dv[row + up, c]
            out[row + up, c] += w * d_normal
            dtx = -kt * (dr[row, c] - ta[row, c]) - dt_ * dv[row, c]
            dty = 0.0
            if up == 2:
                dty = -kt * (dr[row + 1, c] - ta[row + 1, c]) - dt_ * dv[row + 1, c]
            if size > cap:
                ux, uy = tx / size, ty / size
                along = ux * dtx + uy * dty
                ratio = cap / size
                dtx = mu * d_normal * ux + ratio * (dtx - ux * along)
                dty = mu * d_normal * uy + ratio * (dty - uy * along)
            out[row, c] += w * dtx
            if up == 2:
                out[row + 1, c] += w * dty


@njit(cache=True)
def _update_contact_tangents(r, v, tr, tv, contact, cstate, ta):
    """Anchor tangents ta (n*dim, c) through :func:`update_contact_state`; call it just
    before that update (it reads the old anchors and flags)."""
    n, dim = r.shape
    up = dim - 1
    cols = tr.shape[1]
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    mu_s, mu_k = contact.static_friction, contact.kinetic_friction
    for i in range(n):
        row = i * dim
        p, rate, normal = _normal_force(r, v, contact, i, up)
        if p <= 0.0:
            for a in range(up):
                for c in range(cols):
                    ta[row + a, c] = tr[row + a, c]
            continue
        tx, ty = _trial_force(r, v, contact, cstate, i)
        size = np.sqrt(tx * tx + ty * ty)
        stuck = cstate[i, dim] > 0.5
        stuck = size <= (mu_s if stuck else mu_k) * normal
        if stuck:
            continue  # the anchor stays: so does its tangent
        clipped = normal > 0.0
        dn_dp = contact.stiffness + contact.damping * rate
        dn_drate = contact.damping * p
        ux, uy = tx / size, ty / size
        for c in range(cols):
            d_normal = 0.0
            if clipped:
                d_normal = -dn_dp * tr[row + up, c] - dn_drate * tv[row + up, c]
            dtx = -kt * (tr[row, c] - ta[row, c]) - dt_ * tv[row, c]
            dty = 0.0
            if up == 2:
                dty = -kt * (tr[row + 1, c] - ta[row + 1, c]) - dt_ * tv[row + 1, c]
            along = ux * dtx + uy * dty
            ratio = mu_k * normal / size
            fx = mu_k * d_normal * ux + ratio * (dtx - ux * along)
            fy = mu_k * d_normal * uy + ratio * (dty - uy * along)
            ta[row, c] = tr[row, c] + (fx + dt_ * tv[row, c]) / kt
            if up == 2:
                ta[row + 1, c] = tr[row + 1, c] + (fy + dt_ * tv[row + 1, c]) / kt


def contact_acceleration_jacobians(
    r: np.ndarray,
    v: np.ndarray,
    contact: ContactLaw,
    cstate: np.ndarray,
    inv_mass: np.ndarray,
    fresh: bool,
) -> tuple[np.ndarray, np.ndarray]:
    """(d a / d r, d a / d v), each (n*dim, n*dim) (node-major rows and columns), 1/s^2
    and 1/s: the ground's part of the node accelerations at (r, v) with the contact state
    ``cstate`` and its flags held (:func:`_contact_tangent_forcing`, the derivative the
    steppers use). ``fresh``: the anchors are the fresh ones of r (they move with r, as
    :func:`contact_state_at` gives them), else held data."""
    n, dim = r.shape
    size = n * dim
    eye = np.eye(size)
    zero = np.zeros((size, size))
    anchors = np.zeros((size, size))
    if fresh:
        tangential = np.arange(size) % dim != dim - 1
        anchors[tangential] = eye[tangential]
    d_r = np.zeros((size, size))
    d_v = np.zeros((size, size))
    r = np.ascontiguousarray(r, dtype=np.float64)
    v = np.ascontiguousarray(v, dtype=np.float64)
    _contact_tangent_forcing(r, v, eye, zero, contact, cstate, anchors, inv_mass, d_r)
    _contact_tangent_forcing(r, v, zero, eye, contact, cstate, zero, inv_mass, d_v)
    return d_r, d_v


@njit(cache=True, inline="always")
def accelerations(
    r: np.ndarray,
    v: np.ndarray,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
    out: np.ndarray,
) -> None:
    """Node accelerations (n, dim) in m/s^2 into ``out``:
    H^-1 (D^T f + external + ground) + gravity.

    r (n, dim) m, v (n, dim) m/s, rest (m,) m, inv_mass (n,) 1/kg, external (n, dim) N,
    gravity (dim,) m/s^2, contact state cstate (n, dim + 1) (module docstring).
    """
    node_forces(r, v, law, rest, out)
    if contact is not None:
        add_contact_forces(r, v, contact, cstate, out)
    n, dim = r.shape
    for i in range(n):
        for a in range(dim):
            out[i, a] = (out[i, a] + external[i, a]) * inv_mass[i] + gravity[a]


@njit(cache=True)
def member_jacobians(
    delta: np.ndarray, delta_dot: np.ndarray, law: MemberLaw, rest: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-member Jacobians of the force law at member vectors delta (m, dim) m, rates
    delta_dot (m, dim) m/s and rest lengths rest (m,) m.

    Returns (J_delta (m, dim, dim) N/m, J_rate (m, dim, dim) N s/m, J_rest (m, dim) N/m):
    df/d delta, df/d delta_dot and df/d rho. Slack cables give zeros.

        df/d delta (spring) = -mu [(1 - rho/L) I + (rho/L) u u^T]
        df/d delta (axial damping) = -gamma/L [u dv^T (I - u u^T) + (u.dv) (I - u u^T)]
        df/d delta_dot = -gamma I (vector) or -gamma u u^T (axial);  df/d rho = mu u
    """
    m, dim = delta.shape
    jd = np.empty((m, dim, dim))
    jv = np.empty((m, dim, dim))
    jr = np.empty((m, dim))
    member_jacobians_into(delta, delta_dot, law, rest, jd, jv, jr)
    return jd, jv, jr


@njit(cache=True)
def member_jacobians_into(
    delta: np.ndarray,
    delta_dot: np.ndarray,
    law: MemberLaw,
    rest: np.ndarray,
    jd: np.ndarray,
    jv: np.ndarray,
    jr: np.ndarray,
) -> None:
    """:func:`member_jacobians` written into jd, jv (m, dim, dim) and jr (m, dim)."""
    stiffness, damping, one_sided, axial = law.stiffness, law.damping, law.one_sided, law.axial
    m, dim = delta.shape
    jd[:, :, :] = 0.0
    jv[:, :, :] = 0.0
    jr[:, :] = 0.0
    u = np.empty(dim)
    for k in range(m):
        # the sum of squares in index order from 0.0, as np.sum(delta[k] ** 2) adds it
        # (same bits), without that expression's temporary array
        length2 = 0.0
        for a in range(dim):
            length2 += delta[k, a] * delta[k, a]
        length = np.sqrt(length2)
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
# Integrators, written once for x' = y, y' = a(x, y) on 2-D arrays of one shape: the
# state (r, v) (n, dim) and its tangents (d r / d p, d v / d p) (n*dim, c) alike.


@njit(cache=True, inline="always")
def _stage_point(x, y, h, dx, dy, x_out, y_out):
    """An RK4 stage's argument: x_out = x + h dx, y_out = y + h dy (2-D arrays)."""
    rows, cols = x.shape
    for i in range(rows):
        for a in range(cols):
            x_out[i, a] = x[i, a] + h * dx[i, a]
            y_out[i, a] = y[i, a] + h * dy[i, a]


@njit(cache=True, inline="always")
def _rk4_combine(x, y, dt, y2, y3, y4, a1, a2, a3, a4):
    """The RK4 update in place from the stage velocities y2..y4 and accelerations a1..a4:
    x += dt/6 (y + 2 y2 + 2 y3 + y4), y += dt/6 (a1 + 2 a2 + 2 a3 + a4)."""
    sixth = dt / 6.0
    rows, cols = x.shape
    for i in range(rows):
        for a in range(cols):
            x[i, a] += sixth * (y[i, a] + 2.0 * y2[i, a] + 2.0 * y3[i, a] + y4[i, a])
            y[i, a] += sixth * (a1[i, a] + 2.0 * a2[i, a] + 2.0 * a3[i, a] + a4[i, a])


@njit(cache=True, inline="always")
def _euler_update(x, y, dt, acc):
    """Symplectic (semi-implicit) Euler in place: y += dt acc, then x += dt y (new y)."""
    rows, cols = x.shape
    for i in range(rows):
        for a in range(cols):
            y[i, a] += dt * acc[i, a]
            x[i, a] += dt * y[i, a]


@njit(cache=True, inline="always")
def _rk4_stage(
    r, v, h, dr, dv, law, rest, inv_mass, external, gravity, contact, cstate, r_out, v_out, acc
):
    """One RK4 stage of the state: (r_out, v_out) = (r + h dr, v + h dv) and its
    accelerations into ``acc`` (all (n, dim))."""
    _stage_point(r, v, h, dr, dv, r_out, v_out)
    accelerations(r_out, v_out, law, rest, inv_mass, external, gravity, contact, cstate, acc)


@njit(cache=True)
def step(
    r: np.ndarray,
    v: np.ndarray,
    dt: float,
    method: int,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
    work: np.ndarray,
) -> None:
    """Advance (r, v) (n, dim) in place by one step of ``dt`` s with ``method``.

    ``work`` is an (8, n, dim) scratch array. Rest lengths rest (m,) m, external forces
    (n, dim) N and the contact state cstate (n, dim + 1) are held constant over the step;
    then cstate is updated in place (:func:`update_contact_state`). Four force
    evaluations per RK4 step, one per symplectic Euler step.
    """
    if method == SYMPLECTIC_EULER:
        acc = work[0]
        accelerations(r, v, law, rest, inv_mass, external, gravity, contact, cstate, acc)
        _euler_update(r, v, dt, acc)
    else:
        k1, k2, k3, k4 = work[0], work[1], work[2], work[3]
        rt, vt, v2, v3 = work[4], work[5], work[6], work[7]
        half = 0.5 * dt
        g, c, s = gravity, contact, cstate
        accelerations(r, v, law, rest, inv_mass, external, g, c, s, k1)
        _rk4_stage(r, v, half, v, k1, law, rest, inv_mass, external, g, c, s, rt, v2, k2)
        _rk4_stage(r, v, half, v2, k2, law, rest, inv_mass, external, g, c, s, rt, v3, k3)
        _rk4_stage(r, v, dt, v3, k3, law, rest, inv_mass, external, g, c, s, rt, vt, k4)
        _rk4_combine(r, v, dt, v2, v3, vt, k1, k2, k3, k4)
    if contact is not None:
        update_contact_state(r, v, contact, cstate)


@njit(cache=True)
def integrate(
    r0: np.ndarray,
    v0: np.ndarray,
    n_steps: int,
    dt: float,
    method: int,
    law: MemberLaw,
    rest0: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
    actuated: np.ndarray,
    controls: np.ndarray,
    record_every: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrate one system for ``n_steps`` steps of ``dt`` s; return (r_hist, v_hist).

    rest0 (m,) m are the rest lengths at u = 0; controls (rows, k) are rest-length changes
    (m) of the ``actuated`` members (k,) int64; step s uses row min(s, rows - 1), so one
    row means a constant control. States are recorded at step 0 and every
    ``record_every`` steps: r_hist, v_hist (n_steps // record_every + 1, n, dim). The
    contact state cstate (n, dim + 1) is advanced in place (it ends as the last step's).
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
        step(r, v, dt, method, law, rest, inv_mass, external, gravity, contact, cstate, work)
        if (s + 1) % record_every == 0:
            idx = (s + 1) // record_every
            r_hist[idx] = r
            v_hist[idx] = v
    return r_hist, v_hist


@njit(cache=True)
def step_batch(
    r: np.ndarray,
    v: np.ndarray,
    n_substeps: int,
    dt: float,
    method: int,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
) -> None:
    """Advance B systems in place by ``n_substeps`` steps of ``dt`` s each.

    r, v (B, n, dim); rest (B, m) per-copy rest lengths in m; external (B, n_substeps,
    n, dim) node forces in N held over each substep (process noise, pushes); cstate
    (B, n, dim + 1) per-copy contact states, updated in place. Callers go through
    :meth:`TensegrityModel.step_batch`, which builds ``rest`` from controls.
    """
    batch, n, dim = r.shape
    work = np.empty((8, n, dim))
    for b in range(batch):
        for s in range(n_substeps):
            step(
                r[b], v[b], dt, method, law, rest[b], inv_mass, external[b, s], gravity,
                contact, cstate[b], work,
            )  # fmt: skip


@njit(cache=True, parallel=True)
def step_batch_parallel(
    r: np.ndarray,
    v: np.ndarray,
    n_substeps: int,
    dt: float,
    method: int,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
) -> None:
    """:func:`step_batch` with the copies spread over threads (numba prange).

    Each copy runs exactly the same :func:`step` calls, so the numbers do not depend on
    which function or how many threads stepped it. Worth it for B >= ~16.
    """
    batch, n, dim = r.shape
    for b in prange(batch):
        work = np.empty((8, n, dim))
        for s in range(n_substeps):
            step(
                r[b], v[b], dt, method, law, rest[b], inv_mass, external[b, s], gravity,
                contact, cstate[b], work,
            )  # fmt: skip


# ---------------------------------------------------------------------------
# Multi-step drivers for the sampled systems of the estimators (one numba call per
# sample instead of one per physics substep), with and without tangents.


@njit(cache=True)
def step_n(
    r: np.ndarray,
    v: np.ndarray,
    n_steps: int,
    dt: float,
    method: int,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
    work: np.ndarray,
) -> None:
    """``n_steps`` calls of :func:`step` in place (constant rest lengths and forces; the
    contact state cstate (n, dim + 1) advances with them)."""
    for _ in range(n_steps):
        step(r, v, dt, method, law, rest, inv_mass, external, gravity, contact, cstate, work)


@njit(cache=True)
def _tangent_forcing(r, v, dr, dv, n_param, law, rest, inv_mass, actuated, scratch, out):
    """out (n*dim, c) = da/dr dr + da/dv dv (+ da/du on the control columns), member by member.

    From :func:`member_jacobians`: f acts +f on node j and -f on node i, delta = r_j - r_i,
    so each member adds H^-1 D^T (J d delta); ``scratch`` holds the work arrays
    (delta, rate, jd, jv, jr, ddr, ddv, force) that step_tangent_n allocates once.
    """
    pi, pj = law.pi, law.pj
    n, dim = r.shape
    m = pi.shape[0]
    cols = dr.shape[1]
    delta, rate, jd, jvel, jrest, ddr, ddv, force = scratch
    for k in range(m):
        for a in range(dim):
            delta[k, a] = r[pj[k], a] - r[pi[k], a]
            rate[k, a] = v[pj[k], a] - v[pi[k], a]
    member_jacobians_into(delta, rate, law, rest, jd, jvel, jrest)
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
    r: np.ndarray,
    v: np.ndarray,
    tr: np.ndarray,
    tv: np.ndarray,
    n_steps: int,
    n_param: int,
    dt: float,
    method: int,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
    ta: np.ndarray,
    actuated: np.ndarray,
    work: np.ndarray,
) -> None:
    """``n_steps`` steps of :func:`step` in place that also carry tangents.

    tr, tv (n*dim, c) are d r / d p and d v / d p (node-major rows) for c parameters p:
    the first ``n_param`` columns are state directions (no direct forcing), the last
    k = len(actuated) columns the controls u, whose da/du forcing is added. This is the
    exact derivative of the discrete RK4 (or symplectic Euler) map (RK4 on the
    variational equation), with the member Jacobians applied member by member.

    With ground, ``ta`` (n*dim, c) carries the tangents of the contact anchors (rows of
    the tangential axes; zeros when the anchors at the start are held data) and is
    updated with cstate at each step end; the stuck/slip flags and the contact set are
    held within a step, so the tangents are exact away from the switching surfaces.

    The state stages are computed once and serve both the tangents and the state update,
    with the arithmetic of :func:`step` (same bits): per RK4 step, four force and four
    Jacobian evaluations. ``work`` is an (8, n, dim) scratch array.
    """
    n, dim = r.shape
    size = n * dim
    cols = tr.shape[1]
    m = law.pi.shape[0]
    # delta, rate; member Jacobians; tangents of delta, delta_dot and of a member force
    # (three allocations, viewed as the eight arrays of _tangent_forcing)
    per_member = np.empty((3, m, dim))
    jacobians = np.empty((2, m, dim, dim))
    per_force = np.empty((3, dim, cols))
    scratch = (
        per_member[0], per_member[1], jacobians[0], jacobians[1], per_member[2],
        per_force[0], per_force[1], per_force[2],
    )  # fmt: skip
    # tangent stages: forcing t1..t4, stage position tangent, stage velocity tangents
    stages = np.empty((8, size, cols))
    t1, t2, t3, t4 = stages[0], stages[1], stages[2], stages[3]
    dr, dv2, dv3, dv4 = stages[4], stages[5], stages[6], stages[7]
    k1, k2, k3, k4 = work[0], work[1], work[2], work[3]
    rt, vt, v2, v3 = work[4], work[5], work[6], work[7]
    half = 0.5 * dt
    g, cl, cs = gravity, contact, cstate
    for _ in range(n_steps):
        if method == SYMPLECTIC_EULER:
            _tangent_forcing(r, v, tr, tv, n_param, law, rest, inv_mass, actuated, scratch, t1)
            if contact is not None:
                _contact_tangent_forcing(r, v, tr, tv, cl, cs, ta, inv_mass, t1)
            _euler_update(tr, tv, dt, t1)
            accelerations(r, v, law, rest, inv_mass, external, g, cl, cs, k1)
            _euler_update(r, v, dt, k1)
        else:
            # stage 1 at (r, v); tangents (tr, tv)
            accelerations(r, v, law, rest, inv_mass, external, g, cl, cs, k1)
            _tangent_forcing(r, v, tr, tv, n_param, law, rest, inv_mass, actuated, scratch, t1)
            if contact is not None:
                _contact_tangent_forcing(r, v, tr, tv, cl, cs, ta, inv_mass, t1)
            # stage 2 at (r + h/2 v, v + h/2 k1); tangents (tr + h/2 tv, tv + h/2 t1)
            _rk4_stage(r, v, half, v, k1, law, rest, inv_mass, external, g, cl, cs, rt, v2, k2)
            _stage_point(tr, tv, half, tv, t1, dr, dv2)
            _tangent_forcing(rt, v2, dr, dv2, n_param, law, rest, inv_mass, actuated, scratch, t2)
            if contact is not None:
                _contact_tangent_forcing(rt, v2, dr, dv2, cl, cs, ta, inv_mass, t2)
            # stage 3 at (r + h/2 v2, v + h/2 k2); tangents (tr + h/2 dv2, tv + h/2 t2)
            _rk4_stage(r, v, half, v2, k2, law, rest, inv_mass, external, g, cl, cs, rt, v3, k3)
            _stage_point(tr, tv, half, dv2, t2, dr, dv3)
            _tangent_forcing(rt, v3, dr, dv3, n_param, law, rest, inv_mass, actuated, scratch, t3)
            if contact is not None:
                _contact_tangent_forcing(rt, v3, dr, dv3, cl, cs, ta, inv_mass, t3)
            # stage 4 at (r + h v3, v + h k3); tangents (tr + h dv3, tv + h t3)
            _rk4_stage(r, v, dt, v3, k3, law, rest, inv_mass, external, g, cl, cs, rt, vt, k4)
            _stage_point(tr, tv, dt, dv3, t3, dr, dv4)
            _tangent_forcing(rt, vt, dr, dv4, n_param, law, rest, inv_mass, actuated, scratch, t4)
            if contact is not None:
                _contact_tangent_forcing(rt, vt, dr, dv4, cl, cs, ta, inv_mass, t4)
            _rk4_combine(tr, tv, dt, dv2, dv3, dv4, t1, t2, t3, t4)
            _rk4_combine(r, v, dt, v2, v3, vt, k1, k2, k3, k4)
        if contact is not None:
            _update_contact_tangents(r, v, tr, tv, cl, cs, ta)
            update_contact_state(r, v, cl, cs)


# ---------------------------------------------------------------------------
# Fused sampled step for the EKF: state in, (next state, exact Jacobian) out, in one
# compiled call. The linear maps between the estimator's state x and node positions are
# passed in.


@njit(cache=True)
def sampled_step_jacobian(
    x: np.ndarray,
    u: np.ndarray,
    rv_from_x: np.ndarray,
    x_from_rv: np.ndarray,
    n_steps: int,
    dt: float,
    method: int,
    law: MemberLaw,
    rest: np.ndarray,
    inv_mass: np.ndarray,
    external: np.ndarray,
    gravity: np.ndarray,
    contact: ContactLaw | None,
    cstate: np.ndarray,
    anchors_follow: bool,
    actuated: np.ndarray,
    work: np.ndarray,
    x_next: np.ndarray,
    F: np.ndarray,
) -> int:
    """x_next = f(x, u) and F = df/dx of ``n_steps`` steps of ``dt`` s with
    rest[actuated] += u held.

    x (d,), u (k,) m; the state maps: rv_from_x (2 n*dim, d) takes x to the stacked
    node-major flat [r (m); v (m/s)] (and seeds the tangents d r / d x, d v / d x),
    x_from_rv (d, 2 n*dim) takes [r; v] back to x; rest (m,) m are the rest lengths at
    u = 0. The contact state cstate (n, dim + 1) is the start's and is not changed (the
    steps run on a copy): held data that F does not differentiate, or with
    ``anchors_follow`` a function of x (:func:`contact_state_at`: anchors at the nodes'
    start positions, touching nodes stuck), differentiated with them. Writes x_next (d,)
    and F (d, d) and returns -1; returns the index c of the first control that leaves
    its member a rest length <= 0 (writing nothing) instead.
    """
    n, dim = work.shape[1], work.shape[2]
    size = n * dim
    d = x.shape[0]
    state = np.empty((2, n, dim))  # r, v; flat, the stacked [r; v]
    r = state[0]
    v = state[1]
    for s in range(size):
        acc_r = 0.0
        acc_v = 0.0
        for c in range(d):
            acc_r += rv_from_x[s, c] * x[c]
            acc_v += rv_from_x[size + s, c] * x[c]
        r[s // dim, s % dim] = acc_r
        v[s // dim, s % dim] = acc_v
    held = rest.copy()
    for c in range(actuated.shape[0]):
        held[actuated[c]] += u[c]
        if not held[actuated[c]] > 0.0:
            return c
    tangents = rv_from_x.copy()  # [d r / d x; d v / d x], stacked for one product
    tr = tangents[:size]
    tv = tangents[size:]
    no_controls = np.empty(0, dtype=actuated.dtype)  # tangents of x only: no du columns
    local_state = cstate.copy()
    ta = np.zeros((size, d))
    if contact is not None:
        if anchors_follow:
            contact_state_at(r, contact, local_state)
            up = dim - 1
            for i in range(n):
                for a in range(up):
                    for c in range(d):
                        ta[i * dim + a, c] = tr[i * dim + a, c]
    step_tangent_n(
        r, v, tr, tv, n_steps, d, dt, method, law, held, inv_mass, external, gravity,
        contact, local_state, ta, no_controls, work,
    )  # fmt: skip
    F[:, :] = np.dot(x_from_rv, tangents)
    x_next[:] = np.dot(x_from_rv, state.reshape(2 * size))
    return -1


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
