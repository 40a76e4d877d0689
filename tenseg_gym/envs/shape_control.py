"""Shape regulation of a tensegrity structure from noisy partial observations."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ..physics.structure import Structure
from ..sensing.frames import body_frame_rotation
from ..sensing.sensors import Sensor
from .rendering import StructureRenderer
from .task import OBSERVATION_BOUND, ControlView, CostWeights, ShapeTask
from .vector_estimation import (
    VectorEstimation,
    body_frame_states,
    check_observation_options,
    goal_frame_states,
)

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
    Every step's ``info`` holds the four parts, which sum to the reward (as in
    Gymnasium's MuJoCo envs): ``reward_shape`` (-1e4 e^2), ``reward_rate``
    (-1e2 e_rate^2), ``reward_effort`` (-0.1 mean(a^2)) and ``reward_divergence``
    (-100 or 0).

    No ``reward_threshold`` is registered: the return of a good controller depends on the
    arguments (sensor and process noise, reset spread, episode length), so no one level
    means "solved"; compare with the model-based baseline instead (``tenseg eval
    --policy lqg``, LQR on the EKF's estimate).

    ## Starting State

    The equilibrium (for XPaper, whose given geometry is not one, the nearest stable
    equilibrium: a 0.854 m square) with N(0, reset_noise_scale^2) node displacements
    and N(0, reset_velocity_scale^2) node velocities; rest lengths at their nominal
    values.

    Randomness: ``reset(seed=s)`` seeds ``np_random``; every reset draws from it the
    episode's Philox key, then the initial state. The node forces of control step k and
    the reading after it are normals from the Philox4x64-10 counters (j, k, stream, 0)
    under that key, drawn in compiled code (:mod:`tenseg_gym.physics.philox`); the same
    seed gives the same episode bit for bit, and copy i of the native vector env seeded
    s is this env seeded s + i.

    ## Episode End

    Terminated when the structure collapses (a member shorter than ``collapse_ratio``
    of its equilibrium length, or the RMS distance error above half the mean distance;
    ``info["terminated_by"] == "collapsed"``) or the physics diverges (non-finite state,
    a node faster than ``max_speed`` or farther than 1000 m from the origin;
    ``"diverged"``). Truncated at
    ``max_episode_steps`` (250 steps = 5 s by default registration).

    ## Information

    ``info``: ``state`` (true x), ``com`` (centre of mass, m), ``node_positions`` (n, dim),
    ``measurement`` (the noisy reading; a reading not sampled this step, as a multi-rate
    suite's or a contact pseudo-measurement of a node off the ground, is held from its
    last sample), ``sampled`` ((p,) bool, which readings are new this step: an estimator
    takes the others as dropouts), ``rest_length_change`` (the held command, m),
    ``shape_error`` (e, m), ``terminated_by`` (None, "collapsed" or "diverged") and, after
    a step, the reward's parts (see Rewards). ``env.unwrapped.dt`` is the control period
    in s (``dt``: time per step, ``frame_skip`` physics substeps). For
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
    ``damping`` (None: the structure's default), ``gravity`` (0 m/s^2; a scalar is the
    magnitude pulling along -z / -y, a vector is taken as given; without ground the
    structure falls and the reward, a shape error, is blind to the fall), ``ground``
    (None, or a ``tenseg_gym.Ground``: the structure starts resting on its lowest face,
    the state includes the centre of mass),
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
    #: the task this env steps (a subclass may step another, e.g. a locomotion task)
    task_class = ShapeTask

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
        self.task = self.task_class(structure, sensor, **task_options)
        self.observation_mode = observation
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": int(round(1 / self.task.dt))}
        k = self.task.n_controls
        self.action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        size = self.task.dim_y if observation == "measurement" else self.task.dim_x
        self.observation_space = _observation_box(size + self.task.n_features)
        self._renderer: StructureRenderer | None = None
        self._r = self._v = self._u = None
        self._key: np.ndarray | None = None  # (1, 2) uint64 Philox key of the episode's noise
        self._steps = np.zeros(1, dtype=np.int64)  # control steps taken in the episode
        self._contact: np.ndarray | None = None  # (1, n, dim + 1) ground contact state
        self._features = np.zeros((1, self.task.n_features))  # the task entries of obs
        self._held: np.ndarray | None = None  # last sampled reading (multi-rate suites)
        self._ended: tuple[np.ndarray, dict] | None = None  # (obs, info) once terminated

    # -------------------------------------------------------------- gym api
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=check_seed(seed))
        self._ended = None
        r, v, key = self.task.new_episode(self.np_random)
        self._r, self._v = r[None].copy(), v[None].copy()
        self._contact = self.task.initial_contact_state(self._r)
        self._u = np.zeros((1, self.task.n_controls))
        self._key, self._steps = key[None], np.zeros(1, dtype=np.int64)
        self._features = self.task.episode_features(self.np_random)[None]
        self._held = None
        y = self.task.measure(
            self._r, self._v, self._key, self._steps, u=self._u, contact_state=self._contact
        )[0]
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
            ended = {**info, **dict.fromkeys(self.task.step_info_keys, 0.0)}
            return obs.copy(), 0.0, True, False, ended
        self._u, status, reward, error, terms, y = self.task.control_step(
            self._r, self._v, self._u, action[None], self._key, self._steps, self._contact,
            features=self._features,
        )  # fmt: skip
        y = y[0]
        obs, info = self._observe(y, status[0], float(error[0]))
        info.update({name: float(value[0]) for name, value in terms.items()})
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
    @property
    def dt(self) -> float:
        """s, the control period: time between two steps (``frame_skip`` physics
        substeps), as Gymnasium's MuJoCo envs define ``dt``."""
        return self.task.dt

    def control_view(self) -> ControlView:
        """What a controller or estimator may know of this env (:class:`ControlView`:
        the sampled system, equilibrium, action scale, initial covariance, cost)."""
        return self.task.control_view()

    @property
    def task_features(self) -> np.ndarray:
        """(c,) the episode's task entries that end every observation (none for shape
        regulation; the goal direction for locomotion)."""
        return self._features[0].copy()

    @property
    def contact_state(self) -> np.ndarray | None:
        """(n, dim + 1) a copy of the physics' ground contact state (columns 0..dim-2 the
        tangential anchors, m; column dim the stuck flag, 1.0 stuck), None without ground.
        The truth, for diagnostics: an estimator does not see it."""
        if self._u is None:
            raise RuntimeError("call reset() first")
        if self.task.model.ground is None:
            return None
        return self._contact[0].copy()

    @property
    def rest_length_change(self) -> np.ndarray:
        """(k,) m, the rest-length command held over the last step (zeros after reset);
        what an estimator predicts with. Also ``info["rest_length_change"]``."""
        if self._u is None:
            raise RuntimeError("call reset() first")
        return self._u[0].copy()

    def _observe(self, y: np.ndarray, status: str | None, shape_error: float):
        r = self._r[0]
        x = self.task.states(self._r, self._v)[0]
        # a reading not sampled this step (a NaN of y: a multi-rate suite's member, a
        # contact pseudo-measurement of a free node) is observed as its last sample (zero
        # before the first): observations and infos are never NaN; info["sampled"] says
        # which readings are new (an estimator takes the others as dropouts)
        held = np.zeros_like(y) if self._held is None else self._held
        seen = np.where(np.isnan(y), held, y)
        self._held = seen.copy()
        info = {
            "state": x,
            "com": self.task.model.com(r),
            "node_positions": r.copy(),
            "measurement": seen.copy(),
            "sampled": ~np.isnan(y),
            "rest_length_change": self._u[0].copy(),
            "shape_error": shape_error,
            "terminated_by": status,
        }
        if self.observation_mode == "measurement":
            obs = seen
        else:
            obs = x
        obs = np.concatenate([np.asarray(obs, dtype=np.float64), self._features[0]])
        return obs, info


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
    if not np.isfinite(array).all():
        raise ValueError(f"action must be finite, got {array}")
    return array


#: the copies index of a step without autoresets
_NO_COPIES = np.zeros(0, dtype=np.intp)


class TensegrityShapeVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`TensegrityShapeEnv` stepped in one kernel call.

    Same arguments as the single env made by ``gym.make`` (including ``estimator``,
    ``include_covariance``, ``estimator_options`` and ``frame`` of
    :func:`tenseg_gym.envs.make.make_shape_env`) plus ``num_envs`` and
    ``max_episode_steps``. Copy i reset with ``seed`` gets ``seed + i`` and then evolves
    exactly as a single env reset with that seed (same random streams, same physics
    code), bit for bit: observations, rewards, flags and infos. With ``estimator=`` all
    copies' filters advance in compiled batch calls (``estimators.batch``; the UKF, the
    iterated EKF, the anchored filters, ``estimator_options={"contact_anchors": True}``
    or ``"ekf+anchors"`` etc., and the filters with ``sensor_offsets=True`` run one filter
    per copy) and each copy's estimate equals
    that of a single env with the
    :class:`~tenseg_gym.envs.wrappers.EstimatorWrapper`; ``frame="body"`` rotates state
    observations as :class:`~tenseg_gym.envs.wrappers.BodyFrameObservation` does, and
    ``frame="goal"`` (locomotion envs) as
    :class:`~tenseg_gym.envs.wrappers.GoalFrameObservation` does.
    A sensor suite reads as in the single env (same Philox key and step counter: held
    readings in the observation and ``info["measurement"]``, ``info["sampled"]`` False for
    them); on a sensor that reads the held control (an accelerometer: ``"imu"``,
    ``"imu+uwb"``, ``"imu+contact"``) each copy's filter reads under its own control
    (``estimators.batch.ControlledMeasurement``). Gymnasium 1.x next-step autoreset by
    default: the step after an episode ends resets that copy, returns its first
    observation with reward 0 and ignores its action;
    ``autoreset_mode=AutoresetMode.SAME_STEP`` resets it in the step that ended it
    (its last observation in ``info["final_obs"]``, as Gymnasium's same-step mode, and
    what stable-baselines3 expects: ``agents.native_vec_env``). ``info`` holds
    arrays (num_envs, ...) with ``_key`` masks, as SyncVectorEnv gives them (with an
    estimator also ``estimate`` and ``covariance``, with an anchored one
    ``contact_anchors`` (num_envs, n, dim - 1), with ``sensor_offsets=True``
    ``sensor_offsets`` (num_envs, k); after a step also the reward's parts,
    ``reward_shape`` ... ``reward_divergence``, 0 for a copy that was reset, which sum
    to the rewards). ``dt``: the control period, s.
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 50,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }
    #: the task the copies step (as for the single env)
    task_class = ShapeTask

    def __init__(
        self,
        num_envs: int = 1,
        structure: str | Structure = "x",
        sensor: str | Sensor | None = None,
        observation: str = "measurement",
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        estimator: str | None = None,
        include_covariance: bool = False,
        estimator_options: dict | None = None,
        frame: str = "world",
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        **task_options: Any,
    ) -> None:
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            raise ValueError(
                f"autoreset_mode must be 'NextStep' or 'SameStep', got {autoreset_mode!r}"
            ) from None
        if autoreset_mode not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(f"autoreset_mode must be NEXT_STEP or SAME_STEP, got {autoreset_mode}")
        if isinstance(num_envs, bool) or not isinstance(num_envs, int | np.integer):
            raise TypeError(f"num_envs must be a whole number >= 1, got {num_envs!r}")
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs!r}")
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be 'rgb_array' or None, got {render_mode!r}")
        check_observation_options(
            observation, estimator, include_covariance, estimator_options, frame
        )
        self.num_envs = int(num_envs)
        self.task = self.task_class(structure, sensor, **task_options)
        self.observation_mode = observation
        self.max_episode_steps = max_episode_steps
        self.render_mode = render_mode
        self.frame = frame
        if frame == "goal" and self.task.n_features != 3:
            raise ValueError(
                "frame='goal' needs a locomotion env (a goal direction in the observation: "
                "TensegGym/IcosahedronRoll-v0, PrismRoll-v0)"
            )
        self._view = self.task.control_view() if estimator or frame != "world" else None
        self.estimation: VectorEstimation | None = None
        if estimator is not None:
            self.estimation = VectorEstimation(
                self._view, self.num_envs, estimator, include_covariance, estimator_options
            )
        k = self.task.n_controls
        self.single_action_space = spaces.Box(-1.0, 1.0, (k,), dtype=np.float32)
        if self.estimation is not None:
            size = self.estimation.size
        else:
            size = self.task.dim_y if observation == "measurement" else self.task.dim_x
        self.single_observation_space = _observation_box(size + self.task.n_features)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.metadata = {
            **self.metadata,
            "render_fps": int(round(1 / self.task.dt)),
            "autoreset_mode": autoreset_mode,
        }
        n, dim = self.task.model.n_nodes, self.task.model.dim
        self._r = np.zeros((self.num_envs, n, dim))
        self._v = np.zeros((self.num_envs, n, dim))
        self._contact = np.zeros((self.num_envs, n, dim + 1))
        self._u = np.zeros((self.num_envs, k))
        self._y = np.zeros((self.num_envs, self.task.dim_y))
        #: the observed readings: the last sample of each (multi-rate suites; NaN in _y)
        self._held = np.zeros((self.num_envs, self.task.dim_y))
        self._keys = np.zeros((self.num_envs, 2), dtype=np.uint64)  # Philox key per copy
        self._steps = np.zeros(self.num_envs, dtype=np.int64)  # control steps per episode
        self._errors = np.zeros(self.num_envs)  # shape error of the current state, m
        self._features = np.zeros((self.num_envs, self.task.n_features))  # task entries
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._all = np.arange(self.num_envs)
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
        self._reset_copies(self._all)
        if self.estimation is not None:
            self.estimation.reset(self._all)
            self.estimation.update(self._all, self._y)
        self._autoreset[:] = False
        return self._observe(np.full(self.num_envs, None, dtype=object))

    def step(self, actions):
        if not self._rngs:
            raise RuntimeError("call reset() before step()")
        actions = check_action(actions, self.action_space.shape)
        task = self.task
        starting = np.flatnonzero(self._autoreset) if self._autoreset.any() else _NO_COPIES
        if starting.size == 0:  # no autoreset: whole arrays, no gathers
            idx = self._all
            self._u, status, rewards, self._errors, terms, self._y = task.control_step(
                self._r, self._v, self._u, actions, self._keys, self._steps, self._contact,
                features=self._features,
            )  # fmt: skip
            self._hold(self._all)
        else:
            idx = np.flatnonzero(~self._autoreset)
            rewards = np.zeros(self.num_envs)
            terms = {name: np.zeros(self.num_envs) for name in task.step_info_keys}
            status = np.full(self.num_envs, None, dtype=object)
            self._reset_copies(starting)
        if starting.size and idx.size:
            r, v, contact = self._r[idx], self._v[idx], self._contact[idx]
            steps = self._steps[idx]
            u, step_status, rewards[idx], self._errors[idx], step_terms, y = task.control_step(
                r, v, self._u[idx], actions[idx], self._keys[idx], steps, contact,
                features=self._features[idx],
            )  # fmt: skip
            for name, values in step_terms.items():
                terms[name][idx] = values
            self._r[idx], self._v[idx], self._contact[idx] = r, v, contact
            self._u[idx], self._steps[idx], self._y[idx] = u, steps, y
            self._hold(idx)
            status[idx] = step_status
        if self.estimation is not None:
            if starting.size:
                self.estimation.reset(starting)
            if idx.size:
                self.estimation.predict(idx, self._u[idx])
            self.estimation.update(self._all, self._y)
        terminated = status != None  # noqa: E711  (elementwise on an object array)
        truncated = np.zeros(self.num_envs, dtype=bool)
        if self.max_episode_steps is not None:
            truncated = ~terminated & (self._steps >= self.max_episode_steps)
            if starting.size:
                truncated[starting] = False
        done = terminated | truncated
        obs, infos = self._observe(status, terms)
        if self.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP and done.any():
            ended = np.flatnonzero(done)  # reset now; the last observation goes to info
            final_obs = np.full(self.num_envs, None, dtype=object)
            for i in ended:
                final_obs[i] = obs[i]
            self._reset_copies(ended)
            if self.estimation is not None:
                self.estimation.reset(ended)
                self.estimation.update(ended, self._y[ended])
            obs, infos = self._observe(np.full(self.num_envs, None, dtype=object), terms)
            infos["final_obs"], infos["_final_obs"] = final_obs, done.copy()
            done[:] = False
        self._autoreset = done
        return obs, rewards, terminated, truncated, infos

    @property
    def dt(self) -> float:
        """s, the control period of every copy (see :attr:`TensegrityShapeEnv.dt`)."""
        return self.task.dt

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

    def _hold(self, idx: np.ndarray) -> None:
        """Observe the new readings of copies idx, each unsampled one (NaN) as its last
        sample (zero before the first), as the single env does."""
        if idx.size == self.num_envs:  # every copy: in place, no gathers
            np.copyto(self._held, self._y, where=~np.isnan(self._y))
            return
        y = self._y[idx]
        self._held[idx] = np.where(np.isnan(y), self._held[idx], y)

    def _reset_copies(self, idx: np.ndarray) -> None:
        """New episodes for copies idx: key and initial state from each copy's np_random,
        as :meth:`TensegrityShapeEnv.reset` draws them, then the task entries and the first
        readings."""
        for i in idx:
            r, v, key = self.task.new_episode(self._rngs[i])
            self._r[i], self._v[i], self._keys[i] = r, v, key
            self._features[i] = self.task.episode_features(self._rngs[i])
        self._u[idx] = 0.0
        self._steps[idx] = 0
        r, v = self._r[idx], self._v[idx]
        self._contact[idx] = self.task.initial_contact_state(r)
        self._y[idx] = self.task.measure(
            r, v, self._keys[idx], self._steps[idx], u=self._u[idx],
            contact_state=self._contact[idx],
        )  # fmt: skip
        self._held[idx] = 0.0  # nothing sampled yet in the new episodes
        self._hold(idx)
        self._errors[idx] = self.task.shape_errors(r, v)[0]

    def _observe(
        self, status: np.ndarray, terms: dict[str, np.ndarray] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        model = self.task.model
        states = self.task.states(self._r, self._v)
        info = {
            "state": states,
            "com": model.com(self._r),
            "node_positions": self._r.copy(),
            "measurement": self._held.copy(),
            "sampled": ~np.isnan(self._y),
            "rest_length_change": self._u.copy(),
            "shape_error": self._errors.copy(),
            "terminated_by": status,
            **(terms or {}),  # step only: the reward's parts (0 for a copy just reset)
        }
        if self.estimation is not None:
            obs, info["estimate"], covariance = self.estimation.observe()
            info["covariance"] = (
                np.full(self.num_envs, None, dtype=object) if covariance is None else covariance
            )
            anchors, offsets = self.estimation.anchors(), self.estimation.offsets()
            if anchors is not None:
                info["contact_anchors"] = anchors
            if offsets is not None:
                info["sensor_offsets"] = offsets
        elif self.observation_mode == "measurement":
            obs = self._held.copy()  # unsampled readings held (info["sampled"] False)
        else:
            obs = states.copy()
        features = self._features
        if self.frame == "body":
            if self.task.n_features:  # turned with the state (BodyFrameObservation)
                view = self._view
                features = np.array([
                    self.task.rotate_features(f, body_frame_rotation(view.system, x, view.r_eq))
                    for x, f in zip(obs, features, strict=True)
                ])  # fmt: skip
            obs = body_frame_states(self._view, obs)
        elif self.frame == "goal":  # as GoalFrameObservation
            obs = goal_frame_states(self._view, obs, features)
            features = np.broadcast_to([1.0, 0.0, 0.0], features.shape)
        if features.shape[1]:  # the task entries after the observation
            obs = np.concatenate([obs, features], axis=1)
        keys = [f"_{key}" for key in info]  # every entry is there for every copy
        info.update(zip(keys, np.ones((len(keys), self.num_envs), dtype=bool), strict=True))
        return obs, info


__all__ = [
    "CostWeights",
    "TensegrityShapeEnv",
    "TensegrityShapeVectorEnv",
    "check_action",
]
