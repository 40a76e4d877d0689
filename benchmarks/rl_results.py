"""RL results table: PPO on the true state, on the EKF estimate and on raw readings,
against LQG, LQR on the true state and the zero policy.

    python benchmarks/rl_results.py [--envs TensegGym/X-v0,TensegGym/Prism-v0] [--seeds 5]
        [--steps 60000] [--episodes 20] [--jobs 2] [--out out/agents]
        [--backend local|ray] [--address ADDR]

Each PPO configuration (``tenseg train``'s defaults: state observations in the body
frame, the hyperparameters of ``agents/hyperparams/ppo.yaml``) is trained with
``--seeds`` training seeds (``tenseg train``'s
code, saved under OUT/runs/...; an existing run is reused), then every trained model
and every scripted policy is evaluated on the same ``--episodes`` episodes (reset seeds
1000, 1001, ...). The table reports, per configuration, the mean over training seeds
of the mean episode return, and the standard deviation across training seeds (for
scripted policies: across episodes); a second table gives each training seed's return
as a ratio to LQG's and the share of the common episodes won against LQG. Writes
OUT/results.json and OUT/results.md.

Where the jobs run (``tenseg_gym.studies.backends``): ``--backend local`` (default) on
``--jobs`` processes; ``--backend ray`` as one Ray task per (env, configuration, seed)
training + evaluation and per scripted evaluation, on a local Ray instance or the
cluster at ``--address`` (``auto``: the one ``ray start --head`` started on this
machine). The results and their layout are the same either way; on a cluster of
several machines, OUT must be a folder every machine sees at the same path (each run
folder is written by the machine that trained it; the two result files by this one).
No hyperparameter search is offered here (one would be built on Ray Tune).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from tenseg_gym import outputs
from tenseg_gym.studies.backends import BACKENDS, BackendError, open_backend

CONFIGS = {  # the frame of a state observation is tenseg train's default: the body frame
    "PPO, true state": {"observation": "state", "estimator": None},
    "PPO, EKF estimate": {"observation": "measurement", "estimator": "ekf"},
    "PPO, raw readings": {"observation": "measurement", "estimator": None},
}
SCRIPTED = {"LQG (LQR on EKF)": "lqg", "LQR, true state": "lqr-state", "zero policy": "zero"}


def _run_folder(out: Path, env_id: str, label: str, seed: int) -> Path:
    slug = label.split(",")[1].strip().replace(" ", "-")
    return out / "runs" / env_id.replace("/", "_") / slug / f"seed{seed}"


def _train_and_eval(job: tuple) -> dict:
    env_id, label, seed, steps, episodes, folder = job
    from agents.evaluate import evaluate, make_policy_and_env
    from agents.train import train

    folder = Path(folder)
    if not (folder / "model.zip").is_file():
        settings = CONFIGS[label]
        train(env_id, folder, steps=steps, seed=seed, progress_bar=False, **settings)
    policy, env, _ = make_policy_and_env(env_id, str(folder))
    result = evaluate(env, policy, episodes)
    return {"env": env_id, "config": label, "seed": seed, **result}


def _scripted(job: tuple) -> dict:
    env_id, label, episodes = job
    from agents.evaluate import evaluate, make_policy_and_env

    policy, env, _ = make_policy_and_env(env_id, SCRIPTED[label])
    return {"env": env_id, "config": label, **evaluate(env, policy, episodes)}


def _run_all(backend, function, jobs: list[tuple]) -> list[dict]:
    """function(job) for every job on the backend, in the order of jobs."""
    results: list[dict | None] = [None] * len(jobs)
    for index, result in backend.imap_unordered(function, jobs):
        results[index] = result
    return results


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", default="TensegGym/X-v0,TensegGym/Prism-v0")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=60_000)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--out", default="out/agents")
    parser.add_argument("--backend", choices=BACKENDS, default="local")
    parser.add_argument("--address", default=None, help="with --backend ray: the cluster")
    args = parser.parse_args(argv)
    if args.address is not None and args.backend != "ray":
        parser.error("--address needs --backend ray")
    try:  # before ~25 minutes of training
        out = outputs.check_output_folder(args.out, "--out")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    envs = args.envs.split(",")
    jobs = [
        (env_id, label, seed, args.steps, args.episodes, str(_run_folder(out, env_id, label, seed)))
        for env_id in envs
        for label in CONFIGS
        for seed in range(args.seeds)
    ]
    scripted = [(env_id, label, args.episodes) for env_id in envs for label in SCRIPTED]
    try:
        backend = open_backend(args.backend, jobs=args.jobs, address=args.address)
    except BackendError as exc:
        parser.error(str(exc))
    with backend:
        learned = _run_all(backend, _train_and_eval, jobs)
        fixed = _run_all(backend, _scripted, scripted)
    rows = []
    for env_id in envs:
        for label in CONFIGS:
            runs = [r for r in learned if r["env"] == env_id and r["config"] == label]
            means = [r["return_mean"] for r in runs]
            rows.append(
                {
                    "env": env_id,
                    "config": label,
                    "return_mean": float(np.mean(means)),
                    "return_spread": float(np.std(means)),
                    "spread_over": f"{len(runs)} training seeds",
                    "final_shape_error_mm": 1000
                    * float(np.mean([r["final_shape_error_mean"] for r in runs])),
                }
            )
        for label in SCRIPTED:
            r = next(r for r in fixed if r["env"] == env_id and r["config"] == label)
            rows.append(
                {
                    "env": env_id,
                    "config": label,
                    "return_mean": r["return_mean"],
                    "return_spread": r["return_std"],
                    "spread_over": f"{r['episodes']} episodes",
                    "final_shape_error_mm": 1000 * r["final_shape_error_mean"],
                }
            )
    payload = {"config": vars(args), "rows": rows, "runs": learned, "scripted": fixed}
    outputs.write_json(out / "results.json", payload)
    lines = [
        f"PPO: {args.steps} env steps per run, {args.seeds} training seeds; every policy "
        f"evaluated on the same {args.episodes} episodes.",
        "",
        "| env | policy | mean return | spread | final shape error (mm) |",
        "|---|---|---|---|---|",
    ]
    for row in rows:
        lines.append(
            f"| {row['env']} | {row['config']} | {row['return_mean']:.1f} | "
            f"{row['return_spread']:.1f} ({row['spread_over']}) | "
            f"{row['final_shape_error_mm']:.2f} |"
        )
    lines += ["", *_against_lqg(learned, fixed, envs)]
    outputs.write_text(out / "results.md", "\n".join(lines) + "\n")
    print("\n".join(lines))


def _against_lqg(learned: list[dict], fixed: list[dict], envs: list[str]) -> list[str]:
    """Per training seed: mean return / LQG's mean return (below 1 is better than LQG),
    and the share of the common episodes on which the PPO policy beats LQG."""
    lines = [
        "| env | policy | return / LQG's, per training seed | episodes won against LQG |",
        "|---|---|---|---|",
    ]
    for env_id in envs:
        lqg = next(r for r in fixed if r["env"] == env_id and r["config"] == "LQG (LQR on EKF)")
        lqg_returns = np.array(lqg["returns"])
        for label in CONFIGS:
            runs = sorted(
                (r for r in learned if r["env"] == env_id and r["config"] == label),
                key=lambda r: r["seed"],
            )
            ratios = ", ".join(f"{r['return_mean'] / lqg['return_mean']:.2f}" for r in runs)
            won = np.mean([np.array(r["returns"]) > lqg_returns for r in runs])
            lines.append(f"| {env_id} | {label} | {ratios} | {100 * won:.0f}% |")
    return lines


if __name__ == "__main__":
    main()
