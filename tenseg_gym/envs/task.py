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

from ..physics.equilibrium import find_equilibrium
from ..physics.library import load_structure
from ..physics.model import TensegrityModel
from ..physics.stability import STABILITY_LIMIT, max_stable_step
from ..physics.structure import Structure
from ..sensing.rollout import process_forces
from ..sensing.sensors import CableLengthSensor, NodeDistanceSensor, Sensor, make_sensor
from ..sensing.suite import SensorSuite
from ..sensing.system import TensegritySystem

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


OK, COLLAPSED, DIVERGED = 0, 1, 2
_STATUS_NAMES = (None, "collapsed", "diverged")


@njit(cache=True)
def evaluate_batch(
    r, v, pair_i, pair_j, distance_eq, pi, pj, member_length_eq, collapse_ratio, max_speed,
    position_limit,
):  # fmt: skip
    """Shape errors and status of B copies in one pass.

    Returns e (B,) RMS distance error m, e_rate (B,) RMS distance rate m/s and status
    (B,) int: DIVERGED (non-finite, a node faster than max_speed or farther than
    position_limit m from the origin), COLLAPSED (a member shorter than collapse_ratio of
    its equilibrium length, or the RMS distance error above half the mean equilibrium
    distance), else OK.
    """
    batch, n, dim = r.shape
    e = np.zeros(batch)
    e_rate = np.zeros(batch)
    status = np.zeros(batch, dtype=np.int64)
    n_pairs = pair_i.shape[0]
    mean_distance = np.mean(distance_eq)
    for b in range(batch):
        finite = True
        too_far = False
        for i in range(n):
            speed2 = 0.0
            for a in range(dim):
                if not (np.isfinite(r[b, i, a]) and np.isfinite(v[b, i, a])):
                    finite = False
                if abs(r[b, i, a]) > position_limit:
                    too_far = True
                speed2 += v[b, i, a] ** 2
            if speed2 > max_speed**2:
                too_far = True
        if not finite:
            status[b] = DIVERGED
            e[b] = np.inf
            e_rate[b] = np.inf
            continue
        total = 0.0
        total_rate = 0.0
        for p in range(n_pairs):
            i = pair_i[p]
            j = pair_j[p]
            length2 = 0.0
            dot = 0.0
            for a in range(dim):
                d = r[b, j, a] - r[b, i, a]
                length2 += d * d
                dot += d * (v[b, j, a] - v[b, i, a])
            length = np.sqrt(length2)
            total += (length - distance_eq[p]) ** 2
            total_rate += (dot / length) ** 2 if length > 0 else 0.0
        e[b] = np.sqrt(total / n_pairs)
        e_rate[b] = np.sqrt(total_rate / n_pairs)
        collapsed = e[b] > 0.5 * mean_distance
        for k in range(pi.shape[0]):
            length2 = 0.0
            for a in range(dim):
                d = r[b, pj[k], a] - r[b, pi[k], a]
                length2 += d * d
            if np.sqrt(length2) < collapse_ratio * member_length_eq[k]:
                collapsed = True
        if too_far:
            status[b] = DIVERGED
        elif collapsed:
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
    ``initial_covariance`` (dim_x, dim_x), the covariance of the reset state about
    x_eq; ``state_cost`` (dim_x, dim_x) and ``control_cost`` (k, k, for u in m), the
    reward's quadratic cost linearised at equilibrium.
    """

    system: TensegritySystem
    x_eq: np.ndarray
    r_eq: np.ndarray
    max_change: np.ndarray
    initial_covariance: np.ndarray
    state_cost: np.ndarray
    control_cost: np.ndarray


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
        gravity: float = 0.0,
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
        self.model = TensegrityModel(structure, damping=damping, gravity=gravity or None)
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
        self.dim_x = self.system.dim_x

    # ------------------------------------------------------------- episodes
    def initial_state(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """(r, v) (n, dim): the equilibrium with Gaussian node displacements and velocities."""
        shape = self.r_eq.shape
        r = self.r_eq + self.reset_noise_scale * rng.standard_normal(shape)
        v = self.reset_velocity_scale * rng.standard_normal(shape)
        return r, v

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
            initial_covariance=self.initial_covariance(),
            state_cost=state_cost,
            control_cost=control_cost,
        )

    def command(self, action: np.ndarray, u: np.ndarray) -> np.ndarray:
        """New rest-length changes (B, k) m: towards action * max_change, rate-limited."""
        target = np.clip(action, -1.0, 1.0) * self.max_change
        return u + np.clip(target - u, -self.max_rate_step, self.max_rate_step)

    def process_forces(self, rngs: list[np.random.Generator]) -> np.ndarray:
        """(B, frame_skip, n, dim) node forces in N, copy b drawing from rngs[b]
        (:func:`tenseg_gym.rollout.process_forces`)."""
        return process_forces(self.system, rngs)

    def advance(self, r: np.ndarray, v: np.ndarray, u: np.ndarray, forces: np.ndarray) -> None:
        """Step r, v (B, n, dim) in place over one control step.

        u (B, k) rest-length changes in m; forces (B, frame_skip, n, dim) node forces in N.
        """
        self.model.step_batch(
            r, v, u, self.system.physics_dt, substeps=self.frame_skip, forces=forces,
            integrator=self.system.integrator, parallel=r.shape[0] >= PARALLEL_BATCH,
        )  # fmt: skip

    def transition(
        self, r: np.ndarray, v: np.ndarray, u: np.ndarray, action: np.ndarray, forces: np.ndarray
    ) -> tuple[list[str | None], np.ndarray, np.ndarray]:
        """One control step of B copies in place: :meth:`advance`, then status, reward and
        shape error from one :func:`evaluate_batch` pass.

        A copy whose physics diverged is put back to its state before the step, so that
        nothing non-finite ever leaves the task. Returns (status list, reward (B,),
        e_rms (B,) m).
        """
        r_before, v_before = r.copy(), v.copy()
        self.advance(r, v, u, forces)
        e, e_rate, codes = self.evaluate(r, v)
        diverged = codes == DIVERGED
        for b in np.flatnonzero(diverged):
            r[b], v[b] = r_before[b], v_before[b]
        if diverged.any():
            e, e_rate, _ = self.evaluate(r, v)
        w = self.cost
        effort = np.mean(np.clip(action, -1.0, 1.0) ** 2, axis=-1)
        reward = -(
            w.shape * e**2 + w.rate * e_rate**2 + w.effort * effort + w.divergence * diverged
        )
        return [_STATUS_NAMES[c] for c in codes], reward, e

    def draw_offsets(self, rngs: list[np.random.Generator]) -> np.ndarray | None:
        """(B, p) constant per-episode reading offsets (gyroscope biases) of a sensor
        suite, copy b drawing from rngs[b]; None for a sensor without any."""
        if not isinstance(self.sensor, SensorSuite):
            return None
        return np.array([self.sensor.draw_offset(self.model, rng) for rng in rngs])

    def measure(
        self,
        r: np.ndarray,
        v: np.ndarray,
        rngs: list[np.random.Generator],
        u: np.ndarray | None = None,
        steps: np.ndarray | None = None,
        offsets: np.ndarray | None = None,
    ) -> np.ndarray:
        """(B, p) noisy readings of r, v (B, n, dim), copy b drawing from rngs[b].

        A :class:`SensorSuite` reads copy b under the held control u[b] (B, k) (m), at
        episode step steps[b] (NaN for a member not sampled then), plus offsets[b] (B, p).
        """
        if isinstance(self.sensor, SensorSuite):
            return np.array([
                self.sensor.measure(
                    self.model, r[b], v[b], rng, u=None if u is None else u[b],
                    step=None if steps is None else int(steps[b]), dt=self.dt,
                    offset=None if offsets is None else offsets[b],
                )
                for b, rng in enumerate(rngs)
            ])  # fmt: skip
        values = self.sensor.value(self.model, r, v)
        noise = np.empty(values.shape)
        for b, rng in enumerate(rngs):
            rng.standard_normal(out=noise[b])
        return values + self.sensor_std * noise

    # ------------------------------------------------------------------ cost
    def _distances(self, r: np.ndarray) -> np.ndarray:
        return np.linalg.norm(r[:, self.pair_j] - r[:, self.pair_i], axis=-1)

    def evaluate(self, r: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(e (B,) m, e_rate (B,) m/s, status codes (B,)) of r, v (B, n, dim)."""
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
