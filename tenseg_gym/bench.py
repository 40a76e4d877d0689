"""``tenseg bench``: Monte Carlo benchmark of state estimators on tensegrity structures.

A *cell* (scenario) is one (structure, sensor, regime, measurement-noise level). In each
cell, M seeded runs of T estimator steps are simulated; in every run all selected
estimators watch the *same* noisy truth (common random numbers), so their differences
are not sampling noise of the truth.

Structures and sampling
-----------------------
``x-paper`` (the paper's planar X: soft two-sided springs, 1 kg nodes, vector damping)
is sampled at dt = 0.1 s (its slowest period is ~4.4 s; 200 steps = 20 s as in the
paper's Fig. 2); ``x``, ``prism`` and ``icosahedron`` (stiff bars, prestressed one-sided
cables, axial damping) at dt = 0.02 s. Each sample has 10 RK4 physics substeps. Process
noise: independent random node forces of 0.05 N per axis, held over each substep (the
environments' default); the filters know Q (see ``tenseg_gym.discrete``).

Sensors (``--sensors``), all with white noise of std ``--noise`` (m):

* ``delta12`` -- the paper's delta_12 = r_2 - r_1 (both/all components);
* ``cable-lengths`` -- the length of every cable (x-paper has none: every member);
* ``all-distances`` -- every component of every node-distance vector delta_ij.

Length readings cannot see a rigid rotation; node-distance *vectors* can. So with
``cable-lengths`` the rotation modes (marginally stable: eigenvalue 1) are undetectable.
The steady-state designs (``kalman``, ``luenberger``) are then built with
``tenseg_gym.wrappers.DESIGN_MARGIN`` (gains designed for A shifted by 0.05 1/s), so a
Riccati solution exists; the rotation is simply not corrected, and node-position RMSE
(which sees orientation) suffers for every estimator. Any (cell, estimator) pair whose
design still fails is reported as a row with an ``error`` field and null metrics,
never a crash.

Regimes (``--regimes``)
-----------------------
* ``linear`` -- the plant *is* the discretised linearisation ``x[k+1] = A x + c + w``,
  ``y = C x + d + v``: the paper's continuous A, B, c (eq. 14-16) at the linearisation
  point, ZOH-discretised (``estimators.discretize``; Qd by Van Loan from the node-force
  noise density; w ~ N(0, Qd), v ~ N(0, R)). (The Jacobian of the sampled RK4 step is
  not used: at a non-equilibrium point it is the flow Jacobian along the moving
  trajectory, which for x-paper has |eigenvalue| 1.05 per step.) The point: x-paper's given
  configuration (not an equilibrium, c != 0, as in the paper's Fig. 2), the others'
  prestressed equilibrium. Simulated with numpy. Every filter works on this same
  linear model (EKF/UKF through ``estimators.LinearModel``; ``luenberger`` is the
  paper's continuous Riccati observer on the continuous linearisation at that point,
  ZOH-discretised). Initial perturbation: 3 cm / 3 cm/s per node axis (the paper's
  0.03).
* ``near`` -- nonlinear plant (``tenseg_gym.rollout``: the compiled kernel, random node
  forces) from the stable equilibrium (x-paper: its 0.854 m square from
  ``find_equilibrium``) with small perturbations: 1 cm / 1 cm/s per node axis.
* ``large`` -- the same plant with 8 cm / 8 cm/s per node axis: cables go slack (the
  fraction of steps with at least one slack cable is reported as ``slack_fraction``;
  null for structures without cables), and the free rigid rotation becomes large.

In ``near`` and ``large`` the filters are built at the equilibrium x_eq: ``kalman``
(steady-state gain of the discrete linearisation at x_eq), ``luenberger`` (the paper's
observer at x_eq), ``ekf``/``ukf`` on the full nonlinear sampled model; any other
registered estimator by name (``tenseg_gym.wrappers.build_estimator``).

Initial estimate: the truth starts at x0 = state(r_ref + s_r n_r, s_v n_v) with standard
normal n_r, n_v per node axis; x is linear in (r, v), so x0 ~ N(x_ref, P0) exactly, with
P0 the image of diag(s_r^2, s_v^2). Every estimator starts at x_ref with P0 (kalman keeps
its steady-state covariance; luenberger has none).

Metrics per (cell, estimator), over runs and all steps k = 0..T of the posterior
x[k|k] (after the update with y_k; for luenberger, its estimate at t_k):

* ``rmse`` -- sqrt(mean ||x_hat - x||^2) of the minimal state x = [z, z_dot] (mixed
  units: m and m/s);
* ``rmse_tail`` -- the same over the second half of the run only (k >= T/2): the
  error after the start-up transient;
* ``rmse_position`` -- m, RMS distance between estimated and true node positions
  relative to the centre of mass: sqrt(mean over runs, steps and nodes of
  ||r_hat_i - r_i||^2), both through ``model.position_map``;
* ``anees`` -- the time average over k of ANEES_k = mean over the M (non-diverged)
  runs of NEES_k = e_k^T P_k^-1 e_k; ``anees_band`` = the two-sided 95% band
  ``anees_band(dim_x, M)`` of a single ANEES_k; ``anees_inside_fraction`` = fraction of
  steps k whose ANEES_k lies in the band; ``anees_inside`` = that fraction >= 0.9 (a
  consistent filter has ~0.95; the band of the time average itself would be far
  tighter, since it pools M T dim_x degrees of freedom, and would flag any small
  model mismatch). Null for luenberger (no covariance);
* ``nis`` -- mean over runs and steps of nu^T S^-1 nu (its expectation for a
  consistent filter is ``nis_dof`` = dim_y); null for luenberger;
* ``diverged_fraction`` -- fraction of runs that diverged: a non-finite estimate, an
  exception inside the estimator, or an error norm ||x_hat_k - x_k|| above
  ``DIVERGE_FACTOR`` x (sqrt(trace P0) + max_k ||x_k - x_ref||), i.e. far worse than
  not estimating at all. Diverged runs are excluded from rmse, rmse_position, anees
  and nis (null when every run diverged);
* ``us_per_step`` -- microseconds of wall time in the estimator's ``update`` +
  ``predict`` only (``time.perf_counter``), mean per step.

Seeds and parallelism: run m of a cell draws everything from
``np.random.default_rng([m, crc32(cell key)])``; the key names the structure, sensor,
regime, noise and steps only, so a run does not depend on ``--jobs``, the estimator
selection or the other cells. ``--jobs N`` (default: the CPU count, at most 8) maps
(cell, seed) tasks over a ``ProcessPoolExecutor``; the results equal ``--jobs 1``
except for ``us_per_step`` (and timing is noisier when workers share cores).

Default run (``DEFAULT_SCENARIOS``): x-paper with delta12, cable-lengths and
all-distances; x with delta12, cable-lengths and all-distances; prism with
cable-lengths and all-distances; every regime, the four built-in estimators, noise 5 mm,
M = 10 seeds, T = 200 steps (~2 min on 2 cores). The icosahedron (66 states) is not in
the default run: its UKF (133 sigma points through 10 RK4 substeps) costs ~0.5 s per
step and its EKF ~60 ms with all 198 distance components, which alone would exceed the
10-minute budget;
select it explicitly, e.g. ``tenseg bench --structures icosahedron --estimators
kalman,ekf --seeds 4 --steps 100`` (sensor all-distances; delta12 and cable-lengths
leave it undetectable for the steady-state designs).
``--quick``: x-paper and x with delta12 and all-distances, every regime, M = 4, T = 60
(well under a minute). Explicit ``--structures``/``--sensors`` run their full product.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time
import zlib
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

STRUCTURES = ("x-paper", "x", "prism", "icosahedron")
SENSOR_CHOICES = ("delta12", "cable-lengths", "all-distances")
REGIMES = ("linear", "near", "large")
BUILTIN_ESTIMATORS = ("luenberger", "kalman", "ekf", "ukf")

#: sample time in s per structure (10 RK4 substeps each)
SAMPLE_TIME = {"x-paper": 0.1, "x": 0.02, "prism": 0.02, "icosahedron": 0.02}
SUBSTEPS = 10
PROCESS_FORCE_STD = 0.05  # N per node axis per substep
#: (position std m, velocity std m/s) per node axis of the initial perturbation
PERTURBATION = {"linear": (0.03, 0.03), "near": (0.01, 0.01), "large": (0.08, 0.08)}
DIVERGE_FACTOR = 10.0
ANEES_INSIDE_RULE = 0.9

DEFAULT_SCENARIOS: dict[str, tuple[str, ...]] = {
    "x-paper": ("delta12", "cable-lengths", "all-distances"),
    "x": ("delta12", "cable-lengths", "all-distances"),
    "prism": ("cable-lengths", "all-distances"),
}
#: sensors for a structure selected with --structures but no --sensors (not in the default run)
EXTRA_SCENARIOS: dict[str, tuple[str, ...]] = {"icosahedron": ("all-distances",)}
DEFAULTS = {"seeds": 10, "steps": 200, "noise": [0.005]}
QUICK = {
    "structures": ["x-paper", "x"],
    "sensors": ["delta12", "all-distances"],
    "seeds": 4,
    "steps": 60,
    "noise": [0.005],
}

ROW_FIELDS = (
    "structure",
    "sensor",
    "regime",
    "noise",
    "estimator",
    "rmse",
    "rmse_position",
    "rmse_tail",
    "anees",
    "anees_band",
    "anees_inside",
    "anees_inside_fraction",
    "nis",
    "nis_dof",
    "diverged_fraction",
    "us_per_step",
    "runs",
    "steps",
    "dim_x",
    "slack_fraction",
    "error",
)


# --------------------------------------------------------------------------- cells
@dataclass(frozen=True)
class Cell:
    """One scenario: structure, sensor, regime, measurement noise std (m), steps T."""

    structure: str
    sensor: str
    regime: str
    noise: float
    steps: int

    def key(self) -> str:
        """Stable text key (seeds the runs)."""
        return f"{self.structure}|{self.sensor}|{self.regime}|{self.noise!r}|{self.steps}"

    def label(self) -> str:
        """Short name for plots and files."""
        return f"{self.structure}_{self.sensor}_{self.regime}_{self.noise:g}"


@dataclass(frozen=True)
class Task:
    """Run ``seed`` of ``cell`` with ``estimators``."""

    cell_index: int
    cell: Cell
    seed: int
    estimators: tuple[str, ...]


@dataclass
class RunResult:
    """One estimator on one run; arrays have T+1 entries (NaN after a failure)."""

    error_norm: np.ndarray  # (T+1,) ||x_hat - x||
    sq_error: np.ndarray  # (T+1,) ||x_hat - x||^2
    sq_position: np.ndarray  # (T+1,) mean over nodes of ||r_hat_i - r_i||^2, m^2
    nees: np.ndarray | None  # (T+1,)
    nis: np.ndarray | None  # (T+1,)
    diverged: bool
    seconds: float  # wall time of update + predict
    timed_steps: int


@dataclass
class TaskResult:
    """All estimators on one (cell, seed)."""

    cell_index: int
    seed: int
    runs: dict[str, RunResult] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)  # estimator -> failure message
    slack_fraction: float | None = None
    dim_x: int = 0
    dim_y: int = 0


# ------------------------------------------------------------------- scenario setup
class _LinearPlant:
    """The discrete linearisation seen by ``build_estimator`` as a TensegritySystem would be.

    ``f, F, h, H, Q, R, dt, linearize`` of the discrete LinearSystem (via
    ``estimators.LinearModel``); ``continuous_linearization`` returns the continuous
    linearisation at the same point (for the paper's Luenberger observer).
    """

    def __init__(self, discrete, continuous) -> None:
        from estimators import LinearModel

        self._model = LinearModel(discrete)
        self.system = discrete
        self._continuous = continuous
        self.dim_x, self.dim_u, self.dim_y = discrete.dim_x, discrete.dim_u, discrete.dim_y
        self.dt, self.Q, self.R = discrete.dt, discrete.Q, discrete.R
        self.f, self.F, self.G = self._model.f, self._model.F, self._model.G
        self.h, self.H = self._model.h, self._model.H

    def linearize(self, x=None, u=None):
        return self.system

    def continuous_linearization(self, x=None, u=None):
        return self._continuous


def make_sensor(name: str, noise: float):
    """The sensor called ``name`` (see SENSOR_CHOICES) with noise std ``noise`` (m)."""
    from .sensors import CableLengthSensor, NodeDistanceSensor

    if name == "delta12":
        return NodeDistanceSensor(noise_std=noise)
    if name == "cable-lengths":
        return CableLengthSensor(noise_std=noise)
    if name == "all-distances":
        return NodeDistanceSensor(pairs="all", noise_std=noise)
    raise ValueError(f"unknown sensor {name!r}; choose from {', '.join(SENSOR_CHOICES)}")


@dataclass
class _Setup:
    model: Any
    system: Any  # TensegritySystem
    plant: Any  # what the estimators are built on (system, or _LinearPlant)
    linear: Any | None  # discrete LinearSystem of the linear regime
    r_ref: np.ndarray  # (n, dim) reference / linearisation positions
    x_ref: np.ndarray  # (dim_x,)
    P0: np.ndarray  # (dim_x, dim_x)
    scales: tuple[float, float]
    estimators: dict[str, Any] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)


_SETUPS: dict[Cell, _Setup] = {}


def _setup(cell: Cell) -> _Setup:
    """Model, plant, P0 of a cell (cached per process)."""
    if cell in _SETUPS:
        return _SETUPS[cell]
    from .equilibrium import find_equilibrium
    from .library import load_structure
    from .model import TensegrityModel

    structure = load_structure(cell.structure)
    model = TensegrityModel(structure)
    system = model.discrete_system(
        SAMPLE_TIME[cell.structure],
        make_sensor(cell.sensor, cell.noise),
        substeps=SUBSTEPS,
        process_force_std=PROCESS_FORCE_STD,
    )
    if cell.regime == "linear":
        r_ref = np.array(structure.nodes, dtype=float)
    else:
        r_ref = find_equilibrium(model)
    zeros = np.zeros_like(r_ref)
    x_ref = system.state(r_ref, zeros)
    s_r, s_v = PERTURBATION[cell.regime]
    P0 = system.state_covariance(s_r, s_v)
    linear = plant = None
    if cell.regime == "linear":
        from estimators import discretize

        continuous = system.continuous_linearization(x_ref)
        linear = discretize(continuous, system.dt)  # exact ZOH; Van Loan for Qd
        plant = _LinearPlant(linear, continuous)
    else:
        plant = system
    setup = _Setup(model, system, plant, linear, r_ref, x_ref, P0, (s_r, s_v))
    _SETUPS[cell] = setup
    return setup


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


def _estimator(setup: _Setup, name: str):
    """The estimator ``name`` for a cell (cached), or raise with the build failure."""
    from .wrappers import build_estimator

    if name in setup.errors:
        raise ValueError(setup.errors[name])
    if name not in setup.estimators:
        try:
            setup.estimators[name] = build_estimator(name, setup.plant, setup.x_ref, setup.P0)
        except Exception as exc:  # noqa: BLE001 - any design failure becomes a row error
            setup.errors[name] = _short(exc)
            raise ValueError(setup.errors[name]) from None
    return setup.estimators[name]


# ------------------------------------------------------------------------- one run
def _truth(setup: _Setup, cell: Cell, rng: np.random.Generator):
    """True states x (T+1, dim_x), readings y (T+1, dim_y), positions r (T+1, n, dim)."""
    from .rollout import rollout

    system, model = setup.system, setup.model
    s_r, s_v = setup.scales
    shape = setup.r_ref.shape
    r0 = setup.r_ref + s_r * rng.standard_normal(shape)
    v0 = s_v * rng.standard_normal(shape)
    T = cell.steps
    if setup.linear is None:
        out = rollout(system, r0, v0, T, rng)
        return out.x, out.y, out.r
    lin = setup.linear
    x = np.empty((T + 1, lin.dim_x))
    x[0] = system.state(r0, v0)
    try:
        chol = np.linalg.cholesky(lin.Q)
    except np.linalg.LinAlgError:
        # the symmetric square root: unique, unlike V sqrt(w) (V is not, for equal w)
        w, V = np.linalg.eigh(lin.Q)
        chol = (V * np.sqrt(np.clip(w, 0.0, None))) @ V.T
    for k in range(T):
        x[k + 1] = lin.A @ x[k] + lin.c + chol @ rng.standard_normal(lin.dim_x)
    std = np.sqrt(np.diag(lin.R))
    y = x @ lin.C.T + lin.d + std * rng.standard_normal((T + 1, lin.dim_y))
    n_z = model.n_z
    r = (x[:, :n_z] @ model.position_map.T).reshape(T + 1, -1)
    r = np.array([model.unflatten(row) for row in r])
    return x, y, r


def _slack_fraction(model, r: np.ndarray) -> float | None:
    """Fraction of steps with at least one slack cable; None without one-sided members."""
    if not model.one_sided.any():
        return None
    lengths = np.linalg.norm(r[:, model.pj] - r[:, model.pi], axis=-1)
    slack = (lengths < model.rest_length) & model.one_sided
    return float(slack.any(axis=1).mean())


def _run_estimator(est, setup: _Setup, x: np.ndarray, y: np.ndarray) -> RunResult:
    """Run one estimator over a truth trajectory and score it."""
    from estimators import is_diverged

    T1, n = x.shape
    model = setup.model
    n_z = model.n_z
    est.reset(setup.x_ref, setup.P0)
    estimates = np.full((T1, n), np.nan)
    nees = np.full(T1, np.nan)
    nis = np.full(T1, np.nan)
    has_cov = est.P_post is not None
    u = np.zeros(est.dim_u)
    seconds, timed, failed = 0.0, 0, False
    for k in range(T1):
        try:
            t0 = time.perf_counter()
            est.update(y[k])
            t1 = time.perf_counter()
            xk = np.array(est.x_post, dtype=float)
            P = est.P_post
            res, S = est.y_res, est.S
            if k + 1 < T1:
                t2 = time.perf_counter()
                est.predict(u)
                seconds += (t1 - t0) + (time.perf_counter() - t2)
                timed += 1
        except Exception:  # noqa: BLE001 - a failing estimator is a diverged run
            failed = True
            break
        if not np.all(np.isfinite(xk)):
            failed = True
            break
        estimates[k] = xk
        e = xk - x[k]
        if P is not None:
            nees[k] = _quadratic(e, P)
        if res is not None and S is not None:
            nis[k] = _quadratic(np.asarray(res, float), np.asarray(S, float))
    errors = estimates - x
    sq = np.sum(errors**2, axis=1)
    e_pos = errors[:, :n_z] @ model.position_map.T
    sq_pos = np.sum(e_pos**2, axis=1) / model.n_nodes
    scale = math.sqrt(np.trace(setup.P0)) + float(np.linalg.norm(x - setup.x_ref, axis=1).max())
    diverged = failed or is_diverged(errors, DIVERGE_FACTOR * scale)
    return RunResult(
        error_norm=np.sqrt(sq),
        sq_error=sq,
        sq_position=sq_pos,
        nees=nees if has_cov else None,
        nis=nis if has_cov else None,
        diverged=bool(diverged),
        seconds=seconds,
        timed_steps=timed,
    )


def _quadratic(v: np.ndarray, M: np.ndarray) -> float:
    """v^T M^-1 v, NaN when M is not positive definite."""
    try:
        L = np.linalg.cholesky(0.5 * (M + M.T))
    except np.linalg.LinAlgError:
        return math.nan
    z = np.linalg.solve(L, v)
    return float(z @ z)


def run_task(task: Task) -> TaskResult:
    """Simulate run ``task.seed`` of ``task.cell`` and score every estimator on it."""
    cell = task.cell
    result = TaskResult(task.cell_index, task.seed)
    try:
        setup = _setup(cell)
        rng = np.random.default_rng([task.seed, zlib.crc32(cell.key().encode())])
        x, y, r = _truth(setup, cell, rng)
    except Exception as exc:  # noqa: BLE001 - a broken scenario becomes error rows
        message = f"scenario failed: {_short(exc)}"
        result.errors = {name: message for name in task.estimators}
        return result
    result.slack_fraction = _slack_fraction(setup.model, r)
    result.dim_x, result.dim_y = setup.system.dim_x, setup.system.dim_y
    for name in task.estimators:
        try:
            est = _estimator(setup, name)
        except ValueError as exc:
            result.errors[name] = str(exc)
            continue
        result.runs[name] = _run_estimator(est, setup, x, y)
    return result


# ----------------------------------------------------------------------- aggregate
def _clean(value: Any) -> Any:
    """float/np scalars -> JSON-friendly (NaN/inf -> None)."""
    if value is None:
        return None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    value = float(value)
    return value if math.isfinite(value) else None


def aggregate(cell: Cell, estimator: str, results: Sequence[TaskResult]) -> dict:
    """The row of ``estimator`` in ``cell`` from its M task results (see module docstring)."""
    from estimators import anees_band

    row: dict[str, Any] = {key: None for key in ROW_FIELDS}
    row.update(
        structure=cell.structure,
        sensor=cell.sensor,
        regime=cell.regime,
        noise=cell.noise,
        estimator=estimator,
        runs=len(results),
        steps=cell.steps,
    )
    slack = [r.slack_fraction for r in results if r.slack_fraction is not None]
    row["slack_fraction"] = _clean(np.mean(slack)) if slack else None
    dims = [r.dim_x for r in results if r.dim_x]
    row["dim_x"] = dims[0] if dims else None
    errors = sorted({r.errors[estimator] for r in results if estimator in r.errors})
    runs = [r.runs[estimator] for r in results if estimator in r.runs]
    if errors and not runs:
        row["error"] = errors[0]
        return row
    if errors:
        row["error"] = f"{len(results) - len(runs)} runs failed: {errors[0]}"
    row["diverged_fraction"] = _clean(sum(run.diverged for run in runs) / len(results))
    timed = sum(run.timed_steps for run in runs)
    row["us_per_step"] = _clean(1e6 * sum(run.seconds for run in runs) / max(timed, 1))
    ok = [run for run in runs if not run.diverged]
    if not ok:
        return row
    row["rmse"] = _clean(np.sqrt(np.mean([run.sq_error for run in ok])))
    row["rmse_position"] = _clean(np.sqrt(np.mean([run.sq_position for run in ok])))
    half = cell.steps // 2
    row["rmse_tail"] = _clean(np.sqrt(np.mean([run.sq_error[half:] for run in ok])))
    if ok[0].nees is not None and row["dim_x"]:
        per_step = np.mean([run.nees for run in ok], axis=0)  # ANEES_k, (T+1,)
        low, high = anees_band(row["dim_x"], len(ok))
        finite = np.isfinite(per_step)
        inside = float(np.mean((per_step >= low) & (per_step <= high) & finite))
        row["anees"] = _clean(np.mean(per_step[finite])) if finite.any() else None
        row["anees_band"] = [low, high]
        row["anees_inside_fraction"] = inside
        row["anees_inside"] = bool(inside >= ANEES_INSIDE_RULE)
    if ok[0].nis is not None:
        values = np.concatenate([run.nis for run in ok])
        values = values[np.isfinite(values)]
        row["nis"] = _clean(values.mean()) if values.size else None
        row["nis_dof"] = results[0].dim_y
    return row


# ----------------------------------------------------------------------------- run
@dataclass
class BenchConfig:
    """What to run (see :func:`resolve_config`)."""

    scenarios: list[tuple[str, str]]  # (structure, sensor)
    regimes: list[str]
    estimators: list[str]
    seeds: int
    steps: int
    noise: list[float]
    jobs: int = 1
    preset: str = "default"

    def cells(self) -> list[Cell]:
        return [
            Cell(structure, sensor, regime, float(noise), self.steps)
            for structure, sensor in self.scenarios
            for regime in self.regimes
            for noise in self.noise
        ]

    def to_json(self) -> dict:
        data = asdict(self)
        data["scenarios"] = [list(pair) for pair in self.scenarios]
        cells = self.cells()
        data["budget"] = {
            "cells": len(cells),
            "runs": len(cells) * self.seeds,
            "estimator_steps": len(cells) * self.seeds * self.steps * len(self.estimators),
        }
        data["sample_time_s"] = {s: SAMPLE_TIME[s] for s, _ in self.scenarios}
        data["substeps"] = SUBSTEPS
        data["process_force_std_N"] = PROCESS_FORCE_STD
        data["perturbation_std"] = {
            regime: {"position_m": PERTURBATION[regime][0], "velocity_m_s": PERTURBATION[regime][1]}
            for regime in self.regimes
        }
        data["divergence"] = (
            f"non-finite, estimator exception, or ||e_k|| > {DIVERGE_FACTOR:g} x "
            "(sqrt(trace P0) + max_k ||x_k - x_ref||); diverged runs excluded from metrics"
        )
        data["anees_rule"] = (
            "anees = mean over steps of ANEES_k (mean NEES over non-diverged runs); band = "
            "anees_band(dim_x, M) (95%); inside = fraction of steps with ANEES_k in band >= "
            f"{ANEES_INSIDE_RULE:g}"
        )
        data["seeding"] = "np.random.default_rng([seed, crc32(cell key)]), seeds 0..M-1"
        return data


def resolve_config(args: argparse.Namespace) -> BenchConfig:
    """Merge the preset (default or ``--quick``) with the selection flags."""
    preset = QUICK if getattr(args, "quick", False) else DEFAULTS
    structures = args.structures or preset.get("structures")
    sensors = args.sensors or preset.get("sensors")
    if structures is None and sensors is None:
        scenarios = [(s, sensor) for s, group in DEFAULT_SCENARIOS.items() for sensor in group]
    elif sensors is None:
        scenarios = [
            (s, sensor)
            for s in structures
            for sensor in {**DEFAULT_SCENARIOS, **EXTRA_SCENARIOS}[s]
        ]
    elif structures is None:
        scenarios = [(s, sensor) for s in DEFAULT_SCENARIOS for sensor in sensors]
    else:
        scenarios = [(s, sensor) for s in structures for sensor in sensors]
    noise = args.noise if args.noise else preset["noise"]
    return BenchConfig(
        scenarios=scenarios,
        regimes=list(args.regimes or REGIMES),
        estimators=list(args.estimators or BUILTIN_ESTIMATORS),
        seeds=int(args.seeds or preset["seeds"]),
        steps=int(args.steps or preset["steps"]),
        noise=[float(v) for v in noise],
        jobs=int(getattr(args, "jobs", None) or default_jobs()),
        preset="quick" if getattr(args, "quick", False) else "default",
    )


def _execute(tasks: list[Task], jobs: int, progress: bool) -> list[TaskResult]:
    """Run tasks (in processes when jobs > 1) with a progress bar; input order kept."""
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    console = Console(stderr=True)
    bar = Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        disable=not progress,
        transient=False,
    )
    results: list[TaskResult | None] = [None] * len(tasks)
    with bar:
        job = bar.add_task("tenseg bench", total=len(tasks))
        if jobs <= 1:
            for i, task in enumerate(tasks):
                results[i] = run_task(task)
                bar.advance(job)
        else:
            # expensive (large) structures first, for a better balance at the end
            order = sorted(
                range(len(tasks)), key=lambda i: (-STRUCTURES.index(tasks[i].cell.structure), i)
            )
            with ProcessPoolExecutor(max_workers=min(jobs, len(tasks))) as pool:
                futures = {pool.submit(run_task, tasks[i]): i for i in order}
                for future in as_completed(futures):
                    results[futures[future]] = future.result()
                    bar.advance(job)
    return [r for r in results if r is not None]


def run_bench(config: BenchConfig, progress: bool = True) -> dict:
    """Run the benchmark; returns ``{"config": ..., "rows": [...], "curves": ...}``.

    ``curves[label][estimator]`` is the (M, T+1) array of error norms (for plots;
    not written to JSON).
    """
    cells = config.cells()
    tasks = [
        Task(i, cell, seed, tuple(config.estimators))
        for i, cell in enumerate(cells)
        for seed in range(config.seeds)
    ]
    start = time.perf_counter()
    results = _execute(tasks, config.jobs, progress)
    elapsed = time.perf_counter() - start
    by_cell: dict[int, list[TaskResult]] = {}
    for result in results:
        by_cell.setdefault(result.cell_index, []).append(result)
    rows, curves = [], {}
    for i, cell in enumerate(cells):
        group = sorted(by_cell.get(i, []), key=lambda r: r.seed)
        curves[cell.label()] = {}
        for name in config.estimators:
            rows.append(aggregate(cell, name, group))
            runs = [r.runs[name].error_norm for r in group if name in r.runs]
            if runs:
                curves[cell.label()][name] = (SAMPLE_TIME[cell.structure], np.array(runs))
    data = config.to_json()
    data["elapsed_s"] = round(elapsed, 2)
    return {"config": data, "rows": rows, "curves": curves}


# -------------------------------------------------------------------------- output
def _fmt(value: Any, spec: str = ".3g") -> str:
    if value is None:
        return "-"
    return format(value, spec)


def _note(error: str | None) -> str:
    """A short table note for a row's error (the JSON keeps the full text)."""
    if not error:
        return ""
    prefix = error.split(":")[0] + ": " if error[0].isdigit() else ""
    if "Riccati" in error or "detectable" in error:
        return prefix + "no stabilising Riccati gain (undetectable)"
    return error if len(error) <= 48 else error[:45] + "..."


def render_table(rows: Sequence[dict], config: dict):
    """A rich Table of the rows."""
    from rich.table import Table

    budget = config["budget"]
    title = (
        f"tenseg bench ({config['preset']}): M = {config['seeds']} seeds, T = {config['steps']} "
        f"steps, {budget['cells']} cells, {config.get('elapsed_s', '?')} s"
    )
    table = Table(title=title, show_lines=False)
    for name, justify in [
        ("structure", "left"),
        ("sensor", "left"),
        ("regime", "left"),
        ("noise", "right"),
        ("estimator", "left"),
        ("RMSE x", "right"),
        ("RMSE pos mm", "right"),
        ("RMSE tail", "right"),
        ("ANEES", "right"),
        ("band", "right"),
        ("in", "center"),
        ("NIS/p", "right"),
        ("div", "right"),
        ("slack", "right"),
        ("us/step", "right"),
        ("note", "left"),
    ]:
        table.add_column(name, justify=justify)
    previous = None
    for row in rows:
        scenario = (row["structure"], row["sensor"], row["regime"], row["noise"])
        if previous is not None and scenario[:2] != previous[:2]:
            table.add_section()
        previous = scenario
        band = row["anees_band"]
        inside = row["anees_inside"]
        nis = row["nis"] / row["nis_dof"] if row["nis"] is not None and row["nis_dof"] else None
        pos = row["rmse_position"] * 1e3 if row["rmse_position"] is not None else None
        table.add_row(
            row["structure"],
            row["sensor"],
            row["regime"],
            _fmt(row["noise"], "g"),
            row["estimator"],
            _fmt(row["rmse"], ".4f"),
            _fmt(pos, ".2f"),
            _fmt(row["rmse_tail"], ".4f"),
            _fmt(row["anees"], ".3g"),
            "-" if band is None else f"{band[0]:.2f}-{band[1]:.2f}",
            "-" if inside is None else ("yes" if inside else "no"),
            _fmt(nis, ".3g"),
            _fmt(row["diverged_fraction"], ".2f"),
            _fmt(row["slack_fraction"], ".2f"),
            _fmt(row["us_per_step"], ".0f"),
            _note(row["error"]),
        )
    return table


def write_json(path: Path, data: dict) -> None:
    """``{"config", "rows"}`` as JSON."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"config": data["config"], "rows": data["rows"]}, indent=1))


def write_csv(path: Path, rows: Iterable[dict]) -> None:
    """One line per row; ``anees_band`` as two columns ``anees_band_low/high``."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fields = [f for f in ROW_FIELDS if f != "anees_band"]
    fields.insert(fields.index("anees") + 1, "anees_band_low")
    fields.insert(fields.index("anees_band_low") + 1, "anees_band_high")
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=fields)
        writer.writeheader()
        for row in rows:
            flat = {k: row.get(k) for k in fields if k in row}
            band = row.get("anees_band")
            flat["anees_band_low"] = None if band is None else band[0]
            flat["anees_band_high"] = None if band is None else band[1]
            writer.writerow({k: "" if v is None else v for k, v in flat.items()})


def write_plots(folder: Path, data: dict) -> list[Path]:
    """One PNG per scenario (error norm vs time, mean and 10-90% band) and rmse.png."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    written = []
    estimators = data["config"]["estimators"]
    colours = {name: f"C{i}" for i, name in enumerate(estimators)}
    for label, curves in data["curves"].items():
        if not curves:
            continue
        fig, ax = plt.subplots(figsize=(6.4, 3.8))
        for name, (dt, runs) in curves.items():
            t = dt * np.arange(runs.shape[1])
            with np.errstate(all="ignore"):
                mean = np.nanmean(runs, axis=0)
                low, high = np.nanpercentile(runs, [10, 90], axis=0)
            ax.plot(t, mean, color=colours[name], label=name)
            ax.fill_between(t, low, high, color=colours[name], alpha=0.2, linewidth=0)
        ax.set_yscale("log")
        ax.set_xlabel("t, s")
        ax.set_ylabel("state estimation error norm")
        ax.set_title(label.replace("_", "  "))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        path = folder / f"error_{label}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    rows = data["rows"]
    scenarios = []
    for row in rows:
        key = f"{row['structure']}\n{row['sensor']}\n{row['regime']}"
        if len(data["config"]["noise"]) > 1:
            key += f"\n{row['noise']:g}"
        if key not in scenarios:
            scenarios.append(key)
    fig, ax = plt.subplots(figsize=(max(6.0, 0.55 * len(scenarios) * len(estimators) / 2), 4.2))
    width = 0.8 / max(len(estimators), 1)
    index = {key: i for i, key in enumerate(scenarios)}
    for j, name in enumerate(estimators):
        xs, hs = [], []
        for row in rows:
            if row["estimator"] != name or row["rmse_position"] is None:
                continue
            key = f"{row['structure']}\n{row['sensor']}\n{row['regime']}"
            if len(data["config"]["noise"]) > 1:
                key += f"\n{row['noise']:g}"
            xs.append(index[key] + (j - (len(estimators) - 1) / 2) * width)
            hs.append(row["rmse_position"] * 1e3)
        ax.bar(xs, hs, width=width, color=colours[name], label=name)
    ax.set_xticks(range(len(scenarios)), scenarios, fontsize=6)
    ax.set_yscale("log")
    ax.set_ylabel("node position RMSE, mm")
    ax.set_title("Estimator comparison (missing bar: not designable or all runs diverged)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = folder / "rmse.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)
    return written


def _command(args: argparse.Namespace) -> str:
    """The ``tenseg bench`` command line that reproduces ``args``."""
    parts = ["tenseg", "bench"]
    if getattr(args, "quick", False):
        parts.append("--quick")
    for flag in ("structures", "sensors", "regimes", "estimators"):
        value = getattr(args, flag, None)
        if value:
            parts += [f"--{flag}", ",".join(value)]
    for flag in ("seeds", "steps"):
        value = getattr(args, flag, None)
        if value:
            parts += [f"--{flag}", str(value)]
    if getattr(args, "noise", None):
        parts += ["--noise", *(f"{v:g}" for v in args.noise)]
    for flag in ("json", "csv", "plot"):
        value = getattr(args, flag, None)
        if value:
            parts += [f"--{flag}", str(value)]
    return " ".join(parts)


def default_jobs() -> int:
    """Worker processes when ``--jobs`` is not given: the CPU count, at most 8."""
    return max(1, min(8, os.cpu_count() or 1))


def run(args: argparse.Namespace) -> int:
    """``tenseg bench``: resolve the flags, run, print the table, write the outputs."""
    if args.noise is not None and not all(math.isfinite(v) and v > 0 for v in args.noise):
        print(
            f"tenseg bench: error: --noise levels must be finite numbers > 0, got {args.noise}",
            file=sys.stderr,
        )
        return 2
    config = resolve_config(args)
    data = run_bench(config, progress=not getattr(args, "no_progress", False))
    data["config"]["command"] = _command(args)
    data["config"]["cpus"] = os.cpu_count()
    from rich.console import Console

    console = Console()
    if not console.is_terminal:
        console = Console(width=200)
    console.print(render_table(data["rows"], data["config"]))
    if args.json:
        write_json(Path(args.json), data)
        print(f"wrote {args.json}")
    if args.csv:
        write_csv(Path(args.csv), data["rows"])
        print(f"wrote {args.csv}")
    if args.plot:
        paths = write_plots(Path(args.plot), data)
        print(f"wrote {len(paths)} plots to {args.plot}")
    return 0
