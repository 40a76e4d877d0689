"""A tenseg-gym native vector env as a stable-baselines3 ``VecEnv``: all copies stepped
in one compiled call (estimators included) instead of one Python env per copy.

stable-baselines3 (and torch with it) loads on the first :func:`native_vec_env` call, not
on import: ``tenseg`` imports this module for every command.

SB3 resets a finished copy in the step that ended it and passes its last observation as
``info["terminal_observation"]`` (``"TimeLimit.truncated"`` for a time limit); the native
env does the same with ``autoreset_mode=SAME_STEP``. Episode statistics for the
``monitor/`` folder come from SB3's ``VecMonitor`` around it (see ``agents.train``).
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

import tenseg_gym  # noqa: F401  (registers the envs)


def can_use_native(env_id: str) -> bool:
    """True when ``env_id`` is registered with a native vector entry point."""
    spec = gym.spec(env_id)
    return spec.vector_entry_point is not None


def native_vec_env(env_id: str, num_envs: int, env_kwargs: dict[str, Any] | None = None):
    """The SB3 ``VecEnv`` of ``num_envs`` copies of ``env_id`` in its native vector env
    (an instance of :func:`native_vec_env_class`)."""
    return native_vec_env_class()(env_id, num_envs, env_kwargs)


@functools.cache
def native_vec_env_class() -> type:
    """The class ``NativeVecEnv``, an SB3 ``VecEnv`` (built on first use, see above)."""
    from stable_baselines3.common.vec_env import VecEnv

    class NativeVecEnv(VecEnv):
        """``num_envs`` copies of ``env_id`` (keyword arguments ``env_kwargs``, as ``gym.make``
        takes them) in the native vector env, seen as an SB3 VecEnv. Copy i reset with seed s
        gets s + i, as SB3's ``make_vec_env(seed=s)`` seeds its envs."""

        def __init__(self, env_id: str, num_envs: int, env_kwargs: dict[str, Any] | None = None):
            self.vector = gym.make_vec(
                env_id,
                num_envs=num_envs,
                vectorization_mode="vector_entry_point",
                autoreset_mode=AutoresetMode.SAME_STEP,
                **(env_kwargs or {}),
            )
            super().__init__(
                num_envs, self.vector.single_observation_space, self.vector.single_action_space
            )
            self._actions: np.ndarray | None = None
            self._seed: int | None = None

        def seed(self, seed: int | None = None):
            self._seed = seed
            return [None if seed is None else seed + i for i in range(self.num_envs)]

        def reset(self) -> np.ndarray:
            obs, _ = self.vector.reset(seed=self._seed)
            self._seed = None  # seeded once; later resets continue the streams
            return obs

        def step_async(self, actions: np.ndarray) -> None:
            self._actions = np.asarray(actions, dtype=np.float32).reshape(
                self.vector.action_space.shape
            )

        def step_wait(self):
            obs, rewards, terminated, truncated, info = self.vector.step(self._actions)
            dones = terminated | truncated
            infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
            for i in np.flatnonzero(dones):
                infos[i]["terminal_observation"] = info["final_obs"][i]
                infos[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return obs, rewards.astype(np.float32), dones, infos

        def close(self) -> None:
            self.vector.close()

        def get_attr(self, attr_name: str, indices=None) -> list[Any]:
            return [getattr(self.vector.unwrapped, attr_name)] * len(self._indices(indices))

        def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
            setattr(self.vector.unwrapped, attr_name, value)

        def env_method(self, method_name: str, *args, indices=None, **kwargs) -> list[Any]:
            method = getattr(self.vector.unwrapped, method_name)
            return [method(*args, **kwargs)] * len(self._indices(indices))

        def env_is_wrapped(self, wrapper_class, indices=None) -> list[bool]:
            return [False] * len(self._indices(indices))

        def _indices(self, indices) -> list[int]:
            if indices is None:
                return list(range(self.num_envs))
            return [indices] if isinstance(indices, int) else list(indices)

    return NativeVecEnv
