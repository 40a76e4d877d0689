"""The shape-regulation task on a batch of B copies: the one implementation that both
the single environment (B = 1) and the native vector environment step.

Per control step of ``dt`` seconds: the action sets a rate-limited rest-length
command, the compiled kernel advances all copies ``frame_skip`` physics substeps with
random node forces, the sensor reads with noise, and the cost is evaluated.
"""

from __future__ import annotations

import copy
import math
import numbers
from dataclasses import dataclass

import numpy as np
from numba import njit

from estimators._numba_cache import declare_source_dependencies

from ..physics import kernel
from ..physics.contact import Ground
from ..physics.equilibrium import find_equilibrium
from ..physics.kernel import member_lengths_batch
from ..physics.library import load_structure
from ..physics.model import ForceNoise, TensegrityModel
from ..physics.philox import READINGS, draw_key, scaled_normals_batch
from ..physics.stability import STABILITY_LIMIT, max_stable_step
from ..physics.structure import Structure
from ..sensing.rollout import force_noise, process_forces
from ..sensing.sensors import CableLengthSensor, NodeDistanceSensor, Sensor, make_sensor
from ..sensing.suite import SensorSuite, as_suite
from ..sensing.system import TensegritySystem

# evaluate_batch compiles in the kernel's member_lengths_batch: its cache depends on it
declare_source_dependencies(__file__, kernel.__file__)

#: sensor units (m); noise of the sensors the env builds itself
DEFAULT_MEASUREMENT_NOISE = 0.002
#: m; a node this far from the origin counts as diverged (keeps observations bounded)
POSITION_LIMIT = 1.0e3
#: batches at least this large are stepped on all cores (same numbers either way)
PARALLEL_BATCH = 16
#: bound of every observation space (SI units); observations stay far inside it
OBSERVATION_BOUND = 1.0e6


@dataclass(frozen=True)
class CostWeights:
    """reward = -(shape * e_rms^2 + rate * e_rate_rms^2 + effort * mean(a^2)).

    A step whose physics diverges costs ``divergence`` more (and ends the episode).
    e_rms (m): RMS over all node pairs of (distance - equilibrium distance);
    e_rate_rms (m/s): RMS of the distance rates; a: the clipped action in [-1, 1].
    Distances make the cost blind to rigid motion, which internal actuation cannot
    steer. Units: shape in 1/m^2, rate in s^2/m^2, effort dimensionless.
    """

    shape: float = 1.0e4
    rate: float = 1.0e2
    effort: float = 0.1
    divergence: float = 100.0


#: the reward's parts, in ``info`` of every step (each <= 0; they sum to the reward):
#: shape error, distance rates, effort (action), divergence penalty
REWARD_TERMS = ("reward_shape", "reward_rate", "reward_effort", "reward_divergence")

OK, COLLAPSED, DIVERGED = 0, 1, 2
#: status code -> the name in info["terminated_by"]
STATUS_NAMES = (None, "collapsed", "diverged")
_STATUS_OBJECTS = np.array(STATUS_NAMES, dtype=object)


def status_names(codes: np.ndarray) -> np.ndarray:
    """(B,) object array of the names in ``info["terminated_by"]`` (None while running)
    of status codes (B,) int (:data:`STATUS_NAMES`)."""
    return _STATUS_OBJECTS[codes]


_ZERO = np.zeros(1)  # the offset of sensor noise (it is added to the values after)


@njit(cache=True, error_model="numpy")
def evaluate_batch(
    r, v, pair_i, pair_j, distance_eq, pi, pj, member_length_eq, collapse_ratio, max_speed,
    position_limit,
):  # fmt: skip
    """Shape errors and status of B copies in one pass.

    Returns e (B,) RMS distance error m, e_rate (B,) RMS distance rate m/s and status
    (B,) int: DIVERGED (non-finite, a node faster than max_speed or farther than
    position_limit m from the origin), COLLAPSED (a member shorter than collapse_ratio of
    its equilibrium length, or the RMS distance error above half the mean equilibrium
    distance), else OK. A non-finite copy has e = e_rate = inf.

    The copies are the innermost loop (so it vectorises); each copy's sums run over the
    axes and the pairs in order, so its numbers do not depend on B.
    """
    batch, n, dim = r.shape
    r_t = np.empty((n, dim, batch))  # the copies innermost
    v_t = np.empty((n, dim, batch))
    for b in range(batch):
        for i in range(n):
            for a in range(dim):
                r_t[i, a, b] = r[b, i, a]
                v_t[i, a, b] = v[b, i, a]
    finite = np.ones(batch, dtype=np.bool_)
    too_far = np.zeros(batch, dtype=np.bool_)
    speed2 = np.empty(batch)
    for i in range(n):
        speed2[:] = 0.0
        for a in range(dim):
            ra = r_t[i, a]
            va = v_t[i, a]
            for b in range(batch):
                if not (np.isfinite(ra[b]) and np.isfinite(va[b])):
                    finite[b] = False
                if abs(ra[b]) > position_limit:
                    too_far[b] = True
                speed2[b] += va[b] ** 2
        for b in range(batch):
            if speed2[b] > max_speed**2:
                too_far[b] = True
    total = np.zeros(batch)
    total_rate = np.zeros(batch)
    length2 = np.empty(batch)
    dot = np.empty(batch)
    n_pairs = pair_i.shape[0]
    for p in range(n_pairs):
        i = pair_i[p]
        j = pair_j[p]
        length2[:] = 0.0
        dot[:] = 0.0
        for a in range(dim):
            ri, rj, vi, vj = r_t[i, a], r_t[j, a], v_t[i, a], v_t[j, a]
            for b in range(batch):
                d = rj[b] - ri[b]
                length2[b] += d * d
                dot[b] += d * (vj[b] - vi[b])
        target = distance_eq[p]
        for b in range(batch):
            length = np.sqrt(length2[b])
            total[b] += (length - target) ** 2
            total_rate[b] += (dot[b] / length) ** 2 if length > 0 else 0.0
    e = np.empty(batch)
    e_rate = np.empty(batch)
    collapsed = np.empty(batch, dtype=np.bool_)
    limit = 0.5 * np.mean(distance_eq)
    for b in range(batch):
        e[b] = np.sqrt(total[b] / n_pairs)
        e_rate[b] = np.sqrt(total_rate[b] / n_pairs)
        collapsed[b] = e[b] > limit
    lengths = np.empty((batch, pi.shape[0]))
    member_lengths_batch(r, pi, pj, lengths)
    for b in range(batch):
        for k in range(pi.shape[0]):
            if lengths[b, k] < collapse_ratio * member_length_eq[k]:
                collapsed[b] = True
    status = np.zeros(batch, dtype=np.int64)
    for b in range(batch):
        if not finite[b]:
            status[b] = DIVERGED
            e[b] = np.inf
            e_rate[b] = np.inf
        elif too_far[b]:
            status[b] = DIVERGED
        elif collapsed[b]:
            status[b] = COLLAPSED
    return e, e_rate, status


@dataclass(frozen=True, eq=False)
class ControlView:
    """What a controller or an estimator may know of a shape env: the public accessor
    (``env.unwrapped.control_view()``) that agents and wrappers use instead of the
    task's internals.

    Attributes: ``system`` the sampled model the env steps (:class:`TensegritySystem`:
    dt, substeps, sensor, noise, the maps between x and node positions); ``x_eq``
    (dim_x,) the equilibrium state; ``r_eq`` (n, dim) its node positions, m;
    ``max_change`` (k,) m, the rest-length change that action 1 asks for;
    ``max_rate_step`` (k,) m, the most the command moves towards it in one step;
    ``initial_covariance`` (dim_x, dim_x), the covariance of the reset state about
    x_eq; ``state_cost`` (dim_x, dim_x) and ``control_cost`` (k, k, for u in m), the
    reward's quadratic cost linearised at equilibrium.
    """

    system: TensegritySystem
    x_eq: np.ndarray
    r_eq: np.ndarray
    max_change: np.ndarray
    max_rate_step: np.ndarray
    initial_covariance: np.ndarray
    state_cost: np.ndarray
    control_cost: np.ndarray


def rate_limited_command(
    action: np.ndarray, u: np.ndarray, max_change: np.ndarray, max_rate_step: np.ndarray
) -> np.ndarray:
    """The env's command rule: rest-length changes (..., k) m moved from u (..., k) m
    towards clip(action, -1, 1) * max_change (k,) m by at most max_rate_step (k,) m."""
    target = np.clip(action, -1.0, 1.0) * max_change
    return u + np.clip(target - u, -max_rate_step, max_rate_step)


def default_sensor(structure: Structure) -> Sensor:
    """The paper's delta_12 for the paper's X, cable lengths for the rest."""
    if structure.name == "x-paper":
        return NodeDistanceSensor()
    return CableLengthSensor()


class ShapeTask:
    """Model, equilibrium, sensor, noise, actuation and cost of the shape task.

    See :class:`tenseg_gym.envs.shape_control.TensegrityShapeEnv` for the arguments.
    """

    def __init__(
        self,
        structure: str | Structure = "x",
        sensor: str | Sensor | None = None,
        dt: float = 0.02,
        frame_skip: int = 10,
        integrator: str = "rk4",
        damping: str | None = None,
        gravity: float | np.ndarray | None = 0.0,
        ground: Ground | None = None,
        process_noise: float = 0.05,
        measurement_noise: float | None = None,
        reset_noise_scale: float = 0.02,
        reset_velocity_scale: float = 0.05,
        max_rest_change: float = 0.15,
        rest_rate: float = 1.0,
        cost: CostWeights | None = None,
        collapse_ratio: float = 0.3,
        max_speed: float = 50.0,
    ) -> None:
        structure = load_structure(structure) if isinstance(structure, str) else structure
        if not isinstance(structure, Structure):
            raise TypeError(f"structure must be a name, a path or a Structure, got {structure!r}")
        checks = {
            "dt": dt,
            "process_noise": process_noise,
            "reset_noise_scale": reset_noise_scale,
            "reset_velocity_scale": reset_velocity_scale,
            "max_rest_change": max_rest_change,
            "rest_rate": rest_rate,
            "max_speed": max_speed,
        }
        for name, value in checks.items():
            real = isinstance(value, numbers.Real) and not isinstance(value, bool)
            if not (real and np.isfinite(value) and value >= 0):
                raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
        if dt <= 0 or max_speed <= 0:
            raise ValueError("dt and max_speed must be > 0")
        if not 0 < max_rest_change < 1:
            raise ValueError(
                f"max_rest_change is a fraction of the rest length in (0, 1), got {max_rest_change}"
            )
        if not 0 < collapse_ratio < 1:
            raise ValueError(f"collapse_ratio must be in (0, 1), got {collapse_ratio}")
        if isinstance(frame_skip, bool) or not isinstance(frame_skip, numbers.Integral):
            raise ValueError(f"frame_skip must be a whole number >= 1, got {frame_skip!r}")
        if frame_skip < 1:
            raise ValueError(f"frame_skip must be >= 1, got {frame_skip!r}")
        if sensor is None or isinstance(sensor, str):
            # sensors the env builds read with DEFAULT_MEASUREMENT_NOISE unless told
            sensor = default_sensor(structure) if sensor is None else make_sensor(sensor)
            if measurement_noise is None and not isinstance(sensor, SensorSuite):
                # a suite by name ("imu") keeps its members' noise, each in its own unit
                measurement_noise = DEFAULT_MEASUREMENT_NOISE
        elif not isinstance(sensor, Sensor):
            raise TypeError(f"sensor must be a Sensor, a sensor name or None, got {sensor!r}")
        if measurement_noise is not None:
            sensor = _with_noise(sensor, measurement_noise)
        self.structure = structure
        no_gravity = gravity is None or (np.ndim(gravity) == 0 and gravity == 0)
        self.model = TensegrityModel(
            structure, damping=damping, gravity=None if no_gravity else gravity, ground=ground
        )
        #: free fall (gravity, no ground): the status checks use motion relative to the
        #: centre of mass, so the fall itself never ends an episode
        self.falls = self.model.ground is None and bool(np.any(self.model.gravity))
        if integrator in STABILITY_LIMIT and dt / frame_skip > max_stable_step(
            self.model, integrator
        ):
            smallest = math.ceil(dt / max_stable_step(self.model, integrator))
            raise ValueError(
                f"frame_skip={frame_skip} makes the physics step {dt / frame_skip:.4g} s, beyond "
                f"{integrator}'s stability limit {max_stable_step(self.model, integrator):.4g} s "
                f"for '{structure.name}': use frame_skip >= {smallest} (or a smaller dt)"
            )
        if self.model.n_controls == 0:
            raise ValueError(f"structure '{structure.name}' has no actuated members")
        self.sensor = sensor
        #: how the sensor is read (:func:`~tenseg_gym.sensing.suite.as_suite`): None for
        #: a plain sensor (value + white noise)
        self._suite = as_suite(sensor, self.model)
        self.dt = float(dt)
        self.frame_skip = int(frame_skip)
        self.process_noise = float(process_noise)
        self.reset_noise_scale = float(reset_noise_scale)
        self.reset_velocity_scale = float(reset_velocity_scale)
        self.cost = cost or CostWeights()
        self.collapse_ratio = float(collapse_ratio)
        self.max_speed = float(max_speed)

        model = self.model
        self.r_eq = find_equilibrium(model)
        self.system = TensegritySystem(
            self.model,
            self.dt,
            sensor,
            substeps=self.frame_skip,
            integrator=integrator,
            process_force_std=float(process_noise),
            reference=self.r_eq,
        )
        self.x_eq = self.system.state(self.r_eq, np.zeros_like(self.r_eq))
        n = model.n_nodes
        self.pair_i, self.pair_j = np.triu_indices(n, 1)
        self.distance_eq = self._distances(self.r_eq[None])[0]
        self.member_length_eq = np.linalg.norm(self.r_eq[model.pj] - self.r_eq[model.pi], axis=1)
        rest = model.rest_length[model.actuated]
        self.max_change = max_rest_change * rest  # m, per actuated member
        self.max_rate_step = rest_rate * rest * self.dt  # m per control step
        self.n_controls = model.n_controls
        self.dim_y = sensor.dim(model)
        self.sensor_std = sensor.std(model)
        self._sensor_scale = np.ascontiguousarray(
            np.broadcast_to(self.sensor_std, (self.dim_y,)), dtype=np.float64
        )
        self.dim_x = self.system.dim_x

    # ------------------------------------------------------------- episodes
    def new_episode(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r, v, key) of a new episode: the Philox key (2,) uint64 of its noise
        (:func:`tenseg_gym.physics.philox.draw_key`), then :meth:`initial_state`, both
        drawn from ``rng`` (the env's ``np_random``), in that order."""
        key = draw_key(rng)
        r, v = self.initial_state(rng)
        return r, v, key

    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(r, v) (n, dim): the equilibrium with Gaussian node displacements and velocities
        (with ground, lifted so that no node starts deeper than at equilibrium)."""
        shape = self.r_eq.shape
        r = self.r_eq + self.reset_noise_scale * rng.standard_normal(shape)
        v = self.reset_velocity_scale * rng.standard_normal(shape)
        if self.model.ground is not None:
            extra = self.model.penetration(r) - np.maximum(self.model.penetration(self.r_eq), 0)
            r[:, -1] += max(0.0, float(extra.max()))
        return r, v

    #: number of task entries at the end of every observation (see :meth:`episode_features`)
    n_features = 0
    #: the per-step figures :meth:`transition` returns with the reward (into ``info``)
    step_info_keys = REWARD_TERMS

    def episode_features(self, rng: np.random.Generator) -> np.ndarray:
        """(n_features,) the task entries of a new episode (drawn from ``rng`` when the
        task samples them), appended to every observation of the episode. Shape
        regulation has none and draws nothing."""
        return np.zeros(0)

    def rotate_features(self, features: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """``features`` (n_features,) seen from a frame rotated by ``rotation`` (dim, dim):
        how ``frame="body"`` turns them (nothing to turn here)."""
        return features

    def initial_contact_state(self, r: np.ndarray) -> np.ndarray:
        """(B, n, dim + 1) contact states of B configurations r (B, n, dim)."""
        return np.stack([self.model.initial_contact_state(rb) for rb in r])

    def initial_covariance(self) -> np.ndarray:
        """(dim_x, dim_x) covariance of the initial state about x_eq (for estimators)."""
        return self.system.state_covariance(self.reset_noise_scale, self.reset_velocity_scale)

    def control_view(self) -> ControlView:
        """The :class:`ControlView` of this task (the cost is linearised on each call)."""
        state_cost, control_cost = self.quadratic_cost()
        return ControlView(
            system=self.system,
            x_eq=self.x_eq.copy(),
            r_eq=self.r_eq.copy(),
            max_change=self.max_change.copy(),
            max_rate_step=self.max_rate_step.copy(),
            initial_covariance=self.initial_covariance(),
            state_cost=state_cost,
            control_cost=control_cost,
        )

    def command(self, action: np.ndarray, u: np.ndarray) -> np.ndarray:
        """New rest-length changes (B, k) m: :func:`rate_limited_command`."""
        return rate_limited_command(action, u, self.max_change, self.max_rate_step)

    def process_forces(self, keys: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """(B, frame_skip, n, dim) node forces in N over control step ``steps[b]`` (B,) of
        the episode of copy b, whose noise key is ``keys[b]`` ((B, 2) uint64)
        (:func:`tenseg_gym.sensing.rollout.process_forces`)."""
        return process_forces(self.system, keys, steps)

    def force_noise(self, keys: np.ndarray, steps: np.ndarray) -> ForceNoise | np.ndarray:
        """The forces of :meth:`process_forces`, to be drawn in the kernel's threads: a
        ``ForceNoise`` that :meth:`advance` takes in place of the array (the same
        numbers; without process noise, the array itself)."""
        if self.system.process_force_std == 0:
            return self.process_forces(keys, steps)
        return force_noise(self.system, keys, steps)

    def advance(
        self,
        r: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        forces: np.ndarray | ForceNoise,
        contact_state: np.ndarray | None = None,
    ) -> None:
        """Step r, v (B, n, dim) in place over one control step.

        u (B, k) rest-length changes in m; forces (B, frame_skip, n, dim) node forces in N
        (or :meth:`force_noise`'s ``ForceNoise``, drawn in the kernel); contact_state
        (B, n, dim + 1), advanced in place (needed with ground).
        """
        self.model.step_batch(
            r, v, u, self.system.physics_dt, substeps=self.frame_skip, forces=forces,
            integrator=self.system.integrator, parallel=r.shape[0] >= PARALLEL_BATCH,
            contact_state=contact_state,
        )  # fmt: skip

    def transition(
        self,
        r: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        action: np.ndarray,
        forces: np.ndarray | ForceNoise,
        contact_state: np.ndarray | None = None,
        features: np.ndarray | None = None,
        u_before: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """One control step of B copies in place: :meth:`advance`, then status, reward and
        shape error from one :func:`evaluate_batch` pass. ``contact_state``
        (B, n, dim + 1): the copies' ground contact states, advanced in place;
        ``features`` (B, n_features): the copies' task entries and ``u_before`` (B, k) m
        the rest-length changes before this step's command (both unused by shape
        regulation).

        A copy whose physics diverged is put back to its state before the step, so that
        nothing non-finite ever leaves the task. Returns (status (B,) names, reward (B,),
        e_rms (B,) m, reward terms): the terms are :data:`REWARD_TERMS` -> (B,), each
        minus one weighted part of the cost, and reward is exactly their sum.
        """
        codes, e, e_rate = self.advance_checked(r, v, u, forces, contact_state)
        w = self.cost
        effort = np.mean(np.clip(action, -1.0, 1.0) ** 2, axis=-1)
        diverged = codes == DIVERGED
        terms = {
            "reward_shape": -(w.shape * e**2),
            "reward_rate": -(w.rate * e_rate**2),
            "reward_effort": -(w.effort * effort),
            "reward_divergence": -(w.divergence * diverged),
        }
        reward = sum(terms.values())  # = -(cost), summed in the order of the terms
        return status_names(codes), reward, e, terms

    def advance_checked(
        self,
        r: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        forces: np.ndarray | ForceNoise,
        contact_state: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`advance` B copies in place, then judge them in one :func:`evaluate_batch`
        pass: (status codes (B,), e_rms (B,) m, e_rate_rms (B,) m/s). A copy whose physics
        diverged is put back to its state before the step (contact state included), so
        that nothing non-finite ever leaves the task."""
        r_before, v_before = r.copy(), v.copy()
        c_before = None if contact_state is None else contact_state.copy()
        self.advance(r, v, u, forces, contact_state)
        e, e_rate, codes = self.evaluate(r, v)
        diverged = codes == DIVERGED
        for b in np.flatnonzero(diverged):
            r[b], v[b] = r_before[b], v_before[b]
            if contact_state is not None:
                contact_state[b] = c_before[b]
        if diverged.any():
            e, e_rate, _ = self.evaluate(r, v)
        return codes, e, e_rate

    def measure(
        self,
        r: np.ndarray,
        v: np.ndarray,
        keys: np.ndarray,
        steps: np.ndarray,
        u: np.ndarray | None = None,
        contact_state: np.ndarray | None = None,
    ) -> np.ndarray:
        """(B, p) noisy readings of r, v (B, n, dim) after control step ``steps[b]`` (0 at
        reset) of the episode of copy b, whose noise key is ``keys[b]`` ((B, 2) uint64):
        the sensor's values plus N(0, sensor_std^2) from the counter-based generator.

        A :class:`SensorSuite` (or a sensor that needs more than white noise: an
        accelerometer, a biased gyroscope, ranges with outliers) is read by
        :meth:`SensorSuite.read` from the same key and step: copy b under the held
        rest-length command u[b] ((B, k) m; None: zeros) and its ground contact state
        ``contact_state[b]`` ((B, n, dim + 1), the physics' own: what an accelerometer's
        contact forces are evaluated with; None: fresh), with its episode's offsets,
        NaN for a member not sampled at that step.
        """
        if self._suite is not None:
            held = contact_state if self.model.ground is not None else None
            return self._suite.read(self.model, r, v, keys, steps, self.dt, u=u, contact_state=held)
        values = self.sensor.value(self.model, r, v)
        noise = np.empty(values.shape)
        scaled_normals_batch(keys, steps, READINGS, _ZERO, self._sensor_scale, noise)
        return values + noise

    # ------------------------------------------------------------------ cost
    def _distances(self, r: np.ndarray) -> np.ndarray:
        return np.linalg.norm(r[:, self.pair_j] - r[:, self.pair_i], axis=-1)

    def evaluate(self, r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e (B,) m, e_rate (B,) m/s, status codes (B,)) of r, v (B, n, dim)."""
        if self.falls:  # judge the motion in the falling frame of the centre of mass
            r = r - self.model.com(r)[:, None, :]
            v = v - self.model.com(v)[:, None, :]
        return evaluate_batch(
            r, v, self.pair_i, self.pair_j, self.distance_eq, self.model.pi, self.model.pj,
            self.member_length_eq, self.collapse_ratio, self.max_speed, POSITION_LIMIT,
        )  # fmt: skip

    def shape_errors(self, r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(e_rms (B,) m, e_rate_rms (B,) m/s) over all node pairs."""
        e, e_rate, _ = self.evaluate(r, v)
        return e, e_rate

    def quadratic_cost(self) -> tuple[np.ndarray, np.ndarray]:
        """(Q (dim_x, dim_x), R (k, k)): the cost linearised at equilibrium, in x and in u.

        Q = J^T W J with J the Jacobian of (distances, distance rates) in x; R for u in m
        (a = u / max_change). For LQR designs that match the reward.
        """
        eps = 1e-7
        n = self.dim_x
        base = self._error_vector(self.x_eq)
        J = np.zeros((base.size, n))
        for c in range(n):
            step = np.zeros(n)
            step[c] = eps
            J[:, c] = self._error_vector(self.x_eq + step) - self._error_vector(self.x_eq - step)
        J /= 2 * eps
        P = len(self.pair_i)
        W = np.r_[np.full(P, self.cost.shape / P), np.full(P, self.cost.rate / P)]
        Q = (J.T * W) @ J
        R = np.diag(self.cost.effort / self.n_controls / self.max_change**2)
        return 0.5 * (Q + Q.T), R

    def _error_vector(self, x: np.ndarray) -> np.ndarray:
        r, v = self.system.positions(x)
        delta = r[self.pair_j] - r[self.pair_i]
        rate = v[self.pair_j] - v[self.pair_i]
        distance = np.linalg.norm(delta, axis=-1)
        return np.r_[distance - self.distance_eq, np.einsum("pa,pa->p", delta, rate) / distance]

    def states(self, r: np.ndarray, v: np.ndarray) -> np.ndarray:
        """(B, dim_x) true states of r, v (B, n, dim) (finite)."""
        return self.system.states(r, v)


def _with_noise(sensor: Sensor, std: float) -> Sensor:
    """A copy of ``sensor`` whose readings all have noise standard deviation ``std``."""
    if (
        isinstance(std, bool)
        or not isinstance(std, int | float)
        or not (np.isfinite(std) and std >= 0)
    ):
        raise ValueError(f"measurement_noise must be >= 0, got {std!r}")
    out = copy.copy(sensor)
    out.noise_std = np.asarray(float(std))
    return out
