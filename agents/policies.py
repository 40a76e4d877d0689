"""Scripted controllers and the one policy interface that ``tenseg eval`` uses.

A policy maps an observation to an action in the env's Box(-1, 1): ``act(obs)``;
``reset()`` is called at the start of every episode. Scripted policies are built
from the env they will act on (``for_env(env)``), so they know its model, its
equilibrium and what its observation is.

* :class:`ZeroPolicy` -- nominal rest lengths (the passive structure).
* :class:`RandomPolicy` -- uniform random actions.
* :class:`LQRPolicy` -- u = -K (x - x_eq) with K from python-control ``dlqr`` on the
  env's sampled linearisation at equilibrium and the reward's own quadratic cost.
  Acting on an estimator's estimate (``estimator="ekf"``) this is LQG; on
  ``observation="state"`` it is LQR on the true state.
* :class:`PDShapePolicy` -- per actuated cable, shorten the rest length when the cable
  is longer than at equilibrium: u = -kp (L - L_eq) - kd dL/dt, from the state
  (estimate or true).
* :class:`SB3Policy` -- a trained stable-baselines3 model (with its VecNormalize
  statistics, if any).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from tenseg_gym.envs.shape_control import TensegrityShapeEnv
from tenseg_gym.envs.task import ControlView
from tenseg_gym.envs.wrappers import estimates_state
from tenseg_gym.sensing.frames import body_frame_state

from .action_hold import check_steps
from .run_folder import load_model, load_normalizer, read_config


class Policy(ABC):
    """obs -> action in [-1, 1]^k."""

    name = "policy"

    def reset(self) -> None:  # noqa: B027  (optional hook, not abstract)
        """Start of an episode (stateless policies ignore it)."""

    @abstractmethod
    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action (k,) float32 in [-1, 1]."""


def control_view(env: gym.Env) -> ControlView:
    """The env's public :class:`~tenseg_gym.envs.task.ControlView` (TypeError for an env
    that is not a tenseg-gym shape env)."""
    if not isinstance(env.unwrapped, TensegrityShapeEnv):
        raise TypeError("scripted policies need a tenseg-gym env")
    return env.unwrapped.control_view()


def _state_view(env: gym.Env) -> ControlView:
    """The control view of an env whose observation starts with a state (estimate or true
    state); ValueError otherwise."""
    view = control_view(env)
    if not estimates_state(env):
        raise ValueError(
            "this policy acts on a state: use observation='state' or an estimator (e.g. 'ekf')"
        )
    return view


class ZeroPolicy(Policy):
    name = "zero"

    def __init__(self, n_actions: int) -> None:
        self.action = np.zeros(n_actions, dtype=np.float32)

    @classmethod
    def for_env(cls, env: gym.Env) -> ZeroPolicy:
        return cls(env.action_space.shape[0])

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.action.copy()


class RandomPolicy(Policy):
    name = "random"

    def __init__(self, n_actions: int, seed: int | None = None) -> None:
        self.n_actions = n_actions
        self.rng = np.random.default_rng(seed)

    @classmethod
    def for_env(cls, env: gym.Env, seed: int | None = None) -> RandomPolicy:
        return cls(env.action_space.shape[0], seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.rng.uniform(-1.0, 1.0, self.n_actions).astype(np.float32)


def lqr_gain(env: gym.Env, discount: float = 0.999) -> np.ndarray:
    """K (k, dim_x) in m of rest-length change per unit of state.

    ``control.dlqr`` on (sqrt(discount) A, sqrt(discount) B) of the env's sampled
    linearisation at equilibrium, with the reward's Q and R (``ControlView.state_cost``,
    ``control_cost``).
    The discount keeps the rigid-rotation mode (|lambda| = 1, uncontrollable by internal
    actuation and not in the cost) from blocking the Riccati solution.
    """
    view = control_view(env)
    lin = view.system.linearize(view.x_eq)
    scale = np.sqrt(discount)
    import control  # here, not at the top: python-control (and matplotlib) load in ~0.4 s

    K, _, _ = control.dlqr(scale * lin.A, scale * lin.B, view.state_cost, view.control_cost)
    return np.asarray(K)


class LQRPolicy(Policy):
    """u = -K (x_b - x_eq), a = clip(u / max_change), with x_b the state of the first dim_x
    entries of obs, rotated into the equilibrium frame
    (:func:`tenseg_gym.sensing.frames.body_frame_state`; a no-op on a body-frame observation)."""

    name = "lqr"

    def __init__(self, K: np.ndarray, view: ControlView) -> None:
        self.K, self.view = np.asarray(K), view
        self.x_eq, self.max_change = view.x_eq, view.max_change

    @classmethod
    def for_env(cls, env: gym.Env, discount: float = 0.999) -> LQRPolicy:
        return cls(lqr_gain(env, discount), _state_view(env))

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=float)[: self.x_eq.size]
        x = body_frame_state(self.view.system, x, self.view.r_eq)
        u = -self.K @ (x - self.x_eq)
        return np.clip(u / self.max_change, -1.0, 1.0).astype(np.float32)


class PDShapePolicy(Policy):
    """Per actuated member: u = -kp (L - L_eq) - kd dL/dt (m), from the state in obs."""

    name = "pd"

    def __init__(self, env: gym.Env, kp: float = 0.3, kd: float = 0.01) -> None:
        self.view = _state_view(env)
        self.kp, self.kd = float(kp), float(kd)
        model = self.view.system.model
        act = model.actuated
        self.i, self.j = model.pi[act], model.pj[act]
        r_eq = self.view.r_eq
        self.length_eq = np.linalg.norm(r_eq[self.j] - r_eq[self.i], axis=1)

    @classmethod
    def for_env(cls, env: gym.Env, **gains: float) -> PDShapePolicy:
        return cls(env, **gains)

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=float)[: self.view.system.dim_x]
        r, v = self.view.system.positions(x)
        delta = r[self.j] - r[self.i]
        length = np.linalg.norm(delta, axis=1)
        rate = np.einsum("ka,ka->k", delta, v[self.j] - v[self.i]) / length
        u = -self.kp * (length - self.length_eq) - self.kd * rate
        return np.clip(u / self.view.max_change, -1.0, 1.0).astype(np.float32)


class SB3Policy(Policy):
    """A trained stable-baselines3 model saved by ``tenseg train`` (deterministic actions),
    with its observation normaliser, if any. Loading runs no code from the folder
    (:mod:`agents.run_folder`).

    ``hold``: env steps per decision (a run trained with :mod:`agents.action_hold`, its
    config's ``action_hold``): the model is asked every ``hold`` calls to :meth:`act`
    (counted from :meth:`reset`), and its action repeated in between."""

    name = "sb3"

    def __init__(self, model: Any, normalizer: Any = None, hold: int = 1) -> None:
        self.model, self.normalizer = model, normalizer
        self.hold = check_steps(hold)
        self.reset()

    def reset(self) -> None:
        self._calls = 0
        self._action: np.ndarray | None = None

    @classmethod
    def load(cls, folder: str | Path, env: gym.Env, trust_pickle: bool = False) -> SB3Policy:
        """The policy of run folder ``folder`` acting on ``env`` (whose spaces it must fit).

        Raises :class:`~agents.run_folder.RunFolderError` for a folder that is not a
        readable run (missing or corrupt files, an old pickle without ``trust_pickle``).
        """
        config = read_config(folder)
        model = load_model(folder, config, env)
        normalizer = load_normalizer(folder, config, trust_pickle)
        return cls(model, normalizer, hold=config.get("action_hold", 1))

    def act(self, obs: np.ndarray) -> np.ndarray:
        if self._calls % self.hold == 0:  # a decision (the first after reset included)
            obs = np.asarray(obs, dtype=np.float32)[None]
            if self.normalizer is not None:
                obs = self.normalizer.normalize_obs(obs)
            action, _ = self.model.predict(obs, deterministic=True)
            self._action = np.clip(np.asarray(action[0], dtype=np.float32), -1.0, 1.0)
        self._calls += 1
        return self._action.copy()
