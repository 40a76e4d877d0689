"""Inertial sensors on the bars: gyroscopes and accelerometers, in a frame fixed to the bar.

The bar frame. A bar (i, j) is a point-mass bar: two nodes joined by a stiff member. It
has no spin about its own axis (nothing in the model gives it one), so a gyroscope can
only read the angular velocity *normal* to the bar, and the roll of the sensor about the
axis has to be fixed by the structure. The frame of bar (i, j) with reference node k (the
lowest-index node not on the bar; ``frame_nodes`` overrides it) is

* e1 = u = (r_j - r_i) / L, the bar's axis (L = |r_j - r_i|);
* e2 = the component of r_k - r_i normal to u, normalised (3-D); in 2-D e2 = u rotated
  by +90 degrees;
* e3 = e1 x e2 (3-D only).

The frame turns with the structure, so readings in it do not change under a rigid
rotation of the whole structure, as a real body-mounted IMU's do not.

* :class:`Gyroscope` -- the angular velocity of each bar normal to its axis, omega =
  u x (v_j - v_i) / L, read as (omega . e2, omega . e3) in 3-D (2 readings per bar) and
  as the scalar omega_z in 2-D (1 reading), rad/s. Optionally a constant bias per episode
  (``bias_std``, rad/s), drawn by :meth:`Gyroscope.draw_offset` at reset.
* :class:`Accelerometer` -- the specific force at each bar's midpoint, the acceleration
  (a_i + a_j) / 2 minus gravity, in (e1, e2, e3) (3 readings per bar in 3-D, 2 in 2-D),
  m/s^2; or (``nodes=``) at chosen nodes (end caps), a_i minus gravity in the frame of
  the node's bar. The accelerations come from the model's dynamics at the state (member
  forces, external forces, gravity and, on the ground, the contact forces at the contact
  state passed as ``contact_state=``), so they depend on the rest lengths: the reading is taken
  under the control ``u`` *held* when it is taken (the rest-length change of the last
  control step, zero before the first), passed as ``u=`` to :meth:`Accelerometer.value`
  (``uses_control = True``; the env and the sampled system pass it). A free structure
  falls with g, so its specific force is that of the members alone: rotation-invariant,
  it sees no tilt. Supported (ground contact) and at rest it reads -g in the bar frame
  (the contact forces balance gravity): then the tilt of each bar is observable, its
  heading (rotation about g) is not.

Jacobians are analytic (chain rule through the frame; tested against finite differences).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..physics import kernel
from ..physics.model import TensegrityModel
from .sensors import READING_BOUND_FACTOR, Sensor, _indices, fastest_frequency, structure_size


def _cross_matrix(a: np.ndarray) -> np.ndarray:
    """[a]_x (3, 3) with [a]_x b = a x b."""
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


class _BarSensor(Sensor):
    """Shared by the bar-mounted sensors: which bars, their frames and frame Jacobians."""

    def __init__(
        self,
        bars: Sequence[int] | None,
        noise_std: float | Sequence[float],
        frame_nodes: Sequence[int] | None = None,
    ) -> None:
        super().__init__(noise_std)
        self.bars = None if bars is None else _indices(bars, "bars")
        self.frame_nodes = None if frame_nodes is None else _indices(frame_nodes, "frame_nodes")

    def _config(self) -> tuple:
        return (self.bars, self.frame_nodes)

    def _resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        return self._cached(model, "resolve", lambda: self._build_resolve(model))

    def _build_resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(i, j, k) node indices (b,) of each bar's ends and reference node."""
        bars_all = np.flatnonzero(~model.one_sided)
        if self.bars is None:
            chosen = bars_all
        else:
            chosen = np.array(self.bars, dtype=int)
            if np.any((chosen < 0) | (chosen >= model.n_members)):
                raise ValueError(
                    f"{self.name}: bars must be member indices in 0..{model.n_members - 1}"
                )
            not_bar = [int(m) for m in chosen if model.one_sided[m]]
            if not_bar:
                raise ValueError(f"{self.name}: members {not_bar} are cables, not bars")
        if chosen.size == 0:
            raise ValueError(f"{self.name}: the structure has no bars")
        i, j = model.pi[chosen], model.pj[chosen]
        if self.frame_nodes is not None:
            k = np.array(self.frame_nodes, dtype=int)
            if k.shape != i.shape or np.any((k < 0) | (k >= model.n_nodes)):
                raise ValueError(f"{self.name}: frame_nodes must give one node per bar")
            if np.any((k == i) | (k == j)):
                raise ValueError(f"{self.name}: a bar's frame node must not be one of its ends")
        else:
            nodes = set(range(model.n_nodes))
            k = np.array([min(nodes - {a, b}) for a, b in zip(i, j, strict=True)])
        return i, j, k

    def _frames(self, model, r):
        """Per bar: L, u, e2, e3 (3-D) and their Jacobians w.r.t. (delta, n) with
        delta = r_j - r_i, n = r_k - r_i; one configuration r (n, dim)."""
        i, j, k = self._resolve(model)
        delta = r[j] - r[i]
        L = np.linalg.norm(delta, axis=-1)
        if np.any(L == 0):
            raise ValueError(f"{self.name}: a bar has zero length: no frame")
        return delta, L, r[k] - r[i]

    def _frame_vectors(self, delta: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, ...]:
        """Batched (..., dim) u, e2, e3 (e3 None in 2-D) of bar vectors delta and frame
        vectors n (..., dim)."""
        L = np.linalg.norm(delta, axis=-1, keepdims=True)
        u = delta / L
        if delta.shape[-1] == 2:
            e2 = np.stack([-u[..., 1], u[..., 0]], axis=-1)
            return u, e2, None
        perp = n - u * np.sum(u * n, axis=-1, keepdims=True)
        size = np.linalg.norm(perp, axis=-1, keepdims=True)
        if np.any(size == 0):
            raise ValueError(f"{self.name}: a bar's frame node lies on its axis: no frame")
        e2 = perp / size
        return u, e2, np.cross(u, e2)

    def _frame_jacobians(self, delta: np.ndarray, n: np.ndarray):
        """For one bar: (u, e2, e3, du/d delta, de2/d delta, de2/dn, de3/d delta,
        de3/dn), each derivative (dim, dim); e3 parts None in 2-D."""
        dim = delta.size
        L = float(np.linalg.norm(delta))
        u = delta / L
        du = (np.eye(dim) - np.outer(u, u)) / L
        if dim == 2:
            rot = np.array([[0.0, -1.0], [1.0, 0.0]])
            return u, rot @ u, None, du, rot @ du, np.zeros((2, 2)), None, None
        un = float(u @ n)
        perp = n - u * un
        size = float(np.linalg.norm(perp))
        e2 = perp / size
        dperp_dn = np.eye(3) - np.outer(u, u)
        dperp_dd = -(np.outer(u, n) + un * np.eye(3)) @ du
        de2_dperp = (np.eye(3) - np.outer(e2, e2)) / size
        de2_dd, de2_dn = de2_dperp @ dperp_dd, de2_dperp @ dperp_dn
        e3 = np.cross(u, e2)
        de3_dd = _cross_matrix(u) @ de2_dd - _cross_matrix(e2) @ du
        de3_dn = _cross_matrix(u) @ de2_dn
        return u, e2, e3, du, de2_dd, de2_dn, de3_dd, de3_dn


class Gyroscope(_BarSensor):
    """Angular velocity of each bar normal to its axis, in its bar frame (module docstring).

    Args:
        bars: member indices of the bars to carry one (default every bar).
        noise_std: rad/s, white noise per reading.
        bias_std: rad/s, standard deviation of a constant bias per reading, drawn once per
            episode (:meth:`draw_offset`); 0 (default) for none.
        frame_nodes: the reference node of each bar's frame (default: the lowest-index
            node not on the bar).

    Readings: per bar (omega . e2, omega . e3) in 3-D, omega_z in 2-D.
    """

    name = "gyroscope"

    def __init__(
        self,
        bars: Sequence[int] | None = None,
        noise_std: float | Sequence[float] = 0.01,
        bias_std: float = 0.0,
        frame_nodes: Sequence[int] | None = None,
    ) -> None:
        super().__init__(bars, noise_std, frame_nodes)
        if not (isinstance(bias_std, int | float) and np.isfinite(bias_std) and bias_std >= 0):
            raise ValueError(f"bias_std must be a finite number >= 0 rad/s, got {bias_std!r}")
        self.bias_std = float(bias_std)

    def _per_bar(self, model: TensegrityModel) -> int:
        return 1 if model.dim == 2 else 2

    def dim(self, model: TensegrityModel) -> int:
        return len(self._resolve(model)[0]) * self._per_bar(model)

    def value(self, model, r, v):
        i, j, k = self._resolve(model)
        r, v = np.asarray(r, dtype=float), np.asarray(v, dtype=float)
        delta = r[..., j, :] - r[..., i, :]
        rate = v[..., j, :] - v[..., i, :]
        L = np.linalg.norm(delta, axis=-1)
        u, e2, e3 = self._frame_vectors(delta, r[..., k, :] - r[..., i, :])
        if model.dim == 2:
            return np.sum(rate * e2, axis=-1) / L  # omega_z = (u x rate)_z / L
        # omega = u x rate / L: omega . e2 = -rate . e3 / L, omega . e3 = rate . e2 / L
        out = np.stack([-np.sum(rate * e3, axis=-1), np.sum(rate * e2, axis=-1)], axis=-1)
        out = out / L[..., None]
        return out.reshape(*out.shape[:-2], -1)

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """10 omega (rad/s): no bar turns faster than ten times the fastest member mode."""
        return np.full(self.dim(model), READING_BOUND_FACTOR * fastest_frequency(model))

    def jacobian(self, model, r, v):
        i, j, k = self._resolve(model)
        r, v = np.asarray(r, dtype=float), np.asarray(v, dtype=float)
        per = self._per_bar(model)
        d_pos = np.zeros((len(i) * per, model.n_nodes, model.dim))
        d_vel = np.zeros_like(d_pos)
        for b, (a, c, f) in enumerate(zip(i, j, k, strict=True)):
            delta, n, rate = r[c] - r[a], r[f] - r[a], v[c] - v[a]
            L = float(np.linalg.norm(delta))
            u, e2, e3, du, de2_dd, de2_dn, de3_dd, de3_dn = self._frame_jacobians(delta, n)
            dL = u / L**2  # d(1/L)/d delta = -u / L^2
            if model.dim == 2:
                rows = [(e2, de2_dd, de2_dn, 1.0)]
            else:
                rows = [(e3, de3_dd, de3_dn, -1.0), (e2, de2_dd, de2_dn, 1.0)]
            for q, (e, de_dd, de_dn, sign) in enumerate(rows):
                value = sign * float(rate @ e) / L
                g_delta = sign * (rate @ de_dd) / L - value * L * dL  # d/d delta
                g_n = sign * (rate @ de_dn) / L
                g_rate = sign * e / L
                row = b * per + q
                d_pos[row, c] += g_delta
                d_pos[row, a] -= g_delta + g_n
                d_pos[row, f] += g_n
                d_vel[row, c] += g_rate
                d_vel[row, a] -= g_rate
        return d_pos, d_vel

    def offset_std(self, model: TensegrityModel) -> np.ndarray:
        """(p,) ``bias_std`` for every reading, rad/s."""
        return np.full(self.dim(model), self.bias_std)

    def draw_offset(self, model: TensegrityModel, rng: np.random.Generator) -> np.ndarray:
        """(p,) the constant bias of one episode, rad/s (zeros when ``bias_std`` is 0;
        draws nothing from ``rng`` then)."""
        if self.bias_std == 0.0:
            return np.zeros(self.dim(model))
        return self.bias_std * rng.standard_normal(self.dim(model))

    def __repr__(self) -> str:
        return (
            f"Gyroscope(bars={self.bars}, noise_std={self.noise_std.tolist()}, "
            f"bias_std={self.bias_std})"
        )


class Accelerometer(_BarSensor):
    """Specific force at each mount in its bar frame (module docstring), m/s^2.

    Args:
        bars: member indices of the bars to carry one at their midpoint (default every
            bar, when ``nodes`` is not given).
        noise_std: m/s^2, white noise per reading.
        frame_nodes: as for :class:`Gyroscope` (one per mount).
        nodes: node indices to carry one instead (an end cap's IMU): node i reads its own
            specific force in the frame of the first bar ending at it, oriented from i
            (e1 = (r_j - r_i) / L); a node on no bar is refused. Not with ``bars``.

    ``value(model, r, v, u=None, contact_state=None)``: u (k,) the held rest-length
    change, m (None: zero); ``contact_state`` (..., n, dim + 1) the ground contact state
    (anchors, stuck flags; :meth:`TensegrityModel.initial_contact_state`) the contact
    forces are evaluated with: the physics' own, as the envs and rollouts read. None:
    the anchors are unknown (an estimator's case: they are not in its state): each
    touching node's normal force is the kernel's and its friction the quasi-static force
    that holds it -- tangential acceleration 0 while its tangential load is within
    mu_s N, else it slides against mu_k N. (The kernel's fresh state, anchors at the
    nodes, would give a friction of the contact damper alone: several m/s^2 off for a
    loaded resting robot.) With ground the specific force includes the contact forces:
    resting on the ground, at rest, it reads -g (g up, +9.81 m/s^2 along z in the world).
    ``jacobian`` is exact with the contact set and flags held (through the members and
    the ground).
    """

    name = "accelerometer"
    uses_control = True
    #: the reading depends on the ground's contact state (``contact_state=``)
    uses_contact_state = True

    def __init__(
        self,
        bars: Sequence[int] | None = None,
        noise_std: float | Sequence[float] = 0.05,
        frame_nodes: Sequence[int] | None = None,
        nodes: Sequence[int] | None = None,
    ) -> None:
        super().__init__(bars, noise_std, frame_nodes)
        if nodes is not None and bars is not None:
            raise ValueError("accelerometer: give bars or nodes, not both")
        self.nodes = None if nodes is None else _indices(nodes, "nodes")

    def _config(self) -> tuple:
        return (self.bars, self.frame_nodes, getattr(self, "nodes", None))

    def _build_resolve(self, model: TensegrityModel) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if getattr(self, "nodes", None) is None:
            return super()._build_resolve(model)
        chosen = np.array(self.nodes, dtype=int)
        if chosen.size == 0:
            raise ValueError(f"{self.name}: nodes must not be empty")
        if np.any((chosen < 0) | (chosen >= model.n_nodes)):
            raise ValueError(f"{self.name}: nodes must be node indices in 0..{model.n_nodes - 1}")
        bars = np.flatnonzero(~model.one_sided)
        i, j = [], []
        for node in chosen:
            on = [m for m in bars if node in (model.pi[m], model.pj[m])]
            if not on:
                raise ValueError(f"{self.name}: node {int(node)} is on no bar: no frame")
            m = on[0]
            i.append(int(node))
            j.append(int(model.pj[m] if model.pi[m] == node else model.pi[m]))
        i, j = np.array(i), np.array(j)
        if self.frame_nodes is not None:
            k = np.array(self.frame_nodes, dtype=int)
            if k.shape != i.shape or np.any((k < 0) | (k >= model.n_nodes)):
                raise ValueError(f"{self.name}: frame_nodes must give one node per mount")
            if np.any((k == i) | (k == j)):
                raise ValueError(f"{self.name}: a mount's frame node must not be on its bar")
        else:
            every = set(range(model.n_nodes))
            k = np.array([min(every - {a, b}) for a, b in zip(i, j, strict=True)])
        return i, j, k

    def _weight(self) -> float:
        """The weight of end i in the sensing point: 0.5 (bar midpoint) or 1 (node i)."""
        return 0.5 if getattr(self, "nodes", None) is None else 1.0

    def dim(self, model: TensegrityModel) -> int:
        return len(self._resolve(model)[0]) * model.dim

    def _accelerations(self, model, r, v, u, contact_state=None) -> np.ndarray:
        """(..., n, dim) node accelerations minus gravity (specific force per node), from
        ``model.accelerations`` with the ground's contact forces at ``contact_state``
        (..., n, dim + 1) (None: each configuration's fresh state)."""
        r, v = np.asarray(r, dtype=float), np.asarray(v, dtype=float)
        flat_r = np.ascontiguousarray(r.reshape(-1, model.n_nodes, model.dim))
        flat_v = np.ascontiguousarray(v.reshape(-1, model.n_nodes, model.dim))
        if contact_state is None:
            states = [None] * flat_r.shape[0]
        else:
            states = np.asarray(contact_state, dtype=float).reshape(
                -1, model.n_nodes, model.dim + 1
            )
            if states.shape[0] != flat_r.shape[0]:
                raise ValueError(
                    f"{self.name}: contact_state has {states.shape[0]} configurations for "
                    f"{flat_r.shape[0]}"
                )
        out = np.stack([
            self._stuck(model, rb, vb, model.accelerations(rb, vb, u))
            if cb is None and model.contact is not None
            else model.accelerations(rb, vb, u, contact_state=cb)
            for rb, vb, cb in zip(flat_r, flat_v, states, strict=True)
        ])  # fmt: skip
        return (out - model.gravity).reshape(r.shape)

    @staticmethod
    def _touching_loads(model, r, v, accel):
        """For one configuration with the fresh contact state: (touching (n,) bool, N (n,)
        normal forces N, a_o (n, dim - 1) the tangential accelerations without the ground's
        tangential force, m/s^2)."""
        normal, tangential = model.contact_forces(r, v)
        return normal > 0.0, normal, accel[:, :-1] - tangential * model.inv_mass[:, None]

    def _stuck(self, model, r, v, accel):
        """Node accelerations (n, dim) with unknown anchors (``contact_state=None``): a
        touching node's friction is the quasi-static force that holds it, so its
        tangential acceleration is 0 while the load |m a_o| is within mu_s N, else it
        slides under a_o (1 - mu_k N / |m a_o|) (the kernel's normal force either way)."""
        touching, normal, free = self._touching_loads(model, r, v, accel)
        out = accel.copy()
        for node in np.flatnonzero(touching):
            load = np.linalg.norm(free[node]) / model.inv_mass[node]
            if load <= model.contact.static_friction * normal[node]:
                out[node, :-1] = 0.0
            else:
                out[node, :-1] = free[node] * (
                    1.0 - model.contact.kinetic_friction * normal[node] / load
                )
        return out

    def value(self, model, r, v, u=None, contact_state=None):
        i, j, k = self._resolve(model)
        r = np.asarray(r, dtype=float)
        accel = self._accelerations(model, r, v, u, contact_state)
        w = self._weight()
        point = w * accel[..., i, :] + (1.0 - w) * accel[..., j, :]
        frame = self._frame_vectors(r[..., j, :] - r[..., i, :], r[..., k, :] - r[..., i, :])
        axes = [e for e in frame if e is not None]
        out = np.stack([np.sum(point * e, axis=-1) for e in axes], axis=-1)
        return out.reshape(*out.shape[:-2], -1)

    def reading_bound(self, model: TensegrityModel) -> np.ndarray:
        """10 L omega^2 + 10 |g| (m/s^2)."""
        omega = fastest_frequency(model)
        bound = READING_BOUND_FACTOR * (
            structure_size(model) * omega**2 + float(np.linalg.norm(model.gravity))
        )
        return np.full(self.dim(model), bound)

    def _acceleration_jacobians(self, model, r, v, u, contact_state):
        """(da/dr, da/dv) (n, dim, n, dim) of the node accelerations at one configuration:
        the members' part and, with ground, the contact forces' (flags held)."""
        n, dim = model.n_nodes, model.dim
        unknown = contact_state is None
        if model.contact is None or not unknown:  # the model's own, at the held state
            return model.acceleration_jacobians(r, v, u, contact_state)
        da_dr, da_dv = model.acceleration_jacobians(r, v, u, contact=False)  # the members'
        state = model._contact_state(r, contact_state)
        cr, cv = kernel.contact_acceleration_jacobians(
            r, v, model.contact, state, model.inv_mass, unknown
        )
        cr, cv = cr.reshape(n, dim, n, dim), cv.reshape(n, dim, n, dim)
        # unknown anchors (:meth:`_stuck`): the kernel's normal force, the quasi-static
        # friction in place of its tangential one
        da_dr[:, -1] += cr[:, -1]
        da_dv[:, -1] += cv[:, -1]
        accel = model.accelerations(r, v, u)
        touching, normal, free = self._touching_loads(model, r, v, accel)
        mu_s, mu_k = model.contact.static_friction, model.contact.kinetic_friction
        for node in np.flatnonzero(touching):
            mass = 1.0 / model.inv_mass[node]
            load = np.linalg.norm(free[node]) * mass
            if load <= mu_s * normal[node]:
                da_dr[node, :-1] = 0.0
                da_dv[node, :-1] = 0.0
                continue
            # a = a_o (1 - mu_k N / (m |a_o|)): a_o's derivative is the members' (held
            # in da), N's the kernel's normal row times m
            for d_a, d_c in ((da_dr, cr), (da_dv, cv)):
                d_free = d_a[node, :-1].copy()
                d_normal = mass * d_c[node, -1]
                size = np.linalg.norm(free[node])
                ratio = mu_k * normal[node] / (mass * size)
                unit = free[node] / size
                d_size = np.einsum("a,anb->nb", unit, d_free)
                d_ratio = mu_k * d_normal / (mass * size) - ratio * d_size / size
                d_a[node, :-1] = d_free * (1.0 - ratio) - np.einsum(
                    "a,nb->anb", free[node], d_ratio
                )
        return da_dr, da_dv

    def anchor_jacobian(self, model, r, v, u=None, contact_state=None):
        """(p, n, dim - 1) m/s^2 per m: d reading / d tangential anchor of each node, at one
        configuration r, v (n, dim) with the held ``contact_state`` (n, dim + 1) whose
        anchors are differentiated (flags held; zeros without ground). For an estimator
        that carries the anchors as states (:class:`~tenseg_gym.sensing.anchors.
        ContactAnchorSystem`)."""
        i, j, k = self._resolve(model)
        n, dim = model.n_nodes, model.dim
        out = np.zeros((len(i) * dim, n, dim - 1))
        if model.contact is None:
            return out
        if contact_state is None:
            raise ValueError(f"{self.name}: anchor_jacobian needs the contact_state")
        r = np.ascontiguousarray(r, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        state = model._contact_state(r, contact_state)
        d_accel = kernel.contact_anchor_jacobian(r, v, model.contact, state, model.inv_mass)
        d_accel = d_accel.reshape(n, dim, n, dim - 1)
        w = self._weight()
        frame = self._frame_vectors(r[j] - r[i], r[k] - r[i])
        axes = [e for e in frame if e is not None]
        for b, (a, c) in enumerate(zip(i, j, strict=True)):
            point = w * d_accel[a] + (1.0 - w) * d_accel[c]  # (dim, n, dim - 1)
            for q, e in enumerate(axes):
                out[b * dim + q] = np.einsum("a,anb->nb", e[b], point)
        return out

    def jacobian(self, model, r, v, u=None, contact_state=None):
        i, j, k = self._resolve(model)
        r = np.ascontiguousarray(r, dtype=float)
        v = np.ascontiguousarray(v, dtype=float)
        n, dim = model.n_nodes, model.dim
        accel = self._accelerations(model, r, v, u, contact_state)
        da_dr, da_dv = self._acceleration_jacobians(model, r, v, u, contact_state)
        w = self._weight()
        d_pos = np.zeros((len(i) * dim, n, dim))
        d_vel = np.zeros_like(d_pos)
        for b, (a, c, f) in enumerate(zip(i, j, k, strict=True)):
            point = w * accel[a] + (1.0 - w) * accel[c]
            dpoint_dr = w * da_dr[a] + (1.0 - w) * da_dr[c]  # (dim, n, dim)
            dpoint_dv = w * da_dv[a] + (1.0 - w) * da_dv[c]
            u_, e2, e3, du, de2_dd, de2_dn, de3_dd, de3_dn = self._frame_jacobians(
                r[c] - r[a], r[f] - r[a]
            )
            rows = [(u_, du, np.zeros((dim, dim))), (e2, de2_dd, de2_dn)]
            if dim == 3:
                rows.append((e3, de3_dd, de3_dn))
            for q, (e, de_dd, de_dn) in enumerate(rows):
                row = b * dim + q
                d_pos[row] = np.einsum("a,anb->nb", e, dpoint_dr)
                d_vel[row] = np.einsum("a,anb->nb", e, dpoint_dv)
                g_delta = point @ de_dd
                g_n = point @ de_dn
                d_pos[row, c] += g_delta
                d_pos[row, a] -= g_delta + g_n
                d_pos[row, f] += g_n
        return d_pos, d_vel

    def __repr__(self) -> str:
        where = (
            f"nodes={self.nodes}"
            if getattr(self, "nodes", None) is not None
            else (f"bars={self.bars}")
        )
        return f"Accelerometer({where}, noise_std={self.noise_std.tolist()})"
