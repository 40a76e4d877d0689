"""Environment throughput: env steps per second of the single env, of the native vector
env (one kernel call for all copies) at num_envs = 1 .. 1024, and of Gymnasium's
SyncVectorEnv over the same env, in one run.

    python benchmarks/envs.py [--env TensegGym/X-v0] [--quick] [--json FILE]

Steps per second count env steps (num_envs per vector step). Random actions from a
seeded generator; the best of ``--repeats`` timings of about ``--min-time`` s each, after
one warm-up step (``timing.best_rate``).
Target: native vector env >= 10x SyncVectorEnv at num_envs = 256.
"""

from __future__ import annotations

import argparse
import os
import platform

import gymnasium as gym
import numpy as np
from timing import best_rate, repeat_calls

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs


def single_env(env_id: str, min_time: float, repeats: int) -> float:
    env = gym.make(env_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = env.action_space.shape

    def step() -> None:
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1, 1, shape).astype(np.float32))
        if terminated or truncated:
            env.reset()

    return best_rate(repeat_calls(step), min_time, repeats)


def vector_env(env_id: str, n: int, mode: str, min_time: float, repeats: int) -> float:
    envs = gym.make_vec(env_id, num_envs=n, vectorization_mode=mode)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    shape = envs.action_space.shape

    def step() -> None:
        envs.step(rng.uniform(-1, 1, shape).astype(np.float32))

    rate = best_rate(repeat_calls(step), min_time, repeats, items_per_step=n)
    envs.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="TensegGym/X-v0")
    parser.add_argument("--quick", action="store_true", help="fewer sizes, shorter timings")
    parser.add_argument("--min-time", type=float, default=None, help="s per timing")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    try:
        if args.json:
            outputs.check_output_file(args.json, "--json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    sizes = [1, 4, 16, 64, 256] if args.quick else [1, 4, 16, 64, 256, 1024]
    sync_sizes = [1, 16, 256] if args.quick else [1, 4, 16, 64, 256]
    min_time = args.min_time or (0.3 if args.quick else 1.0)
    repeats = 1 if args.quick else args.repeats
    single = single_env(args.env, min_time, repeats)
    rows = []
    for n in sizes:
        native = vector_env(args.env, n, "vector_entry_point", min_time, repeats)
        sync = vector_env(args.env, n, "sync", min_time, repeats) if n in sync_sizes else None
        rows.append({"num_envs": n, "native": native, "sync": sync})
    print(f"{args.env}: env steps per second (2 cores, {platform.python_version()})")
    print(f"  single env (gym.make, with its wrappers): {single:,.0f}")
    print(f"  {'num_envs':>8} {'native vector':>14} {'SyncVectorEnv':>14} {'ratio':>7}")
    for row in rows:
        sync = row["sync"]
        ratio = f"{row['native'] / sync:6.1f}x" if sync else "      -"
        sync_text = f"{sync:14,.0f}" if sync else f"{'-':>14}"
        print(f"  {row['num_envs']:>8} {row['native']:14,.0f} {sync_text} {ratio}")
    at_256 = next(r for r in rows if r["num_envs"] == 256)
    ratio_256 = at_256["native"] / at_256["sync"]
    verdict = "met" if ratio_256 >= 10 else "NOT met"
    print(f"target: native >= 10x SyncVectorEnv at num_envs = 256: {ratio_256:.1f}x, {verdict}")
    if args.json:
        payload = {
            "env": args.env,
            "single": single,
            "rows": rows,
            "ratio_at_256": ratio_256,
            "cpus": os.cpu_count(),
        }
        outputs.write_json(args.json, payload)


if __name__ == "__main__":
    main()
