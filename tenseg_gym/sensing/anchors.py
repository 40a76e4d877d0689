"""The ground's contact anchors as filter states: a sampled system whose estimate knows
where each stuck end cap is held.

On the ground a stuck node is held by a stiff tangential spring to its anchor (k_t,
:mod:`tenseg_gym.physics.contact`), and the anchor is state: the motion and what an
accelerometer reads depend on it. A :class:`~tenseg_gym.sensing.TensegritySystem` does
not carry it (f starts each sample from fresh anchors, h reads accelerometers with a
quasi-static friction): on a settled PrismRoll-v0 the accelerometer model then misses
the truth's reading at the true state by 1.6-3.4 m/s^2, 30-70 times the noise (README,
"Sensors and consistency"), and no filter on the robot's suite (``imu+contact``) is
consistent.
:class:`ContactAnchorSystem` appends the anchors to the state,

    x_a = [x, a],   a (n (dim - 1),) m, node-major over the tangential axes (x, y in 3-D),

and advances them with the kernel's stick-slip law (the one implementation: the anchors
and their tangents go through the same RK4 substeps as the physics, so F is exact away
from the switching surfaces, with the flags held within a substep; a stuck anchor stays,
a slipping one is dragged, a free node's anchor sits at the node). Accelerometers are
read at the state's anchors, with their exact derivative d h / d a
(``Accelerometer.anchor_jacobian``).

The stuck flags are held data, not state: ``contact_flags`` (n,) (1.0 stuck, 0.0
slipping or free) are the ones f and h start from; the owner advances them along the
estimate (:meth:`ContactAnchorSystem.end_flags` of the posterior mean, before the
predict), as the estimator wrapper does. At an episode start the anchors sit at the
nodes (the physics' fresh contact state): :meth:`ContactAnchorSystem.initial` maps an
(x0, P0) prior to (x_a0, P_a0) accordingly (a = the nodes' tangential positions, fully
correlated with them) and sets the flags of x0.

Process noise: on x the base system's Q *with the ground's springs*
(:meth:`TensegritySystem.ground_process_noise`: at rest the stuck anchors and the normal
springs hold what the members-only Q lets wander), the base q_floor (m^2) on the anchors
(a stuck anchor does not move; a slipping one, dragged by its node, gets the node's noise
only through F: an approximation).

The mean motion under the noise (``noise_samples`` = M > 0): on the ground the noise
enters through the friction cone, so the mean of the next state is not the next state of
the mean. A resting light robot shows it: its feet slip now and then, always the way
their loads push them, and creep (PrismRoll-v0's three feet move 0.5 mm inward in 100
steps), while f at the mean, where every load is inside the cone, never slips. With M > 0
f is the mean of the step over M fixed node-force noise sequences (M / 2 antithetic
pairs, N(0, process_force_std^2) per node, axis and substep as the envs draw them, from a
fixed Philox key: f stays a deterministic function; the pairs cancel the noise's linear
part exactly, so what the mean adds is the nonlinear part: slips). F stays the exact
Jacobian of the noise-free step; the flags advance along the noise-free step of the
mean. Q does not use the samples (their spread, with M of order dim_x, is rank-poor).
The sequences are fixed in the frame of the state's heading (3-D: turned about the
vertical by the inverse of the state's :func:`~tenseg_gym.sensing.rotation.best_rotation`
onto the base system's reference; the noise is isotropic, so each turned sequence has
the same distribution), so f commutes with a turn of the state about the vertical, as the
physics does: the predicted mean does not depend on the (unobservable) heading.

Cost: dim_x grows by n (dim - 1) (12 on the prism, 24 on the icosahedron); f and F are
one compiled tangent step (``kernel.step_tangent_n``) plus, with samples, one batched
plain step of M copies; h and H the sensors' own (plus the anchor columns of the
accelerometers), and advancing the flags (:meth:`ContactAnchorSystem.end_flags`) one
more plain step. In the native vector env each copy runs its own anchored filter (its own
flags; ``estimators.batch.EstimatorArray``, a Python loop over the copies, no compiled
batch), bit for bit the single env's.
"""

from __future__ import annotations

import numpy as np

from estimators import Estimator, make_estimator, register_estimator

from ..physics import kernel
from .rollout import process_forces
from .rotation import best_rotation
from .system import TensegritySystem

#: the Philox key of the fixed noise sequences of ``noise_samples`` (sample j: step j)
NOISE_KEY = np.array([0x5EED, 0xA2C40125], dtype=np.uint64)
#: noise samples of the anchored EKF and quotient EKF by default (the UKF's f runs once
#: a sigma point: there the default is 0, and its Q the members-only one)
DEFAULT_NOISE_SAMPLES = 32

#: d/d heading of a point: the generator of turns about the vertical
_TURN = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]])


class ContactAnchorSystem:
    """A grounded :class:`TensegritySystem` with the tangential contact anchors as states
    (module docstring). Implements ``estimators.NonlinearSystem`` and the fused
    ``f_and_F`` / ``h_and_H`` the EKF uses.

    Args:
        system: the sampled system (its model must have a ground).
        noise_samples: M, an even number >= 0: f is the mean of the step over M fixed
            noise sequences (module docstring); 0 (default): the noise-free step.
        ground_noise: Q on x with the ground's springs (default) or, False, the base
            system's members-only Q (what the anchored filters used before; kept to show
            the difference).

    Attributes: ``base`` the system, ``dim_x`` = base dim_x + n (dim - 1), ``dim_u``,
    ``dim_y``, ``dt``, ``Q``, ``R``, ``measurement_bound`` (the base's), ``contact_flags``
    (n,) the held stuck flags, ``noise_samples``.
    """

    def __init__(
        self, system: TensegritySystem, noise_samples: int = 0, ground_noise: bool = True
    ) -> None:
        if not isinstance(system, TensegritySystem):
            raise TypeError(
                f"ContactAnchorSystem needs a TensegritySystem, got {type(system).__name__}"
            )
        model = system.model
        if model.ground is None:
            raise ValueError(
                "ContactAnchorSystem: the model has no ground: there are no contact anchors"
            )
        self.base = system
        self.model = model
        self.n_nodes, self.dim = model.n_nodes, model.dim
        self.n_anchors = self.n_nodes * (self.dim - 1)
        self.base_dim_x = system.dim_x
        self.dim_x = system.dim_x + self.n_anchors
        self.dim_u = system.dim_u
        self.dim_y = system.dim_y
        self.dt = system.dt
        self.R = system.R
        self.measurement_bound = system.measurement_bound
        if (
            isinstance(noise_samples, bool)
            or not isinstance(noise_samples, int | np.integer)
            or noise_samples < 0
            or noise_samples % 2
        ):
            raise ValueError(
                f"noise_samples must be an even whole number >= 0, got {noise_samples!r}"
            )
        if not isinstance(ground_noise, bool | np.bool_):
            raise ValueError(f"ground_noise must be True or False, got {ground_noise!r}")
        floor = system._q_floor
        self.Q = np.zeros((self.dim_x, self.dim_x))
        self.ground_noise = bool(ground_noise)
        on_x = system.ground_process_noise() if self.ground_noise else system.Q
        self.Q[: self.base_dim_x, : self.base_dim_x] = on_x
        self.Q[self.base_dim_x :, self.base_dim_x :] = floor * np.eye(self.n_anchors)
        # no noise, nothing to average: the plain step
        self.noise_samples = int(noise_samples) if system.process_force_std > 0 else 0
        self._noise_forces = self._fixed_noise_forces(self.noise_samples)
        #: the sequences' noise alone (the external forces taken out), what is turned
        self._noise_part = (
            None if self._noise_forces is None else self._noise_forces - model.external_forces
        )
        q_ref, _ = system.positions(system.reference_state)
        self._reference_positions = q_ref  # (n, dim) m: where the noise's frame is aligned
        #: node-major flat rows of the tangential axes (the anchors' rows in r)
        self._tangential = np.array(
            [i * self.dim + a for i in range(self.n_nodes) for a in range(self.dim - 1)]
        )
        self._anchors_from_x = system._r_from_x[self._tangential]  # a = r_t at the start
        sensor = system.sensor
        self._uses_contact_state = bool(getattr(sensor, "uses_contact_state", False))
        members = getattr(sensor, "sensors", [sensor])
        for member in members:  # d h / d a must be known wherever h reads the anchors
            if getattr(member, "uses_contact_state", False) and not hasattr(
                member, "anchor_jacobian"
            ):
                raise ValueError(
                    f"ContactAnchorSystem: {member.name} reads the contact state but has no "
                    "anchor_jacobian (d reading / d anchor)"
                )
        self._flags = np.zeros(self.n_nodes)
        self._blind: np.ndarray | None = None  # which ground motions the sensor cannot see

    def _fixed_noise_forces(self, samples: int) -> np.ndarray | None:
        """(M, substeps, n, dim) node forces in N: the model's external forces plus
        M / 2 antithetic pairs of N(0, process_force_std^2) noise from a fixed Philox key
        (:data:`NOISE_KEY`); None for M = 0."""
        if samples == 0:
            return None
        half = samples // 2  # the envs' own draws: sequence j is key NOISE_KEY at step j
        drawn = process_forces(self.base, np.tile(NOISE_KEY, (half, 1)), np.arange(half))
        mirrored = 2.0 * self.model.external_forces - drawn  # external - the same noise
        return np.ascontiguousarray(np.concatenate([drawn, mirrored]))

    def _heading_noise_forces(self, r: np.ndarray) -> np.ndarray:
        """(M, substeps, n, dim) N: the fixed noise sequences turned about the vertical
        into the heading of positions r (n, dim) m, the model's external forces added
        unturned: noise n_j becomes R^T n_j with R = best_rotation(r, reference) about z,
        so that a state turned about the vertical is stepped with its noise turned alike.
        f then commutes with such a turn where the physics does (gravity along -z,
        external forces zero or vertical, as on every ground env). The heading is
        atan2 of the mass-weighted match with the reference, which jumps where the
        match vanishes (a pose far from the reference's): f jumps there by the samples'
        error, which F does not see. Turned by plain products, not a matrix product, so
        that no BLAS kernel rounds it. 2-D: as drawn."""
        if self.dim != 3:
            return self._noise_forces
        up = np.array([0.0, 0.0, 1.0])
        R = best_rotation(r, self._reference_positions, self.model.masses, up)
        n = self._noise_part  # rows: (R^T n)^T = n^T R = sum_k n_k R[k]
        turned = n[..., 0:1] * R[0] + n[..., 1:2] * R[1] + n[..., 2:3] * R[2]
        return self.model.external_forces + turned

    def _noise_mean(self, xa: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(dim_x,) the mean over the fixed noise sequences of x_a at the next sample
        from x_a under u (m), with the state's anchors and the held flags."""
        x, _ = self.split(xa)
        base, model = self.base, self.model
        M = self.noise_samples
        r, v = base.positions(x)
        rb = np.broadcast_to(r, (M, *r.shape)).copy()  # the copies, stepped in place
        vb = np.broadcast_to(v, (M, *v.shape)).copy()
        state = np.broadcast_to(self.contact_state(xa), (M, self.n_nodes, self.dim + 1)).copy()
        model.step_batch(
            rb, vb, u, base.physics_dt, substeps=base.substeps,
            forces=self._heading_noise_forces(r), integrator=base.integrator,
            contact_state=state,
        )  # fmt: skip
        X = np.hstack([base.states(rb, vb), state[:, :, : self.dim - 1].reshape(M, -1)])
        return X.mean(axis=0)

    @property
    def contact_flags(self) -> np.ndarray:
        """(n,) the held stuck flags (1.0 stuck, 0.0 slipping or free) that f and h start
        from; set them to a (n,) array of 0s and 1s (validated)."""
        return self._flags

    @contact_flags.setter
    def contact_flags(self, flags: np.ndarray) -> None:
        flags = np.asarray(flags, dtype=float)
        if flags.shape != (self.n_nodes,) or not np.all((flags == 0.0) | (flags == 1.0)):
            raise ValueError(
                f"contact_flags must be ({self.n_nodes},) of 0.0 and 1.0, got shape {flags.shape}"
            )
        self._flags = flags.copy()

    # ----------------------------------------------------------- state maps
    def split(self, xa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x (base dim_x,), anchors (n, dim - 1) m) of x_a (dim_x,) (validated)."""
        xa = np.asarray(xa, dtype=float)
        if xa.shape != (self.dim_x,):
            raise ValueError(f"x must have shape ({self.dim_x},), got {xa.shape}")
        if not np.isfinite(xa).all():
            raise ValueError("x must be finite")
        return xa[: self.base_dim_x], xa[self.base_dim_x :].reshape(self.n_nodes, self.dim - 1)

    def contact_state(self, xa: np.ndarray) -> np.ndarray:
        """(n, dim + 1) the kernel's contact state of x_a: its anchors (columns 0..dim-2),
        column dim-1 unused (0), the held flags (column dim)."""
        _, anchors = self.split(xa)
        state = np.zeros((self.n_nodes, self.dim + 1))
        state[:, : self.dim - 1] = anchors
        state[:, self.dim] = self._flags
        return state

    def initial(self, x0: np.ndarray, P0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(x_a0 (dim_x,), P_a0 (dim_x, dim_x)) of a prior (x0, P0) on the base state at an
        episode start, where every anchor sits at its node: a = T x with T the tangential
        rows of the position map, P_a0 = [I; T] P0 [I; T]^T + q_floor I. Sets
        ``contact_flags`` to x0's (touching nodes stuck)."""
        x0 = self.base._check_x(x0)
        P0 = np.asarray(P0, dtype=float)
        if P0.shape != (self.base_dim_x, self.base_dim_x):
            raise ValueError(
                f"P0 must have shape ({self.base_dim_x}, {self.base_dim_x}), got {P0.shape}"
            )
        r, _ = self.base.positions(x0)
        self.contact_flags = self.model.initial_contact_state(r)[:, self.dim].copy()
        lift = np.vstack([np.eye(self.base_dim_x), self._anchors_from_x])
        Pa = lift @ P0 @ lift.T + self.base._q_floor * np.eye(self.dim_x)
        # the anchors from the nodes' positions themselves (not lift @ x0, whose product
        # rounds differently under another BLAS kernel): exactly at the nodes everywhere
        return np.concatenate([x0, r[:, : self.dim - 1].ravel()]), 0.5 * (Pa + Pa.T)

    # ------------------------------------------------------------- dynamics
    def _step(self, xa, u, tangents):
        x, anchors = self.split(xa)
        model, base = self.model, self.base
        u = self._control(u)
        r, v = base.positions(x)
        r, v = np.ascontiguousarray(r), np.ascontiguousarray(v)
        state = self.contact_state(xa)
        rest = model.rest_lengths(u)
        if not tangents:
            kernel.step_n(
                r, v, base.substeps, base.physics_dt, base.method, model.law, rest,
                model.inv_mass, model.external_forces, model.gravity, model.contact, state,
                base._work,
            )  # fmt: skip
            return r, v, state, None
        d, k = self.dim_x, self.dim_u
        bx = self.base_dim_x
        size = self.n_nodes * self.dim
        tr = np.zeros((size, d + k))
        tv = np.zeros((size, d + k))
        ta = np.zeros((size, d + k))
        tr[:, :bx] = base._r_from_tangent[:, :bx]
        tr[:, d:] = base._r_from_tangent[:, bx:]
        tv[:, :bx] = base._v_from_tangent[:, :bx]
        tv[:, d:] = base._v_from_tangent[:, bx:]
        ta[self._tangential, bx + np.arange(self.n_anchors)] = 1.0
        kernel.step_tangent_n(
            r, v, tr, tv, base.substeps, d, base.physics_dt, base.method, model.law, rest,
            model.inv_mass, model.external_forces, model.gravity, model.contact, state, ta,
            model.actuated, base._work,
        )  # fmt: skip
        jac = base._x_from_r @ tr + base._x_from_v @ tv
        F = np.vstack([jac[:, :d], ta[self._tangential, :d]])
        return r, v, state, F

    def _next(self, r, v, state) -> np.ndarray:
        x = self.base.states(r[None], v[None])[0]
        return np.concatenate([x, state[:, : self.dim - 1].ravel()])

    def f(self, xa: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x_a at the next sample (dim_x,): the base step with the state's anchors and the
        held flags; the anchors as the kernel's stick-slip law moves them. With
        ``noise_samples`` > 0 the mean of that step over the fixed noise sequences."""
        if self.noise_samples:
            return self._noise_mean(xa, self._control(u))
        r, v, state, _ = self._step(xa, u, tangents=False)
        return self._next(r, v, state)

    def _control(self, u: np.ndarray | None) -> np.ndarray:
        """(dim_u,) u checked (None: zeros), held by the base for its sensors."""
        u = self.model.check_control(u if u is not None else np.zeros(self.dim_u))
        self.base.held_control = u
        return u

    def F(self, xa: np.ndarray, u: np.ndarray) -> np.ndarray:
        """df/dx_a (dim_x, dim_x), exact (tangents through the same substeps)."""
        return self.f_and_F(xa, u)[1]

    def f_and_F(self, xa: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f (dim_x,), F (dim_x, dim_x)) from one tangent step (F of the noise-free step;
        f with ``noise_samples`` > 0 the samples' mean, as :meth:`f`)."""
        r, v, state, F = self._step(xa, u, tangents=True)
        if self.noise_samples:
            return self._noise_mean(xa, self._control(u)), F
        return self._next(r, v, state), F

    def end_flags(self, xa: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(n,) the stuck flags at the end of the sample started at x_a under u (what
        ``contact_flags`` becomes when x_a is the estimate the filter predicts from)."""
        _, _, state, _ = self._step(xa, u, tangents=False)
        return state[:, self.dim].copy()

    # ------------------------------------------------------------- symmetry
    def canonical(self, xa: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_c (dim_x,), N (dim_x, k), A (k, dim_x)): the ``estimators`` protocol
        ``Symmetry`` for the motions a level, isotropic ground cannot tell apart: a turn
        about the vertical (heading) and a horizontal translation, of the nodes and their
        anchors together (3-D only), those of them the sensor cannot see
        (k = 3 for the robot's sensors: lengths, bar-frame IMUs, contact heights, a stuck
        contact's claimed velocity 0 turned into itself; k = 0 with ranges to fixed
        anchors, which see both). The physics is unchanged by them.

        x_c: x_a turned about the vertical through its centre of mass by the best such
        rotation onto the base system's reference (mass-weighted, :func:`~tenseg_gym.
        sensing.rotation.best_rotation` about z), and moved horizontally to the
        reference's centre of mass (height kept). N: the tangents at x_c (x units per rad,
        per m); A: the orbit coordinates to first order, A N = I, reading the nodes only
        (the heading as :meth:`TensegritySystem.canonical` reads a rotation; the
        horizontal centre of mass).
        """
        x, anchors = self.split(xa)
        base, model = self.base, self.model
        if self.dim != 3:
            raise ValueError("ContactAnchorSystem.canonical: 3-D structures only")
        blind = self._blind_ground_motions()
        if not blind.any():
            return xa.copy(), np.zeros((self.dim_x, 0)), np.zeros((0, self.dim_x))
        masses = model.masses
        r, v = base.positions(x)
        q_full, _ = base.positions(base.reference_state)
        com = np.average(r, axis=0, weights=masses)
        q_com = np.average(q_full, axis=0, weights=masses)
        q = q_full - q_com
        up = np.array([0.0, 0.0, 1.0])
        R = best_rotation(r - com, q, masses, up) if blind[0] else np.eye(3)
        p, v = (r - com) @ R.T, v @ R.T
        held = np.zeros((self.n_nodes, 3))  # the anchors as points, about the centre
        held[:, :2] = anchors - com[:2]
        held = held @ R.T
        centre = np.array([q_com[0], q_com[1], com[2]]) if blind[1] else com
        x_c = base.states((p + centre)[None], v[None])[0]
        anchors_c = held[:, :2] + centre[:2]
        turn, *moves = self._ground_tangents(p, v, held)
        mass = np.repeat(masses, 3)
        heading = np.zeros(self.dim_x)
        heading[: self.base_dim_x] = (mass * (q @ _TURN.T).ravel()) @ base._r_from_x
        heading /= heading @ turn
        tangents, readouts = [], []
        if blind[0]:
            tangents.append(turn)
            readouts.append(heading)
        if blind[1]:
            for axis, move in enumerate(moves):
                tangents.append(move)
                readout = np.zeros(self.dim_x)
                readout[2 * base.n_z + axis] = 1.0  # the centre of mass (x holds it)
                readouts.append(readout)
        xa_c = np.concatenate([x_c, anchors_c.ravel()])
        return xa_c, np.stack(tangents, axis=1), np.stack(readouts)

    def _ground_tangents(self, p: np.ndarray, v: np.ndarray, held: np.ndarray) -> list:
        """[turn, move x, move y], each (dim_x,): the tangents of the heading (per rad)
        and of the horizontal translations (per m) at nodes p (n, 3) about the centre of
        mass (x units), velocities v (n, 3) and anchors ``held`` (n, 3) about it."""
        base = self.base
        turn = np.concatenate(
            [base.states((p @ _TURN.T)[None], (v @ _TURN.T)[None])[0],
             (held @ _TURN.T)[:, :2].ravel()]
        )  # fmt: skip
        out = [turn]
        for axis in range(2):
            shift = np.zeros_like(p)
            shift[:, axis] = 1.0
            move = np.zeros((self.n_nodes, 2))
            move[:, axis] = 1.0
            still = base.states(shift[None], np.zeros_like(v)[None])[0]
            out.append(np.concatenate([still, move.ravel()]))
        return out

    def _blind_ground_motions(self) -> np.ndarray:
        """(2,) bool: whether the sensor cannot see (heading, horizontal translation) of
        the nodes with their anchors, to first order at the base system's reference (its
        H, with the reference's flags, against the motions' tangents; relative tolerance
        1e-7; under no rest-length change, whatever control the shared base holds: the
        same answer for every copy of a vector env), found once."""
        if self._blind is None:
            base = self.base
            r, v = base.positions(base.reference_state)
            flags, held_control = self._flags, base.held_control
            self._flags = self.model.initial_contact_state(r)[:, self.dim].copy()
            base.held_control = np.zeros(self.dim_u)
            try:
                H = self.H(np.concatenate([base.reference_state, r[:, : self.dim - 1].ravel()]))
            finally:
                self._flags, base.held_control = flags, held_control
            com = np.average(r, axis=0, weights=self.model.masses)
            held = np.zeros_like(r)
            held[:, :2] = r[:, :2] - com[:2]
            tol = 1e-7 * max(np.linalg.norm(H), 1e-300)
            unseen = [
                np.linalg.norm(H @ t) <= tol * np.linalg.norm(t)
                for t in self._ground_tangents(r - com, v, held)
            ]
            self._blind = np.array([unseen[0], unseen[1] and unseen[2]])
        return self._blind

    # ---------------------------------------------------------- measurement
    def _options(self, xa):
        options = {}
        if self.base._uses_control:
            options["u"] = self.base.held_control
        if self._uses_contact_state:
            options["contact_state"] = self.contact_state(xa)
        return options

    def h(self, xa: np.ndarray) -> np.ndarray:
        """The sensor's noise-free reading (dim_y,) of x_a, accelerometers at its anchors
        (under the held control)."""
        x, _ = self.split(xa)
        r, v = self.base.positions(x)
        return self.base.sensor.value(self.model, r, v, **self._options(xa))

    def H(self, xa: np.ndarray) -> np.ndarray:
        """dh/dx_a (dim_y, dim_x): the sensor's Jacobian in x and, for the members that
        read the contact state, in the anchors."""
        return self.h_and_H(xa)[1]

    def h_and_H(self, xa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h (dim_y,), H (dim_y, dim_x)) from one evaluation of the sensor."""
        x, _ = self.split(xa)
        base, model = self.base, self.model
        r, v = base.positions(x)
        options = self._options(xa)
        y = base.sensor.value(model, r, v, **options)
        d_pos, d_vel = base.sensor.jacobian(model, r, v, **options)
        p = d_pos.shape[0]
        H = np.zeros((p, self.dim_x))
        H[:, : self.base_dim_x] = (
            d_pos.reshape(p, -1) @ base._r_from_x + d_vel.reshape(p, -1) @ base._v_from_x
        )
        if self._uses_contact_state and hasattr(base.sensor, "anchor_jacobian"):
            H[:, self.base_dim_x :] = base.sensor.anchor_jacobian(model, r, v, **options).reshape(
                p, -1
            )
        return y, H

    def __repr__(self) -> str:
        return f"ContactAnchorSystem({self.base!r}, dim_x={self.dim_x})"


#: the filters that run on a ContactAnchorSystem; each is registered as "<name>+anchors"
ANCHORED_BASES = ("ekf", "iekf", "ukf", "quotient-ekf")


def anchored_name(estimator: object, system: TensegritySystem) -> str:
    """The registered name of ``estimator`` run on the contact anchors of ``system``
    (``"ekf"`` -> ``"ekf+anchors"``): what ``contact_anchors=True`` asks of an env's
    estimator. ValueError, naming the option, for a filter that does not run on the
    anchors (by name, one of :data:`ANCHORED_BASES`) or a system off the ground."""
    if estimator not in ANCHORED_BASES:
        raise ValueError(f"contact_anchors runs {ANCHORED_BASES} (by name), got {estimator!r}")
    if system.model.ground is None:
        raise ValueError(
            "contact_anchors=True needs an env on the ground (e.g. "
            "TensegGym/PrismRoll-v0, TensegGym/IcosahedronRoll-v0)"
        )
    return f"{estimator}+anchors"


class AnchoredFilter(Estimator):
    """A filter on the :class:`ContactAnchorSystem` of ``system`` that presents itself as
    a filter on ``system``: ``x``, ``P``, ``x_post``, ``P_post`` are the base state's (the
    anchors marginalised out: dim_x = ``system.dim_x``), ``anchors`` (n, dim - 1) m their
    estimate. It owns the stuck flags: each predict first advances them along its
    posterior mean (:meth:`ContactAnchorSystem.end_flags`), so that the update reads the
    sensors with the flags of the step's end. Readings beyond ``measurement_bound`` are
    rejected by this filter (counted in ``rejected``); covariance repairs are the inner
    filter's (``inner.repairs``); x and P are read-only views of the inner filter's.

    Registered as ``"ekf+anchors"``, ``"iekf+anchors"``, ``"ukf+anchors"`` and
    ``"quotient-ekf+anchors"`` (``estimators.make_estimator``,
    ``tenseg_gym.sensing.build_estimator``, ``gym.make(..., estimator=...)``, ``tenseg bench
    --estimators``).

    Args:
        base: the filter on the augmented state, one of :data:`ANCHORED_BASES`.
        system: a grounded :class:`TensegritySystem`.
        x0: (dim_x,) prior of the base state (default its reference state).
        P0: (dim_x, dim_x) its covariance (required); the anchors start at the nodes.
        noise_samples: the predict's mean over that many fixed noise sequences
            (:class:`ContactAnchorSystem`); default :data:`DEFAULT_NOISE_SAMPLES` for the
            EKF, the iterated EKF and the quotient EKF, 0 (the noise-free step) for the
            UKF.
        ground_noise: Q with the ground's springs (:class:`ContactAnchorSystem`); default
            True for the EKF, the iterated EKF and the quotient EKF, False for the UKF (on
            PrismRoll-v0 the UKF with anchors is overconfident either way, and more so
            with it: shape ANEES median 59.9 without, 420 with, 464 with the samples too;
            README).
        **options: for ``estimators.make_estimator(base, ...)``.
    """

    def __init__(
        self,
        base: str,
        system: TensegritySystem,
        x0: np.ndarray | None = None,
        P0: np.ndarray | None = None,
        noise_samples: int | None = None,
        ground_noise: bool | None = None,
        **options,
    ) -> None:
        if base not in ANCHORED_BASES:
            raise ValueError(f"an anchored filter runs one of {ANCHORED_BASES}, got {base!r}")
        if not isinstance(system, TensegritySystem):
            raise TypeError(f"{base}+anchors needs a TensegritySystem, got {type(system).__name__}")
        if system.model.ground is None:
            raise ValueError(
                f"{base}+anchors needs a model on the ground (an env such as "
                "TensegGym/PrismRoll-v0 or TensegGym/IcosahedronRoll-v0): without ground "
                "there are no contact anchors"
            )
        if P0 is None:
            raise ValueError(f"{base}+anchors needs P0, the prior covariance of the state")
        if noise_samples is None:
            noise_samples = 0 if base == "ukf" else DEFAULT_NOISE_SAMPLES
        if ground_noise is None:
            ground_noise = base != "ukf"
        self.plant = ContactAnchorSystem(system, noise_samples, ground_noise)
        #: the system this filter presents itself on (the plant's base: what its x is of,
        #: and whose ``held_control`` its accelerometers read under)
        self.system = system
        self._reference = system.reference_state
        x0 = self._reference if x0 is None else x0
        xa0, Pa0 = self.plant.initial(x0, P0)
        bound = options.pop("measurement_bound", None)
        # readings beyond the bound are rejected (and counted) here, once: the inner
        # filter takes no bound of its own
        self.inner = make_estimator(
            base, self.plant, x0=xa0, P0=Pa0, measurement_bound=np.inf, **options
        )
        self.name = f"{base}+anchors"
        self.inner.name = self.name  # its errors name this filter
        super().__init__(
            system.dim_x, system.dim_u, system.dim_y, measurement_bound=bound, system=system
        )
        self.reset(x0, P0)

    @property
    def x(self) -> np.ndarray:
        return self.inner.x[: self.dim_x]

    @property
    def P(self) -> np.ndarray | None:
        P = self.inner.P
        return None if P is None else P[: self.dim_x, : self.dim_x]

    @property
    def anchors(self) -> np.ndarray:
        """(n, dim - 1) m, the posterior estimate of the tangential anchors."""
        return self.plant.split(self.inner.x_post)[1].copy()

    def reset(self, x0: np.ndarray | None = None, P0: np.ndarray | None = None) -> None:
        """Restart from x0 (dim_x,) (default the system's reference state) and P0
        (dim_x, dim_x) (required), the anchors at the nodes."""
        if P0 is None:
            raise ValueError(f"{self.name}: reset needs P0, the prior covariance of the state")
        super().reset(self._reference if x0 is None else x0, P0)

    def _reset(self, x0: np.ndarray, P0: np.ndarray | None) -> None:
        self.inner.reset(*self.plant.initial(x0, P0))

    def _predict(self, u: np.ndarray) -> None:
        # the flags at the end of this step, along the mean it starts from (the posterior
        # after an update; the prior when two predicts follow each other)
        flags = self.plant.end_flags(self.inner.x, u)
        self.inner.predict(u)
        self.plant.contact_flags = flags

    def _update(self, y: np.ndarray, rows: np.ndarray) -> None:
        full = np.full(self.dim_y, np.nan)
        full[rows] = y
        self.inner.update(full)
        self.y_res, self.S = self.inner.y_res, self.inner.S

    def _skip_update(self) -> None:
        self.inner.update(np.full(self.dim_y, np.nan))


def _anchored_factory(base: str):
    def factory(system, **kwargs) -> AnchoredFilter:
        return AnchoredFilter(base, system, **kwargs)

    return factory


for _base in ANCHORED_BASES:
    register_estimator(f"{_base}+anchors", _anchored_factory(_base))
