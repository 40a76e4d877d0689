"""Shape regulation of a tensegrity structure from noisy partial observations."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..physics.structure import Structure
from ..sensing.sensors import Sensor
from .rendering import StructureRenderer
from .task import OBSERVATION_BOUND, ControlView, CostWeights, ShapeTask

OBSERVATIONS = ("measurement", "state")


class TensegrityShapeEnv(gym.Env):
    """
    ## Description

    A free-floating tensegrity structure (the paper's X, a planar X, a 3-bar prism or
    a 6-bar icosahedron) is knocked out of its prestressed equilibrium and buffeted by
    random node forces. The agent changes the rest lengths of the actuated cables to
    bring the shape back (XPaper: of its four two-sided "cable" springs), seeing only
    noisy sensor readings: by default the paper's
    node-distance vector delta_12 (XPaper) or the cable lengths (the others). Dynamics
    are the nonlinear node-distance model of "State Observer for Tensegrity Structures",
    integrated by the project's compiled kernel (RK4, ``frame_skip`` physics substeps
    per control step of ``dt`` seconds).

    ## Action Space

    ``Box(-1, 1, (k,), float32)``, one entry per actuated member (k = 4 for the X
    structures, 3 for the prism, 24 for the icosahedron). Action ``a_i`` asks for the
    rest-length change ``a_i * max_rest_change * rho_i`` (m); the command moves towards
    it by at most ``rest_rate * rho_i * dt`` per step (rate limit) and is held over the
    step. Values outside [-1, 1] are clipped; NaN/inf or a wrong shape raise ValueError.

    ## Observation Space

    ``observation="measurement"`` (default): ``Box(-1e6, 1e6, (p,), float64)``, the
    sensor's noisy readings, e.g.

    | Env        | Sensor (default)       | p  | readings                       |
    |------------|------------------------|----|--------------------------------|
    | XPaper-v0  | node distance delta_12 | 2  | x and y of r_2 - r_1 (m)       |
    | X-v0       | cable lengths          | 4  | lengths of the 4 cables (m)    |
    | Prism-v0   | cable lengths          | 9  | lengths of the 9 cables (m)    |
    | Icosahedron-v0 | cable lengths      | 24 | lengths of the 24 cables (m)   |

    ``observation="state"``: the true minimal state x = [z, z_dot] (2 (n-1) dim,),
    metres and m/s, for baselines. With ``estimator=...`` (see
    :func:`tenseg_gym.envs.make.make_shape_env`) the observation is the estimate instead.
    ``frame="body"`` (``make_shape_env``; a state observation, true or estimated, only)
    rotates it about the centre of mass onto the equilibrium
    (``tenseg_gym.sensing.frames``), so that a rigid rotation, which the reward
    ignores and the cables cannot undo, does not change it.

    ## Rewards

    ``r = -(1e4 e^2 + 1e2 e_rate^2 + 0.1 mean(a^2))`` per step, with ``e`` the RMS over
    all node pairs of (distance - equilibrium distance) in m, ``e_rate`` the RMS of the
    distance rates in m/s and ``a`` the clipped action (weights: ``cost``). Distances
    make the cost blind to rigid motion, which internal actuation cannot steer. A 1 cm
    RMS shape error costs 1 per step. A step whose physics diverges costs 100 more
    (and the state is put back to the last finite one before the episode ends).

    ## Starting State

    The equilibrium (for XPaper, whose given geometry is not one, the nearest stable
    equilibrium: a 0.854 m square) with N(0, reset_noise_scale^2) node displacements
    and N(0, reset_velocity_scale^2) node velocities; rest lengths at their nominal
    values.

    ## Episode End

    Terminated when the structure collapses (a member shorter than ``collapse_ratio``
    of its equilibrium length, or the RMS distance error above half the mean distance;
    ``info["terminated_by"] == "collapsed"``) or the physics diverges (non-finite state,
    a node faster than ``max_speed`` or farther than 1000 m from the origin;
    ``"diverged"``). Truncated at
    ``max_episode_steps`` (250 steps = 5 s by default registration).

    ## Information

    ``info``: ``state`` (true x), ``com`` (centre of mass, m), ``node_positions`` (n, dim),
    ``measurement`` (the noisy reading), ``rest_length_change`` (the held command, m),
    ``shape_error`` (e, m), ``terminated_by`` (None, "collapsed" or "diverged"). For
    estimators and controllers the env offers typed accessors instead: the observation
    itself (in measurement mode, the reading), ``rest_length_change`` (property) and
    ``control_view()`` (model, equilibrium, action scale, initial covariance, cost).

    ## Arguments

    ``structure`` (name, YAML path or Structure), ``sensor`` (a Sensor or a
    ``SensorSuite``, a name of ``tenseg_gym.sensing.SENSOR_NAMES``: "delta12",
    "all-distances", "cable-lengths", "node-positions", "imu", "imu+uwb", or None for the
    default: cable lengths, shape-only sensing, on the free structures; the paper's
    delta_12 on x-paper),
    ``observation``, ``dt`` (0.02 s), ``frame_skip`` (10), ``integrator`` ("rk4"),
    ``damping`` (None: the structure's default), ``gravity`` (0 m/s^2),
    ``process_noise`` (0.05 N node-force std per substep), ``measurement_noise`` (sensor
    units; default 0.002 for a sensor given by name or None, a Sensor instance's own
    noise otherwise; a suite given by name keeps its members' noise, each in its unit),
    ``reset_noise_scale`` (0.02 m),
    ``reset_velocity_scale`` (0.05 m/s), ``max_rest_change`` (0.15 of the rest length),
    ``rest_rate`` (1.0 rest lengths per second), ``cost`` (CostWeights),
    ``collapse_ratio`` (0.3), ``max_speed`` (50 m/s), ``render_mode``.

    ## Version History

    * v0: initial version.
    """

    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 50}

    def __init__(
        self,
        structure: str | Structure = "x",
        sensor: str | Sensor | None = None,
        observation: str = "measurement",
        render_mode: str | None = None,
        **task_options: Any,
    ) -> None:
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.task = ShapeTask(structure, sensor, **task_options)
        self.observation_mode = observation
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1 / self.task.dt))}
        k = self.task.n_controls
        self.action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        size = self.task.dim_y if observation == "measurement" else self.task.dim_x
        self.observation_space = _observation_box(size)
        self._renderer: StructureRenderer | None = None
        self._r = self._v = self._u = None
        self._step_count = 0
        self._offsets: np.ndarray | None = None  # (1, p) per-episode reading offsets
        self._held: np.ndarray | None = None  # last sampled reading (multi-rate suites)
        self._ended: tuple[np.ndarray, dict] | None = None  # (obs, info) once terminated

    # -------------------------------------------------------------- gym api
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        self._ended = None
        r, v = self.task.initial_state(self.np_random)
        self._r, self._v = r[None].copy(), v[None].copy()
        self._u = np.zeros((1, self.task.n_controls))
        self._step_count = 0
        self._offsets = self.task.draw_offsets([self.np_random])
        self._held = None
        y = self._measure()
        obs, info = self._observe(y, None, float(self.task.shape_errors(self._r, self._v)[0][0]))
        if self.render_mode == "human":
            self.render()
        return obs, info

    def step(self, action):
        if self._r is None:
            raise RuntimeError("call reset() before step()")
        action = check_action(action, self.action_space.shape)
        if self._ended is not None:
            # the episode is over: it stays over (same observation, no reward) until reset
            gym.logger.warn("step() called after the episode terminated: call reset()")
            obs, info = self._ended
            return obs.copy(), 0.0, True, False, dict(info)
        task = self.task
        self._u = task.command(action[None], self._u)
        forces = task.process_forces([self.np_random])
        status, reward, error = task.transition(self._r, self._v, self._u, action[None], forces)
        self._step_count += 1
        y = self._measure()
        obs, info = self._observe(y, status[0], float(error[0]))
        if status[0] is not None:
            self._ended = (obs.copy(), dict(info))
        if self.render_mode == "human":
            self.render()
        return obs, float(reward[0]), status[0] is not None, False, info

    def render(self):
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode")
            return None
        if self._renderer is None:
            self._renderer = StructureRenderer(self.task.model, self.task.r_eq)
        frame = self._renderer.draw(self._r[0] if self._r is not None else self.task.r_eq)
        if self.render_mode == "human":
            self._renderer.show()
            return None
        return frame

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_renderer"] = None
        return state

    # ------------------------------------------------------- public accessors
    def control_view(self) -> ControlView:
        """What a controller or estimator may know of this env (:class:`ControlView`:
        the sampled system, equilibrium, action scale, initial covariance, cost)."""
        return self.task.control_view()

    @property
    def rest_length_change(self) -> np.ndarray:
        """(k,) m, the rest-length command held over the last step (zeros after reset);
        what an estimator predicts with. Also ``info["rest_length_change"]``."""
        if self._u is None:
            raise RuntimeError("call reset() first")
        return self._u[0].copy()

    def _measure(self) -> np.ndarray:
        """The reading (p,) of this step: NaN where a suite's member is not sampled."""
        steps = np.array([self._step_count])
        return self.task.measure(
            self._r, self._v, [self.np_random], u=self._u, steps=steps, offsets=self._offsets
        )[0]

    def _observe(self, y: np.ndarray, status: str | None, shape_error: float):
        r = self._r[0]
        x = self.task.states(self._r, self._v)[0]
        info = {
            "state": x,
            "com": self.task.model.com(r),
            "node_positions": r.copy(),
            "measurement": y,
            "rest_length_change": self._u[0].copy(),
            "shape_error": shape_error,
            "terminated_by": status,
        }
        if self.observation_mode == "measurement":
            # a reading not sampled this step (NaN in info["measurement"]) is observed as
            # its last sample (zero before the first): observations are never NaN
            held = np.zeros_like(y) if self._held is None else self._held
            obs = np.where(np.isnan(y), held, y)
            self._held = obs.copy()
        else:
            obs = x
        return np.asarray(obs, dtype=np.float64).copy(), info


def _observation_box(size: int) -> spaces.Box:
    return spaces.Box(-OBSERVATION_BOUND, OBSERVATION_BOUND, (size,), dtype=np.float64)


def check_seed(seed: Any) -> int | None:
    """A reset seed as a Python int (NumPy integers accepted), or None; a clear error for
    anything else or a negative seed."""
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer):
        raise TypeError(f"seed must be a whole number >= 0 or None, got {seed!r}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return int(seed)


def check_action(action, shape: tuple[int, ...]) -> np.ndarray:
    """Action as float64 (shape,); ValueError for a wrong shape, complex values or NaN/inf."""
    if np.iscomplexobj(action):
        raise ValueError(f"action must be real, got complex values {action}")
    array = np.asarray(action, dtype=np.float64)
    if array.shape != shape:
        raise ValueError(f"action must have shape {shape}, got {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"action must be finite, got {array}")
    return array


class TensegrityShapeVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`TensegrityShapeEnv` stepped in one kernel call.

    Same arguments as the single env plus ``num_envs`` and ``max_episode_steps``.
    Copy i reset with ``seed`` gets ``seed + i`` and then evolves exactly as a single
    env reset with that seed (same random streams, same physics code). Gymnasium 1.x
    next-step autoreset: the step after an episode ends resets that copy, returns its
    first observation with reward 0 and ignores its action. ``info`` holds arrays
    (num_envs, ...) with ``_key`` masks, as SyncVectorEnv gives them.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 50,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(
        self,
        num_envs: int = 1,
        structure: str | Structure = "x",
        sensor: str | Sensor | None = None,
        observation: str = "measurement",
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        **task_options: Any,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        if task_options.pop("estimator", None) is not None:
            raise ValueError("the native vector env takes no estimator; wrap single envs")
        if task_options.pop("frame", "world") != "world":
            raise ValueError(
                "the native vector env gives world-frame observations; for frame='body' "
                "wrap single envs"
            )
        self.num_envs = int(num_envs)
        self.task = ShapeTask(structure, sensor, **task_options)
        self.observation_mode = observation
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        k = self.task.n_controls
        self.single_action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        size = self.task.dim_y if observation == "measurement" else self.task.dim_x
        self.single_observation_space = _observation_box(size)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.metadata = {**self.metadata, "render_fps": int(round(1 / self.task.dt))}
        n, dim = self.task.model.n_nodes, self.task.model.dim
        self._r = np.zeros((self.num_envs, n, dim))
        self._v = np.zeros((self.num_envs, n, dim))
        self._u = np.zeros((self.num_envs, k))
        self._y = np.zeros((self.num_envs, self.task.dim_y))
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._rngs: list[np.random.Generator] = []
        self._renderer: StructureRenderer | None = None

    def reset(self, *, seed: int | list[int] | None = None, options: dict | None = None):
        if seed is None:
            seeds = [None] * self.num_envs
        elif isinstance(seed, int | np.integer) and not isinstance(seed, bool):
            seeds = [check_seed(seed) + i for i in range(self.num_envs)]
        else:
            seeds = [check_seed(s) for s in seed]
            if len(seeds) != self.num_envs:
                raise ValueError(f"seed list must have {self.num_envs} entries, got {len(seeds)}")
        if seed is not None or not self._rngs:
            self._rngs = [gym.utils.seeding.np_random(s)[0] for s in seeds]
        for i in range(self.num_envs):
            self._reset_copy(i)
        self._autoreset[:] = False
        return self._observations(), self._infos([None] * self.num_envs)

    def step(self, actions):
        if not self._rngs:
            raise RuntimeError("call reset() before step()")
        actions = check_action(actions, self.action_space.shape)
        task = self.task
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.zeros(self.num_envs, dtype=bool)
        stepping = ~self._autoreset
        for i in np.flatnonzero(self._autoreset):
            self._reset_copy(i)
        idx = np.flatnonzero(stepping)
        status: list[str | None] = [None] * self.num_envs
        if idx.size:
            self._u[idx] = task.command(actions[idx], self._u[idx])
            rngs = [self._rngs[i] for i in idx]
            forces = task.process_forces(rngs)
            r, v = self._r[idx], self._v[idx]
            step_status, rewards[idx], _ = task.transition(r, v, self._u[idx], actions[idx], forces)
            self._r[idx], self._v[idx] = r, v
            self._y[idx] = task.measure(r, v, rngs, u=self._u[idx])
            for pos, i in enumerate(idx):
                status[i] = step_status[pos]
                self._steps[i] += 1
                terminated[i] = step_status[pos] is not None
                if self.max_episode_steps is not None and not terminated[i]:
                    truncated[i] = self._steps[i] >= self.max_episode_steps
        self._autoreset = terminated | truncated
        return self._observations(), rewards, terminated, truncated, self._infos(status)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = StructureRenderer(self.task.model, self.task.r_eq)
        return tuple(self._renderer.draw(r) for r in self._r)

    def close_extras(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _reset_copy(self, i: int) -> None:
        rng = self._rngs[i]
        r, v = self.task.initial_state(rng)
        self._r[i], self._v[i] = r, v
        self._u[i] = 0.0
        self._y[i] = self.task.measure(r[None], v[None], [rng])[0]
        self._steps[i] = 0

    def _observations(self) -> np.ndarray:
        if self.observation_mode == "measurement":
            return self._y.copy()
        return self.task.states(self._r, self._v)

    def _infos(self, status: list[str | None]) -> dict[str, Any]:
        model = self.task.model
        info = {
            "state": self.task.states(self._r, self._v),
            "com": model.com(self._r),
            "node_positions": self._r.copy(),
            "measurement": self._y.copy(),
            "rest_length_change": self._u.copy(),
            "shape_error": self.task.shape_errors(self._r, self._v)[0],
            "terminated_by": np.array(status, dtype=object),
        }
        mask = np.ones(self.num_envs, dtype=bool)
        info.update({f"_{key}": mask.copy() for key in list(info)})
        return info


__all__ = [
    "CostWeights",
    "TensegrityShapeEnv",
    "TensegrityShapeVectorEnv",
    "check_action",
]
