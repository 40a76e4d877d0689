"""The ``tenseg`` command: ``tenseg paper | bench | train | eval``.

Each sub-command is a thin layer over a library function: ``paper`` and ``bench`` from
:mod:`tenseg_gym.studies`, ``train`` and ``eval`` from the ``agents`` package (this CLI
is the one place where ``tenseg_gym`` reaches up to it; stable-baselines3 and torch
load only when a command needs them). Bad arguments exit with status 2 and a one-line
message that lists the valid choices.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from agents.evaluate import run as run_eval
from agents.train import run as run_train
from estimators import available_estimators

from .envs.registration import ENV_IDS
from .outputs import OutputPathError
from .sensing.sensors import SENSOR_NAMES
from .studies import bench, paper
from .studies.bench.config import REGIMES, SENSOR_CHOICES, STRUCTURES

#: sub-command -> its ``run(args) -> int``
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "paper": paper.run,
    "bench": bench.run,
    "train": run_train,
    "eval": run_eval,
}


def _whole_number(minimum: int):
    """An argparse type: a whole number >= ``minimum``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected a whole number >= {minimum}, got {text!r}"
            ) from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {minimum}, got {value}")
        return value

    return parse


_positive_int = _whole_number(1)
_nonnegative_int = _whole_number(0)


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}") from None
    if not (value > 0 and value < float("inf")):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text}")
    return value


def _choice_list(choices: Sequence[str], what: str):
    """A comma-separated list whose items must come from ``choices``."""

    def parse(text: str) -> list[str]:
        items = [item.strip() for item in text.split(",") if item.strip()]
        wrong = [item for item in items if item not in choices]
        if wrong or not items:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {', '.join(wrong) or repr(text)}; choose from {', '.join(choices)}"
            )
        return items

    return parse


def _add_paper(commands) -> None:
    paper = commands.add_parser("paper", help="reproduce the paper's Section VI (Fig. 2)")
    paper.add_argument("--out", default="out/paper", help="output folder (default out/paper)")
    paper.add_argument("--json", default=None, help="JSON file (default OUT/paper.json)")
    paper.add_argument(
        "--t-final", type=_positive_float, default=20.0, help="horizon in s (default 20)"
    )
    paper.add_argument(
        "--dt", type=_positive_float, default=0.01, help="output step in s (default 0.01)"
    )
    paper.add_argument(
        "--basis",
        choices=["canonical", "orth"],
        default="canonical",
        help="basis N of col(D): canonical (Loewdin, the same on every machine; default) or "
        "orth (the paper's orth(D), which changes with the BLAS kernel)",
    )


def _add_bench(commands) -> None:
    bench = commands.add_parser("bench", help="compare state estimators over scenarios")
    bench.add_argument("--quick", action="store_true", help="small preset (< 1 min on 2 cores)")
    bench.add_argument(
        "--structures",
        type=_choice_list(STRUCTURES, "structure"),
        help=f"comma-separated, from: {', '.join(STRUCTURES)}",
    )
    bench.add_argument(
        "--sensors",
        type=_choice_list(SENSOR_CHOICES, "sensor"),
        help="comma-separated, from: "
        + "; ".join(f"{name} ({SENSOR_NAMES[name]})" for name in SENSOR_CHOICES),
    )
    bench.add_argument(
        "--regimes",
        type=_choice_list(REGIMES, "regime"),
        help=f"comma-separated, from: {', '.join(REGIMES)}",
    )
    bench.add_argument(
        "--estimators",
        type=_choice_list(available_estimators(), "estimator"),
        help=f"comma-separated, from: {', '.join(available_estimators())}",
    )
    bench.add_argument("--seeds", type=_positive_int, help="Monte Carlo runs per cell (M)")
    bench.add_argument("--steps", type=_positive_int, help="estimator steps per run")
    bench.add_argument(
        "--noise", type=float, nargs="+", help="measurement noise levels (sensor units)"
    )
    bench.add_argument(
        "--jobs",
        type=_positive_int,
        default=None,
        help="worker processes (default: the CPU count, at most 8; results do not depend on it)",
    )
    bench.add_argument(
        "--smooth",
        action="store_true",
        help="also score the fixed-interval RTS smoother of the EKF and UKF",
    )
    bench.add_argument("--json", default=None, help="write results as JSON")
    bench.add_argument("--csv", default=None, help="write results as CSV")
    bench.add_argument("--plot", default=None, help="write plots to this folder")


def _add_agents(commands) -> None:
    env_ids = list(ENV_IDS)
    estimators = available_estimators()
    train = commands.add_parser("train", help="train a stable-baselines3 agent")
    train.add_argument("--env", required=True, choices=env_ids)
    train.add_argument("--estimator", choices=estimators, default=None)
    train.add_argument("--observation", choices=["measurement", "state"], default="measurement")
    train.add_argument(
        "--frame",
        choices=["world", "body"],
        default=None,
        help="frame of a state observation (default: body for a state or an estimate)",
    )
    train.add_argument("--algo", choices=["ppo", "sac"], default="ppo")
    train.add_argument("--steps", type=_positive_int, default=100_000)
    train.add_argument("--seed", type=_nonnegative_int, default=0)
    train.add_argument("--out", required=True, help="output folder (must be empty or new)")
    train.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    train.add_argument("--n-envs", type=_positive_int, default=None, help="parallel envs")
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    evaluate = commands.add_parser("eval", help="evaluate a policy on an env")
    evaluate.add_argument("--env", required=True, choices=env_ids)
    evaluate.add_argument(
        "--policy", required=True, help="lqg | lqr-state | pd | zero | random | a trained-model DIR"
    )
    evaluate.add_argument("--estimator", choices=estimators, default=None)
    evaluate.add_argument("--episodes", type=_positive_int, default=10)
    evaluate.add_argument(
        "--seed", type=_nonnegative_int, default=1000, help="episode i resets with seed + i"
    )
    evaluate.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also read an old run folder's vecnormalize.pkl (a pickle runs code: only for "
        "folders whose origin you trust)",
    )
    evaluate.add_argument("--json", default=None)
    evaluate.add_argument("--video", default=None, help="record videos into this folder")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="tenseg", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    _add_paper(commands)
    _add_bench(commands)
    _add_agents(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(COMMANDS[args.command](args) or 0)
    except OutputPathError as exc:  # a write that failed after the work: say so, no traceback
        print(f"tenseg {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # bench and train keep their results themselves
        print(f"tenseg {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
