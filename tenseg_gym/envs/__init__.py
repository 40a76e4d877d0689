"""Gymnasium environments (IDs registered by :mod:`tenseg_gym.registration` on
``import tenseg_gym``): ``TensegGym/XPaper-v0``, ``TensegGym/X-v0``,
``TensegGym/Prism-v0``, ``TensegGym/Icosahedron-v0``; also reachable as
``gym.make("tenseg_gym:TensegGym/X-v0")``. Each has a native vector env:
``gym.make_vec(ID, num_envs, vectorization_mode="vector_entry_point")``.
"""

from __future__ import annotations

from ..registration import ENV_IDS, MAX_EPISODE_STEPS, register_envs
from .shape_control import TensegrityShapeEnv, TensegrityShapeVectorEnv, make_shape_env

__all__ = [
    "ENV_IDS",
    "MAX_EPISODE_STEPS",
    "TensegrityShapeEnv",
    "TensegrityShapeVectorEnv",
    "make_shape_env",
    "register_envs",
]
