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

from ..physics import kernel, philox
from ..physics.contact import Ground
from ..physics.equilibrium import find_equilibrium
from ..physics.kernel import member_lengths_batch
from ..physics.library import load_structure
from ..physics.model import ForceNoise, TensegrityModel
from ..physics.philox import READINGS, draw_key, scaled_normals_batch, scaled_normals_rows
from ..physics.stability import STABILITY_LIMIT, max_stable_step
from ..physics.structure import Structure
from ..sensing.rollout import force_noise, process_forces
from ..sensing.sensors import CableLengthSensor, NodeDistanceSensor, Sensor, make_sensor
from ..sensing.suite import SensorSuite, as_suite
from ..sensing.system import TensegritySystem

# noisy_lengths_batch compiles in the kernel's member_lengths_batch and philox's draws:
# this file's cache depends on those files
declare_source_dependencies(__file__, kernel.__file__, philox.__file__)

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


@njit(cache=True)
def copies_innermost(x):
    """(n, dim, B) copy of x (B, n, dim) (C-contiguous): the copies innermost, for loops
    that vectorise across them. Written entry by entry along the output's rows (the
    faster order: contiguous stores)."""
    batch, n, dim = x.shape
    out = np.empty((n, dim, batch))
    flat = x.reshape((batch, n * dim))
    rows = out.reshape((n * dim, batch))
    for c in range(n * dim):
        for b in range(batch):
            rows[c, b] = flat[b, c]
    return out


@njit(cache=True, error_model="numpy")
def evaluate_batch(
    r, v, pair_i, pair_j, distance_eq, pi, pj, member_length_eq, collapse_ratio, max_speed,
    position_limit,
):  # fmt: skip
    """Shape errors and status of B copies in one pass.

    r, v (B, n, dim): positions m and velocities m/s, C-contiguous float64.
    Returns e (B,) RMS distance error m, e_rate (B,) RMS distance rate m/s and status
    (B,) int: DIVERGED (non-finite, a node faster than max_speed or farther than
    position_limit m from the origin), COLLAPSED (a member shorter than collapse_ratio of
    its equilibrium length, or the RMS distance error above half the mean equilibrium
    distance), else OK. A non-finite copy has e = e_rate = inf.

    The copies are the innermost loop (so it vectorises); each copy's sums run over the
    axes and the pairs in order, so its numbers do not depend on B.
    """
    batch, n, dim = r.shape
    r_t = copies_innermost(r)
    v_t = copies_innermost(v)
    # branch-free checks (so that they vectorise): a non-finite entry makes x * 0 NaN, and
    # a NaN stays in the sum; the farthest coordinate and the fastest node of each copy
    # (compared with the limits once; a copy with a NaN is non-finite whatever they say)
    poison = np.zeros(batch)
    farthest = np.zeros(batch)
    fastest2 = np.zeros(batch)
    speed2 = np.empty(batch)
    for i in range(n):
        speed2[:] = 0.0
        for a in range(dim):
            ra = r_t[i, a]
            va = v_t[i, a]
            for b in range(batch):
                poison[b] += ra[b] * 0.0 + va[b] * 0.0
                x = abs(ra[b])
                farthest[b] = x if x > farthest[b] else farthest[b]
                speed2[b] += va[b] * va[b]
        for b in range(batch):
            fastest2[b] = speed2[b] if speed2[b] > fastest2[b] else fastest2[b]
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
        for b in range(batch):  # squares as products, the quotient outside the select:
            length = np.sqrt(length2[b])  # the same numbers, and the loop vectorises
            deviation = length - target
            total[b] += deviation * deviation
            rate = dot[b] / length
            total_rate[b] += rate * rate if length > 0 else 0.0
    e = np.empty(batch)
    e_rate = np.empty(batch)
    collapsed = np.empty(batch, dtype=np.bool_)
    limit = 0.5 * np.mean(distance_eq)
    for b in range(batch):
        e[b] = np.sqrt(total[b] / n_pairs)
        e_rate[b] = np.sqrt(total_rate[b] / n_pairs)
        collapsed[b] = e[b] > limit
    # member lengths as member_lengths_batch sums them (the squares over the axes in
    # order, then the root), the copies innermost
    for k in range(pi.shape[0]):
        i = pi[k]
        j = pj[k]
        length2[:] = 0.0
        for a in range(dim):
            ri, rj = r_t[i, a], r_t[j, a]
            for b in range(batch):
                d = rj[b] - ri[b]
                length2[b] += d * d
        shortest = collapse_ratio * member_length_eq[k]
        for b in range(batch):
            if np.sqrt(length2[b]) < shortest:
                collapsed[b] = True
    finite = poison == 0.0
    too_far = (farthest > position_limit) | (fastest2 > max_speed**2)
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


@njit(cache=True, error_model="numpy")
def noisy_lengths_batch(r, ends_i, ends_j, keys, steps, scale, out):
    """out (B, p) m = |r[b, ends_j] - r[b, ends_i]| + scale * (copy b's standard normals
    of stream READINGS at control step steps[b] under key keys[b]), for r (B, n, dim) m,
    ends (p,) int, keys (B, 2) uint64, steps (B,) int64, scale (p,) or (1,) m: the numbers
    of the sensor's value plus :func:`~tenseg_gym.physics.philox.scaled_normals_batch`'s
    noise (offset 0), in one pass."""
    member_lengths_batch(r, ends_i, ends_j, out)
    noise = np.empty(out.shape)
    scaled_normals_rows(keys, steps, READINGS, _ZERO, scale, noise, 0, out.shape[0])
    for b in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[b, k] += noise[b, k]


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
    towards clip(action, -1, 1) * max_change (k,) m by at most max_rate_step (k,) m.

    All four broadcast against each other as in NumPy; a NaN stays NaN. One compiled
    pass over the entries (:func:`_command_entry`), so a batch costs one call: the rows
    of action and u as they come when they are C-contiguous float64 of one shape and the
    limits (k,) (an env's step), NumPy's broadcast otherwise (the same numbers)."""
    if _rows_as_given(action, u, max_change, max_rate_step):
        out = np.empty(action.shape)
        k = action.shape[-1]
        _command_rows(
            action.reshape(-1, k), u.reshape(-1, k), max_change, max_rate_step,
            out.reshape(-1, k),
        )  # fmt: skip
        return out
    arrays = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (action, u, max_change, max_rate_step))
    )
    flat = [np.ascontiguousarray(a).reshape(-1) for a in arrays]
    out = np.empty(arrays[0].shape)
    _command_entries(*flat, out.reshape(-1))
    return out


def _rows_as_given(action, u, max_change, max_rate_step) -> bool:
    """Whether :func:`rate_limited_command` can pass its arguments as they are: action
    and u C-contiguous float64 arrays of one shape (..., k), k >= 1, the limits
    C-contiguous float64 (k,)."""
    for a in (action, u, max_change, max_rate_step):  # a loop: this runs every env step
        if type(a) is not np.ndarray or a.dtype != np.float64 or not a.flags.c_contiguous:
            return False
    shape = action.shape
    return (
        len(shape) >= 1
        and shape[-1] >= 1
        and u.shape == shape
        and max_change.shape == max_rate_step.shape == shape[-1:]
    )


@njit(cache=True, inline="always")
def _clipped_action(a):
    """clip(a, -1, 1) of one action entry, as NumPy's clip (a NaN passes through)."""
    if a < -1.0:
        return -1.0
    if a > 1.0:
        return 1.0
    return a


@njit(cache=True, inline="always")
def _command_entry(action, u, max_change, max_rate_step):
    """u + clip(clip(action, -1, 1) max_change - u, -max_rate_step, max_rate_step) for
    one entry, as NumPy's clip (a NaN passes through)."""
    a = _clipped_action(action)
    move = a * max_change - u
    if move < -max_rate_step:
        move = -max_rate_step
    elif move > max_rate_step:
        move = max_rate_step
    return u + move


@njit(cache=True)
def _command_entries(action, u, max_change, max_rate_step, out):
    """:func:`_command_entry` entry by entry (1-D arrays of one length)."""
    for c in range(out.shape[0]):
        out[c] = _command_entry(action[c], u[c], max_change[c], max_rate_step[c])


@njit(cache=True)
def _command_rows(action, u, max_change, max_rate_step, out):
    """:func:`_command_entry` of rows action, u (B, k) under limits (k,) into out (B, k)."""
    for b in range(out.shape[0]):
        for c in range(out.shape[1]):
            out[b, c] = _command_entry(action[b, c], u[b, c], max_change[c], max_rate_step[c])


def action_effort(action: np.ndarray) -> np.ndarray | np.float64:
    """(...,) the effort of actions (..., k) (in [-1, 1] after clipping): the mean of the
    squared clipped entries over the last axis, dimensionless; the effort term of every
    task's reward.

    In one compiled pass (:func:`_effort_rows`), with the numbers of NumPy's
    ``np.mean(np.clip(action, -1, 1) ** 2, axis=-1)`` of the action as float64 in C order
    (every env's): NumPy sums a row pairwise (:func:`_pairwise_sum`, its order), then
    divides by k. These numbers do not depend on the array's memory layout (NumPy's own
    mean of a column-major array adds its rows in another order); a float32 action is
    taken as float64. A scalar for one action (k,); TypeError for a complex one.
    """
    if np.iscomplexobj(action):
        raise TypeError(f"action must be real, got complex values {action!r}")
    action = np.asarray(action, dtype=np.float64)
    if action.ndim == 0 or action.shape[-1] == 0:
        raise ValueError(f"action must have shape (..., k) with k >= 1, got {action.shape}")
    k = action.shape[-1]
    rows = np.ascontiguousarray(action).reshape(-1, k)
    out = np.empty(rows.shape[0])
    _effort_rows(rows, out)
    return out.reshape(action.shape[:-1])[()]


@njit(cache=True)
def _effort_rows(action, out):
    """out[b] = the mean of clip(action[b], -1, 1) ** 2 (action (B, k)), its sum taken as
    NumPy takes it (:func:`_pairwise_sum`); a NaN passes through."""
    k = action.shape[1]
    squares = np.empty(k)
    for b in range(action.shape[0]):
        for c in range(k):
            a = _clipped_action(action[b, c])
            squares[c] = a * a
        out[b] = (0.0 + _pairwise_sum(squares, 0, k)) / k


@njit(cache=True)
def _pairwise_sum(values, start, n):
    """The sum of values[start:start + n] in the order of NumPy's pairwise summation
    (``pairwise_sum`` in NumPy's ``loops_utils.h.src``, the float64 ``add.reduce`` of a
    row, added to the reduction's initial 0): up to 128 terms as :func:`_pairwise_block`;
    more split in two at a multiple of 8 below the half, each part summed so, left +
    right. The splits are walked with an explicit stack (a recursive function in numba's
    disk cache crashes the process that loads it). Tested against ``np.mean`` for 1 to 40
    terms and across the splits."""
    if n <= 128:
        return _pairwise_block(values, start, n)
    # each level at most halves the part, plus 8: under 60 levels for any int64 n
    starts = np.empty(64, dtype=np.int64)
    counts = np.empty(64, dtype=np.int64)
    stage = np.empty(64, dtype=np.int64)  # 0: fresh, 1: left summed, 2: right summed
    left = np.empty(64)
    top = 0
    starts[0], counts[0], stage[0] = start, n, 0
    value = 0.0  # the sum the last finished part returned
    while top >= 0:
        count = counts[top]
        if count <= 128:
            value = _pairwise_block(values, starts[top], count)
            top -= 1
            continue
        half = count // 2
        half -= half % 8
        if stage[top] == 0:
            stage[top] = 1
            starts[top + 1], counts[top + 1], stage[top + 1] = starts[top], half, 0
            top += 1
        elif stage[top] == 1:
            left[top] = value
            stage[top] = 2
            starts[top + 1], counts[top + 1] = starts[top] + half, count - half
            stage[top + 1] = 0
            top += 1
        else:
            value = left[top] + value
            top -= 1
    return value


@njit(cache=True, inline="always")
def _pairwise_block(values, start, n):
    """NumPy's pairwise sum of at most 128 terms: fewer than 8 in order; else 8 running
    sums, combined as ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7)), then the rest in
    order."""
    if n < 8:
        total = 0.0
        for i in range(n):
            total += values[start + i]
        return total
    r0, r1, r2, r3 = values[start], values[start + 1], values[start + 2], values[start + 3]
    r4, r5, r6, r7 = values[start + 4], values[start + 5], values[start + 6], values[start + 7]
    i = 8
    stop = n - n % 8
    while i < stop:
        base = start + i
        r0 += values[base]
        r1 += values[base + 1]
        r2 += values[base + 2]
        r3 += values[base + 3]
        r4 += values[base + 4]
        r5 += values[base + 5]
        r6 += values[base + 6]
        r7 += values[base + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        total += values[start + i]
        i += 1
    return total


@njit(cache=True)
def _shape_reward_rows(e, e_rate, effort, codes, weights, terms, reward):
    """terms (4, B): minus the weighted shape, rate, effort and divergence costs
    (weights (4,) as :class:`CostWeights`), and reward (B,) their sum, added in that
    order from 0 (the numbers of ``sum`` over the terms)."""
    for b in range(e.shape[0]):
        terms[0, b] = -(weights[0] * (e[b] * e[b]))
        terms[1, b] = -(weights[1] * (e_rate[b] * e_rate[b]))
        terms[2, b] = -(weights[2] * effort[b])
        terms[3, b] = -(weights[3] * (1.0 if codes[b] == DIVERGED else 0.0))
        total = 0.0
        for t in range(4):
            total += terms[t, b]
        reward[b] = total


@njit(cache=True, error_model="numpy")
def judge_and_read_batch(
    r, v, cstate, r_before, v_before, c_before, effort, keys, steps,
    pair_i, pair_j, distance_eq, pi, pj, member_length_eq, collapse_ratio, max_speed,
    position_limit, weights, ends_i, ends_j, sensor_scale,
    e_out, codes_out, terms, reward, y,
):  # fmt: skip
    """What the shape task does after the physics of a control step, for B copies in one
    compiled call: the composition, in order, of the pieces the step calls one by one
    otherwise (the same functions, so the same numbers).

    :func:`evaluate_batch` of r, v (B, n, dim); a diverged copy put back to its state
    before the step (r_before, v_before, c_before: r, v and cstate (B, n, dim + 1)) and
    all copies judged again (as :meth:`ShapeTask.advance_checked`); the reward
    (effort (B,), :func:`action_effort`; :func:`_shape_reward_rows`: terms (4, B),
    reward (B,)); steps (B,) int64 incremented; :func:`noisy_lengths_batch` of the new
    state into y (B, p). e_out (B,) m and codes_out (B,) int64: the shape errors and
    status codes.
    """
    batch = r.shape[0]
    e, e_rate, codes = evaluate_batch(
        r, v, pair_i, pair_j, distance_eq, pi, pj, member_length_eq, collapse_ratio,
        max_speed, position_limit,
    )  # fmt: skip
    diverged = False
    for b in range(batch):
        if codes[b] == DIVERGED:
            diverged = True
            r[b] = r_before[b]
            v[b] = v_before[b]
            cstate[b] = c_before[b]
    if diverged:
        e, e_rate, _ = evaluate_batch(
            r, v, pair_i, pair_j, distance_eq, pi, pj, member_length_eq, collapse_ratio,
            max_speed, position_limit,
        )  # fmt: skip
    _shape_reward_rows(e, e_rate, effort, codes, weights, terms, reward)
    for b in range(batch):
        e_out[b] = e[b]
        codes_out[b] = codes[b]
        steps[b] += 1
    noisy_lengths_batch(r, ends_i, ends_j, keys, steps, sensor_scale, y)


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
        #: (i, j) node indices (p,) of a plain sensor that reads member lengths
        #: (``Sensor.length_ends``), else None: then :meth:`measure` reads and noises
        #: them in one compiled call (:func:`noisy_lengths_batch`)
        self._length_ends = None
        if self._suite is None:
            ends = sensor.length_ends(model)
            if ends is not None:
                self._length_ends = tuple(np.ascontiguousarray(e, dtype=np.intp) for e in ends)
        #: whether :meth:`control_step` may take its compiled path (see there); a subclass
        #: that changes a step of the task takes the methods
        self._fusable = (
            self._length_ends is not None
            and not self.falls
            and self.system.process_force_std > 0
            and all(
                getattr(type(self), name) is getattr(ShapeTask, name)
                for name in (
                    "command",
                    "advance",
                    "transition",
                    "advance_checked",
                    "evaluate",
                    "measure",
                )
            )
        )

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
        """(B, n, dim + 1) contact states of B configurations r (B, n, dim)
        (:meth:`TensegrityModel.initial_contact_state` of each; zeros without ground)."""
        if self.model.ground is None:
            return np.zeros((r.shape[0], self.model.n_nodes, self.model.dim + 1))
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

    def control_step(
        self,
        r: np.ndarray,
        v: np.ndarray,
        u: np.ndarray,
        action: np.ndarray,
        keys: np.ndarray,
        steps: np.ndarray,
        contact_state: np.ndarray,
        features: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict, np.ndarray]:
        """One control step of B copies, what an env's ``step`` does to its state.

        :meth:`command` (from u (B, k) m, the commands before, and action (B, k), float64
        as the envs' ``check_action`` gives it), the physics with the node-force noise of
        copy b's key ``keys[b]`` ((B, 2) uint64) at step ``steps[b]`` (:meth:`force_noise`,
        :meth:`transition`: r, v (B, n, dim) and contact_state (B, n, dim + 1) advanced
        in place), then
        ``steps`` ((B,) int64) incremented in place and the readings of the new state
        (:meth:`measure`). Returns (u_new (B, k) m, status (B,) names, reward (B,),
        e_rms (B,) m, step figures (:data:`step_info_keys` -> (B,)), readings (B, p)).

        For the shape task with cable lengths (a sensor with ``length_ends``), process
        noise and no free fall, all that comes after the physics is one compiled call
        (:func:`judge_and_read_batch`: the same functions in the same order, so the same
        numbers); otherwise the methods are called in turn.
        """
        if self._fuses(r, v, u, action, keys, steps, contact_state):
            return self._fused_control_step(r, v, u, action, keys, steps, contact_state)
        u_new = self.command(action, u)
        forces = self.force_noise(keys, steps)
        status, reward, e, figures = self.transition(
            r, v, u_new, action, forces, contact_state, features=features, u_before=u
        )
        steps += 1
        y = self.measure(r, v, keys, steps, u=u_new, contact_state=contact_state)
        return u_new, status, reward, e, figures, y

    #: set False to step through the methods one by one (tests compare the two paths)
    fused_step = True

    def _fuses(self, r, v, u, action, keys, steps, contact_state) -> bool:
        """Whether :meth:`control_step` can take the compiled path for these arrays."""
        if not (self.fused_step and self._fusable):
            return False
        batch = r.shape[0]
        k = self.n_controls
        shapes = (
            (r, (batch, *self.r_eq.shape), np.float64),
            (v, (batch, *self.r_eq.shape), np.float64),
            (u, (batch, k), np.float64),
            (action, (batch, k), np.float64),
            (keys, (batch, 2), np.uint64),
            (steps, (batch,), np.int64),
            (contact_state, (batch, self.model.n_nodes, self.model.dim + 1), np.float64),
        )
        for a, shape, dtype in shapes:  # a loop: this runs every env step
            if a is None or a.shape != shape or a.dtype != dtype or not a.flags.c_contiguous:
                return False
        return True

    def _fused_control_step(self, r, v, u, action, keys, steps, contact_state):
        """:meth:`control_step` as the command (:meth:`command`), the physics
        (:meth:`advance`, the node-force draws in the kernel) and one compiled call for
        the rest (:func:`judge_and_read_batch`)."""
        batch = r.shape[0]
        model, w = self.model, self.cost
        u_new = self.command(action, u)
        r_before, v_before, c_before = r.copy(), v.copy(), contact_state.copy()
        self.advance(r, v, u_new, self.force_noise(keys, steps), contact_state)
        e, codes = np.empty(batch), np.empty(batch, dtype=np.int64)
        terms, reward = np.empty((4, batch)), np.empty(batch)
        y = np.empty((batch, self.dim_y))
        ends_i, ends_j = self._length_ends
        judge_and_read_batch(
            r, v, contact_state, r_before, v_before, c_before, action_effort(action), keys, steps,
            self.pair_i, self.pair_j, self.distance_eq, model.pi, model.pj,
            self.member_length_eq, self.collapse_ratio, self.max_speed, POSITION_LIMIT,
            np.array([w.shape, w.rate, w.effort, w.divergence]), ends_i, ends_j,
            self._sensor_scale, e, codes, terms, reward, y,
        )  # fmt: skip
        figures = dict(zip(REWARD_TERMS, terms, strict=True))
        return u_new, status_names(codes), reward, e, figures, y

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
        weights = np.array([w.shape, w.rate, w.effort, w.divergence])
        terms_array, reward = np.empty((4, e.shape[0])), np.empty(e.shape[0])
        _shape_reward_rows(e, e_rate, action_effort(action), codes, weights, terms_array, reward)
        terms = dict(zip(REWARD_TERMS, terms_array, strict=True))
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
        if diverged.any():
            for b in np.flatnonzero(diverged):
                r[b], v[b] = r_before[b], v_before[b]
                if contact_state is not None:
                    contact_state[b] = c_before[b]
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
        r = np.asarray(r)
        if self._length_ends is not None and r.ndim == 3 and r.shape[1:] == self.r_eq.shape:
            # member lengths (cable lengths): read and noised in one compiled call
            out = np.empty((r.shape[0], self.dim_y))
            keys = np.ascontiguousarray(keys, dtype=np.uint64)
            steps = np.ascontiguousarray(steps, dtype=np.int64).reshape(-1)
            if keys.shape != (r.shape[0], 2) or steps.shape[0] != r.shape[0]:
                raise ValueError(
                    f"measure needs one key and one step per copy: {r.shape[0]} copies, "
                    f"{keys.shape[0]} keys, {steps.shape[0]} steps"
                )
            ends_i, ends_j = self._length_ends
            r = np.ascontiguousarray(r, dtype=np.float64)
            noisy_lengths_batch(r, ends_i, ends_j, keys, steps, self._sensor_scale, out)
            return out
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
        r, v = np.ascontiguousarray(r, dtype=np.float64), np.ascontiguousarray(v, dtype=np.float64)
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
