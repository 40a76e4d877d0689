"""Rolling results table: PPO on the EKF estimate, on raw readings and on the true state,
against the scripted gait, on TensegGym/IcosahedronRoll-v0.

    python benchmarks/roll_results.py [--env TensegGym/IcosahedronRoll-v0] [--steps 1000000]
        [--seeds 0 [1 ...]] [--configs ekf readings state] [--episodes 10] [--out out/roll]
        [--train] [--overrides JSON] [--frame world|goal]

With ``--train`` each PPO configuration (``--configs``: ``ekf``, ``readings``,
``state``; all by default) is trained for each training seed (``--seeds``) by ``tenseg
train``'s code (its hyperparameters for the env, ``agents/hyperparams/ppo.yaml``) into
OUT/<config> (seed 0) or OUT/<config>-seed<N>; a folder that already holds a finished
model is kept, not trained again, so the pieces can run as separate processes (e.g.
``--configs ekf`` and ``--configs readings state`` at once) and a last run without
``--train`` tabulates them all. Without ``--train`` the script only evaluates the run
folders already there (a run stopped with Ctrl-C keeps what it learned and says how many
steps it did). Every policy, the gait included, meets the same ``--episodes`` episodes
(reset seeds 1000, 1001, ...: random goal directions).

``--frame`` is the frame of the state rows (EKF estimate, true state): by default the
entry's (``env_kwargs``; IcosahedronRoll-v0: ``goal``, ``gym.make(..., frame="goal")``),
``--frame world`` for the world frame; raw readings have no frame. ``--overrides``
replaces top-level hyperparameters of the file's entry (JSON, e.g. ``'{"use_sde":
false}'``, or ``'{"env_wrapper": [{"agents.action_hold.ActionHold": {"steps": 10}}]}'``
for an action hold; recorded in each run's config.json). ``--steps`` counts env steps:
with an action hold the agent makes ``steps / hold`` decisions. The tuning runs of
ppo.yaml's comment are ``--train --configs ekf --steps 300000 --overrides ...``.

Reports, per configuration, the mean forward speed of the centre of mass along the goal
(m/s) and the return with their spread across all its episodes (of every seed), each
seed's mean speed, and the training budget. Writes OUT/results.json and OUT/results.md
atomically.
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from tenseg_gym import outputs

#: slug -> (row label, the observation settings given to ``train``)
CONFIGS = {
    "ekf": ("PPO, EKF estimate", {"observation": "measurement", "estimator": "ekf"}),
    "readings": ("PPO, raw readings", {"observation": "measurement", "estimator": None}),
    "state": ("PPO, true state", {"observation": "state", "estimator": None}),
}


def run_folder(out, slug: str, seed: int):
    """OUT/<slug> for seed 0 (the layout of one-seed tables), else OUT/<slug>-seed<N>."""
    return out / (slug if seed == 0 else f"{slug}-seed{seed}")


def _row(label: str, results: list[dict], budget: str, seeds: list[int] | None) -> dict:
    """One table row from one evaluation per training seed (the gait: one, seeds None):
    mean and spread over all their episodes, and each seed's mean speed."""
    speeds = np.concatenate([r["forward_speeds"] for r in results])
    returns = np.concatenate([r["returns"] for r in results])
    return {
        "policy": label,
        "budget": budget,
        "seeds": seeds,
        "forward_speed_mean": float(np.mean(speeds)),
        "forward_speed_std": float(np.std(speeds)),
        "forward_speed_per_seed": [r["forward_speed_mean"] for r in results],
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "episodes": int(speeds.size),
    }


def _overrides(text: str) -> dict:
    """``--overrides``: a JSON object (top-level hyperparameters of the entry)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError(f"must be a JSON object, got {text!r}")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--env", default="TensegGym/IcosahedronRoll-v0")
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds")
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGS), default=list(CONFIGS))
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--out", default="out/roll")
    parser.add_argument("--train", action="store_true", help="train the PPO runs first")
    parser.add_argument(
        "--frame",
        choices=["world", "goal"],
        default=None,
        help="frame of the state rows (ekf, state; raw readings have none); default: the "
        "env's entry in ppo.yaml (env_kwargs)",
    )
    parser.add_argument(
        "--overrides", type=_overrides, default=None, help="JSON object of hyperparameters"
    )
    args = parser.parse_args()
    from agents.action_hold import hold_steps_of
    from agents.train import load_entry

    # before hours of training, and before the output folder is made: --steps counts env
    # steps; with an action hold (env_wrapper) the agent decides every `hold` of them,
    # and SB3 counts decisions
    try:
        entry = load_entry("ppo", args.env)
    except ValueError as exc:
        parser.error(f"--env: {exc}")
    state_frame = args.frame or (entry.get("env_kwargs") or {}).get("frame", "world")
    try:
        hold = hold_steps_of((args.overrides or {}).get("env_wrapper", entry.get("env_wrapper")))
    except ValueError as exc:
        parser.error(f"--overrides: {exc}")
    if args.train and args.steps < hold:
        parser.error(f"--steps {args.steps} is less than one decision of {hold} env steps")
    try:
        out = outputs.check_output_folder(args.out, "--out")
        outputs.check_output_file(out / "results.json", "results.json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    from agents.evaluate import evaluate, make_policy_and_env
    from agents.train import TrainingInterrupted, train

    rows = []
    policy, env, _ = make_policy_and_env(args.env, "roll")
    rows.append(
        _row("scripted gait (true state)", [evaluate(env, policy, args.episodes)], "-", None)
    )
    print(rows[-1], flush=True)
    for slug in args.configs:
        label, settings = CONFIGS[slug]
        results, budgets, seeds, frames = [], [], [], []
        for seed in args.seeds:
            folder = run_folder(out, slug, seed)
            if args.train and not (folder / "model.zip").is_file():
                try:
                    frame = None if slug == "readings" else state_frame
                    train(args.env, folder, steps=args.steps // hold, seed=seed, progress_bar=False,
                          overrides=args.overrides, frame=frame, **settings)  # fmt: skip
                except TrainingInterrupted:
                    pass  # kept: evaluated below with the steps it did
            if not (folder / "config.json").is_file():
                print(f"{label}, seed {seed}: no run in {folder}; skipped", flush=True)
                continue
            config = json.loads((folder / "config.json").read_text())
            done = config.get("env_steps_done", config.get("steps_done", config["steps"]))
            held = config.get("action_hold", 1)
            budgets.append(
                f"{done:,}"
                + (f" (decisions every {held})" if held > 1 else "")
                + ("" if config.get("complete", True) else " (stopped early)")
            )
            frames.append(config.get("frame", "world"))
            seeds.append(int(config["seed"]))
            policy, env, _ = make_policy_and_env(args.env, str(folder))
            results.append(evaluate(env, policy, args.episodes))
            print(
                f"{label}, seed {seeds[-1]}: {results[-1]['forward_speed_mean']:.3f} m/s",
                flush=True,
            )
        if results:
            budget = (
                f"{' / '.join(dict.fromkeys(budgets))} steps, seed{'s' * (len(seeds) > 1)} "
                + ", ".join(map(str, seeds))
            )
            if slug != "readings":  # the state rows say their frame
                label = f"{label} ({' / '.join(dict.fromkeys(frames))} frame)"
            rows.append(_row(label, results, budget, seeds))
            print(rows[-1], flush=True)
    lines = [
        f"{args.env}, {args.episodes} episodes of 10 s (reset seeds 1000...), random goals",
        "",
        "| policy | training | forward speed (m/s) | per seed (m/s) | return |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        per_seed = ", ".join(f"{v:.3f}" for v in row["forward_speed_per_seed"])
        lines.append(
            f"| {row['policy']} | {row['budget']} | {row['forward_speed_mean']:.3f} +- "
            f"{row['forward_speed_std']:.3f} | {per_seed if row['seeds'] else '-'} | "
            f"{row['return_mean']:.1f} +- {row['return_std']:.1f} |"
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
