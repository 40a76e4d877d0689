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

**Lane layout.** The step, its tangents and the contact law are written once, for L
systems side by side with the copy index last: r, v (n, dim, L), rest (m, L), cstate
(n, dim + 1, L), tangents (n*dim, c, L) (:func:`step_lanes`, :func:`step_tangent_lanes`,
:func:`sampled_steps_jacobians_lanes`). The loops over lanes are innermost, so LLVM runs
them in SIMD registers; every lane gets the operations of a lone system in the same
order (no fused multiply-add, no reassociation: no fastmath), so a copy's bits do not
depend on L or on its place among the lanes. One system is one lane: :func:`step`,
:func:`step_tangent_n`, :func:`sampled_step_jacobian` and :func:`accelerations` pass
their (n, dim) arrays as (n, dim, 1) views (C-contiguous arrays required). The batched
steppers transpose groups of :data:`LANES` copies into this layout and back. The
functions use ``error_model="numpy"`` (a division by zero gives inf instead of raising;
every such value is masked, e.g. the direction of a member of zero length), which lets
the lane loops vectorise.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import literally, njit, prange

from estimators._numba_cache import declare_source_dependencies

from . import philox
from .philox import FORCES, scaled_normals_rows

# the parallel stepper compiles in philox's draws: its cache entries depend on that file
declare_source_dependencies(__file__, philox.__file__)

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


@njit(cache=True, error_model="numpy")
def _member_force(dx, dy, dz, vx, vy, vz, mu, rho, gamma, cable, axial):
    """(f_x, f_y, f_z) N, the force on the j end of one member (the member law, its one
    implementation): member vector (dx, dy, dz) m, its rate (vx, vy, vz) m/s (dz = vz = 0
    in 2-D), stiffness mu N/m, rest length rho m, damping gamma N s/m; zero when a cable
    (``cable``) is slack or the nodes coincide (no direction). Scalars, so that the lane
    loops that call it run in SIMD registers. A plain compiled function, which LLVM
    inlines into its callers (same machine code as numba's ``inline="always"``, which
    re-types every inlined copy: the kernel's first compilation took minutes with it)."""
    length = np.sqrt(dx * dx + dy * dy + dz * dz)
    stretch = length - rho
    inv = 1.0 / length
    ux, uy, uz = dx * inv, dy * inv, dz * inv
    if axial:
        scale = -mu * stretch - gamma * (ux * vx + uy * vy + uz * vz)
        fx, fy, fz = scale * ux, scale * uy, scale * uz
    else:
        spring = -mu * stretch
        fx = spring * ux - gamma * vx
        fy = spring * uy - gamma * vy
        fz = spring * uz - gamma * vz
    slack = (cable & (stretch <= 0.0)) | (length == 0.0)
    return (0.0 if slack else fx), (0.0 if slack else fy), (0.0 if slack else fz)


@njit(cache=True, error_model="numpy")
def member_forces(
    delta: np.ndarray, delta_dot: np.ndarray, law: MemberLaw, rest: np.ndarray
) -> np.ndarray:
    """(m, dim) member forces f in N (on the j ends) from member vectors delta (m, dim) m,
    their rates delta_dot (m, dim) m/s and rest lengths rest (m,) m.

    Only the law's stiffness, damping, one_sided and axial are used (delta is given).
    """
    m, dim = delta.shape
    out = np.zeros((m, dim))
    three = dim == 3
    for k in range(m):
        dz = delta[k, 2] if three else 0.0
        vz = delta_dot[k, 2] if three else 0.0
        fx, fy, fz = _member_force(
            delta[k, 0], delta[k, 1], dz, delta_dot[k, 0], delta_dot[k, 1], vz,
            law.stiffness[k], rest[k], law.damping[k], law.one_sided[k], law.axial,
        )  # fmt: skip
        out[k, 0] = fx
        out[k, 1] = fy
        if three:
            out[k, 2] = fz
    return out


@njit(cache=True)
def rest_lengths_batch(rest_length, actuated, u, out):
    """out (B, m) m = rest_length (m,) on every row, plus u[b, c] on member actuated[c]
    (u (B, k) m, actuated (k,) int, distinct): the rest lengths of B copies under their
    rest-length changes, one addition per actuated entry."""
    for b in range(out.shape[0]):
        for j in range(rest_length.shape[0]):
            out[b, j] = rest_length[j]
        for c in range(actuated.shape[0]):
            out[b, actuated[c]] = rest_length[actuated[c]] + u[b, c]


@njit(cache=True)
def weighted_node_sums(r, weights, out):
    """out[b, a] = sum_i weights[i] r[b, i, a], the nodes added in order from 0, for r
    (B, n, dim) and weights (n,): with the mass fractions, the centre of mass of each
    copy (``model.centre_of_mass``)."""
    batch, n, dim = r.shape
    for b in range(batch):
        for a in range(dim):
            total = 0.0
            for i in range(n):
                total += weights[i] * r[b, i, a]
            out[b, a] = total


@njit(cache=True)
def member_lengths_batch(r, ends_i, ends_j, out):
    """out[b, k] = |r[b, ends_j[k]] - r[b, ends_i[k]]| for r (B, n, dim) m, ends (p,) int,
    out (B, p) m: the squares summed over the axes in order, as ``np.linalg.norm`` does
    (the same numbers; a compiled loop instead of a gather and a reduction)."""
    batch, _, dim = r.shape
    for b in range(batch):
        for k in range(ends_i.shape[0]):
            total = 0.0
            for a in range(dim):
                d = r[b, ends_j[k], a] - r[b, ends_i[k], a]
                total += d * d
            out[b, k] = np.sqrt(total)


@njit(cache=True, inline="always", error_model="numpy")
def _node_forces_lanes(r, v, law, rest, out, lanes, force):
    """Net elastic node forces D^T f of L systems side by side, into ``out`` (n, dim, L)
    N, overwriting it: r, v, out (n, dim, L) (copy b in lane b), rest (m, L); ``lanes``
    = L (passed, not read from the shape, so that a caller compiled for a fixed L gives
    LLVM a constant trip count: see :func:`_step_lanes_fixed`); ``force`` a (3, L)
    scratch array (one member's force on its j end, per lane), allocated by the caller
    once per step rather than here on every force evaluation.

    The member law is :func:`_member_force` (scalars, inlined); this is the hot loop of
    every simulation, with the copies innermost so that the lane loop runs in SIMD
    registers: a slack member's force is computed and then replaced by zero (adding +0.0
    leaves every sum's bits as skipping it would). A lone system (L = 1 known when
    compiling) adds each member's force to its two nodes at once, scalars in registers,
    without the scratch: the same additions in the same order, so the same bits.
    """
    pi, pj = law.pi, law.pj
    stiffness, damping = law.stiffness, law.damping
    one_sided, axial = law.one_sided, law.axial
    n, dim = r.shape[0], r.shape[1]
    for i in range(n):
        for a in range(dim):
            for b in range(lanes):
                out[i, a, b] = 0.0
    three = dim == 3
    a2 = 2 if three else 1  # the z rows (read only in 3-D)
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        mu = stiffness[k]
        gamma = damping[k]
        cable = one_sided[k]
        if lanes == 1:  # a lone system (a constant when compiled for one lane): scalars
            fx, fy, fz = _lane_member_force(
                r, v, i, j, 0, three, a2, mu, rest[k, 0], gamma, cable, axial
            )  # fmt: skip
            out[j, 0, 0] += fx
            out[i, 0, 0] -= fx
            out[j, 1, 0] += fy
            out[i, 1, 0] -= fy
            if three:
                out[j, 2, 0] += fz
                out[i, 2, 0] -= fz
            continue
        for b in range(lanes):
            fx, fy, fz = _lane_member_force(
                r, v, i, j, b, three, a2, mu, rest[k, b], gamma, cable, axial
            )  # fmt: skip
            force[0, b] = fx
            force[1, b] = fy
            force[2, b] = fz
        for a in range(dim):  # f on node j, -f on node i; rows as views: these vectorise
            fa = force[a]
            oj = out[j, a]
            for b in range(lanes):
                oj[b] += fa[b]
            oi = out[i, a]
            for b in range(lanes):
                oi[b] -= fa[b]


@njit(cache=True, error_model="numpy")
def _lane_member_force(r, v, i, j, b, three, a2, mu, rho, gamma, cable, axial):
    """:func:`_member_force` of member (i, j) in lane b of r, v (n, dim, L) (``a2`` the z
    row, read only when ``three``)."""
    dx = r[j, 0, b] - r[i, 0, b]
    dy = r[j, 1, b] - r[i, 1, b]
    dz = r[j, a2, b] - r[i, a2, b] if three else 0.0
    vx = v[j, 0, b] - v[i, 0, b]
    vy = v[j, 1, b] - v[i, 1, b]
    vz = v[j, a2, b] - v[i, a2, b] if three else 0.0
    return _member_force(dx, dy, dz, vx, vy, vz, mu, rho, gamma, cable, axial)


# ---------------------------------------------------------------------------
# The contact law (module docstring); one implementation, used by every stepper. Like
# the member law it works on L systems side by side (arrays (n, dim, L), cstate
# (n, dim + 1, L)); one system is L = 1.


@njit(cache=True, inline="always", error_model="numpy")
def _normal_force(r, v, contact, i, up, b):
    """(p, p', N) of node i of lane b: penetration m, its rate m/s, normal force N (>= 0)."""
    p = contact.height + contact.radius[i] - r[i, up, b]
    if p <= 0.0:
        return p, 0.0, 0.0
    rate = -v[i, up, b]
    normal = p * (contact.stiffness + contact.damping * rate)
    return p, rate, normal if normal > 0.0 else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _trial_force(r, v, contact, cstate, i, b):
    """The tangential trial force T = -k_t (r_t - a_t) - d_t v_t of node i of lane b:
    (tx, ty) N (ty = 0 in 2-D)."""
    up = r.shape[1] - 1
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    tx = -kt * (r[i, 0, b] - cstate[i, 0, b]) - dt_ * v[i, 0, b]
    ty = 0.0
    if up == 2:
        ty = -kt * (r[i, 1, b] - cstate[i, 1, b]) - dt_ * v[i, 1, b]
    return tx, ty


@njit(cache=True, inline="always", error_model="numpy")
def _add_contact_forces_lanes(r, v, contact, cstate, out, lanes):
    """Add the ground's node forces at (r, v) with contact state ``cstate`` into ``out``
    (``lanes`` lanes)."""
    n, dim = r.shape[0], r.shape[1]
    up = dim - 1
    for i in range(n):
        for b in range(lanes):
            p, rate, normal = _normal_force(r, v, contact, i, up, b)
            if normal <= 0.0:
                continue
            out[i, up, b] += normal
            stuck = cstate[i, dim, b] > 0.5
            mu = contact.static_friction if stuck else contact.kinetic_friction
            cap = mu * normal
            tx, ty = _trial_force(r, v, contact, cstate, i, b)
            size = np.sqrt(tx * tx + ty * ty)
            if size > cap:
                scale = cap / size
                tx *= scale
                ty *= scale
            out[i, 0, b] += tx
            if up == 2:
                out[i, 1, b] += ty


@njit(cache=True, error_model="numpy")
def add_contact_forces(r, v, contact, cstate, out):
    """Add the ground's node forces (n, dim) N at (r, v) with contact state ``cstate``
    (n, dim + 1) into ``out``."""
    n, dim = r.shape
    _add_contact_forces_lanes(
        r.reshape((n, dim, 1)), v.reshape((n, dim, 1)), contact,
        cstate.reshape((n, dim + 1, 1)), out.reshape((n, dim, 1)), 1,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def contact_forces(
    r: np.ndarray, v: np.ndarray, contact: ContactLaw, cstate: np.ndarray
) -> np.ndarray:
    """(n, dim) ground forces on the nodes in N (normal along the last axis)."""
    out = np.zeros(r.shape)
    if contact is not None:
        add_contact_forces(r, v, contact, cstate, out)
    return out


@njit(cache=True, inline="always", error_model="numpy")
def _contact_state_at_lanes(r, contact, cstate):
    """:func:`contact_state_at` of L systems: r (n, dim, L), cstate (n, dim + 1, L)."""
    n, dim, lanes = r.shape
    up = dim - 1
    for i in range(n):
        for b in range(lanes):
            for a in range(dim + 1):
                cstate[i, a, b] = 0.0
            for a in range(up):
                cstate[i, a, b] = r[i, a, b]
            if contact.height + contact.radius[i] - r[i, up, b] > 0.0:
                cstate[i, dim, b] = 1.0


@njit(cache=True, error_model="numpy")
def contact_state_at(r: np.ndarray, contact: ContactLaw, cstate: np.ndarray) -> None:
    """The fresh contact state of positions r (n, dim) into cstate (n, dim + 1): every
    anchor at its node, the touching nodes (penetration > 0) stuck, the others free."""
    n, dim = r.shape
    _contact_state_at_lanes(r.reshape((n, dim, 1)), contact, cstate.reshape((n, dim + 1, 1)))


@njit(cache=True, inline="always", error_model="numpy")
def _update_contact_state_lanes(r, v, contact, cstate, lanes):
    """The end-of-step update of the anchors and stuck flags (module docstring), in place
    (``lanes`` lanes)."""
    n, dim = r.shape[0], r.shape[1]
    up = dim - 1
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    for i in range(n):
        for b in range(lanes):
            p, rate, normal = _normal_force(r, v, contact, i, up, b)
            if p <= 0.0:
                for a in range(up):
                    cstate[i, a, b] = r[i, a, b]
                cstate[i, dim, b] = 0.0
                continue
            tx, ty = _trial_force(r, v, contact, cstate, i, b)
            size = np.sqrt(tx * tx + ty * ty)
            stuck = cstate[i, dim, b] > 0.5
            if stuck:
                stuck = size <= contact.static_friction * normal
            else:
                stuck = size <= contact.kinetic_friction * normal
            if stuck:
                cstate[i, dim, b] = 1.0
                continue
            cstate[i, dim, b] = 0.0
            scale = contact.kinetic_friction * normal / size
            cstate[i, 0, b] = r[i, 0, b] + (scale * tx + dt_ * v[i, 0, b]) / kt
            if up == 2:
                cstate[i, 1, b] = r[i, 1, b] + (scale * ty + dt_ * v[i, 1, b]) / kt


@njit(cache=True, error_model="numpy")
def update_contact_state(
    r: np.ndarray, v: np.ndarray, contact: ContactLaw, cstate: np.ndarray
) -> None:
    """The end-of-step update of the anchors and stuck flags (module docstring), in place:
    r, v (n, dim), cstate (n, dim + 1)."""
    n, dim = r.shape
    _update_contact_state_lanes(
        r.reshape((n, dim, 1)), v.reshape((n, dim, 1)), contact, cstate.reshape((n, dim + 1, 1)), 1
    )


@njit(cache=True, error_model="numpy")
def _contact_tangent_forcing(r, v, dr, dv, contact, cstate, ta, inv_mass, out):
    """Add the contact part of da/dr dr + da/dv dv + da/d anchor ta to out (n*dim, c, L):
    the exact derivative of :func:`add_contact_forces` / m with the flags held (lanes:
    r, v (n, dim, L), cstate (n, dim + 1, L), dr, dv, ta (n*dim, c, L))."""
    n, dim, lanes = r.shape
    up = dim - 1
    cols = dr.shape[1]
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    for i in range(n):
        w = inv_mass[i]
        row = i * dim
        for b in range(lanes):
            p, rate, normal = _normal_force(r, v, contact, i, up, b)
            if normal <= 0.0:
                continue
            stuck = cstate[i, dim, b] > 0.5
            mu = contact.static_friction if stuck else contact.kinetic_friction
            cap = mu * normal
            tx, ty = _trial_force(r, v, contact, cstate, i, b)
            size = np.sqrt(tx * tx + ty * ty)
            dn_dp = contact.stiffness + contact.damping * rate
            dn_drate = contact.damping * p
            for c in range(cols):
                d_normal = -dn_dp * dr[row + up, c, b] - dn_drate * dv[row + up, c, b]
                out[row + up, c, b] += w * d_normal
                dtx = -kt * (dr[row, c, b] - ta[row, c, b]) - dt_ * dv[row, c, b]
                dty = 0.0
                if up == 2:
                    dty = -kt * (dr[row + 1, c, b] - ta[row + 1, c, b]) - dt_ * dv[row + 1, c, b]
                if size > cap:
                    ux, uy = tx / size, ty / size
                    along = ux * dtx + uy * dty
                    ratio = cap / size
                    dtx = mu * d_normal * ux + ratio * (dtx - ux * along)
                    dty = mu * d_normal * uy + ratio * (dty - uy * along)
                out[row, c, b] += w * dtx
                if up == 2:
                    out[row + 1, c, b] += w * dty


@njit(cache=True, error_model="numpy")
def _update_contact_tangents(r, v, tr, tv, contact, cstate, ta):
    """Anchor tangents ta (n*dim, c, L) through :func:`update_contact_state`; call it just
    before that update (it reads the old anchors and flags). Lanes as
    :func:`_contact_tangent_forcing`."""
    n, dim, lanes = r.shape
    up = dim - 1
    cols = tr.shape[1]
    kt, dt_ = contact.tangential_stiffness, contact.tangential_damping
    mu_s, mu_k = contact.static_friction, contact.kinetic_friction
    for i in range(n):
        row = i * dim
        for b in range(lanes):
            p, rate, normal = _normal_force(r, v, contact, i, up, b)
            if p <= 0.0:
                for a in range(up):
                    for c in range(cols):
                        ta[row + a, c, b] = tr[row + a, c, b]
                continue
            tx, ty = _trial_force(r, v, contact, cstate, i, b)
            size = np.sqrt(tx * tx + ty * ty)
            stuck = cstate[i, dim, b] > 0.5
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
                    d_normal = -dn_dp * tr[row + up, c, b] - dn_drate * tv[row + up, c, b]
                dtx = -kt * (tr[row, c, b] - ta[row, c, b]) - dt_ * tv[row, c, b]
                dty = 0.0
                if up == 2:
                    dty = -kt * (tr[row + 1, c, b] - ta[row + 1, c, b]) - dt_ * tv[row + 1, c, b]
                along = ux * dtx + uy * dty
                ratio = mu_k * normal / size
                fx = mu_k * d_normal * ux + ratio * (dtx - ux * along)
                fy = mu_k * d_normal * uy + ratio * (dty - uy * along)
                ta[row, c, b] = tr[row, c, b] + (fx + dt_ * tv[row, c, b]) / kt
                if up == 2:
                    ta[row + 1, c, b] = tr[row + 1, c, b] + (fy + dt_ * tv[row + 1, c, b]) / kt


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
    d_r = np.zeros((size, size, 1))  # one lane (the kernel's layout, copies last)
    d_v = np.zeros((size, size, 1))
    r = np.ascontiguousarray(np.asarray(r, dtype=np.float64)[..., None])
    v = np.ascontiguousarray(np.asarray(v, dtype=np.float64)[..., None])
    cstate = np.ascontiguousarray(np.asarray(cstate, dtype=np.float64)[..., None])
    eye, zero, anchors = (np.ascontiguousarray(x[..., None]) for x in (eye, zero, anchors))
    _contact_tangent_forcing(r, v, eye, zero, contact, cstate, anchors, inv_mass, d_r)
    _contact_tangent_forcing(r, v, zero, eye, contact, cstate, zero, inv_mass, d_v)
    return d_r[..., 0], d_v[..., 0]


def contact_anchor_jacobian(
    r: np.ndarray, v: np.ndarray, contact: ContactLaw, cstate: np.ndarray, inv_mass: np.ndarray
) -> np.ndarray:
    """(n*dim, n*(dim - 1)) 1/s^2: d a / d anchor, the ground's part of the node
    accelerations (node-major rows) differentiated with respect to the tangential anchors
    of ``cstate`` (columns node-major over the tangential axes), flags held: +k_t / m on
    a stuck node's own tangential rows while its trial force is within mu N, the
    derivative of the capped force beyond (:func:`_contact_tangent_forcing` with the
    anchors' tangents as the only seeds)."""
    n, dim = r.shape
    size = n * dim
    up = dim - 1
    seeds = np.zeros((size, n * up, 1))
    for i in range(n):
        for a in range(up):
            seeds[i * dim + a, i * up + a, 0] = 1.0
    zero = np.zeros((size, n * up, 1))
    out = np.zeros((size, n * up, 1))
    r = np.ascontiguousarray(np.asarray(r, dtype=np.float64)[..., None])
    v = np.ascontiguousarray(np.asarray(v, dtype=np.float64)[..., None])
    cstate = np.ascontiguousarray(np.asarray(cstate, dtype=np.float64)[..., None])
    _contact_tangent_forcing(r, v, zero, zero, contact, cstate, seeds, inv_mass, out)
    return out[..., 0]


@njit(cache=True, inline="always", error_model="numpy")
def _accelerations_lanes(
    r, v, law, rest, inv_mass, external, gravity, contact, cstate, out, lanes, force
):
    """:func:`accelerations` of L = ``lanes`` systems side by side: r, v, external, out
    (n, dim, L), rest (m, L), cstate (n, dim + 1, L)."""
    _node_forces_lanes(r, v, law, rest, out, lanes, force)
    if contact is not None:
        _add_contact_forces_lanes(r, v, contact, cstate, out, lanes)
    n, dim = r.shape[0], r.shape[1]
    for i in range(n):
        w = inv_mass[i]
        for a in range(dim):
            g = gravity[a]
            for b in range(lanes):
                out[i, a, b] = (out[i, a, b] + external[i, a, b]) * w + g


@njit(cache=True, error_model="numpy")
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
    gravity (dim,) m/s^2, contact state cstate (n, dim + 1) (module docstring); all
    C-contiguous (one system: lane layout with L = 1).
    """
    n, dim = r.shape
    _accelerations_lanes(
        r.reshape((n, dim, 1)), v.reshape((n, dim, 1)), law, rest.reshape((rest.shape[0], 1)),
        inv_mass, external.reshape((n, dim, 1)), gravity, contact,
        cstate.reshape((n, dim + 1, 1)), out.reshape((n, dim, 1)), 1, np.empty((3, 1)),
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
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


@njit(cache=True, error_model="numpy")
def member_jacobians_into(
    delta: np.ndarray,
    delta_dot: np.ndarray,
    law: MemberLaw,
    rest: np.ndarray,
    jd: np.ndarray,
    jv: np.ndarray,
    jr: np.ndarray,
) -> None:
    """:func:`member_jacobians` written into jd, jv (m, dim, dim) and jr (m, dim) (all
    C-contiguous: :func:`_member_jacobians_lanes` with one lane)."""
    m, dim = delta.shape
    _member_jacobians_lanes(
        delta.reshape((m, dim, 1)), delta_dot.reshape((m, dim, 1)), law,
        rest.reshape((m, 1)), jd.reshape((m, dim, dim, 1)), jv.reshape((m, dim, dim, 1)),
        jr.reshape((m, dim, 1)), np.empty((dim + 4, 1)),
    )  # fmt: skip


@njit(cache=True, inline="always", error_model="numpy")
def _member_jacobians_lanes(delta, delta_dot, law, rest, jd, jv, jr, scratch):
    """:func:`member_jacobians` of L systems side by side: delta, delta_dot (m, dim, L),
    rest (m, L) into jd, jv (m, dim, dim, L) and jr (m, dim, L); ``scratch`` (dim + 4, L).
    Slack members (and coincident nodes) get exact zeros."""
    stiffness, damping, one_sided, axial = law.stiffness, law.damping, law.one_sided, law.axial
    m, dim, lanes = delta.shape
    u = scratch[:dim]
    length, ratio, rate, slack = scratch[dim], scratch[dim + 1], scratch[dim + 2], scratch[dim + 3]
    for k in range(m):
        mu = stiffness[k]
        gamma = damping[k]
        cable = one_sided[k]
        for b in range(lanes):
            # the sum of squares in index order from 0.0, as np.sum(delta[k] ** 2) adds it
            length2 = 0.0
            for a in range(dim):
                length2 += delta[k, a, b] * delta[k, a, b]
            size = np.sqrt(length2)
            stretch = size - rest[k, b]
            slack[b] = 1.0 if (cable & (stretch <= 0.0)) | (size == 0.0) else 0.0
            length[b] = size
            ratio[b] = rest[k, b] / size
            along = 0.0
            for a in range(dim):
                u[a, b] = delta[k, a, b] / size
                along += u[a, b] * delta_dot[k, a, b]
            rate[b] = along
        for a in range(dim):
            for b in range(lanes):
                jr[k, a, b] = 0.0 if slack[b] > 0.0 else mu * u[a, b]
            for c in range(dim):
                eye = 1.0 if a == c else 0.0
                for b in range(lanes):
                    value = -mu * ((1.0 - ratio[b]) * eye + ratio[b] * u[a, b] * u[c, b])
                    if axial:
                        # projector P = I - u u^T; d(rate u)/d delta = u (P dv)^T / L + rate P / L
                        pdv_c = delta_dot[k, c, b] - rate[b] * u[c, b]
                        proj = eye - u[a, b] * u[c, b]
                        value -= gamma / length[b] * (u[a, b] * pdv_c + rate[b] * proj)
                        damp = -gamma * u[a, b] * u[c, b]
                    else:
                        damp = -gamma * eye
                    jd[k, a, c, b] = 0.0 if slack[b] > 0.0 else value
                    jv[k, a, c, b] = 0.0 if slack[b] > 0.0 else damp


# ---------------------------------------------------------------------------
# Integrators, written once for x' = y, y' = a(x, y) on 2-D arrays of one shape: the
# state (r, v) (n, dim) and its tangents (d r / d p, d v / d p) (n*dim, c) alike.


@njit(cache=True, inline="always", error_model="numpy")
def _stage_point(x, y, h, dx, dy, x_out, y_out, lanes):
    """An RK4 stage's argument: x_out = x + h dx, y_out = y + h dy (3-D arrays: states
    (n, dim, L) or tangents (n*dim, c, L); indexed as they are, never reshaped: numba's
    reshape is a helper call, and at L = 1 those calls cost more than the arithmetic)."""
    rows, cols = x.shape[0], x.shape[1]
    for i in range(rows):
        for a in range(cols):
            for b in range(lanes):
                x_out[i, a, b] = x[i, a, b] + h * dx[i, a, b]
                y_out[i, a, b] = y[i, a, b] + h * dy[i, a, b]


@njit(cache=True, inline="always", error_model="numpy")
def _rk4_combine(x, y, dt, y2, y3, y4, a1, a2, a3, a4, lanes):
    """The RK4 update in place from the stage velocities y2..y4 and accelerations a1..a4:
    x += dt/6 (y + 2 y2 + 2 y3 + y4), y += dt/6 (a1 + 2 a2 + 2 a3 + a4) (3-D arrays)."""
    sixth = dt / 6.0
    rows, cols = x.shape[0], x.shape[1]
    for i in range(rows):
        for a in range(cols):
            for b in range(lanes):
                x[i, a, b] += sixth * (
                    y[i, a, b] + 2.0 * y2[i, a, b] + 2.0 * y3[i, a, b] + y4[i, a, b]
                )
                y[i, a, b] += sixth * (
                    a1[i, a, b] + 2.0 * a2[i, a, b] + 2.0 * a3[i, a, b] + a4[i, a, b]
                )


@njit(cache=True, inline="always", error_model="numpy")
def _euler_update(x, y, dt, acc, lanes):
    """Symplectic (semi-implicit) Euler in place: y += dt acc, then x += dt y (new y)
    (3-D arrays)."""
    rows, cols = x.shape[0], x.shape[1]
    for i in range(rows):
        for a in range(cols):
            for b in range(lanes):
                y[i, a, b] += dt * acc[i, a, b]
                x[i, a, b] += dt * y[i, a, b]


@njit(cache=True, inline="always", error_model="numpy")
def _step_lanes_body(
    r, v, dt, method, law, rest, inv_mass, external, gravity, contact, cstate, work, lanes
):  # fmt: skip
    """The one implementation of a plain step (state only), L = ``lanes`` systems side by
    side (arguments as :func:`step_lanes`). The tangent step
    (:func:`step_tangent_lanes`) runs the same stage loop for its state, each stage
    beside its tangents' stage (same bits)."""
    force = np.empty((3, lanes))  # the member loop's scratch, once per step
    # the stages in one loop, so that the member loop is compiled once (numba inlines
    # every call: four written-out stages made four copies, and compiling took minutes).
    # work: k1..k4 = work[0..3] (accelerations), work[4] the stage positions, work[6],
    # work[7], work[5] the velocities of stages 2, 3, 4
    stages = 1 if method == SYMPLECTIC_EULER else 4
    half = 0.5 * dt
    for s in range(stages):
        if s == 0:  # at (r, v)
            x_s, y_s = r, v
        else:  # at (r + h y_{s-1}, v + h k_{s-1}), h = dt/2, dt/2, dt
            y_before = v if s == 1 else work[4 + s]
            y_s = work[5] if s == 3 else work[5 + s]
            x_s = work[4]
            _stage_point(r, v, dt if s == 3 else half, y_before, work[s - 1], x_s, y_s, lanes)
        _accelerations_lanes(
            x_s, y_s, law, rest, inv_mass, external, gravity, contact, cstate, work[s], lanes,
            force,
        )  # fmt: skip
    if method == SYMPLECTIC_EULER:
        _euler_update(r, v, dt, work[0], lanes)
    else:
        _rk4_combine(r, v, dt, work[6], work[7], work[5], work[0], work[1], work[2], work[3], lanes)
    if contact is not None:
        _update_contact_state_lanes(r, v, contact, cstate, lanes)


@njit(cache=True, error_model="numpy")
def step_lanes(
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
    """:func:`step` of L systems side by side, in place.

    Lane layout, copy b in the last index b: r, v, external (n, dim, L), rest (m, L),
    cstate (n, dim + 1, L), work (8, n, dim, L), all C-contiguous. Each lane gets the
    arithmetic of a lone system (L = 1), operation for operation, so its bits do not
    depend on L or on its place among the lanes. L is read from r's shape (any L);
    :func:`_step_lanes_fixed` is the same step compiled for one L.
    """
    _step_lanes_body(
        r, v, dt, method, law, rest, inv_mass, external, gravity, contact, cstate, work,
        r.shape[2],
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
def _step_lanes_fixed(
    r, v, dt, method, law, rest, inv_mass, external, gravity, contact, cstate, work, lanes
):  # fmt: skip
    """:func:`step_lanes` compiled for a lane count known when compiling: ``lanes`` must
    be a constant at the call site (numba's ``literally``: one machine-code version per
    count; used for L = 1). Every loop over the lanes then has a constant trip count, and
    at L = 1 LLVM removes it: a lone system runs scalar code (with L read from the shape,
    those loops' set-up cost a single env 2-3x its arithmetic). Not used for full groups
    of :data:`LANES`: fully unrolled, they ran slower. Same arithmetic, same bits."""
    literally(lanes)
    _step_lanes_body(
        r, v, dt, method, law, rest, inv_mass, external, gravity, contact, cstate, work, lanes
    )


@njit(cache=True, error_model="numpy")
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
    evaluations per RK4 step, one per symplectic Euler step. All C-contiguous: this is
    :func:`step_lanes` with one lane, compiled for one lane (:func:`_step_lanes_fixed`).
    """
    n, dim = r.shape
    _step_lanes_fixed(
        r.reshape((n, dim, 1)), v.reshape((n, dim, 1)), dt, method, law,
        rest.reshape((rest.shape[0], 1)), inv_mass, external.reshape((n, dim, 1)), gravity,
        contact, cstate.reshape((n, dim + 1, 1)), work.reshape((8, n, dim, 1)), 1,
    )  # fmt: skip


@njit(cache=True, error_model="numpy")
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
    work = np.empty((8, n, dim, 1))
    r_hist[0] = r
    v_hist[0] = v
    # one-lane views, made once (a numba reshape is a helper call)
    r1, v1 = r.reshape((n, dim, 1)), v.reshape((n, dim, 1))
    rest1, ext1 = rest.reshape((rest.shape[0], 1)), external.reshape((n, dim, 1))
    state1 = cstate.reshape((n, dim + 1, 1))
    rows = controls.shape[0]
    last_row = -1
    for s in range(n_steps):
        row = min(s, rows - 1)
        if row != last_row:
            for c in range(actuated.shape[0]):
                rest[actuated[c]] = rest0[actuated[c]] + controls[row, c]
            last_row = row
        _step_lanes_fixed(
            r1, v1, dt, method, law, rest1, inv_mass, ext1, gravity, contact, state1, work, 1
        )
        if (s + 1) % record_every == 0:
            idx = (s + 1) // record_every
            r_hist[idx] = r
            v_hist[idx] = v
    return r_hist, v_hist


#: copies stepped side by side in one lane group of the batched steppers (the SIMD
#: width times a few: enough to fill the vector units, small enough to stay in cache)
LANES = 32


@njit(cache=True, inline="always", error_model="numpy")
def _step_group(
    r, v, start, stop, n_substeps, dt, method, law, rest, inv_mass, external, gravity,
    contact, cstate,
):  # fmt: skip
    """Copies start..stop-1 of the batch (B, n, dim) through ``n_substeps`` steps: into
    the lane layout, :func:`step_lanes` (a group of one: :func:`_step_lanes_fixed`, compiled
    for one lane), and back."""
    _, n, dim = r.shape
    m = rest.shape[1]
    lanes = stop - start
    rl = np.empty((n, dim, lanes))
    vl = np.empty((n, dim, lanes))
    restl = np.empty((m, lanes))
    ext = np.empty((n, dim, lanes))
    cl = np.empty((n, dim + 1, lanes))
    work = np.empty((8, n, dim, lanes))
    for b in range(lanes):
        for i in range(n):
            for a in range(dim):
                rl[i, a, b] = r[start + b, i, a]
                vl[i, a, b] = v[start + b, i, a]
        for k in range(m):
            restl[k, b] = rest[start + b, k]
        if contact is not None:
            for i in range(n):
                for a in range(dim + 1):
                    cl[i, a, b] = cstate[start + b, i, a]
    for s in range(n_substeps):
        for b in range(lanes):
            for i in range(n):
                for a in range(dim):
                    ext[i, a, b] = external[start + b, s, i, a]
        if lanes == 1:  # a lone system: compiled for one lane
            _step_lanes_fixed(
                rl, vl, dt, method, law, restl, inv_mass, ext, gravity, contact, cl, work, 1
            )
        else:
            step_lanes(rl, vl, dt, method, law, restl, inv_mass, ext, gravity, contact, cl, work)
    for b in range(lanes):
        for i in range(n):
            for a in range(dim):
                r[start + b, i, a] = rl[i, a, b]
                v[start + b, i, a] = vl[i, a, b]
        if contact is not None:
            for i in range(n):
                for a in range(dim + 1):
                    cstate[start + b, i, a] = cl[i, a, b]


@njit(cache=True, error_model="numpy")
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
    :meth:`TensegrityModel.step_batch`, which builds ``rest`` from controls. The copies
    run in groups of :data:`LANES` side by side (:func:`_step_group`); copy b's numbers
    are those of a lone system, whatever B and its group.
    """
    batch = r.shape[0]
    for g in range((batch + LANES - 1) // LANES):
        start = g * LANES
        stop = min(batch, start + LANES)
        _step_group(
            r, v, start, stop, n_substeps, dt, method, law, rest, inv_mass, external, gravity,
            contact, cstate,
        )  # fmt: skip


@njit(cache=True, parallel=True, error_model="numpy")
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
    keys: np.ndarray | None = None,
    steps: np.ndarray | None = None,
    offset: np.ndarray | None = None,
    scale: np.ndarray | None = None,
) -> None:
    """:func:`step_batch` with the lane groups spread over threads (numba prange).

    Each copy runs exactly the same arithmetic, so the numbers do not depend on which
    function or how many threads stepped it. Worth it for B >= ~16.

    With ``keys`` the node forces are drawn in the same threads: each thread first writes
    its lane group's forces into ``external`` (then an output), ``offset + scale * z``
    with z copy b's standard normals of Philox stream
    :data:`~tenseg_gym.physics.philox.FORCES` under its key ``keys[b]`` ((B, 2) uint64)
    at control step ``steps[b]`` ((B,) int64) (offset and scale as in
    :func:`~tenseg_gym.physics.philox.scaled_normals_batch`, against a row of
    n_substeps n dim numbers), then steps the group: the draws run on every thread, in
    the region the physics opens anyway, with the same numbers as drawn apart.
    """
    batch = r.shape[0]
    for g in prange((batch + LANES - 1) // LANES):
        start = g * LANES
        stop = min(batch, start + LANES)
        if keys is not None:  # (external C-contiguous here: the model's own buffer)
            flat = external.reshape((batch, external.size // batch))
            scaled_normals_rows(keys, steps, FORCES, offset, scale, flat, start, stop)
        _step_group(
            r, v, start, stop, n_substeps, dt, method, law, rest, inv_mass, external, gravity,
            contact, cstate,
        )  # fmt: skip


# ---------------------------------------------------------------------------
# Multi-step drivers for the sampled systems of the estimators (one numba call per
# sample instead of one per physics substep), with and without tangents.


@njit(cache=True, error_model="numpy")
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
    contact state cstate (n, dim + 1) advances with them). The one-lane views are made
    once, not per step (a numba reshape is a helper call)."""
    n, dim = r.shape
    r1, v1 = r.reshape((n, dim, 1)), v.reshape((n, dim, 1))
    rest1, ext1 = rest.reshape((rest.shape[0], 1)), external.reshape((n, dim, 1))
    state1, work1 = cstate.reshape((n, dim + 1, 1)), work.reshape((8, n, dim, 1))
    for _ in range(n_steps):
        _step_lanes_fixed(
            r1, v1, dt, method, law, rest1, inv_mass, ext1, gravity, contact, state1, work1, 1
        )


@njit(cache=True, inline="always", error_model="numpy")
def _member_tangent_one_lane(k, i, j, dim, cols, dr, dv, jd, jvel, wi, wj, ddr, ddv, force, out):
    """Member k's part of :func:`_tangent_forcing` for one lane (L = 1): the lane loop's
    arithmetic, element by element in the same order, with the columns innermost."""
    for e in range(dim):
        for c in range(cols):
            ddr[e, c, 0] = dr[j * dim + e, c, 0] - dr[i * dim + e, c, 0]
            ddv[e, c, 0] = dv[j * dim + e, c, 0] - dv[i * dim + e, c, 0]
    for a in range(dim):
        for c in range(cols):
            force[a, c, 0] = 0.0
        for e in range(dim):
            jde = jd[k, a, e, 0]
            jve = jvel[k, a, e, 0]
            for c in range(cols):
                force[a, c, 0] += jde * ddr[e, c, 0] + jve * ddv[e, c, 0]
    for a in range(dim):
        row_i = i * dim + a
        row_j = j * dim + a
        for c in range(cols):
            out[row_j, c, 0] += wj * force[a, c, 0]
        for c in range(cols):
            out[row_i, c, 0] -= wi * force[a, c, 0]


@njit(cache=True, error_model="numpy")
def _tangent_forcing(r, v, dr, dv, n_param, law, rest, inv_mass, actuated, scratch, out):
    """out (n*dim, c, L) = da/dr dr + da/dv dv (+ da/du on the control columns), member by
    member, for L systems side by side: r, v (n, dim, L), dr, dv (n*dim, c, L), rest (m, L).

    From :func:`member_jacobians`: f acts +f on node j and -f on node i, delta = r_j - r_i,
    so each member adds H^-1 D^T (J d delta); ``scratch`` holds the work arrays
    (delta, rate, jd, jv, jr, ddr, ddv, force, jacobian scratch) that
    :func:`step_tangent_lanes` allocates once. A member slack in every lane adds nothing
    and is skipped.
    """
    pi, pj = law.pi, law.pj
    n, dim, lanes = r.shape
    m = pi.shape[0]
    cols = dr.shape[1]
    delta, rate, jd, jvel, jrest, ddr, ddv, force, jscratch = scratch
    for k in range(m):
        for a in range(dim):
            for b in range(lanes):
                delta[k, a, b] = r[pj[k], a, b] - r[pi[k], a, b]
                rate[k, a, b] = v[pj[k], a, b] - v[pi[k], a, b]
    _member_jacobians_lanes(delta, rate, law, rest, jd, jvel, jrest, jscratch)
    for row in range(out.shape[0]):
        for c in range(cols):
            for b in range(lanes):
                out[row, c, b] = 0.0
    for k in range(m):
        slack = True
        for a in range(dim):
            for e in range(dim):
                for b in range(lanes):
                    if jd[k, a, e, b] != 0.0 or jvel[k, a, e, b] != 0.0:
                        slack = False
        if slack:
            continue
        i = pi[k]
        j = pj[k]
        wi = inv_mass[i]
        wj = inv_mass[j]
        if lanes == 1:
            # one system (the single EKF): the same arithmetic element by element, with
            # the columns innermost (a lane loop of one would stop the compiler from
            # vectorising)
            _member_tangent_one_lane(k, i, j, dim, cols, dr, dv, jd, jvel, wi, wj, ddr, ddv,
                                     force, out)  # fmt: skip
            continue
        for e in range(dim):
            for c in range(cols):
                for b in range(lanes):
                    ddr[e, c, b] = dr[j * dim + e, c, b] - dr[i * dim + e, c, b]
                    ddv[e, c, b] = dv[j * dim + e, c, b] - dv[i * dim + e, c, b]
        for a in range(dim):
            for c in range(cols):
                for b in range(lanes):
                    force[a, c, b] = 0.0
            for e in range(dim):
                for c in range(cols):
                    for b in range(lanes):
                        force[a, c, b] += (
                            jd[k, a, e, b] * ddr[e, c, b] + jvel[k, a, e, b] * ddv[e, c, b]
                        )
        for a in range(dim):
            row_i = i * dim + a
            row_j = j * dim + a
            for c in range(cols):
                for b in range(lanes):
                    out[row_j, c, b] += wj * force[a, c, b]
                for b in range(lanes):
                    out[row_i, c, b] -= wi * force[a, c, b]
    for c in range(actuated.shape[0]):
        k = actuated[c]
        for a in range(dim):
            for b in range(lanes):
                out[pj[k] * dim + a, n_param + c, b] += inv_mass[pj[k]] * jrest[k, a, b]
                out[pi[k] * dim + a, n_param + c, b] -= inv_mass[pi[k]] * jrest[k, a, b]


@njit(cache=True, error_model="numpy")
def step_tangent_lanes(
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
    """:func:`step_tangent_n` of L systems side by side (the one implementation): r, v,
    external (n, dim, L), rest (m, L), cstate (n, dim + 1, L), tangents tr, tv, ta
    (n*dim, c, L), work (8, n, dim, L), all C-contiguous. The state advances through the
    stages of :func:`step_lanes` (same bits)."""
    n, dim, lanes = r.shape
    size = n * dim
    cols = tr.shape[1]
    m = law.pi.shape[0]
    # delta, rate, jr; member Jacobians; tangents of delta, delta_dot and of a member force
    per_member = np.empty((3, m, dim, lanes))
    jacobians = np.empty((2, m, dim, dim, lanes))
    per_force = np.empty((3, dim, cols, lanes))
    force = np.empty((3, lanes))  # the state's member loop scratch
    scratch = (
        per_member[0], per_member[1], jacobians[0], jacobians[1], per_member[2],
        per_force[0], per_force[1], per_force[2], np.empty((dim + 4, lanes)),
    )  # fmt: skip
    # tangent stages: forcing t1..t4, stage position tangent, stage velocity tangents
    tangents = np.empty((8, size, cols, lanes))
    half = 0.5 * dt
    count = 1 if method == SYMPLECTIC_EULER else 4
    cl, cs = contact, cstate
    for _ in range(n_steps):
        # the stages in one loop, as in _step_lanes_body (one inlined copy of the member
        # loop): state stage s at (x_s, y_s) into work (as there); its tangents at
        # (p_s, q_s) = (tr + h q_{s-1}, tv + h t_{s-1}), forcing t_s = tangents[s], p_s
        # in tangents[4], q_2..q_4 in tangents[5..7]
        for stage in range(count):
            if stage == 0:  # at (r, v), tangents (tr, tv)
                x_s, y_s, p_s, q_s = r, v, tr, tv
            else:
                h = dt if stage == 3 else half
                y_before = v if stage == 1 else work[4 + stage]
                y_s = work[5] if stage == 3 else work[5 + stage]
                x_s = work[4]
                _stage_point(r, v, h, y_before, work[stage - 1], x_s, y_s, lanes)
                q_before = tv if stage == 1 else tangents[3 + stage]
                p_s, q_s = tangents[4], tangents[4 + stage]
                _stage_point(tr, tv, h, q_before, tangents[stage - 1], p_s, q_s, lanes)
            _accelerations_lanes(
                x_s, y_s, law, rest, inv_mass, external, gravity, cl, cs, work[stage], lanes,
                force,
            )  # fmt: skip
            forcing = tangents[stage]
            _tangent_forcing(
                x_s, y_s, p_s, q_s, n_param, law, rest, inv_mass, actuated, scratch, forcing
            )
            if contact is not None:
                _contact_tangent_forcing(x_s, y_s, p_s, q_s, cl, cs, ta, inv_mass, forcing)
        if method == SYMPLECTIC_EULER:
            _euler_update(tr, tv, dt, tangents[0], lanes)
            _euler_update(r, v, dt, work[0], lanes)
        else:
            t1, t2, t3, t4 = tangents[0], tangents[1], tangents[2], tangents[3]
            _rk4_combine(tr, tv, dt, tangents[5], tangents[6], tangents[7], t1, t2, t3, t4, lanes)
            k1, k2, k3, k4 = work[0], work[1], work[2], work[3]
            _rk4_combine(r, v, dt, work[6], work[7], work[5], k1, k2, k3, k4, lanes)
        if contact is not None:
            _update_contact_tangents(r, v, tr, tv, cl, cs, ta)
            _update_contact_state_lanes(r, v, cl, cs, lanes)


@njit(cache=True, error_model="numpy")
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
    Jacobian evaluations. ``work`` is an (8, n, dim) scratch array; all arrays
    C-contiguous (:func:`step_tangent_lanes` with one lane).
    """
    n, dim = r.shape
    size, cols = tr.shape
    step_tangent_lanes(
        r.reshape((n, dim, 1)), v.reshape((n, dim, 1)), tr.reshape((size, cols, 1)),
        tv.reshape((size, cols, 1)), n_steps, n_param, dt, method, law,
        rest.reshape((rest.shape[0], 1)), inv_mass, external.reshape((n, dim, 1)), gravity,
        contact, cstate.reshape((n, dim + 1, 1)), ta.reshape((size, cols, 1)), actuated,
        work.reshape((8, n, dim, 1)),
    )  # fmt: skip


# ---------------------------------------------------------------------------
# Fused sampled step for the EKF: state in, (next state, exact Jacobian) out, in one
# compiled call. The linear maps between the estimator's state x and node positions are
# passed in.


@njit(cache=True, error_model="numpy")
def sampled_steps_jacobians_lanes(
    X: np.ndarray,
    U: np.ndarray,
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
    n: int,
    dim: int,
    x_next: np.ndarray,
    F: np.ndarray,
    bad: np.ndarray,
) -> None:
    """:func:`sampled_step_jacobian` of L estimates side by side (the one implementation):
    X (L, d), U (L, k) into x_next (L, d), F (L, d, d) and bad (L,) (-1, or the first
    control that leaves its member a rest length <= 0: that row's x_next and F are then
    meaningless). ``cstate`` (n, dim + 1), the held contact state, is only read."""
    lanes, d = X.shape
    size = n * dim
    m = rest.shape[0]
    state = np.empty((2, n, dim, lanes))  # r, v
    r = state[0]
    v = state[1]
    for s in range(size):
        for b in range(lanes):
            acc_r = 0.0
            acc_v = 0.0
            for c in range(d):
                acc_r += rv_from_x[s, c] * X[b, c]
                acc_v += rv_from_x[size + s, c] * X[b, c]
            r[s // dim, s % dim, b] = acc_r
            v[s // dim, s % dim, b] = acc_v
    held = np.empty((m, lanes))
    for k in range(m):
        for b in range(lanes):
            held[k, b] = rest[k]
    for b in range(lanes):
        bad[b] = -1
        for c in range(actuated.shape[0]):
            held[actuated[c], b] += U[b, c]
            if not held[actuated[c], b] > 0.0 and bad[b] < 0:
                bad[b] = c
    tangents = np.empty((2 * size, d, lanes))  # [d r / d x; d v / d x], stacked
    for s in range(2 * size):
        for c in range(d):
            for b in range(lanes):
                tangents[s, c, b] = rv_from_x[s, c]
    tr = tangents[:size]
    tv = tangents[size:]
    no_controls = np.empty(0, dtype=actuated.dtype)  # tangents of x only: no du columns
    local_state = np.empty((n, dim + 1, lanes))
    for i in range(n):
        for a in range(dim + 1):
            for b in range(lanes):
                local_state[i, a, b] = cstate[i, a]
    ext = np.empty((n, dim, lanes))
    for i in range(n):
        for a in range(dim):
            for b in range(lanes):
                ext[i, a, b] = external[i, a]
    ta = np.zeros((size, d, lanes))
    if contact is not None:
        if anchors_follow:
            _contact_state_at_lanes(r, contact, local_state)
            up = dim - 1
            for i in range(n):
                for a in range(up):
                    for c in range(d):
                        for b in range(lanes):
                            ta[i * dim + a, c, b] = tr[i * dim + a, c, b]
    work = np.empty((8, n, dim, lanes))
    step_tangent_lanes(
        r, v, tr, tv, n_steps, d, dt, method, law, held, inv_mass, ext, gravity,
        contact, local_state, ta, no_controls, work,
    )  # fmt: skip
    column = np.empty((2 * size, d))
    flat = np.empty(2 * size)
    for b in range(lanes):
        for s in range(2 * size):
            for c in range(d):
                column[s, c] = tangents[s, c, b]
        for s in range(size):
            flat[s] = r[s // dim, s % dim, b]
            flat[size + s] = v[s // dim, s % dim, b]
        F[b] = np.dot(x_from_rv, column)
        x_next[b] = np.dot(x_from_rv, flat)


@njit(cache=True, error_model="numpy")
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
    its member a rest length <= 0 (writing nothing) instead. ``work`` (8, n, dim) only
    gives n and dim. This is :func:`sampled_steps_jacobians_lanes` with one lane.
    """
    n, dim = work.shape[1], work.shape[2]
    d = x.shape[0]
    out_x = np.empty((1, d))
    out_F = np.empty((1, d, d))
    bad = np.empty(1, dtype=np.int64)
    sampled_steps_jacobians_lanes(
        x.reshape((1, d)), u.reshape((1, u.shape[0])), rv_from_x, x_from_rv, n_steps, dt,
        method, law, rest, inv_mass, external, gravity, contact, cstate, anchors_follow,
        actuated, n, dim, out_x, out_F, bad,
    )  # fmt: skip
    if bad[0] >= 0:
        return bad[0]
    x_next[:] = out_x[0]
    F[:, :] = out_F[0]
    return -1


@njit(cache=True, error_model="numpy")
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
