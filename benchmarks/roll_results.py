"""Rolling results table: PPO on the EKF estimate, on raw readings and on the true state,
against the scripted gait, on TensegGym/IcosahedronRoll-v0.

    python benchmarks/roll_results.py [--env TensegGym/IcosahedronRoll-v0] [--steps 1000000]
        [--seed 0] [--episodes 10] [--out out/roll] [--train]

With ``--train`` each PPO configuration is trained by ``tenseg train``'s code (its
hyperparameters for the env, ``agents/hyperparams/ppo.yaml``; the world frame) into
OUT/<config>; without it the script only evaluates the run folders already there (a
run stopped with Ctrl-C keeps what it learned and says how many steps it did). Every
policy, the gait included, meets the same ``--episodes`` episodes (reset seeds 1000,
1001, ...: random goal directions). Reports the mean forward speed of the centre of
mass along the goal (m/s) and the return, with their spread across episodes, and each
run's training budget. Writes OUT/results.json and OUT/results.md atomically.
"""

from __future__ import annotations

import argparse
import json

from tenseg_gym import outputs

CONFIGS = {
    "PPO, EKF estimate": ("ekf", {"observation": "measurement", "estimator": "ekf"}),
    "PPO, raw readings": ("readings", {"observation": "measurement", "estimator": None}),
    "PPO, true state": ("state", {"observation": "state", "estimator": None}),
}


def _row(label: str, result: dict, budget: str) -> dict:
    return {
        "policy": label,
        "budget": budget,
        "forward_speed_mean": result["forward_speed_mean"],
        "forward_speed_std": result["forward_speed_std"],
        "return_mean": result["return_mean"],
        "return_std": result["return_std"],
        "episodes": result["episodes"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="TensegGym/IcosahedronRoll-v0")
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", default="out/roll")
    parser.add_argument("--train", action="store_true", help="train the PPO runs first")
    args = parser.parse_args()
    try:  # before hours of training
        out = outputs.check_output_folder(args.out, "--out")
        outputs.check_output_file(out / "results.json", "results.json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    from agents.evaluate import evaluate, make_policy_and_env
    from agents.train import TrainingInterrupted, train

    rows = []
    policy, env, _ = make_policy_and_env(args.env, "roll")
    rows.append(_row("scripted gait (true state)", evaluate(env, policy, args.episodes), "-"))
    print(rows[-1], flush=True)
    for label, (slug, settings) in CONFIGS.items():
        folder = out / slug
        if args.train and not (folder / "model.zip").is_file():
            try:
                train(args.env, folder, steps=args.steps, seed=args.seed, progress_bar=False,
                      **settings)  # fmt: skip
            except TrainingInterrupted:
                pass  # kept: evaluated below with the steps it did
        if not (folder / "config.json").is_file():
            print(f"{label}: no run in {folder}; skipped", flush=True)
            continue
        config = json.loads((folder / "config.json").read_text())
        done = config.get("steps_done", config["steps"])
        budget = f"{done:,} steps, seed {config['seed']}" + (
            "" if config.get("complete", True) else " (stopped early)"
        )
        policy, env, _ = make_policy_and_env(args.env, str(folder))
        rows.append(_row(label, evaluate(env, policy, args.episodes), budget))
        print(rows[-1], flush=True)
    lines = [
        f"{args.env}, {args.episodes} episodes of 10 s (reset seeds 1000...), random goals",
        "",
        "| policy | training | forward speed (m/s) | return |",
        "|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['policy']} | {row['budget']} | {row['forward_speed_mean']:.3f} +- "
            f"{row['forward_speed_std']:.3f} | {row['return_mean']:.1f} +- "
            f"{row['return_std']:.1f} |"
        )
    outputs.write_json(out / "results.json", {"env": args.env, "rows": rows}, indent=2)
    outputs.write_text(out / "results.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    speeds = {row["policy"]: row["forward_speed_mean"] for row in rows}
    gait = speeds["scripted gait (true state)"]
    for label, value in speeds.items():
        print(f"{label}: {value / gait:.2f} x the gait's speed" if gait else label)


if __name__ == "__main__":
    main()
