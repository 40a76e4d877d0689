"""``tenseg warmup``: compile every numba kernel now, so that no later run pays for it.

The kernels are ``@njit(cache=True)``: compiled on first use and cached on disk (see
``estimators._numba_cache``). A first use on a new install therefore costs seconds of
compilation (the first ``gym.make(..., estimator="ekf")`` and a step: 31 s of CPU time,
nearly all of them).
:func:`compile_kernels` runs each group once on tiny inputs (every kernel is compiled per
argument *types*, which do not depend on the structure's size), with a progress bar:
the physics (every integrator), the sampled system and its sensors, every built-in
estimator inside an env, the native vector env (also its parallel batch path), and a
3-step bench run of every regime. Afterwards every later process loads them from the
cache in milliseconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

from ..envs.task import PARALLEL_BATCH
from ..physics import TensegrityModel, load_structure, simulate
from ..physics.simulate import INTEGRATORS
from .bench.config import BUILTIN_ESTIMATORS, Cell, Task
from .bench.run import run_task

#: s, a cold `tenseg warmup` (measured 2026-12-21: 147 s of CPU time, 173 s wall; more
#: wall time on a busy machine); quoted by --help and the notice
ABOUT_SECONDS = 150


def _physics() -> None:
    for name in ("x", "prism"):
        model = TensegrityModel(load_structure(name))
        for integrator in INTEGRATORS:
            simulate(model, model.structure.nodes, None, t_final=0.02, dt=0.01,
                     integrator=integrator)  # fmt: skip


def _envs() -> None:
    for estimator in (None, *BUILTIN_ESTIMATORS):
        frame = "world" if estimator is None else "body"
        env = gym.make("TensegGym/X-v0", estimator=estimator, frame=frame)
        env.reset(seed=0)
        for _ in range(2):
            env.step(env.action_space.sample())
        env.close()


def _vector_env() -> None:
    for count in (1, PARALLEL_BATCH):
        envs = gym.make_vec(
            "TensegGym/Prism-v0", num_envs=count, vectorization_mode="vector_entry_point"
        )
        envs.reset(seed=0)
        for _ in range(2):
            envs.step(np.zeros(envs.action_space.shape, dtype=np.float32))
        envs.close()


def _bench() -> None:
    sensors = ("delta12", "cable-lengths", "all-distances")
    for index, (sensor, regime) in enumerate(
        [(s, "near") for s in sensors] + [("all-distances", "large"), ("delta12", "linear")]
    ):
        cell = Cell("x", sensor, regime, 0.005, 3)
        run_task(Task(index, cell, 0, BUILTIN_ESTIMATORS))


#: (description, stage) in order
STAGES: tuple[tuple[str, Callable[[], None]], ...] = (
    ("physics (integrators)", _physics),
    ("envs with each estimator", _envs),
    ("native vector env", _vector_env),
    ("bench (every regime and sensor)", _bench),
)


def compile_kernels(progress: bool = True) -> float:
    """Compile (or load from the cache) every kernel; returns the seconds it took."""
    start = time.perf_counter()
    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=Console(stderr=True),
        disable=not progress,
    )
    with bar:
        job = bar.add_task("compiling", total=len(STAGES))
        for description, stage in STAGES:
            bar.update(job, description=f"compiling: {description}")
            stage()
            bar.advance(job)
    return time.perf_counter() - start


def run(args: argparse.Namespace) -> int:
    """``tenseg warmup`` entry point."""
    quiet = getattr(args, "quiet", False)
    if not quiet:
        print(
            f"compiling every kernel (first run only; about {ABOUT_SECONDS} s when nothing "
            "is cached, about a second when everything is)",
            file=sys.stderr,
        )
    seconds = compile_kernels(progress=not quiet)
    print(f"kernels ready ({seconds:.1f} s)")
    return 0
