"""A scripted rolling gait for the locomotion envs: punctuated rolling by lookahead.

A tensegrity robot rolls by tipping: shorten cables so that the centre of mass moves
over an edge of the support polygon, let it tip onto the next face and settle, repeat
(the punctuated rolling of NASA's SUPERball). :class:`RollGait` does exactly that, and
picks the cables by simulation: at the start of each cycle it takes the state (the
estimate or the true state in the observation), and steps the env's own sampled model
(:class:`~tenseg_gym.sensing.TensegritySystem`, with its ground) from it for every
candidate, one cable or a pair of cables fully shortened for ``contract_steps`` control
steps and then released for ``settle_steps``, all candidates in one batched kernel call.
It then plays the candidate that carried the centre of mass furthest along the goal
direction: contract, release, and plan again. Candidates that tip the robot backwards
or sideways lose to those that tip it forwards, so the choice of "the cables on the
leading side" is made by the physics, not by a table of faces.

The plan uses no noise and holds the contact anchors where the nodes are (a fresh
:meth:`~tenseg_gym.TensegrityModel.initial_contact_state`), so it is what the robot
would do on average; it acts on whatever state the observation gives (true or
estimated, world frame).
"""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np

from tenseg_gym.envs.task import rate_limited_command
from tenseg_gym.envs.wrappers import BodyFrameObservation, GoalFrameObservation, wrapper_chain

from .policies import Policy, _state_view


class RollGait(Policy):
    """Punctuated rolling by lookahead (module docstring).

    Args:
        env: a locomotion env (``TensegGym/IcosahedronRoll-v0``, ``PrismRoll-v0``) whose
            observation starts with a state (``observation="state"`` or an estimator) in
            the world frame and ends with the goal direction.
        contract_steps: control steps a chosen cable stays fully shortened (default 35,
            0.7 s at dt = 0.02 s).
        settle_steps: control steps of release after it (default 25).
        pairs: also try every pair of cables (default True: from a closed triangle face
            SUPERball tips only with two cables).
    """

    name = "roll"

    def __init__(
        self,
        env: gym.Env,
        contract_steps: int = 35,
        settle_steps: int = 25,
        pairs: bool = True,
    ) -> None:
        view = _state_view(env)
        turned = (BodyFrameObservation, GoalFrameObservation)
        if any(isinstance(e, turned) for e in wrapper_chain(env)):
            raise ValueError("the roll gait plans under gravity: use frame='world'")
        task = env.unwrapped.task
        if task.n_features != 3:
            raise ValueError("the roll gait needs a locomotion env (a goal in the observation)")
        if contract_steps < 1 or settle_steps < 0:
            raise ValueError("contract_steps must be >= 1 and settle_steps >= 0")
        self.view = view
        self.system = view.system
        self.model = view.system.model
        self.contract_steps, self.settle_steps = int(contract_steps), int(settle_steps)
        k = self.model.n_controls
        singles = -np.eye(k)
        candidates = [singles]
        if pairs:
            candidates.append(
                np.array([singles[i] + singles[j] for i, j in itertools.combinations(range(k), 2)])
            )
        self.candidates = np.vstack(candidates)
        self.reset()

    def reset(self) -> None:
        self._u = np.zeros(self.model.n_controls)  # the env's command, tracked
        self._step = 0
        self._action = np.zeros(self.model.n_controls)

    def act(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=float)
        dim_x = self.system.dim_x
        cycle = self.contract_steps + self.settle_steps
        if self._step % cycle == 0:
            self._action = self.plan(obs[:dim_x], obs[dim_x : dim_x + 3], self._u)
        action = self._action if self._step % cycle < self.contract_steps else 0.0 * self._action
        self._step += 1
        self._u = self._command(action, self._u)
        return action.astype(np.float32)

    def plan(self, x: np.ndarray, goal: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The candidate action (k,) whose contract-and-settle cycle, simulated from state
        x (dim_x,) with the command u (k,) m, moves the centre of mass furthest along
        ``goal`` (3,)."""
        model, system = self.model, self.system
        r0, v0 = system.positions(x)
        batch = self.candidates.shape[0]
        r = np.ascontiguousarray(np.broadcast_to(r0, (batch, *r0.shape)))
        v = np.ascontiguousarray(np.broadcast_to(v0, (batch, *v0.shape)))
        contact = np.ascontiguousarray(
            np.broadcast_to(
                model.initial_contact_state(r0), (batch, *r.shape[1:-1], r.shape[-1] + 1)
            )
        )
        command = np.ascontiguousarray(np.broadcast_to(u, (batch, u.size)))
        for step in range(self.contract_steps + self.settle_steps):
            actions = self.candidates if step < self.contract_steps else 0.0 * self.candidates
            command = self._command(actions, command)
            model.step_batch(
                r, v, command, system.physics_dt, substeps=system.substeps,
                integrator=system.integrator, contact_state=contact,
            )  # fmt: skip
        progress = (model.com(r) - model.com(r0)) @ goal
        progress[~np.isfinite(progress)] = -np.inf
        return self.candidates[int(np.argmax(progress))].copy()

    def _command(self, action: np.ndarray, u: np.ndarray) -> np.ndarray:
        """The env's command rule (:func:`~tenseg_gym.envs.task.rate_limited_command`)."""
        return rate_limited_command(action, u, self.view.max_change, self.view.max_rate_step)
