"""The sampled tensegrity as a system the estimators understand.

:class:`TensegritySystem` implements the ``estimators.NonlinearSystem`` protocol for a
:class:`TensegrityModel` watched by a :class:`Sensor`:

    x[k+1] = f(x[k], u[k]) + w[k],    y[k] = h(x[k]) + v[k]

where f is ``substeps`` steps of the compiled integrator (RK4 by default) over one
sample time ``dt`` with the control u (rest-length changes, m) held, and F = df/dx,
G = df/du are its *exact* Jacobians, carried through the same steps as tangents
(RK4 on the variational equation), not finite differences.

State: x = [z, z_dot] (2 n_z,) in the model's minimal coordinates; if the sensor sees
the centre of mass (motion capture) or ``include_com=True``, x = [z, z_dot, r_C, v_C]
(2 n_z + 2 dim,).

Ground contact: when the model has a ground, the motion depends on the absolute pose,
so x always carries the centre of mass (``include_com`` is forced on), and on the
contact state (anchors and stuck flags, see :mod:`tenseg_gym.physics.contact`), which
is not part of x. f stays a pure function of (x, u): by default
(``contact_state = None``) each call starts from the *fresh* contact state of x's own
positions (every anchor at its node, the touching nodes stuck), and F differentiates
that choice too (the anchors move with x); or the owner sets ``system.contact_state``
to a held (n, dim + 1) array (e.g. the contact state of the trajectory it advanced
along), which f reads and never changes, and F treats as data. Over one sample the
anchors then evolve inside f as the kernel's stick-slip law says. Q (below) is built
from the members' linearisation only: the ground's springs are not in it
(:meth:`TensegritySystem.ground_process_noise` adds them; the anchored filters, whose
state holds the anchors, use that one). A sensor that
reads the contact forces (an accelerometer on the ground, ``uses_contact_state``) is read
by h and H at the same contact state: the held one, or the fresh one of x.

Process noise: random node forces, independent N(0, process_force_std^2) per node and
axis, held over each physics substep (that is how the environments inject it). Q is
that noise mapped through the linearised substep dynamics at the reference
configuration: Q = sum_s Phi^s Gamma S Gamma^T Phi^s^T, with Phi, Gamma the exact
zero-order-hold maps of one substep. Measurement noise: R from the sensor.

Batched evaluation (optional extras of the protocol, used by the UKF when present):
``f_batch(X (s, dim_x), u) -> (s, dim_x)`` steps s states in one compiled call
(``TensegrityModel.step_batch``) and ``h_batch(X (s, dim_x)) -> (s, dim_y)`` reads them;
both agree with ``f`` and ``h`` row by row.
"""

from __future__ import annotations

import numbers

import numba
import numpy as np
import scipy.linalg
from numba import njit

from estimators import LinearSystem, zoh

from ..physics import kernel
from ..physics.contact import Ground
from ..physics.coordinates import flat_index
from ..physics.model import TensegrityModel
from ..physics.stability import check_time_step
from .batch_kernels import lengths_and_jacobians, sampled_steps_and_jacobians
from .pair_shape import pair_difference_maps, pair_shape, pair_shape_moments
from .rotation import best_rotation
from .sensors import NodeDistanceSensor, Sensor


def _is_real(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


@njit(cache=True)
def apply_state_maps(r_flat, v_flat, x_from_r, x_from_v):
    """x (B, d) = r_flat x_from_r^T + v_flat x_from_v^T for r_flat, v_flat (B, n*dim) and
    maps (d, n*dim), as loops, so that each row's numbers do not depend on B: every row
    sums its terms in the order c = 0, 1, ..., with the copies side by side (innermost,
    in SIMD registers).

    A term with a zero weight is left out (x's position rows do not read v, its velocity
    rows not r): for finite r, v that gives the numbers of the full sum, since adding
    +-0 to a sum that starts at +0 changes no bit.
    """
    batch, size = r_flat.shape
    d = x_from_r.shape[0]
    r_t = np.ascontiguousarray(r_flat.T)  # (size, B): the copies innermost
    v_t = np.ascontiguousarray(v_flat.T)
    total = np.empty(batch)
    out = np.empty((batch, d))
    for row in range(d):
        for b in range(batch):
            total[b] = 0.0
        for c in range(size):
            wr = x_from_r[row, c]
            wv = x_from_v[row, c]
            rc = r_t[c]
            vc = v_t[c]
            if wr != 0.0 and wv != 0.0:
                for b in range(batch):
                    total[b] += wr * rc[b] + wv * vc[b]
            elif wr != 0.0:
                for b in range(batch):
                    total[b] += wr * rc[b]
            elif wv != 0.0:
                for b in range(batch):
                    total[b] += wv * vc[b]
        for b in range(batch):
            out[b, row] = total[b]
    return out


#: bytes of dense matrices above which :class:`TensegritySystem` refuses to build unless
#: asked (``max_bytes=``)
MAX_SYSTEM_BYTES = 2e9


def estimated_bytes(model: TensegrityModel, include_com: bool = False) -> dict[str, float]:
    """Estimated bytes a :class:`TensegritySystem` (and a filter on it) allocates, by part:

    ``"maps"``: the model's dense maps not built yet (``TensegrityModel.map_cost``);
    ``"system"``: the system's own state maps and tangent seeds (about 10 (n dim) dim_x
    numbers); ``"per_covariance"``: one (dim_x, dim_x) matrix, of which Q, the Van Loan
    block of its discretisation (4x), an EKF's P and F and the UKF's sigma points each
    take one or more; ``"total"``: maps + system + 8 covariances, about what a system
    with an EKF holds (measured on tower-30 and tower-60: held 1.08x this, peak while
    building 1.85x). Linear-size arrays are left out.
    """
    dim_x = 2 * model.n_z + (2 * model.dim if include_com else 0)
    size = model.n_nodes * model.dim
    maps = model.map_cost(unbuilt_only=True)["total"]
    system = 8.0 * (10 * size * (dim_x + model.n_controls))
    per_covariance = 8.0 * dim_x**2
    return {
        "maps": maps,
        "system": system,
        "per_covariance": per_covariance,
        "total": maps + system + 8 * per_covariance,
    }


def _check_size(model: TensegrityModel, include_com: bool, max_bytes: float) -> None:
    if not (_is_real(max_bytes) and max_bytes > 0):
        raise ValueError(f"max_bytes must be a positive number of bytes or None, got {max_bytes!r}")
    cost = estimated_bytes(model, include_com)
    if cost["total"] > max_bytes:
        dim_x = 2 * model.n_z + (2 * model.dim if include_com else 0)
        raise ValueError(
            f"a TensegritySystem on {model.structure.name} ({model.n_nodes} nodes, dim_x = "
            f"{dim_x}) needs about {cost['total'] / 1e9:.1f} GB of dense matrices (model maps "
            f"{cost['maps'] / 1e9:.1f} GB, system maps {cost['system'] / 1e9:.1f} GB, "
            f"{cost['per_covariance'] / 1e9:.2f} GB per dim_x^2 matrix such as P, F, Q) and "
            f"~{2.0 * dim_x**3:.1e} flops per filter step, more than max_bytes = "
            f"{max_bytes / 1e9:.1f} GB; pass max_bytes=None (or a larger bound) to build it anyway"
        )


class TensegritySystem:
    """A sampled :class:`TensegrityModel` with a sensor (see the module docstring).

    Args:
        model: the model (its gravity and external forces are part of f).
        dt: sample time in s (one estimator step, one env control step).
        sensor: a :class:`Sensor`, default the paper's delta_12.
        substeps: physics steps per sample; the physics step is dt / substeps.
        integrator: ``"rk4"`` or ``"symplectic-euler"``.
        process_force_std: N, standard deviation of the random node forces.
        include_com: estimate the centre of mass too (default: when the sensor sees it).
        q_floor: added to Q's diagonal (units of x^2) to keep it positive definite when
            process_force_std is 0 (default 1e-12).
        reference: (n, dim) node positions of the linearisation point of Q and of
            :meth:`continuous_linearization` (default the structure's nodes; the envs pass
            their equilibrium).
        max_bytes: refuse (ValueError, with the estimate) a system whose dense matrices
            would take more than this many bytes (:func:`estimated_bytes`; default
            ``MAX_SYSTEM_BYTES``, 2 GB); None builds it whatever the size. Everything
            here is dense in dim_x = 2 (n-1) dim: a filter on tower-1000 (18k states)
            needs tens of GB and O(dim_x^3) flops a step, not a reasonable default.
        ground: run the model on this ground (``model.with_ground``); default the
            model's own. With ground, x includes the centre of mass (module docstring).

    Attribute ``contact_state``: None (default: fresh contact state of each x) or a held
    (n, dim + 1) contact state that f, F and f_batch start from (module docstring).

    f, F and G share a one-entry cache: the arrays they return are read-only.
    """

    def __init__(
        self,
        model: TensegrityModel,
        dt: float,
        sensor: Sensor | None = None,
        substeps: int = 1,
        integrator: str = "rk4",
        process_force_std: float = 0.0,
        include_com: bool | None = None,
        q_floor: float = 1e-12,
        reference: np.ndarray | None = None,
        max_bytes: float | None = MAX_SYSTEM_BYTES,
        ground: Ground | None = None,
    ) -> None:
        if ground is not None:
            if model.ground is not None and model.ground != ground:
                raise ValueError("TensegritySystem: the model already has a different ground")
            model = model.with_ground(ground)
        if model.ground is not None:
            if include_com is False:
                raise ValueError(
                    "with ground the dynamics depend on the absolute pose: include_com must "
                    "be on (or None)"
                )
            include_com = True
        if not (_is_real(dt) and np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if not (isinstance(substeps, int | np.integer) and substeps >= 1):
            raise ValueError(f"substeps must be a whole number >= 1, got {substeps!r}")
        if integrator not in ("rk4", "symplectic-euler"):
            raise ValueError(f"integrator must be 'rk4' or 'symplectic-euler', got {integrator!r}")
        if not (
            _is_real(process_force_std)
            and np.isfinite(process_force_std)
            and process_force_std >= 0
        ):
            raise ValueError(f"process_force_std must be >= 0 N, got {process_force_std!r}")
        self.model = model
        self.sensor = sensor if sensor is not None else NodeDistanceSensor()
        self.dt = float(dt)
        self.substeps = int(substeps)
        self.physics_dt = self.dt / self.substeps
        what = f"the physics step (dt / substeps = {dt:g} s / {substeps})"
        check_time_step(model, self.physics_dt, integrator, what)
        self.method = kernel.METHODS[integrator]
        self.integrator = integrator
        self.process_force_std = float(process_force_std)
        self.include_com = self.sensor.sees_com if include_com is None else bool(include_com)
        if self.sensor.sees_com and not self.include_com:
            raise ValueError(f"{self.sensor.name} sees the centre of mass: include_com must be on")
        if max_bytes is not None:
            _check_size(model, self.include_com, max_bytes)
        n, dim, n_z = model.n_nodes, model.dim, model.n_z
        self.n_z = n_z
        self.dim_x = 2 * n_z + (2 * dim if self.include_com else 0)
        self.dim_u = model.n_controls
        self.dim_y = self.sensor.dim(model)
        size = n * dim
        # the state maps, between x and node-major flat positions r (n*dim,): z = z_map r
        # (the model's), r - r_C = positions_from_z z, r_C = com_weights r
        order = flat_index(n, dim, model.ordering).ravel()
        self._positions_from_z = np.ascontiguousarray(model.position_map[order])  # (size, n_z)
        self._z_from_positions = model.z_map  # (n_z, size)
        self._translation = np.tile(np.eye(dim), (n, 1))  # (size, dim)
        self._com_weights = np.kron(model.masses / model.masses.sum(), np.eye(dim))  # (dim, size)
        self._seed_tangent = np.zeros((2 * size, self.dim_x + self.dim_u))  # d(r, v)/d(x, u)
        self._seed_tangent[:size, :n_z] = self._positions_from_z
        self._seed_tangent[size:, n_z : 2 * n_z] = self._positions_from_z
        if self.include_com:
            self._seed_tangent[:size, 2 * n_z : 2 * n_z + dim] = self._translation
            self._seed_tangent[size:, 2 * n_z + dim : self.dim_x] = self._translation
        self._work = np.empty((8, n, dim))
        self._size = size
        self._r_from_x = np.zeros((size, self.dim_x))  # node-major flat r = M x[:dim_x]
        self._r_from_x[:, :n_z] = self._positions_from_z
        self._v_from_x = np.zeros((size, self.dim_x))
        self._v_from_x[:, n_z : 2 * n_z] = self._positions_from_z
        if self.include_com:
            self._r_from_x[:, 2 * n_z : 2 * n_z + dim] = self._translation
            self._v_from_x[:, 2 * n_z + dim :] = self._translation
        self._x_from_r, self._x_from_v = self._state_maps()
        self._x_from_rv = np.hstack([self._x_from_r, self._x_from_v])  # (dim_x, 2 size)
        self._rv_from_x = np.vstack([self._r_from_x, self._v_from_x])  # (2 size, dim_x)
        self._length_maps = self._difference_maps()
        self._r_from_tangent = np.ascontiguousarray(self._seed_tangent[:size])
        self._v_from_tangent = np.ascontiguousarray(self._seed_tangent[size:])
        self._H_const: np.ndarray | None = None  # H of a sensor with a constant Jacobian
        self._blind: tuple[np.ndarray, list[int]] | None = None  # quotient's motions
        self._pair_maps: np.ndarray | None = None  # (P, dim, n_z), built on first use
        self._uses_control = bool(getattr(self.sensor, "uses_control", False))
        self._uses_contact_state = bool(getattr(self.sensor, "uses_contact_state", False))
        #: (dim_u,) the control of the last step (f, F, G, f_and_F, f_batch), m: what a
        #: sensor that reads the dynamics (an accelerometer) is read under by h and H
        self.held_control = np.zeros(model.n_controls)
        self._cache_key: bytes | None = None
        self.contact_state: np.ndarray | None = None
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self.R = self.sensor.R(model)
        #: (dim_y,) largest plausible |reading| (``estimators.BoundedMeasurement``)
        self.measurement_bound = self.sensor.reading_bound(model)
        reference = model.structure.nodes if reference is None else reference
        self.reference_state = self.state(reference, np.zeros((n, dim)))
        self.Q = self._process_noise(q_floor)

    # --------------------------------------------------------- conversions
    def state(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """x (dim_x,) from node positions and velocities (n, dim) (validated)."""
        r = self.model._positions(r, "r")
        v = self.model._positions(v, "v")
        return self.states(r[None], v[None])[0]

    def states(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """x (B, dim_x) of B configurations r, v (B, n, dim), unchecked: the one map from
        (r, v) to x. Each row's numbers do not depend on B (compiled loops, no BLAS)."""
        batch = r.shape[0]
        return apply_state_maps(
            np.ascontiguousarray(r).reshape(batch, self._size),
            np.ascontiguousarray(v).reshape(batch, self._size),
            self._x_from_r,
            self._x_from_v,
        )

    def positions(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Node positions and velocities (n, dim) of x; centre of mass at 0 unless estimated."""
        x = self._check_x(x)
        shape = (self.model.n_nodes, self.model.dim)
        return (self._r_from_x @ x).reshape(shape), (self._v_from_x @ x).reshape(shape)

    def _state_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """(dim_x, size) maps from node-major flat r and v to x (the rows of ``state``)."""
        n_z, dim, size = self.n_z, self.model.dim, self._size
        from_r = np.zeros((self.dim_x, size))
        from_v = np.zeros((self.dim_x, size))
        from_r[:n_z] = self._z_from_positions
        from_v[n_z : 2 * n_z] = self._z_from_positions
        if self.include_com:
            from_r[2 * n_z : 2 * n_z + dim] = self._com_weights
            from_v[2 * n_z + dim :] = self._com_weights
        return from_r, from_v

    def _difference_maps(self) -> np.ndarray | None:
        """(p, dim, dim_x) maps D_k with D_k x = r_j - r_i for a sensor that reads the
        lengths of members (i, j) (``Sensor.length_ends``), else None."""
        ends = self.sensor.length_ends(self.model)
        if ends is None:
            return None
        dim = self.model.dim
        r_rows = self._r_from_x.reshape(self.model.n_nodes, dim, self.dim_x)
        return np.ascontiguousarray(r_rows[ends[1]] - r_rows[ends[0]])

    def state_covariance(self, position_std: float, velocity_std: float) -> np.ndarray:
        """(dim_x, dim_x) covariance of x for independent N(0, position_std^2) node
        displacements (m) and N(0, velocity_std^2) node velocities (m/s), plus 1e-12 I.

        Exact: x is linear in (r, v).
        """
        P = position_std**2 * self._x_from_r @ self._x_from_r.T
        P += velocity_std**2 * self._x_from_v @ self._x_from_v.T
        return 0.5 * (P + P.T) + 1e-12 * np.eye(self.dim_x)

    def _batch_positions(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        X = np.asarray(X, dtype=float)
        if X.ndim != 2 or X.shape[1] != self.dim_x:
            raise ValueError(f"X must have shape (s, {self.dim_x}), got {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("X must be finite")
        shape = (X.shape[0], self.model.n_nodes, self.model.dim)
        return (X @ self._r_from_x.T).reshape(shape), (X @ self._v_from_x.T).reshape(shape)

    # ----------------------------------------------------- rigid motions
    def rigid_motion_directions(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """(D (dim_x, k), V (dim_x, k), names) at x (dim_x,): the tangents of the rigid
        motions of the whole structure and of their rates.

        Column i of D moves positions and velocities alike: a rotation about the centre of
        mass (about z in 2-D; about x, y, z in 3-D; x units per radian) or, when x holds
        the centre of mass, a translation along an axis (x units per m). Column i of V is
        the velocity of that motion, positions unchanged: the velocity field of a spin at
        1 rad/s about the same axis, or 1 m/s along it. ``names`` labels the columns
        ("rotation z", "translation x", ...)."""
        r, v = self.positions(x)
        model = self.model
        com = np.average(r, axis=0, weights=model.masses)
        rel = r - com
        dim = model.dim
        zeros = np.zeros_like(r)
        moved, rates, names = [], [], []
        for axis in [2] if dim == 2 else [0, 1, 2]:
            G = np.zeros((dim, dim))
            if dim == 2:
                G[1, 0], G[0, 1] = 1.0, -1.0
            else:
                b, c = (axis + 1) % 3, (axis + 2) % 3
                G[c, b], G[b, c] = 1.0, -1.0  # e_axis x (.)
            moved.append((rel @ G.T, v @ G.T))
            rates.append((zeros, rel @ G.T))
            names.append(f"rotation {'xyz'[axis]}")
        if self.include_com:
            for axis in range(dim):
                shift = np.zeros_like(r)
                shift[:, axis] = 1.0
                moved.append((shift, zeros))
                rates.append((zeros, shift))
                names.append(f"translation {'xyz'[axis]}")

        def tangents(pairs):
            return self.states(np.stack([p for p, _ in pairs]), np.stack([q for _, q in pairs])).T

        return tangents(moved), tangents(rates), names

    def unobservable_directions(self, x: np.ndarray, rtol: float = 1e-7) -> np.ndarray:
        """(dim_x, k) a basis of the rigid motions (and their rates) at x (dim_x,) that the
        sensor cannot tell, to first order about rest (what ``tenseg bench`` reports per
        scenario).

        From :meth:`rigid_motion_directions` (D, V): the combinations D c that H(x) does
        not see (||H D c|| <= rtol ||H|| ||D c||), and with each the rate V c when H does
        not see that either (a motion whose rate is unseen drifts freely; one whose rate is
        seen is held by the readings). Cable lengths: every rotation and spin (and
        translation and velocity of the centre of mass, when x has it). Node positions:
        none. Gyroscopes: rotations (not spins). Accelerometers on a free structure read
        the member forces only (free fall hides gravity): rotations stay unseen; under
        gravity with a support (ground contact) they would see the tilt, not the
        heading. Ranges to anchors: none. Columns normalised.
        """
        D, V, _ = self.rigid_motion_directions(x)
        D = D / np.linalg.norm(D, axis=0)
        V = V / np.linalg.norm(V, axis=0)
        H = self.H(x)
        norm = np.linalg.norm(H)
        if norm == 0.0:
            return np.hstack([D, V])
        _, s, Vt = np.linalg.svd(H @ D)
        s = np.concatenate([s, np.zeros(D.shape[1] - s.size)])
        blind = Vt[s <= rtol * norm].T  # (k, b) combinations c
        if blind.shape[1] == 0:
            return np.zeros((self.dim_x, 0))
        moved = D @ blind
        _, s, Vt = np.linalg.svd(H @ V @ blind)
        s = np.concatenate([s, np.zeros(blind.shape[1] - s.size)])
        spun = V @ blind @ Vt[s <= rtol * norm].T
        out = np.hstack([moved, spun])
        return out / np.linalg.norm(out, axis=0)

    def _blind_motions(self) -> tuple[np.ndarray, list[int]]:
        """(B (3, b) in 3-D / (1, b) in 2-D: the rotation axes the quotient removes, as
        an orthonormal basis in axis space; the translation axes it removes (indices into
        the centre of mass, each unseen alone)), found once from H at the reference
        state: the rigid motions the sensor cannot see that are also symmetries of the
        dynamics. A free structure's dynamics is unchanged by every rigid motion; on a
        level ground only by a turn about the vertical and a horizontal translation (the
        tilt and the height change the contact forces), so there the unseen motions are
        cut down to those: with cable lengths, the heading and the horizontal centre of
        mass. The turn only where gravity and the external node forces are vertical (as
        on every ground env); a horizontal load fixes the heading."""
        if getattr(self, "_blind", None) is None:
            x = self.reference_state
            D, _, names = self.rigid_motion_directions(x)
            D = D / np.linalg.norm(D, axis=0)
            H = self.H(x)
            tol = 1e-7 * max(np.linalg.norm(H), 1e-300)
            rot = [k for k, name in enumerate(names) if name.startswith("rotation")]
            _, s, Vt = np.linalg.svd(H @ D[:, rot])
            s = np.concatenate([s, np.zeros(len(rot) - s.size)])
            axes = Vt[s <= tol].T
            moves = [k for k, name in enumerate(names) if name.startswith("translation")]
            move_axes = [  # the axes along which the sensor cannot see a translation
                axis for axis, k in enumerate(moves) if np.linalg.norm(H @ D[:, k]) <= tol
            ]
            if self.model.ground is not None:
                up = self.model.dim - 1  # the ground's normal axis (z in 3-D, y in 2-D)
                move_axes = [axis for axis in move_axes if axis != up]
                if self.model.dim == 2:
                    axes = axes[:, :0]  # the one rotation tilts the structure
                else:  # the heading, if the sensor cannot see it and the loads allow
                    vertical = np.zeros(3)
                    vertical[up] = 1.0
                    seen = np.linalg.norm(vertical - axes @ (axes.T @ vertical)) > 1e-6
                    level = not (
                        np.any(self.model.gravity[:up])
                        or np.any(self.model.external_forces[:, :up])
                    )  # a turn about the vertical leaves gravity and the loads as they were
                    axes = vertical[:, None] if level and not seen else np.zeros((3, 0))
            self._blind = (axes, move_axes)
        return self._blind

    # ------------------------------------------------------------- the shape
    @property
    def pair_maps(self) -> np.ndarray:
        """(P, dim, n_z) the maps from z to r_j - r_i of every node pair i < j
        (:func:`~tenseg_gym.sensing.pair_shape.pair_difference_maps`), built once."""
        if self._pair_maps is None:
            self._pair_maps = pair_difference_maps(self.model)
            self._pair_maps.setflags(write=False)
        return self._pair_maps

    def invariant(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s (2P,), ds/dx (2P, dim_x)): the shape of x (dim_x,), every node-pair distance
        and rate (:func:`~tenseg_gym.sensing.shape_map`), unchanged by a rigid motion."""
        s, J = pair_shape(self.pair_maps, self.dim_x, self._check_x(x))
        return s, J

    def invariant_moments(
        self, x: np.ndarray, P: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(s, ds/dx, b (2P,), T (2P, 2P)) at x (dim_x,) for x ~ N(x, P (dim_x, dim_x)):
        the shape, its Jacobian, and the second-order offset of its mean and term of its
        covariance (``estimators.InvariantMoments``;
        :func:`~tenseg_gym.sensing.pair_shape.pair_shape_moments`)."""
        s, J = self.invariant(x)
        b, T = pair_shape_moments(self.pair_maps, self.dim_x, x, np.asarray(P, dtype=float))
        return s, J, b, T

    def canonical(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_c (dim_x,), N (dim_x, k), A (k, dim_x)): the ``estimators`` protocol
        ``Symmetry`` of the quotient EKF, for the rigid motions this sensor cannot see.

        x_c is x turned about its centre of mass by the best rotation (mass-weighted
        Kabsch, :func:`~tenseg_gym.sensing.rotation.best_rotation`) onto the reference
        configuration (``reference_state``) -- about every axis when the sensor sees no
        rotation (lengths), about the one unseen axis when it sees the others (heading,
        with a tilt sensor) -- and, when x holds a centre of mass the
        sensor cannot see, moved to the reference's. On a level ground only the motions
        that leave its dynamics unchanged are removed: the turn about the vertical and
        the horizontal translation (the height is kept; :meth:`_blind_motions`). N: the
        tangents at x_c of the
        unseen rotations (x units per radian) and translations (per m). A: the
        first-order orbit coordinates, A N = I, zero on the slice's tangent: for the
        rotations, J^-1 [sum_i m_i (e x q_i) . dr_i for each unseen axis e], with q the
        reference positions about the centre of mass and J the matrix that makes A N = I
        (the linearised Kabsch condition); for a translation, the centre of mass. k = 0
        when the sensor sees every rigid motion.
        """
        x = self._check_x(x)
        axes, move_axes = self._blind_motions()
        model = self.model
        dim, masses = model.dim, model.masses
        if axes.shape[1] == 0 and not move_axes:
            return x.copy(), np.zeros((self.dim_x, 0)), np.zeros((0, self.dim_x))
        r, v = self.positions(x)
        q_full, _ = self.positions(self.reference_state)
        com = np.average(r, axis=0, weights=masses)
        q = q_full - np.average(q_full, axis=0, weights=masses)
        p = r - com
        if axes.shape[1]:
            full = axes.shape[1] == axes.shape[0]
            if not full and axes.shape[1] != 1:
                raise ValueError("canonical: the sensor cannot see two rotation axes of three")
            R = best_rotation(p, q, masses, None if full else axes[:, 0])
            p, v = p @ R.T, v @ R.T
        if move_axes:
            com[move_axes] = np.average(q_full, axis=0, weights=masses)[move_axes]
        x_c = self.states((p + com)[None], v[None])[0]
        tangents, readouts = [], []
        mass = np.repeat(masses, dim)
        for c in range(axes.shape[1]):
            if dim == 2:
                G = np.array([[0.0, -1.0], [1.0, 0.0]])
            else:
                e = axes[:, c]
                G = np.array([[0.0, -e[2], e[1]], [e[2], 0.0, -e[0]], [-e[1], e[0], 0.0]])
            tangents.append(self.states((p @ G.T)[None], (v @ G.T)[None])[0])
            readouts.append((mass * (q @ G.T).ravel()) @ self._r_from_x)  # m_i (e x q_i)
        if readouts:  # normalise: A N = I on the rotations
            rows = np.stack(readouts)
            rows = np.linalg.solve(rows @ np.stack(tangents, axis=1), rows)
            readouts = list(rows)
        if move_axes:
            for axis in move_axes:
                shift = np.zeros_like(p)
                shift[:, axis] = 1.0
                tangents.append(self.states(shift[None], np.zeros_like(v)[None])[0])
                readout = np.zeros(self.dim_x)
                readout[2 * self.n_z + axis] = 1.0
                readouts.append(readout)
        return x_c, np.stack(tangents, axis=1), np.stack(readouts)

    # ------------------------------------------------------------ dynamics
    def f(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """x[k+1] (dim_x,) from x (dim_x,) and u (dim_u,)."""
        return self._propagate(x, u, tangents=False)[0]

    def F(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Exact df/dx (dim_x, dim_x) of the discrete step."""
        return self._propagate(x, u, tangents=True)[1]

    def G(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """Exact df/du (dim_x, dim_u) of the discrete step."""
        return self._propagate(x, u, tangents=True)[2]

    def h(self, x: np.ndarray) -> np.ndarray:
        """Noise-free reading (dim_y,)."""
        r, v = self.positions(x)
        return self._read(r, v)

    def _sensor_options(self, r: np.ndarray) -> dict:
        """The keyword arguments of a sensor that reads the dynamics: the held control and,
        on the ground, the contact state (``contact_state``: None, the fresh state of each
        configuration, or the held one, broadcast over r's leading axes)."""
        options = {}
        if self._uses_control:
            options["u"] = self.held_control
        if self._uses_contact_state and self.contact_state is not None:
            held = self._held_contact_state()
            options["contact_state"] = np.broadcast_to(held, (*r.shape[:-2], *held.shape))
        return options

    def _read(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """The sensor's noise-free reading of r, v (..., n, dim), under ``held_control``
        (and the contact state) when it reads the dynamics."""
        return self.sensor.value(self.model, r, v, **self._sensor_options(r))

    def _sensor_jacobian(self, r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.sensor.jacobian(self.model, r, v, **self._sensor_options(r))

    def H(self, x: np.ndarray) -> np.ndarray:
        """dh/dx (dim_y, dim_x)."""
        if self._H_const is not None:
            self._check_x(x)
            return self._H_const.copy()
        r, v = self.positions(x)
        d_pos, d_vel = self._sensor_jacobian(r, v)
        p, size = d_pos.shape[0], r.size
        H = d_pos.reshape(p, size) @ self._r_from_x + d_vel.reshape(p, size) @ self._v_from_x
        if self.sensor.constant_jacobian:
            self._H_const = H.copy()
        return H

    # ------------------------------------------------- fused fast paths (EKF)
    def f_and_F(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f(x, u) (dim_x,), F(x, u) (dim_x, dim_x)) in one compiled call, uncached.

        For estimators that validate x and u themselves (the EKF): no shape or finiteness
        checks; only a control that leaves a rest length <= 0 is refused (by
        ``model.check_control``, which names the member).
        """
        model = self.model
        self.held_control = u
        x_next = np.empty(self.dim_x)
        F = np.empty((self.dim_x, self.dim_x))
        bad = kernel.sampled_step_jacobian(
            x, u, self._rv_from_x, self._x_from_rv, self.substeps, self.physics_dt, self.method,
            model.law, model.rest_length, model.inv_mass, model.external_forces, model.gravity,
            model.contact, self._held_contact_state(), self.contact_state is None,
            model.actuated, self._work, x_next, F,
        )  # fmt: skip
        if bad >= 0:  # a rest length <= 0: the model's check names the member
            model.check_control(u)
        return x_next, F

    def h_and_H(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(h(x) (dim_y,), H(x) (dim_y, dim_x)) from one evaluation, unchecked.

        Cable lengths: one compiled call on the sensor's difference maps in x.
        """
        if self._length_maps is not None:
            y = np.empty(self.dim_y)
            H = np.empty((self.dim_y, self.dim_x))
            bad = kernel.lengths_and_jacobian(x, self._length_maps, y, H)
            if bad >= 0:
                ends = self.sensor.length_ends(self.model)
                pair = (int(ends[0][bad]), int(ends[1][bad]))
                raise ValueError(
                    f"{self.sensor.name}: reading {bad} (nodes {pair}) has zero length: "
                    "no derivative"
                )
            return y, H
        model = self.model
        shape = (model.n_nodes, model.dim)
        r = (self._r_from_x @ x).reshape(shape)
        v = (self._v_from_x @ x).reshape(shape)
        y = self._read(r, v)
        if self._H_const is not None:
            return y, self._H_const
        d_pos, d_vel = self._sensor_jacobian(r, v)
        p = d_pos.shape[0]
        H = d_pos.reshape(p, -1) @ self._r_from_x + d_vel.reshape(p, -1) @ self._v_from_x
        if self.sensor.constant_jacobian:
            self._H_const = H.copy()
            self._H_const.setflags(write=False)
        return y, H

    def f_and_F_batch(self, X: np.ndarray, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(f (B, dim_x), F (B, dim_x, dim_x)) of B estimates X (B, dim_x) under controls U
        (B, dim_u), in one parallel compiled call (``estimators.batch.FusedBatchDynamics``):
        row b equals :meth:`f_and_F` (X[b], U[b]) bit for bit. Unchecked inputs, as
        :meth:`f_and_F`; a control that leaves a rest length <= 0, or a non-finite result,
        raises ValueError naming the copy."""
        model = self.model
        X = np.ascontiguousarray(X, dtype=np.float64)
        U = np.ascontiguousarray(U, dtype=np.float64)
        x_next, F, bad = sampled_steps_and_jacobians(
            X, U, self._rv_from_x, self._x_from_rv, self.substeps, self.physics_dt,
            self.method, model.law, model.rest_length, model.inv_mass, model.external_forces,
            model.gravity, model.contact, self._held_contact_state(), self.contact_state is None,
            model.actuated, model.n_nodes, model.dim, numba.get_num_threads(),
        )  # fmt: skip
        for b in np.flatnonzero(bad >= 0):
            try:
                model.check_control(U[b])
            except ValueError as exc:
                raise ValueError(f"copy {b}: {exc}") from None
        if not (np.isfinite(x_next).all() and np.isfinite(F).all()):
            b = int(np.flatnonzero(~np.isfinite(x_next).all(1) | ~np.isfinite(F).all((1, 2)))[0])
            raise ValueError(f"copy {b}: the step of its estimate gave non-finite values")
        return x_next, F

    @property
    def measurement_uses_control(self) -> bool:
        """True when h reads the held control (an accelerometer; the ``estimators.batch``
        protocol ``ControlledMeasurement``)."""
        return self._uses_control

    def h_and_H_batch(
        self, X: np.ndarray, U: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(h (B, dim_y), H (B, dim_y, dim_x)) of B estimates X (B, dim_x)
        (``estimators.batch.FusedBatchMeasurement``): row b equals :meth:`h_and_H` (X[b])
        bit for bit, read under the held control U[b] ((B, dim_u) m, when the sensor
        reads it; None: ``held_control``; it is left at the last row's). Length sensors:
        one parallel compiled call; others: a loop."""
        X = np.ascontiguousarray(X, dtype=np.float64)
        if self._length_maps is None:
            pairs = []
            for b, x in enumerate(X):
                if U is not None and self._uses_control:
                    self.held_control = np.array(U[b], dtype=float)
                pairs.append(self.h_and_H(x))
            if not pairs:
                return np.zeros((0, self.dim_y)), np.zeros((0, self.dim_y, self.dim_x))
            return np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
        y, H, bad = lengths_and_jacobians(X, self._length_maps)
        for b in np.flatnonzero(bad >= 0):
            try:
                self.h_and_H(X[b])
            except ValueError as exc:
                raise ValueError(f"copy {b}: {exc}") from None
        return y, H

    def f_batch(self, X: np.ndarray, u: np.ndarray) -> np.ndarray:
        """f of each row of X (s, dim_x) under one control u (dim_u,): (s, dim_x)."""
        u = self.model.check_control(u if u is not None else np.zeros(self.dim_u))
        self.held_control = u
        r, v = self._batch_positions(X)
        r, v = np.ascontiguousarray(r), np.ascontiguousarray(v)
        held = None
        if self.model.ground is not None and self.contact_state is not None:
            held = np.ascontiguousarray(
                np.broadcast_to(
                    self._held_contact_state(), r.shape[:1] + self._held_contact_state().shape
                )
            )
        self.model.step_batch(
            r, v, u, self.physics_dt, substeps=self.substeps, integrator=self.integrator,
            contact_state=held,
        )  # fmt: skip
        return self.states(r, v)

    def h_batch(self, X: np.ndarray) -> np.ndarray:
        """h of each row of X (s, dim_x): (s, dim_y)."""
        r, v = self._batch_positions(X)
        return self._read(r, v)

    def linearize(self, x: np.ndarray, u: np.ndarray | None = None) -> LinearSystem:
        """Discrete linearisation at (x, u): A = F, B = G, c, C = H, d, with Q, R, dt."""
        x = self._check_x(x)
        u = np.zeros(self.dim_u) if u is None else self.model.check_control(u)
        x_next, A, B = self._propagate(x, u, tangents=True)
        C = self.H(x)
        return LinearSystem(
            A=A,
            B=B,
            C=C,
            c=x_next - A @ x - B @ u,
            d=self.h(x) - C @ x,
            dt=self.dt,
            Q=self.Q,
            R=self.R,
        )

    def continuous_linearization(
        self, x: np.ndarray | None = None, u: np.ndarray | None = None
    ) -> LinearSystem:
        """Continuous linearisation (the paper's A, B, c of eq. 14-16) with C = H(x).

        Default point: the reference configuration at rest, u = 0. Q is the spectral
        density of the node-force noise held over a physics substep (std^2 * substep).
        Only for x = [z, z_dot] (no centre of mass).
        """
        if self.include_com:
            raise ValueError("continuous_linearization covers x = [z, z_dot] only")
        x = self.reference_state if x is None else self._check_x(x)
        r, v = self.positions(x)
        lin = self.model.linearize(r, v, u)
        C = self.H(x)
        density = self.process_force_std**2 * self.physics_dt
        noise_in = self._noise_input_continuous()
        Qc = density * noise_in @ noise_in.T + self._q_floor * np.eye(self.dim_x)
        return LinearSystem(A=lin.A, B=lin.B, C=C, c=lin.c, d=self.h(x) - C @ x, Q=Qc, R=self.R)

    # ------------------------------------------------------------ internals
    def _check_x(self, x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        if x.shape != (self.dim_x,):
            raise ValueError(f"x must have shape ({self.dim_x},), got {x.shape}")
        if not np.isfinite(x).all():
            raise ValueError("x must be finite")
        return x

    def _propagate(self, x, u, tangents):
        x = self._check_x(x)
        u = self.model.check_control(u if u is not None else np.zeros(self.dim_u))
        self.held_control = u
        key = x.tobytes() + u.tobytes()
        if self.contact_state is not None:
            key += self._held_contact_state().tobytes()
        if self._cache_key == key and (self._cache[1] is not None or not tangents):
            return self._cache
        model = self.model
        r, v = self.positions(x)
        r, v = np.ascontiguousarray(r), np.ascontiguousarray(v)
        rest = model.rest_lengths(u)
        if self.contact_state is None:
            cstate = model.initial_contact_state(r)
        else:
            cstate = self._held_contact_state().copy()
        if tangents:
            tr = self._r_from_tangent.copy()  # step_tangent_n works in place
            tv = self._v_from_tangent.copy()
            ta = np.zeros_like(tr)
            if model.ground is not None and self.contact_state is None:
                # fresh anchors sit at the nodes: they move with x (module docstring)
                tangential = np.arange(tr.shape[0]) % model.dim != model.dim - 1
                ta[tangential] = tr[tangential]
            kernel.step_tangent_n(
                r, v, tr, tv, self.substeps, self.dim_x, self.physics_dt, self.method,
                model.law, rest, model.inv_mass, model.external_forces, model.gravity,
                model.contact, cstate, ta, model.actuated, self._work,
            )  # fmt: skip
            jac = self._x_from_r @ tr + self._x_from_v @ tv
            F, G = jac[:, : self.dim_x], jac[:, self.dim_x :]
        else:
            kernel.step_n(
                r, v, self.substeps, self.physics_dt, self.method, model.law, rest,
                model.inv_mass, model.external_forces, model.gravity, model.contact, cstate,
                self._work,
            )  # fmt: skip
            F = G = None
        result = (self.states(r[None], v[None])[0], F, G)
        for array in result:  # the cache is shared: callers must not change it
            if array is not None:
                array.setflags(write=False)
        self._cache_key, self._cache = key, result
        return result

    def _held_contact_state(self) -> np.ndarray:
        """The held contact state (validated), or a zero one when f uses fresh states."""
        model = self.model
        if self.contact_state is None:
            return np.zeros((model.n_nodes, model.dim + 1))
        return model._contact_state(np.zeros((model.n_nodes, model.dim)), self.contact_state)

    def _noise_input_continuous(self) -> np.ndarray:
        """d x_dot / d F_node (dim_x, n*dim): node forces enter through H^-1."""
        model = self.model
        size = model.n_nodes * model.dim
        inv_mass = np.repeat(model.inv_mass, model.dim)
        out = np.zeros((self.dim_x, size))
        out[self.n_z : 2 * self.n_z] = self._z_from_positions * inv_mass
        if self.include_com:
            out[2 * self.n_z + model.dim :] = self._com_weights * inv_mass  # sum F / M
        return out

    def _process_noise(self, q_floor: float) -> np.ndarray:
        self._q_floor = float(q_floor)
        n = self.dim_x
        if self.process_force_std == 0.0:
            return self._q_floor * np.eye(n)
        A = np.zeros((n, n))
        x0 = self.reference_state
        r, v = self.positions(x0)
        A[: 2 * self.n_z, : 2 * self.n_z] = self.model.linearize(r, v).A
        if self.include_com:
            dim = self.model.dim
            A[2 * self.n_z : 2 * self.n_z + dim, 2 * self.n_z + dim :] = np.eye(dim)
        return self._held_force_noise(A)

    def ground_process_noise(self) -> np.ndarray:
        """(dim_x, dim_x) Q with the ground's springs: the node-force noise through the
        dynamics linearised at the reference configuration at rest *with* its contact
        forces, at its resting contact set held (anchors at the nodes, touching nodes
        stuck: :meth:`TensegrityModel.acceleration_jacobians`), the same substep
        construction as ``Q`` (which has the members only). Without ground, ``Q``.

        At rest a stuck node's tangential spring and every touching node's normal spring
        hold what the members' Q lets wander (a Monte Carlo of one control step from the
        resting pose, whitened by ``Q``, has mean square 0.61 on PrismRoll-v0):
        the anchored filters (:class:`~tenseg_gym.sensing.ContactAnchorSystem`), whose
        state carries the anchors, use this one."""
        model = self.model
        if model.ground is None or self.process_force_std == 0.0:
            return self.Q.copy()
        r, v = self.positions(self.reference_state)
        size = r.size
        da_dr, da_dv = model.acceleration_jacobians(r, v)
        da_dx = da_dr.reshape(size, size) @ self._r_from_x + da_dv.reshape(size, size) @ (
            self._v_from_x
        )
        # x' = x_from_r r' + x_from_v v' with r' = v = v_from_x x and v' = a(r, v)
        A = self._x_from_r @ self._v_from_x + self._x_from_v @ da_dx
        return self._held_force_noise(A)

    def _held_force_noise(self, A: np.ndarray) -> np.ndarray:
        """Q (dim_x, dim_x) of the node-force noise held over each physics substep, mapped
        through x' = A x (A (dim_x, dim_x), 1/s) by the exact zero-order-hold maps of a
        substep and summed over the substeps of a sample, plus the floor (and a shift
        that keeps it positive semi-definite against round-off)."""
        n = self.dim_x
        noise_in = self._noise_input_continuous()
        phi, gamma, _ = zoh(A, noise_in, np.zeros(n), self.physics_dt)
        single = self.process_force_std**2 * gamma @ gamma.T
        Q = np.zeros((n, n))
        for _ in range(self.substeps):
            Q = phi @ Q @ phi.T + single
        Q = 0.5 * (Q + Q.T)
        # guard against round-off making it indefinite
        lowest = scipy.linalg.eigvalsh(Q)[0]
        return Q + self._q_floor * np.eye(n) + (max(0.0, -lowest) * np.eye(n))

    def __repr__(self) -> str:
        return (
            f"TensegritySystem({self.model!r}, dt={self.dt}, sensor={self.sensor!r}, "
            f"substeps={self.substeps}, dim_x={self.dim_x}, dim_y={self.dim_y})"
        )
