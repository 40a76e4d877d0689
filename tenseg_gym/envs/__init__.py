"""Gymnasium environments, registered on ``import tenseg_gym``.

IDs: ``TensegGym/XPaper-v0``, ``TensegGym/X-v0``, ``TensegGym/Prism-v0``,
``TensegGym/Icosahedron-v0``; also ``gym.make("tenseg_gym:TensegGym/X-v0")``. Each has
a native vector env: ``gym.make_vec(ID, num_envs, vectorization_mode="vector_entry_point")``.
"""

from __future__ import annotations

import gymnasium as gym

from .shape_control import TensegrityShapeEnv, TensegrityShapeVectorEnv, make_shape_env

ENV_IDS = {
    "TensegGym/XPaper-v0": "x-paper",
    "TensegGym/X-v0": "x",
    "TensegGym/Prism-v0": "prism",
    "TensegGym/Icosahedron-v0": "icosahedron",
}
MAX_EPISODE_STEPS = 250


def register_envs() -> None:
    """Register every ID (idempotent)."""
    for env_id, structure in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="tenseg_gym.envs.shape_control:make_shape_env",
            vector_entry_point="tenseg_gym.envs.shape_control:TensegrityShapeVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"structure": structure},
        )


__all__ = [
    "ENV_IDS",
    "TensegrityShapeEnv",
    "TensegrityShapeVectorEnv",
    "make_shape_env",
    "register_envs",
]
