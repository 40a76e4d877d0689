"""Environment throughput: the native vector env against Gymnasium's SyncVectorEnv of the
same env, side by side in interleaved rounds, with the kernel-only floor (roofline).

    python benchmarks/envs.py [--num-envs 256] [--rounds 5] [--quick] [--json FILE]
                              [--case X-v0 --case Icosahedron-v0 --case X-v0+ekf]

For each case (an env ID, optionally ``+estimator``) one round times, in turn, ``steps``
native vector steps, ``sync_steps`` SyncVectorEnv steps and ``steps`` kernel-only calls
(``ShapeTask.advance`` of all copies over one control step with forces drawn beforehand:
the physics alone, the floor of an env step). Actions: uniform in [-1, 1], drawn once
before timing (one array per step, reused in every round). Every round gives a ratio
native / SyncVectorEnv; the report gives the median and the range over the rounds, and
how far the native step is above the floor (goal: within 2x). The floor is also given
with the node-force draws in it, as the env's step makes them: ``ShapeTask.advance`` of
all copies with ``ShapeTask.force_noise`` (the kernel's threads draw each lane group's
forces, Philox, compiled, then step it), timed in the same rounds: the compiled work of
the physics and its noise; the rest of the step over that floor is the readings (with
their own draws), the reward's pass and the Python side. With an estimator in the loop
the floor is also given with the draws and the filter in it (one predict + update of all
copies' batched filters, ``estimators.batch``, timed alone in the same rounds): the
physics alone does not do the filter's work. That floor is a sum of parts timed apart,
so a round on a noisy host can fall below it (a ratio under 1).

Targets (at 256 copies): native >= 20x SyncVectorEnv on X-v0 and Icosahedron-v0, >= 10x
with the EKF in the loop on X-v0. The machine is shared: ratios from interleaved rounds
are what to read; absolute rates move with the load.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import time

import gymnasium as gym
import numpy as np

import tenseg_gym  # noqa: F401  (registers the envs)
from tenseg_gym import outputs

TARGETS = {"X-v0": 20.0, "Icosahedron-v0": 20.0, "X-v0+ekf": 10.0}


def _make(case: str, n: int, mode: str):
    env_id, _, estimator = case.partition("+")
    kwargs = {"estimator": estimator} if estimator else {}
    envs = gym.make_vec(f"TensegGym/{env_id}", num_envs=n, vectorization_mode=mode, **kwargs)
    envs.reset(seed=0)
    return envs


def _stepper(envs, actions: np.ndarray):
    state = {"k": 0}

    def step() -> None:
        envs.step(actions[state["k"] % len(actions)])
        state["k"] += 1

    return step


def _noise_keys(n: int) -> np.ndarray:
    """(n, 2) uint64 fixed Philox keys, one per copy, for the floors' draws."""
    return np.stack([np.array([i, 7], dtype=np.uint64) for i in range(n)])


def _kernel_only(native, n: int):
    """One control step of the physics alone for all n copies (forces drawn before)."""
    task = native.unwrapped.task
    rng = np.random.default_rng(0)
    r0, v0 = [], []
    for _ in range(n):
        r, v = task.initial_state(rng)
        r0.append(r)
        v0.append(v)
    r, v = np.array(r0), np.array(v0)
    u = np.zeros((n, task.n_controls))
    forces = task.process_forces(_noise_keys(n), np.zeros(n, dtype=np.int64))

    def step() -> None:
        task.advance(r, v, u, forces)

    return step


def _kernel_with_draws(native, n: int):
    """One control step of the physics for all n copies with its node-force draws, as
    the env's step makes them (``ShapeTask.force_noise``: drawn in the kernel's
    threads)."""
    task = native.unwrapped.task
    rng = np.random.default_rng(0)
    states = [task.initial_state(rng) for _ in range(n)]
    r, v = np.array([s[0] for s in states]), np.array([s[1] for s in states])
    u = np.zeros((n, task.n_controls))
    noise = task.force_noise(_noise_keys(n), np.zeros(n, dtype=np.int64))

    def step() -> None:
        task.advance(r, v, u, noise)

    return step


def _filter_only(native, n: int):
    """One predict + update of all n copies' batched filters alone (the env's
    estimator, built again as the env builds it: ``VectorEstimation``), from the
    equilibrium under zero control with fixed readings: the filter's share of the floor;
    None for a case without an estimator."""
    env = native.unwrapped
    if env.estimation is None:
        return None
    from tenseg_gym.envs.vector_estimation import VectorEstimation

    view = env.task.control_view()
    estimation = VectorEstimation(view, n, env.estimation.name)
    every = np.arange(n)
    U = np.zeros((n, env.task.n_controls))
    Y = np.broadcast_to(view.system.h(view.x_eq), (n, view.system.dim_y)).copy()
    estimation.reset(every)
    estimation.update(every, Y)  # as the env's reset: the first readings

    def step() -> None:
        estimation.predict(every, U)
        estimation.update(every, Y)

    return step


def _time(fn, number: int) -> float:
    begin = time.perf_counter()
    for _ in range(number):
        fn()
    return (time.perf_counter() - begin) / number


def measure(case: str, n: int, rounds: int, steps: int, sync_steps: int) -> dict:
    native = _make(case, n, "vector_entry_point")
    sync = _make(case, n, "sync")
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (steps,) + native.action_space.shape).astype(np.float32)
    cases = {
        "native": (_stepper(native, actions), steps),
        "sync": (_stepper(sync, actions), sync_steps),
        "kernel": (_kernel_only(native, n), steps),
        "kernel+draws": (_kernel_with_draws(native, n), steps),
    }
    filter_step = _filter_only(native, n)
    if filter_step is not None:
        cases["filter"] = (filter_step, steps)
    for fn, _ in cases.values():  # warm-up (compiles, caches)
        fn()
    times: dict[str, list[float]] = {name: [] for name in cases}
    for _ in range(rounds):
        for name, (fn, number) in cases.items():
            times[name].append(_time(fn, number) / n)  # s per env-step
    native.close()
    sync.close()
    ratios = [s / v for s, v in zip(times["sync"], times["native"], strict=True)]
    floors = [v / k for v, k in zip(times["native"], times["kernel"], strict=True)]
    extra = {
        "kernel_with_draws_us": [1e6 * t for t in times["kernel+draws"]],
        "over_floor_with_draws": [
            v / d for v, d in zip(times["native"], times["kernel+draws"], strict=True)
        ],
    }
    if "filter" in times:  # the floor with the filter in it
        extra["filter_us"] = [1e6 * t for t in times["filter"]]
        extra["over_floor_with_draws_and_filter"] = [
            v / (d + f)
            for v, d, f in zip(times["native"], times["kernel+draws"], times["filter"], strict=True)
        ]
    return {
        "case": case,
        "num_envs": n,
        "rounds": rounds,
        "native_rate": [1 / t for t in times["native"]],
        "sync_rate": [1 / t for t in times["sync"]],
        "kernel_us": [1e6 * t for t in times["kernel"]],
        "native_us": [1e6 * t for t in times["native"]],
        "ratio": ratios,
        "over_floor": floors,
        **extra,
    }


def _spread(values: list[float], fmt: str) -> str:
    return (
        f"{format(statistics.median(values), fmt)} "
        f"({format(min(values), fmt)}-{format(max(values), fmt)})"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--case", action="append", default=None, help="ID[+estimator]")
    parser.add_argument("--num-envs", type=int, default=256)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="2 rounds, fewer steps")
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    try:
        if args.json:
            outputs.check_output_file(args.json, "--json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    if args.num_envs < 1 or args.rounds < 1:
        parser.error("--num-envs and --rounds must be >= 1")
    cases = args.case or list(TARGETS)
    rounds = 2 if args.quick else args.rounds
    steps, sync_steps = (5, 1) if args.quick else (20, 3)
    results = [measure(c, args.num_envs, rounds, steps, sync_steps) for c in cases]
    stamp = datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC")
    print(
        f"env-steps/s at num_envs = {args.num_envs}, {rounds} interleaved rounds, median "
        f"(min-max); {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.1f}, "
        f"{platform.machine()}, Python {platform.python_version()}, {stamp}"
    )
    header = f"  {'case':<18} {'native':>22} {'SyncVectorEnv':>20} {'ratio':>18} {'target':>7}"
    print(header)
    for res in results:
        target = TARGETS.get(res["case"])
        verdict = "" if target is None else (
            f"{target:.0f}x " + ("met" if statistics.median(res["ratio"]) >= target else "NOT met")
        )  # fmt: skip
        print(
            f"  {res['case']:<18} {_spread(res['native_rate'], ',.0f'):>22} "
            f"{_spread(res['sync_rate'], ',.0f'):>20} {_spread(res['ratio'], '.1f'):>18} "
            f"{verdict}"
        )
    print("roofline: kernel-only time per env-step (the floor) and the full native step")
    for res in results:
        print(
            f"  {res['case']:<18} kernel {_spread(res['kernel_us'], '.2f')} us, native "
            f"{_spread(res['native_us'], '.2f')} us: {_spread(res['over_floor'], '.2f')}x "
            "the floor (goal <= 2x)"
        )
        print(
            f"  {'':<18} with the node-force draws in the floor (kernel and draws "
            f"{_spread(res['kernel_with_draws_us'], '.2f')} us): "
            f"{_spread(res['over_floor_with_draws'], '.2f')}x"
        )
        if "filter_us" in res:
            print(
                f"  {'':<18} with the draws and the batched filter's predict + update "
                f"{_spread(res['filter_us'], '.2f')} us in the floor: "
                f"{_spread(res['over_floor_with_draws_and_filter'], '.2f')}x"
            )
    if args.json:
        payload = {"date": stamp, "cpus": os.cpu_count(), "results": results}
        outputs.write_json(args.json, payload)


if __name__ == "__main__":
    main()
