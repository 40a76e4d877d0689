"""Gymnasium environments (IDs registered by :mod:`.registration` on ``import
tenseg_gym``): ``TensegGym/XPaper-v0``, ``TensegGym/X-v0``, ``TensegGym/Prism-v0``,
``TensegGym/Icosahedron-v0`` (shape regulation, free floating) and the locomotion IDs
``TensegGym/IcosahedronRoll-v0``, ``TensegGym/PrismRoll-v0`` (rolling on the ground);
also reachable as ``gym.make("tenseg_gym:TensegGym/X-v0")``.
Each has a native vector env: ``gym.make_vec(ID, num_envs,
vectorization_mode="vector_entry_point")``.

Registration imports nothing heavy; the env classes load on first use (``gym.make``
or an attribute of this package), so ``import tenseg_gym`` stays fast.
"""

from __future__ import annotations

import importlib

from .registration import ENV_IDS, MAX_EPISODE_STEPS, ROLL_ENV_IDS, register_envs

#: public name -> module of this package that defines it (loaded on first access)
_LAZY = {
    "TensegrityShapeEnv": "shape_control",
    "TensegrityShapeVectorEnv": "shape_control",
    "TensegrityRollEnv": "locomotion",
    "TensegrityRollVectorEnv": "locomotion",
    "RollTask": "locomotion",
    "RollWeights": "locomotion",
    "make_roll_env": "make",
    "make_shape_env": "make",
    "ControlView": "task",
    "CostWeights": "task",
    "ShapeTask": "task",
    "EstimatorWrapper": "wrappers",
    "BodyFrameObservation": "wrappers",
    "GoalFrameObservation": "wrappers",
}

__all__ = ["ENV_IDS", "MAX_EPISODE_STEPS", "ROLL_ENV_IDS", "register_envs", *_LAZY]


def __getattr__(name: str):
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
