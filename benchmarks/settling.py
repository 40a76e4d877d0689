"""Does a locomotion env's reset state settle? (issue 14: would a settled start give the
filters a prior they can describe?)

    python benchmarks/settling.py [--env TensegGym/PrismRoll-v0] [--seeds 4]
        [--steps 150] [--every 10] [--json FILE]

Each seed draws the env's reset state as ``reset`` does (``task.initial_state`` from
``np.random.default_rng(seed)``: the equilibrium with Gaussian node displacements
``reset_noise_scale`` and velocities ``reset_velocity_scale``, lifted so that no end cap
starts deeper than at rest), then runs the physics alone for ``--steps`` control steps:
zero rest-length change, no process noise, the ground's contact law
(``TensegrityModel.step_batch`` with the env's substeps and ``contact_state``). Every
``--every`` steps it prints the fastest node's speed (m/s) and the shape error
(``task.shape_errors``: the RMS error of every node-pair distance against the
equilibrium, mm). A state that has settled has speeds near 0 and a shape error that no
longer changes; a shape error that stays above 0 at rest is held by friction (the end
caps stuck where they landed).
"""

from __future__ import annotations

import argparse
import datetime

import gymnasium as gym
import numpy as np

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs


def settle(env_id: str, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(speed (steps,) m/s, shape error (steps,) m) after each control step of a reset
    state of ``env_id`` drawn with ``seed`` under zero command and no noise."""
    env = gym.make(env_id)
    task = env.unwrapped.task
    model = task.model
    r, v = task.initial_state(np.random.default_rng(seed))
    r, v = r[None].copy(), v[None].copy()
    contact = task.initial_contact_state(r)
    speed, error = np.empty(steps), np.empty(steps)
    for k in range(steps):
        model.step_batch(
            r, v, None, task.system.physics_dt, substeps=task.frame_skip, contact_state=contact
        )
        speed[k] = float(np.linalg.norm(v[0], axis=1).max())
        error[k] = float(task.shape_errors(r, v)[0][0])
    env.close()
    return speed, error


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", action="append", default=None, help="a ground env id")
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--steps", type=int, default=150, help="control steps (50 a second)")
    parser.add_argument("--every", type=int, default=10, help="print every this many steps")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    if args.seeds < 1 or args.steps < 1 or args.every < 1:
        parser.error("--seeds, --steps and --every must be >= 1")
    try:
        if args.json:
            outputs.check_output_file(args.json, "--json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    env_ids = args.env or ["TensegGym/PrismRoll-v0", "TensegGym/IcosahedronRoll-v0"]
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(f"reset states under zero command, no noise; {stamp}")
    results = []
    for env_id in env_ids:
        if gym.make(env_id).unwrapped.task.model.ground is None:
            parser.error(f"{env_id} has no ground: nothing to settle on")
        shown = list(range(args.every - 1, args.steps, args.every))
        print(f"{env_id}: fastest node m/s / shape error mm after steps {[k + 1 for k in shown]}")
        for seed in range(args.seeds):
            speed, error = settle(env_id, seed, args.steps)
            cells = " ".join(f"{speed[k]:.1e}/{1e3 * error[k]:.2f}" for k in shown)
            print(f"  seed {seed}: {cells}")
            run = {"env": env_id, "seed": seed, "speed": speed.tolist()}
            results.append({**run, "shape_error": error.tolist()})
    if args.json:
        outputs.write_json(args.json, {"date": stamp, "steps": args.steps, "runs": results})


if __name__ == "__main__":
    main()
