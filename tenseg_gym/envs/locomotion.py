"""Rolling locomotion on the ground: a tensegrity robot rolls towards a goal direction."""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..physics.contact import Ground
from ..physics.model import ForceNoise
from ..physics.structure import Structure
from ..sensing.sensors import Sensor
from .rendering import StructureRenderer
from .shape_control import TensegrityShapeEnv, TensegrityShapeVectorEnv
from .task import DIVERGED, ShapeTask, action_effort, status_names

#: per-step figures of a locomotion env's info (zero after reset): the forward velocity
#: (m/s) and the reward's terms, which sum to the reward
ROLL_INFO_KEYS = (
    "forward_velocity",
    "reward_forward",
    "reward_effort",
    "reward_energy",
    "reward_divergence",
)


#: the locomotion envs' default sensor: the cable lengths. The robot's own suite,
#: ``"imu+contact"`` (cable lengths, an IMU on every bar and the end caps' contact switches
#: as contact-aided pseudo-measurements, :func:`~tenseg_gym.sensing.suite.imu_contact_suite`),
#: is one argument away; it is not the default while no estimator here is consistent on
#: it at the envs' 5 mm reset noise (without the contact anchors a filter is far off; with
#: them, ``contact_anchors=True``, consistent on IcosahedronRoll-v0 only from a 0.2 mm
#: reset noise: README, "Sensors and consistency")
DEFAULT_ROLL_SENSOR = "cable-lengths"


@dataclass(frozen=True)
class RollWeights:
    """reward = forward * v_goal - effort * mean(a^2) - energy * P_act / (M g v_ref).

    v_goal (m/s): the centre of mass's mean velocity over the step along the goal
    direction (horizontal). a: the clipped action in [-1, 1]. P_act (W): the actuators'
    mechanical power, sum over actuated cables of tension (N) times |d rest / dt| (m/s)
    over the step. The energy term is made dimensionless by the weight M g (N) times
    ``reference_speed`` (m/s): at P_act = M g v_ref it costs ``energy``. A step whose
    physics diverges costs ``divergence`` more (and ends the episode).
    """

    forward: float = 1.0
    effort: float = 0.01
    energy: float = 0.002
    reference_speed: float = 0.1
    divergence: float = 10.0


class RollTask(ShapeTask):
    """The rolling task on B copies: the shape task's model, sensor, noise and actuation,
    on the ground under gravity, with a goal direction per episode and a locomotion
    reward. See :class:`TensegrityRollEnv` for the arguments."""

    n_features = 3
    step_info_keys = ROLL_INFO_KEYS

    def __init__(
        self,
        structure: str | Structure = "superball",
        sensor: str | Sensor | None = None,
        *,
        goal_direction: Any = None,
        ground: Ground | None = None,
        gravity: Any = 9.81,
        cost: RollWeights | None = None,
        max_rest_change: float = 0.7,
        rest_rate: float = 1.0,
        reset_noise_scale: float = 0.005,
        reset_velocity_scale: float = 0.01,
        process_noise: float = 0.5,
        collapse_ratio: float = 0.1,
        **options: Any,
    ) -> None:
        if cost is not None and not isinstance(cost, RollWeights):
            raise TypeError(f"cost must be RollWeights, got {type(cost).__name__}")
        super().__init__(
            structure,
            DEFAULT_ROLL_SENSOR if sensor is None else sensor,
            ground=Ground() if ground is None else ground,
            gravity=gravity,
            max_rest_change=max_rest_change,
            rest_rate=rest_rate,
            reset_noise_scale=reset_noise_scale,
            reset_velocity_scale=reset_velocity_scale,
            process_noise=process_noise,
            collapse_ratio=collapse_ratio,
            **options,
        )
        if self.model.dim != 3:
            raise ValueError(f"rolling needs a 3-D structure, '{self.structure.name}' is planar")
        self.goal_direction = _goal(goal_direction)
        self.roll_cost = cost or RollWeights()
        self.weight = float(self.model.masses.sum() * np.linalg.norm(self.model.gravity))
        model = self.model
        self._cable = model.one_sided[model.actuated]
        self._actuated_i = model.pi[model.actuated]
        self._actuated_j = model.pj[model.actuated]

    # ------------------------------------------------------------- episodes
    def episode_features(self, rng: np.random.Generator) -> np.ndarray:
        """(3,) the unit goal direction (x, y, 0) in the world frame: ``goal_direction``
        when fixed, else at an angle drawn uniformly from [0, 2 pi) (one draw)."""
        if self.goal_direction is not None:
            return self.goal_direction.copy()
        angle = rng.uniform(0.0, 2.0 * np.pi)
        return np.array([np.cos(angle), np.sin(angle), 0.0])

    def rotate_features(self, features: np.ndarray, rotation: np.ndarray) -> np.ndarray:
        """The goal direction (3,) seen from a frame rotated by ``rotation`` (3, 3)."""
        return rotation @ features

    # ----------------------------------------------------------------- step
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
        """One control step of B copies in place (:meth:`advance_checked`) and the
        locomotion reward (:class:`RollWeights`). ``features`` (B, 3): the goal
        directions; ``u_before`` (B, k) m: the commands before this step (for the
        actuator power). Returns (status (B,) names, reward (B,), e_rms (B,) m, step figures), as
        the shape task: the figures are :data:`ROLL_INFO_KEYS` -> (B,), the forward
        velocity m/s and the reward's terms, which sum to the reward."""
        batch = r.shape[0]
        if features is None or features.shape != (batch, 3):
            raise ValueError("the rolling task needs the goal directions (B, 3) as features")
        com_before = self.model.com(r)
        codes, e, _ = self.advance_checked(r, v, u, forces, contact_state)
        forward = np.einsum("ba,ba->b", self.model.com(r) - com_before, features) / self.dt
        terms = self.reward_terms(r, u, action, u_before, forward, codes == DIVERGED)
        reward = sum(terms.values())
        figures = {"forward_velocity": forward, **terms}
        return status_names(codes), reward, e, figures

    def reward_terms(
        self,
        r: np.ndarray,
        u: np.ndarray,
        action: np.ndarray,
        u_before: np.ndarray | None,
        forward: np.ndarray,
        diverged: np.ndarray,
    ) -> dict[str, np.ndarray]:
        """The reward's signed terms (B,) each (they sum to the reward): ``reward_forward``
        (weight x v_goal), ``reward_effort``, ``reward_energy``, ``reward_divergence``."""
        w = self.roll_cost
        effort = action_effort(action)
        power = self.actuator_power(r, u, u_before)
        return {
            "reward_forward": w.forward * forward,
            "reward_effort": -w.effort * effort,
            "reward_energy": -w.energy * power / (self.weight * w.reference_speed),
            "reward_divergence": -w.divergence * diverged.astype(float),
        }

    def actuator_power(
        self, r: np.ndarray, u: np.ndarray, u_before: np.ndarray | None
    ) -> np.ndarray:
        """(B,) W: sum over actuated members of tension x |rest-length rate| over the step,
        tensions (N, >= 0 for cables) at node positions r (B, n, 3) after the step with
        the rest lengths of command u (B, k) m; zero without ``u_before``."""
        if u_before is None:
            return np.zeros(r.shape[0])
        model = self.model
        k = model.actuated
        length = np.linalg.norm(r[:, self._actuated_j] - r[:, self._actuated_i], axis=-1)
        tension = model.stiffness[k] * (length - (model.rest_length[k] + u))
        tension = np.where(self._cable, np.maximum(tension, 0.0), np.abs(tension))
        return np.sum(tension * np.abs(u - u_before), axis=-1) / self.dt


def _goal(direction: Any) -> np.ndarray | None:
    """The fixed goal (3,) unit vector from a 2-vector (x, y) or a horizontal 3-vector."""
    if direction is None:
        return None
    if isinstance(direction, numbers.Real) and not isinstance(direction, bool):
        raise ValueError(
            f"goal_direction is a horizontal direction (x, y), not a number: got {direction!r}"
        )
    try:
        goal = np.array(direction, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"goal_direction must be (x, y) numbers, got {direction!r}") from None
    if goal.shape == (3,):
        if goal[2] != 0.0:
            raise ValueError(f"goal_direction must be horizontal (z = 0), got {goal.tolist()}")
        goal = goal[:2]
    if goal.shape != (2,):
        raise ValueError(f"goal_direction must be (x, y), got shape {goal.shape}")
    size = float(np.hypot(goal[0], goal[1]))
    if not np.isfinite(size) or size == 0.0:
        raise ValueError(f"goal_direction must be finite and non-zero, got {goal.tolist()}")
    return np.array([goal[0] / size, goal[1] / size, 0.0])


class TensegrityRollEnv(TensegrityShapeEnv):
    """
    ## Description

    A tensegrity robot rests on flat ground under gravity: SUPERball, NASA Ames' 6-bar
    icosahedron (``TensegGym/IcosahedronRoll-v0``, the figures of NTRT's model of it:
    1.684 m bars, 3.5 kg each, 24 actuated cables of 613 N/m pretensioned to 245 N), or
    a 3-bar prism robot (``TensegGym/PrismRoll-v0``). The agent changes the rest lengths
    of the actuated cables to roll it towards a goal direction on the ground, seeing
    only noisy sensor readings (by default the cable lengths; ``sensor="imu+contact"``:
    the robot's own, cable lengths, an IMU on every bar and the end caps' contact
    switches) and the goal. Rolling a
    tensegrity is punctuated: shift the centre of mass over an edge of the support
    polygon, tip onto the next face, repeat. Dynamics: the node-distance model of the
    shape envs with gravity and ground contact (each node a sphere of the structure's
    ``node_radius``; Hunt-Crossley normal law, stick-slip Coulomb friction,
    :class:`tenseg_gym.Ground`), integrated by the compiled kernel (RK4, ``frame_skip``
    substeps per control step of ``dt`` s).

    ## Action Space

    ``Box(-1, 1, (k,), float32)``, one entry per actuated cable (24 for SUPERball, 9 for
    the prism robot): action ``a_i`` asks for the rest-length change
    ``a_i * max_rest_change * rho_i`` (m; default 70 % of the rest length: from a closed
    face SUPERball tips only with large contractions), reached at most
    ``rest_rate * rho_i * dt`` per step (default one rest length per second) and held
    over the step. Clipped to [-1, 1]; NaN/inf or a wrong shape raise ValueError.

    ## Observation Space

    ``Box(-1e6, 1e6, (p + 3,), float64)``: the sensor's noisy readings
    (``observation="measurement"``) or the true state (``observation="state"``:
    x = [z, z_dot, r_C, v_C], minimal shape coordinates and the centre of mass, m and
    m/s; the ground makes the pose matter), followed by the goal direction (3,) (a
    horizontal unit vector (g_x, g_y, 0) in the world frame). The default sensor is
    ``"cable-lengths"`` (p = 24 for SUPERball, 9 for the prism, m, noise std 5 mm). The
    robot's suite ``sensor="imu+contact"``
    (:func:`~tenseg_gym.sensing.suite.imu_contact_suite`), all read every step:

    | readings                  | SUPERball | prism | unit  | noise std      |
    |---------------------------|-----------|-------|-------|----------------|
    | cable lengths             | 24        | 9     | m     | 5 mm           |
    | gyroscope per bar (2)     | 12        | 6     | rad/s | 0.01           |
    | accelerometer per bar (3) | 18        | 9     | m/s^2 | 0.05           |
    | contact per end cap (3)   | 36        | 18    | m, m/s| 2 mm, 0.02 m/s |

    (p = 90 for SUPERball, 42 for the prism.) The accelerometers read the specific force
    of the bar's midpoint in its frame, the contact forces included; a contact switch
    reports an end cap on the ground as three pseudo-readings 0.0 (height above the
    ground less its radius, and its two tangential velocities: it rests and does not
    slide), off the ground as dropouts: held in the observation, ``info["sampled"]``
    False (:class:`~tenseg_gym.sensing.contact.ContactSensor`). Noise figures are chosen,
    not measured.
    With ``estimator=...`` the state part is the estimate; with ``frame="body"`` the
    state and the goal are both turned into the body frame; with ``frame="goal"``
    (:class:`~tenseg_gym.envs.wrappers.GoalFrameObservation`) the state is seen from the
    ground point below the centre of mass, z up, x along the goal, and the goal entries
    are (1, 0, 0).

    ## Rewards

    ``r = v_goal - 0.01 mean(a^2) - 0.002 P / (M g 0.1 m/s)`` per step (weights:
    ``cost``, a :class:`RollWeights`): ``v_goal`` the centre of mass's mean velocity over
    the step along the goal, m/s; ``a`` the clipped action; ``P`` the actuators'
    mechanical power (cable tension times rest-length rate, W) over the robot's weight
    times 0.1 m/s. A diverged step costs 10 more. ``info`` has each term
    (``reward_forward``, ``reward_effort``, ``reward_energy``, ``reward_divergence``;
    they sum to the reward).

    ## Starting State

    The resting equilibrium on the structure's lowest face (``find_equilibrium`` with
    ground: normal forces sum to the weight), with N(0, 5 mm^2) node displacements
    (lifted so no node starts deeper in the ground) and N(0, (0.01 m/s)^2) velocities;
    the goal direction drawn uniformly on the circle unless ``goal_direction=(x, y)``
    fixes it.

    ## Episode End

    Terminated when the robot collapses into an impossible state (a member shorter than
    ``collapse_ratio`` of its equilibrium length, or the shape error above half the mean
    node distance; ``info["terminated_by"] == "collapsed"``) or the physics diverges
    (``"diverged"``). Truncated after 500 steps (10 s).

    ## Information

    As the shape envs (``state``, ``com``, ``node_positions``, ``measurement``,
    ``rest_length_change``, ``shape_error``, ``terminated_by``) plus
    ``goal_direction`` (3,), ``forward_velocity`` (m/s), ``in_contact`` (n,) bool and the
    reward terms.

    ## Arguments

    As :class:`~tenseg_gym.envs.shape_control.TensegrityShapeEnv` (``structure``,
    ``sensor``, ``observation``, ``dt``, ``frame_skip``, ``integrator``, ``damping``,
    ``process_noise`` (0.5 N), ``measurement_noise``, ``reset_noise_scale`` (0.005 m),
    ``reset_velocity_scale`` (0.01 m/s), ``max_rest_change`` (0.7), ``rest_rate`` (1.0),
    ``collapse_ratio``, ``max_speed``, ``render_mode``) plus ``goal_direction`` (None:
    sampled per episode), ``ground`` (a :class:`tenseg_gym.Ground`, default flat ground
    at z = 0 with mu_s 0.8, mu_k 0.6), ``gravity`` (9.81 m/s^2 down, or a vector) and
    ``cost`` (:class:`RollWeights`).

    ## Version History

    * v0: initial version (default sensor: cable lengths). Since the robot-sensor
      update, still v0: ``sensor="imu+contact"`` (cable lengths, an IMU on every bar,
      contact switches) is offered, and ``info["sampled"]`` flags which readings are
      new. Later, still v0: ``frame="goal"`` is offered (the default stays the world
      frame; dynamics and reward unchanged).
    """

    task_class = RollTask

    def render(self):
        if self.render_mode is None:
            return super().render()
        if self._renderer is None:
            self._renderer = StructureRenderer(self.task.model, self.task.r_eq, follow=True)
        r = self._r[0] if self._r is not None else self.task.r_eq
        frame = self._renderer.draw(
            r, goal=self._features[0], contact=self.task.model.in_contact(r)
        )
        if self.render_mode == "human":
            self._renderer.show()
            return None
        return frame

    def _observe(self, y: np.ndarray, status: str | None, shape_error: float):
        obs, info = super()._observe(y, status, shape_error)
        info["goal_direction"] = self._features[0].copy()
        info["in_contact"] = self.task.model.in_contact(self._r[0])
        if status is None and not self._stepped:  # reset: no step figures yet
            info.update(dict.fromkeys(ROLL_INFO_KEYS, 0.0))
        return obs, info

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._stepped = False
        return super().reset(seed=seed, options=options)

    def step(self, action):
        self._stepped = True
        return super().step(action)


class TensegrityRollVectorEnv(TensegrityShapeVectorEnv):
    """``num_envs`` copies of :class:`TensegrityRollEnv` stepped in one kernel call
    (copy i reset with ``seed`` gets ``seed + i`` and evolves as a single env reset with
    that seed; next-step autoreset; see
    :class:`~tenseg_gym.envs.shape_control.TensegrityShapeVectorEnv`)."""

    task_class = RollTask

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = StructureRenderer(self.task.model, self.task.r_eq, follow=True)
        model = self.task.model
        return tuple(
            self._renderer.draw(r, goal=g, contact=model.in_contact(r))
            for r, g in zip(self._r, self._features, strict=True)
        )

    def _observe(
        self, status: np.ndarray, terms: dict[str, np.ndarray] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        obs, info = super()._observe(status, terms)
        model = self.task.model
        info["goal_direction"] = self._features.copy()
        info["in_contact"] = np.stack([model.in_contact(r) for r in self._r])
        if terms is None:  # reset: no step figures yet
            info.update({key: np.zeros(self.num_envs) for key in ROLL_INFO_KEYS})
        mask = np.ones(self.num_envs, dtype=bool)
        keys = ("goal_direction", "in_contact", *ROLL_INFO_KEYS)
        info.update({f"_{key}": mask.copy() for key in keys})
        return obs, info
