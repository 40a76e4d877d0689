"""What each PPO design choice is worth on X-v0 with the EKF estimate.

    python benchmarks/ppo_ablation.py [--seeds 2] [--steps 60000] [--episodes 20]
        [--jobs 2] [--out out/ppo-ablation]

Trains PPO (``agents.train.train``) with the project's choices -- a linear policy
(``net_arch.pi = []``), ``log_std_init = -2`` and the body-frame observation -- and with
each of them undone in turn, plus all three undone (the first session's settings: a
[64, 64] tanh policy, ``log_std_init = -1``, world frame). Every model is evaluated on
the same episodes (reset seeds 1000, ...) next to LQG. Prints a table and writes
OUT/ablation.json; existing runs under OUT are reused.
"""

from __future__ import annotations

import argparse
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from tenseg_gym import outputs

ENV_ID = "TensegGym/X-v0"
LINEAR = {"pi": [], "vf": [64, 64]}
VARIANTS = {
    "project (linear, log-std -2, body frame)": ("body", LINEAR, -2.0),
    "world frame": ("world", LINEAR, -2.0),
    "[64, 64] policy": ("body", [64, 64], -2.0),
    "log-std -1": ("body", LINEAR, -1.0),
    "all three undone": ("world", [64, 64], -1.0),
}


def _run(job: tuple) -> dict:
    label, seed, steps, episodes, folder = job
    from agents.evaluate import evaluate, make_policy_and_env
    from agents.train import train

    frame, arch, log_std = VARIANTS[label]
    folder = Path(folder)
    if not (folder / "model.zip").is_file():
        train(
            ENV_ID, folder, steps=steps, seed=seed, estimator="ekf", frame=frame,
            progress_bar=False,
            overrides={"policy_kwargs": {"net_arch": arch, "log_std_init": log_std}},
        )  # fmt: skip
    policy, env, _ = make_policy_and_env(ENV_ID, str(folder))
    return {"config": label, "seed": seed, **evaluate(env, policy, episodes)}


def _lqg(episodes: int) -> dict:
    from agents.evaluate import evaluate, make_policy_and_env

    policy, env, _ = make_policy_and_env(ENV_ID, "lqg")
    return evaluate(env, policy, episodes)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="out/ppo-ablation")
    args = parser.parse_args()
    try:  # before the training runs
        out = outputs.check_output_folder(args.out, "--out")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    jobs = [
        (label, seed, args.steps, args.episodes, str(out / f"variant{i}" / f"seed{seed}"))
        for i, label in enumerate(VARIANTS)
        for seed in range(args.seeds)
    ]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        lqg_future = pool.submit(_lqg, args.episodes)
        runs = list(pool.map(_run, jobs))
        lqg = lqg_future.result()
    lines = [
        f"X-v0, EKF estimate, PPO {args.steps} steps, {args.seeds} training seeds, "
        f"{args.episodes} common episodes; LQG returns {lqg['return_mean']:.1f}.",
        "",
        "| PPO variant | mean return | per seed | return / LQG's | final shape error (mm) |",
        "|---|---|---|---|---|",
    ]
    for label in VARIANTS:
        mine = [r for r in runs if r["config"] == label]
        means = [r["return_mean"] for r in mine]
        final = 1000 * np.mean([r["final_shape_error_mean"] for r in mine])
        per_seed = ", ".join(f"{m:.0f}" for m in means)
        ratio = np.mean(means) / lqg["return_mean"]
        lines.append(f"| {label} | {np.mean(means):.1f} | {per_seed} | {ratio:.2f} | {final:.2f} |")
    payload = {"config": vars(args), "lqg": lqg, "runs": runs}
    outputs.write_json(out / "ablation.json", payload)
    print("\n".join(lines))


if __name__ == "__main__":
    main()
