"""The ``tenseg`` command: ``tenseg paper | bench | train | eval | export | warmup``.

Each sub-command is a thin layer over a library function: ``paper``, ``bench`` and
``warmup`` from :mod:`tenseg_gym.studies`, ``train`` and ``eval`` from the ``agents``
package (this CLI is the one place where ``tenseg_gym`` reaches up to it;
stable-baselines3 and torch load only when a command needs them). Bad arguments exit
with status 2 and a one-line message that lists the valid choices. Every ``--help``
lists each flag's choices and default, in plain text.
"""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Callable, Sequence

from agents.evaluate import run as run_eval
from agents.train import run as run_train
from estimators import available_estimators

from .envs.registration import ENV_IDS, ROLL_ENV_IDS
from .outputs import OutputPathError, check_output_file, write_text
from .physics import StructureError, library_names, load_structure
from .physics.export import to_mjcf, to_ntrt_yaml, to_yaml
from .sensing.sensors import SENSOR_NAMES
from .studies import bench, paper, warmup
from .studies.backends import BACKENDS
from .studies.bench.config import (
    BUILTIN_ESTIMATORS,
    DEFAULTS,
    GROUND_REGIMES,
    QUICK,
    REGIME_CHOICES,
    REGIMES,
    SENSOR_CHOICES,
    STRUCTURES,
    SUPERBALL,
)

DESCRIPTION = (
    "tenseg-gym: tensegrity simulation, state estimators and Gymnasium envs. "
    "Sub-commands: paper (the paper's Section VI), bench (estimator benchmark), train "
    "(stable-baselines3 agent), eval (a policy on an env), export (a structure as MJCF, "
    "NTRT or YAML), warmup (compile the kernels now). `tenseg COMMAND --help` lists "
    "each command's flags, choices and defaults."
)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Plain-text help that ends every flag's line with its default, as
    ``argparse.ArgumentDefaultsHelpFormatter`` does, but only for a real default (not
    None or False) and not when the help already says it."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        if (
            "%(default)" in text
            or "(default" in text
            or default is None
            or default is False
            or default is argparse.SUPPRESS
            or not action.option_strings
        ):
            return text
        return f"{text} (default: %(default)s)"

    def _split_lines(self, text: str, width: int) -> list[str]:
        # wrap at spaces only: a choice such as "quotient-ekf+anchors" stays whole
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)


#: ``tenseg export --format`` -> the writer
EXPORTERS = {"mjcf": to_mjcf, "ntrt": to_ntrt_yaml, "yaml": to_yaml}


def run_export(args: argparse.Namespace) -> int:
    """``tenseg export``: the output path is checked first, then the file written atomically."""
    try:
        out = check_output_file(args.out, "-o/--out")
    except OutputPathError as exc:
        print(f"tenseg export: error: {exc}", file=sys.stderr)
        return 2
    try:
        structure = load_structure(args.structure, scale=args.scale)
        text = EXPORTERS[args.format](structure)
    except StructureError as exc:
        print(f"tenseg export: error: {exc}", file=sys.stderr)
        return 2
    write_text(out, text)
    print(
        f"wrote {out} ({args.format}: {structure.name}, {structure.n_nodes} nodes, "
        f"{structure.n_members} members)"
    )
    return 0


#: sub-command -> its ``run(args) -> int``
COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "paper": paper.run,
    "bench": bench.run,
    "train": run_train,
    "eval": run_eval,
    "export": run_export,
    "warmup": warmup.run,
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

    parse.choices = tuple(choices)  # type: ignore[attr-defined]  (for help and its test)
    return parse


def _command(commands, name: str, summary: str, description: str) -> argparse.ArgumentParser:
    return commands.add_parser(
        name,
        help=summary,
        description=textwrap.fill(description, 88),
        formatter_class=HelpFormatter,
    )


def _add_paper(commands) -> None:
    paper = _command(
        commands,
        "paper",
        "reproduce the paper's Section VI (Fig. 2)",
        "Reproduce Section VI of 'State Observer for Tensegrity Structures': the planar X, "
        "the observer's error norm |e(t)| (Fig. 2) and the eigenvalues of A - L C.",
    )
    paper.add_argument("--out", default="out/paper", help="output folder")
    paper.add_argument("--json", default=None, help="JSON file (default: OUT/paper.json)")
    paper.add_argument("--t-final", type=_positive_float, default=20.0, help="horizon, s")
    paper.add_argument("--dt", type=_positive_float, default=0.01, help="output step, s")
    paper.add_argument(
        "--basis",
        choices=["canonical", "orth"],
        default="canonical",
        help="basis N of col(D): canonical (Loewdin, the same on every machine) or orth "
        "(the paper's orth(D), which changes with the BLAS kernel)",
    )


def _list_help(text: str, choices: Sequence[str], default: str) -> str:
    return f"{text}, comma-separated, from: {', '.join(choices)} (default: {default})"


def _add_bench(commands) -> None:
    default_structures = ", ".join(f"{s}" for s in ("x-paper", "x", "prism"))
    bench = _command(
        commands,
        "bench",
        "compare state estimators over scenarios",
        "Monte Carlo benchmark of state estimators on tensegrity structures: per "
        "scenario (structure, sensor, regime, noise), M seeded runs of T steps, every "
        "estimator on the same truth. Prints a table that fits 100 columns (--wide: all "
        "columns); --json and --csv hold every metric.",
    )
    bench.add_argument(
        "--quick",
        action="store_true",
        help=f"small preset: {', '.join(QUICK['structures'])} with "
        f"{', '.join(QUICK['sensors'])}, M = {QUICK['seeds']}, T = {QUICK['steps']} "
        "(under a minute on 2 cores)",
    )
    bench.add_argument(
        "--superball",
        action="store_true",
        help="the SUPERball preset (Caluwaerts et al., ICRA 2016): superball on the ground "
        f"with {', '.join(SUPERBALL['sensors'])} (cable lengths, an IMU per bar, UWB "
        f"ranges to 4 base stations), regime {', '.join(SUPERBALL['regimes'])}, "
        f"{', '.join(SUPERBALL['estimators'])}, M = {SUPERBALL['seeds']}, "
        f"T = {SUPERBALL['steps']}; position RMSE in world coordinates",
    )
    bench.add_argument(
        "--structures",
        type=_choice_list(STRUCTURES, "structure"),
        help=_list_help(
            "structures",
            STRUCTURES,
            f"{default_structures}; --quick: {', '.join(QUICK['structures'])}",
        ),
    )
    bench.add_argument(
        "--sensors",
        type=_choice_list(SENSOR_CHOICES, "sensor"),
        help=_list_help(
            "sensors ("
            + "; ".join(f"{name}: {SENSOR_NAMES[name]}" for name in SENSOR_CHOICES)
            + ")",
            SENSOR_CHOICES,
            "the sensors of each structure's default scenarios",
        ),
    )
    bench.add_argument(
        "--regimes",
        type=_choice_list(REGIME_CHOICES, "regime"),
        help=_list_help(
            "regimes",
            REGIME_CHOICES,
            f"{', '.join(REGIMES)} (free structures), {', '.join(GROUND_REGIMES)} (on the ground)",
        ),
    )
    bench.add_argument(
        "--estimators",
        type=_choice_list(available_estimators(), "estimator"),
        help=_list_help("estimators", available_estimators(), ", ".join(BUILTIN_ESTIMATORS)),
    )
    bench.add_argument(
        "--seeds",
        type=_positive_int,
        help=f"Monte Carlo runs per cell, M (default: {DEFAULTS['seeds']}; --quick: "
        f"{QUICK['seeds']})",
    )
    bench.add_argument(
        "--steps",
        type=_positive_int,
        help=f"estimator steps per run, T (default: {DEFAULTS['steps']}; --quick: "
        f"{QUICK['steps']})",
    )
    bench.add_argument(
        "--noise",
        type=float,
        nargs="+",
        help="measurement noise std levels, m (default: "
        + " ".join(f"{v:g}" for v in DEFAULTS["noise"])
        + ")",
    )
    bench.add_argument(
        "--jobs",
        type=_positive_int,
        default=None,
        help="worker processes; results do not depend on it (default: the CPU count, at most 8)",
    )
    bench.add_argument(
        "--backend",
        choices=BACKENDS,
        default="local",
        help="where the runs go: local (--jobs processes) or ray (Ray tasks; "
        'needs pip install -e ".[ray]"; results do not depend on it)',
    )
    bench.add_argument(
        "--address",
        default=None,
        help="with --backend ray: the cluster to join (auto: the one started by "
        "`ray start --head` on this machine; none given: start a local Ray instance)",
    )
    bench.add_argument(
        "--smooth",
        action="store_true",
        help="also score the fixed-interval RTS smoother of the EKF and UKF (adds the "
        "smoothed position RMSE beside the filter's)",
    )
    bench.add_argument(
        "--wide", action="store_true", help="print every column (about 190 characters wide)"
    )
    bench.add_argument("--json", default=None, help="write every metric as JSON to this file")
    bench.add_argument("--csv", default=None, help="write every metric as CSV to this file")
    bench.add_argument("--plot", default=None, help="write PNG plots to this folder")


def _add_agents(commands) -> None:
    env_ids = [*ENV_IDS, *ROLL_ENV_IDS]
    estimators = available_estimators()
    train = _command(
        commands,
        "train",
        "train a stable-baselines3 agent",
        "Train PPO or SAC on a tenseg-gym env. Settings not given on the command line come "
        "from the env's entry in agents/hyperparams/ALGO.yaml (RL Zoo's format, the file "
        "`python -m rl_zoo3.train -conf` reads): n_timesteps, n_envs, env_kwargs (the "
        "observation: the EKF's estimate in the body frame) and the algorithm's "
        "arguments. Writes model.zip, config.json, normalization.json and monitor logs.",
    )
    train.add_argument("--env", required=True, choices=env_ids, help="environment ID")
    train.add_argument(
        "--algo", choices=["ppo", "sac"], default="ppo", help="stable-baselines3 algorithm"
    )
    train.add_argument(
        "--estimator",
        choices=[*estimators, "none"],
        default=None,
        help="observe this estimator's state estimate; none: no estimator (default: the "
        "hyperparameter file's env_kwargs, ekf)",
    )
    train.add_argument(
        "--observation",
        choices=["measurement", "state"],
        default=None,
        help="what the env gives: measurement (sensor readings, or the estimate under "
        "--estimator) or state (the true state) (default: the file's env_kwargs when no "
        "observation flag is given, else measurement)",
    )
    train.add_argument(
        "--frame",
        choices=["world", "body", "goal"],
        default=None,
        help="frame of a state observation or estimate (goal: locomotion envs, below the "
        "centre of mass with x along the goal; default: the file's env_kwargs, else body "
        "for a state or an estimate (goal on the locomotion envs) and world for readings)",
    )
    train.add_argument(
        "--steps",
        type=_positive_int,
        default=None,
        help="agent steps to train (decisions; env steps with an action hold in the "
        "file's env_wrapper: steps x hold) (default: the file's n_timesteps)",
    )
    train.add_argument("--seed", type=_nonnegative_int, default=0, help="random seed")
    train.add_argument("--out", required=True, help="output folder (must be empty or new)")
    train.add_argument("--overwrite", action="store_true", help="replace an earlier run in --out")
    train.add_argument(
        "--n-envs",
        type=_positive_int,
        default=None,
        help="parallel envs (default: the file's n_envs)",
    )
    train.add_argument(
        "--vectorization",
        choices=("native", "sync"),
        default="native",
        help="native: all copies in the env's native vector env, one compiled call; "
        "sync: one Python env per copy (SB3 DummyVecEnv)",
    )
    train.add_argument("--no-progress", action="store_true", help="hide the progress bar")

    evaluate = _command(
        commands,
        "eval",
        "evaluate a policy on an env",
        "Mean and spread of the return and the final shape error of a policy over "
        "seeded episodes. POLICY: a scripted controller or a run folder of `tenseg "
        "train` or of RL Zoo (logs/ppo/TensegGym-X-v0_1), read without running code "
        "from it.",
    )
    evaluate.add_argument("--env", required=True, choices=env_ids, help="environment ID")
    evaluate.add_argument(
        "--policy",
        required=True,
        help="lqg (LQR on the EKF estimate) | lqr-state | pd | zero | random | roll (the "
        "scripted gait, roll envs) | a `tenseg train --out` folder | an RL Zoo run folder",
    )
    evaluate.add_argument(
        "--estimator",
        choices=estimators,
        default=None,
        help="estimator to observe through (default: the policy's own: ekf for lqg and "
        "pd, the run's for a trained model, none otherwise)",
    )
    evaluate.add_argument("--episodes", type=_positive_int, default=10, help="episodes")
    evaluate.add_argument(
        "--seed", type=_nonnegative_int, default=1000, help="episode i resets with seed + i"
    )
    evaluate.add_argument(
        "--trust-pickle",
        action="store_true",
        help="also read a pickled vecnormalize.pkl (an RL Zoo run, or a tenseg-gym 0.1 "
        "folder); a pickle runs code: only for folders whose origin you trust",
    )
    evaluate.add_argument("--json", default=None, help="write the results as JSON to this file")
    evaluate.add_argument("--video", default=None, help="record videos into this folder")


def _add_export(commands) -> None:
    export = _command(
        commands,
        "export",
        "write a structure as MuJoCo MJCF, an NTRT structure file or this project's YAML",
        "Write a structure (a library name or a structure file, this project's YAML or an "
        "NTRT file) as MuJoCo MJCF, an NTRT structure file or this project's YAML. The "
        "output path is checked before anything is read; the file is written atomically.",
    )
    export.add_argument(
        "structure",
        help=f"a library name ({', '.join(library_names())}) or a structure file "
        "(this project's YAML or an NTRT file, detected)",
    )
    export.add_argument(
        "--format", required=True, choices=sorted(EXPORTERS), help="output format (required)"
    )
    export.add_argument("-o", "--out", required=True, help="output file (written atomically)")
    export.add_argument(
        "--scale",
        type=_positive_float,
        default=1.0,
        help="NTRT input files only: metres per file length unit",
    )


def _add_warmup(commands) -> None:
    command = _command(
        commands,
        "warmup",
        "compile the numba kernels now (first run only)",
        "Compile every numba kernel the envs, estimators and bench use, and cache them on "
        "disk, so that no later command pays the compilation (about "
        f"{warmup.ABOUT_SECONDS} s of CPU time, once per install).",
    )
    command.add_argument("--quiet", action="store_true", help="no progress output")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tenseg", description=textwrap.fill(DESCRIPTION, 88), formatter_class=HelpFormatter
    )
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    _add_paper(commands)
    _add_bench(commands)
    _add_agents(commands)
    _add_export(commands)
    _add_warmup(commands)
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
