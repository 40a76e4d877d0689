"""Consistency under the unobservable rigid rotation (issue 14): the shape ANEES of an
estimator in a shape env with its default sensor (cable lengths), as a user sees it.

    python benchmarks/shape_consistency.py --env TensegGym/X-v0 --estimator quotient-ekf
        [--episodes 20] [--steps 250]

``gym.make(env, estimator=...)``, seeded resets 0..episodes-1, zero action; per step the
shape NEES of ``info["estimate"]`` against ``info["state"]``
(``tenseg_gym.sensing.shape_nees``: every node-pair distance and rate, dof the rank of the
mapped covariance) and the world NEES e^T P^-1 e; ANEES per step over the episodes, its
95 % band (``estimators.anees_band``) and the fraction of steps inside it.
Target (issue 14): shape ANEES inside its band at >= 80 % of steps.
"""

from __future__ import annotations

import argparse

import gymnasium as gym
import numpy as np

import tenseg_gym  # noqa: F401  (registers the envs)
from estimators import anees_band
from tenseg_gym.sensing import shape_nees


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="TensegGym/X-v0")
    parser.add_argument("--estimator", default="quotient-ekf")
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--steps", type=int, default=250)
    args = parser.parse_args()
    shape = np.zeros((args.episodes, args.steps))
    world = np.zeros_like(shape)
    dof = 0
    for seed in range(args.episodes):
        env = gym.make(args.env, estimator=args.estimator)
        system = env.unwrapped.control_view().system
        _, info = env.reset(seed=seed)
        action = np.zeros(env.action_space.shape)
        for k in range(args.steps):
            _, _, _, _, info = env.step(action)
            x_hat, P, x = info["estimate"], info["covariance"], info["state"]
            shape[seed, k], dof = shape_nees(system, x_hat, P, x)
            e = x_hat - x
            world[seed, k] = e @ np.linalg.solve(P, e)
    for name, values, n in (("shape", shape, dof), ("world", world, x.size)):
        a = values.mean(axis=0)
        lo, hi = anees_band(n, args.episodes)
        inside = np.mean((a >= lo) & (a <= hi))
        print(
            f"{args.env} {args.estimator} {name}: dof {n}, ANEES step 1 {a[0]:.3g}, median "
            f"{np.median(a):.3g}, last {a[-1]:.3g}; band {lo:.2f}-{hi:.2f}; inside at "
            f"{inside:.0%} of {args.steps} steps ({args.episodes} episodes)"
        )


if __name__ == "__main__":
    main()
