"""Gymnasium registration of the tenseg-gym IDs, done on ``import tenseg_gym``.

Entry points are strings, so registering imports nothing heavy: the env module (and
the estimators it may use) loads on the first ``gym.make``.

No ID has a ``reward_threshold``: the return of a good policy depends on the env's
arguments (noise levels, reset spread, episode length), so no single level means
"solved" (see the env's docstring, "Rewards"); the LQG baseline is the reference.
"""

from __future__ import annotations

import gymnasium as gym

ENV_IDS = {
    "TensegGym/XPaper-v0": "x-paper",
    "TensegGym/X-v0": "x",
    "TensegGym/Prism-v0": "prism",
    "TensegGym/Icosahedron-v0": "icosahedron",
}
MAX_EPISODE_STEPS = 250
#: the locomotion IDs -> their structures (robots on the ground; 10 s episodes)
ROLL_ENV_IDS = {
    "TensegGym/IcosahedronRoll-v0": "superball",
    "TensegGym/PrismRoll-v0": "prism-robot",
}
ROLL_EPISODE_STEPS = 500


def register_envs() -> None:
    """Register every ID (idempotent)."""
    for env_id, structure in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="tenseg_gym.envs.make:make_shape_env",
            vector_entry_point="tenseg_gym.envs.shape_control:TensegrityShapeVectorEnv",
            max_episode_steps=MAX_EPISODE_STEPS,
            kwargs={"structure": structure},
        )
    for env_id, structure in ROLL_ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point="tenseg_gym.envs.make:make_roll_env",
            vector_entry_point="tenseg_gym.envs.locomotion:TensegrityRollVectorEnv",
            max_episode_steps=ROLL_EPISODE_STEPS,
            kwargs={"structure": structure},
        )
