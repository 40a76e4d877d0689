"""Action hold: the agent decides every ``steps`` env steps and its action is repeated in
between (the "frame skip" of Atari agents, done on the agent's side so the env, its
sensors and its estimator still run at every control step).

A rolling gait is slow next to the control period (SUPERball tips about once a second;
the env steps at 50 Hz), and the action is a target rest length that the motors slew to
at their rate limit: an agent that changes its mind every 20 ms spends its energy
driving the motors back and forth. Holding each decision for a few steps shortens the
horizon the agent must credit, and lets the motors reach a target and stop.

* :class:`ActionHold` -- a Gymnasium wrapper for one env: ``step(a)`` steps the env with
  ``a`` up to ``steps`` times, stopping at the end of an episode; the reward is the sum
  of the rewards of those steps, the observation and info the last step's
  (``info["held_steps"]``: how many steps it took). RL Zoo applies it from a
  hyperparameter entry (``env_wrapper: [{agents.action_hold.ActionHold: {steps: 10}}]``).
* :func:`vec_action_hold` -- the same on a stable-baselines3 ``VecEnv`` whose copies
  reset themselves (the native vector env). A vector env steps every copy at once, so a
  hold ends for all copies at the step where any copy's episode ends: that copy reports
  its end (summed reward, ``done``, ``terminal_observation``) and makes its next
  decision from its new episode's first observation, as the wrapper's single env does;
  the other copies' decision is then shorter than ``steps`` (``info["held_steps"]``).
  While no episode ends inside a hold (a time limit that is a multiple of ``steps``, as
  IcosahedronRoll-v0's 500 steps for 10, and no early termination) the copies are
  exactly single envs with :class:`ActionHold` (rewards to float32 rounding: SB3's
  VecEnv rounds each step's reward); tested.
* :func:`hold_steps_of` -- the hold of an RL Zoo style ``env_wrapper`` entry (1 for none).

A policy trained with a hold acts with the same hold when evaluated
(:class:`agents.policies.SB3Policy` repeats its decision ``hold`` calls to ``act``).
"""

from __future__ import annotations

import functools
import numbers
from typing import Any

import gymnasium as gym
import numpy as np

#: the name of the wrapper in an ``env_wrapper`` entry
WRAPPER_NAME = "agents.action_hold.ActionHold"


def check_steps(steps: Any) -> int:
    """``steps`` as an int >= 1 (ValueError naming it otherwise)."""
    if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 1:
        raise ValueError(f"action hold steps must be a whole number >= 1, got {steps!r}")
    return int(steps)


class ActionHold(gym.Wrapper):
    """Repeat each action for up to ``steps`` env steps (module docstring).

    Args:
        env: any Gymnasium env.
        steps: env steps per decision (>= 1; 1 is the env itself).
    """

    def __init__(self, env: gym.Env, steps: int = 10) -> None:
        super().__init__(env)
        self.steps = check_steps(steps)

    def step(self, action):
        total, held = 0.0, 0
        while held < self.steps:
            obs, reward, terminated, truncated, info = self.env.step(action)
            total += float(reward)
            held += 1
            if terminated or truncated:
                break
        info = dict(info)
        info["held_steps"] = held
        return obs, total, terminated, truncated, info


def hold_steps_of(env_wrapper: Any) -> int:
    """Env steps per decision of an RL Zoo ``env_wrapper`` entry: the ``steps`` of its
    :class:`ActionHold` (10 if not given), 1 without one. ValueError for any other
    wrapper (tenseg train and tenseg eval apply only this one)."""
    if env_wrapper is None:
        return 1
    entries = env_wrapper if isinstance(env_wrapper, list) else [env_wrapper]
    steps = 1
    for entry in entries:
        if isinstance(entry, dict) and len(entry) == 1:
            ((name, kwargs),) = entry.items()
        else:
            name, kwargs = entry, {}
        if name != WRAPPER_NAME:
            raise ValueError(f"env_wrapper: only {WRAPPER_NAME} is supported, got {name!r}")
        if not isinstance(kwargs, dict) or set(kwargs) - {"steps"}:
            raise ValueError(f"env_wrapper: {WRAPPER_NAME} takes only 'steps', got {kwargs!r}")
        steps *= check_steps(kwargs.get("steps", 10))
    return steps


def vec_action_hold(venv: Any, steps: int) -> Any:
    """``venv`` (an SB3 VecEnv) with each action held for ``steps`` env steps (an
    instance of :func:`vec_action_hold_class`; ``venv`` itself for ``steps == 1``)."""
    steps = check_steps(steps)
    return venv if steps == 1 else vec_action_hold_class()(venv, steps)


@functools.cache
def vec_action_hold_class() -> type:
    """The class ``VecActionHold``, an SB3 ``VecEnvWrapper`` (SB3 loads on first use)."""
    from stable_baselines3.common.vec_env import VecEnvWrapper

    class VecActionHold(VecEnvWrapper):
        """Each action of ``venv`` held for ``steps`` env steps (module docstring)."""

        def __init__(self, venv: Any, steps: int) -> None:
            super().__init__(venv)
            self.steps = check_steps(steps)
            self._actions: np.ndarray | None = None

        def reset(self) -> np.ndarray:
            return self.venv.reset()

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = actions

        def step_wait(self):
            total = np.zeros(self.num_envs, dtype=np.float32)
            held = 0
            while held < self.steps:
                self.venv.step_async(self._actions)
                obs, rewards, dones, infos = self.venv.step_wait()
                total += rewards
                held += 1
                if dones.any():  # the hold ends for all: that copy decides anew
                    break
            infos = [{**info, "held_steps": held} for info in infos]
            return obs, total, dones, infos

    return VecActionHold
