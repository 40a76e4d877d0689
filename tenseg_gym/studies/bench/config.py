"""``tenseg bench`` configuration: scenarios, presets and the spec of every metric.

Monte Carlo benchmark of state estimators on tensegrity structures.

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
* ``all-distances`` -- every component of every node-distance vector delta_ij;
* ``imu`` -- cable lengths (std ``--noise``) plus a gyroscope (0.01 rad/s) and an
  accelerometer (0.05 m/s^2) on every bar, in the bar's frame
  (``tenseg_gym.sensing.inertial``);
* ``imu+uwb`` -- imu plus ranges from every node to 4 fixed anchors (2 cm): the pose
  becomes observable (the state then holds the centre of mass);
* ``imu+contact`` -- imu plus the end caps' contact switches as contact-aided
  pseudo-measurements (``tenseg_gym.sensing.contact``; on the ground only).

On the ground (``superball``, ``prism-robot``: gravity 9.81 m/s^2, ``tenseg_gym.Ground()``,
the state holds the centre of mass) the regimes are ``near`` (resting on the lowest face,
1 cm / 1 cm/s perturbations, lifted so that no node starts deeper than at rest) and
``rolling`` (5 mm / 1 cm/s, driven by the open-loop ``ROLLING_COMMAND``, which the
estimators know); not in the default run. ``--superball`` runs the setting of
Caluwaerts et al. (ICRA 2016): superball with imu+uwb, rolling, UKF and EKF, reporting
``rmse_world_position_mm``.

Length readings cannot see a rigid rotation; node-distance *vectors* can. So with
``cable-lengths`` the rotation modes (marginally stable: eigenvalue 1) are undetectable.
The steady-state designs (``kalman``, ``luenberger``) are then built with
``tenseg_gym.sensing.DESIGN_MARGIN`` (gains designed for A shifted by 0.05 1/s), so a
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
registered estimator by name (``tenseg_gym.sensing.build_estimator``).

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
* ``rmse_position_mm`` -- mm, RMS distance between estimated and true node positions
  relative to the centre of mass: sqrt(mean over runs, steps and nodes of
  ||r_hat_i - r_i||^2), both through ``model.position_map``;
* ``rmse_world_position_mm`` -- mm, the same in world coordinates (the centre of mass
  included: the error of a robot's position estimate), where the state holds the centre
  of mass (sensors that see it, the robots on the ground); null otherwise;
* ``rmse_shape`` -- the error of the rigid-motion-invariant shape
  (``tenseg_gym.sensing.shape_map``: every node-pair distance d_ij, m, and its rate,
  m/s): sqrt(mean over runs, steps and node pairs of (d_hat - d)^2 + (d_dot_hat -
  d_dot)^2), mixed units like ``rmse``. In ``linear`` the shape is linearised at the
  linearisation point, as the plant is: ds/dx(x_ref) (x_hat - x);
* ``rmse_bound``, ``rmse_position_bound_mm``, ``rmse_shape_bound`` -- the posterior
  Cramér-Rao bound (``estimators.pcrb``) of the same three quantities, same units:
  sqrt(mean over the same runs and steps of trace B_k), with B_k the covariance-form
  PCRB after the reading y_k along each run's own truth (the plant's Jacobians at the
  true states, the filters' Q, R and P0; node positions and shape through their
  Jacobians, to first order). Exact in ``linear`` (it is the time-varying Kalman
  covariance there); a first-order bound in ``near`` and ``large`` (the truth's node
  forces are the filters' additive Q only to first order). Null where it is infinite:
  a quantity that sees a direction no reading informs and the dynamics do not forget
  (``unobservable_dim`` > 0). With cable lengths that is the rigid rotation (found by
  the linear plant's own test in ``linear``; given as ``rotation_directions`` in
  ``near``/``large``, where a rotation-blind sensor is detected from H at x_ref): the
  state and node positions relative to the centre of mass see the orientation, so their
  bounds are null; the shape does not, so ``rmse_shape_bound`` stays finite;
* ``efficiency``, ``efficiency_position``, ``efficiency_shape`` -- bound / error of the
  same quantity (``rmse_bound / rmse`` etc.): 1 = at the limit, below 1 = that far from
  it. Above 1 only by Monte Carlo chance, or in ``near``/``large`` where the bound is a
  first-order one; ``efficiency_se`` (``_position_se``, ``_shape_se``) -- its Monte
  Carlo standard error from the spread over the M runs of each run's mean square bound
  b_m and error s_m (delta method: var(log efficiency) = var(b_m / mean b - s_m / mean s)
  / 4M; the per-run errors are heavy-tailed, so with M = 10 this is itself rough);
  ``unobservable_dim`` -- the dimension of those directions (0: observable);
* ``anees`` -- the time average over k of ANEES_k = mean over the M (non-diverged)
  runs of NEES_k = e_k^T P_k^-1 e_k; ``anees_band`` = the two-sided 95% band
  ``anees_band(dim_x, M)`` of a single ANEES_k; ``anees_inside_fraction`` = fraction of
  steps k whose ANEES_k lies in the band; ``anees_inside`` = that fraction >= 0.9 (a
  consistent filter has ~0.95; the band of the time average itself would be far
  tighter, since it pools M T dim_x degrees of freedom, and would flag any small
  model mismatch). Null for luenberger (no covariance);
* ``anees_sense`` -- in which sense the ANEES is meaningful for the sensor: ``both``
  (world and shape) when it sees every rigid motion the state holds, ``shape`` when it
  does not (``unobservable_motions`` names them, from
  ``TensegritySystem.unobservable_directions`` at x_ref, e.g. "rotation z"); ``tenseg
  bench`` prints them per scenario;
* ``shape_anees``, ``shape_anees_band``, ``shape_anees_inside_fraction``, ``shape_dof``
  -- the same for the shape NEES (``tenseg_gym.sensing.shape_nees``: every node-pair
  distance and its rate, covariance ds/dx P ds/dx^T, dof its rank; in ``linear`` the
  shape map linearised at x_ref): the rigid-motion-invariant consistency, meaningful
  whatever the sensor sees. The quotient EKF (``quotient-ekf``) estimates in the body
  frame: only its shape ANEES means something when the rotation is unobservable;
* ``rmse_smoothed``, ``rmse_shape_smoothed`` -- with ``--smooth``: the rmse and
  rmse_shape of the fixed-interval RTS smoother (``estimators.smooth``) over the same
  runs, for the EKF and UKF (null for the others);
* ``nis`` -- mean over runs and steps of nu^T S^-1 nu (its expectation for a
  consistent filter is ``nis_dof`` = dim_y); null for luenberger;
* ``diverged_fraction`` -- fraction of runs that diverged: a non-finite estimate, an
  exception inside the estimator, or an error norm ||x_hat_k - x_k|| above
  ``DIVERGE_FACTOR`` x (sqrt(trace P0) + max_k ||x_k - x_ref||), i.e. far worse than
  not estimating at all. Diverged runs are excluded from rmse, rmse_position_mm, anees
  and nis (null when every run diverged);
* ``us_per_step`` -- microseconds of wall time in the estimator's ``update`` +
  ``predict`` only (``time.perf_counter``), mean per step; never compile time: the
  kernels are compiled (or loaded from numba's cache) before the runs start
  (``run.compile_kernels``), and every run begins with one untimed step.

Seeds and parallelism: run m of a cell draws everything from
``np.random.default_rng([m, crc32(cell key)])``; the key names the structure, sensor,
regime, noise and steps only, so a run does not depend on ``--jobs``, the estimator
selection or the other cells. ``--jobs N`` (default: the CPU count, at most 8) maps
(cell, seed) tasks over a process pool; ``--backend ray [--address ADDR]`` runs each
(cell, seed) as a Ray task instead (a local Ray instance, or the cluster at ADDR;
``--jobs`` is then unused: the cluster's CPUs set the parallelism). The results equal
``--jobs 1`` on every backend except for ``us_per_step`` (and timing is noisier when
workers share cores).

Default run (``DEFAULT_SCENARIOS``): x-paper with delta12, cable-lengths and
all-distances; x with delta12, cable-lengths and all-distances; prism with
cable-lengths and all-distances; every regime, the four built-in estimators, noise 5 mm,
M = 10 seeds, T = 200 steps (about 75 s on 2 cores). The icosahedron (66 states) is not in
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
import os
from dataclasses import asdict, dataclass

#: robots on the ground (gravity 9.81 m/s^2 down, ``tenseg_gym.Ground()``): SUPERball and
#: the 3-bar prism robot of the locomotion envs
GROUND_STRUCTURES = ("superball", "prism-robot")
STRUCTURES = ("x-paper", "x", "prism", "icosahedron", *GROUND_STRUCTURES)
#: the sensors a bench scenario can use (names from :data:`tenseg_gym.sensing.SENSOR_NAMES`;
#: ``imu+contact`` on the ground only)
SENSOR_CHOICES = ("delta12", "cable-lengths", "all-distances", "imu", "imu+uwb", "imu+contact")
#: the regimes of the free structures
REGIMES = ("linear", "near", "large")
#: the regimes of the robots on the ground: at rest, and driven by ``ROLLING_COMMAND``
GROUND_REGIMES = ("near", "rolling")
#: every regime ``--regimes`` accepts; a cell is run only where its regime applies
REGIME_CHOICES = ("linear", "near", "large", "rolling")
#: the open-loop command of the ``rolling`` regime (``run.rolling_command``): every
#: actuated cable contracts by up to ``amplitude`` of its rest length, 0.5 (1 - cos) in
#: a wave that travels round the cables once per ``period_s``, faded in over ``ramp_s``
ROLLING_COMMAND = {"amplitude": 0.5, "period_s": 1.0, "ramp_s": 0.5}
BUILTIN_ESTIMATORS = ("luenberger", "kalman", "ekf", "ukf")
#: estimators whose stored moments the RTS smoother (``--smooth``) can use
SMOOTHABLE = ("ekf", "ukf")

#: sample time in s per structure (10 RK4 substeps each)
SAMPLE_TIME = {
    "x-paper": 0.1, "x": 0.02, "prism": 0.02, "icosahedron": 0.02,
    "superball": 0.02, "prism-robot": 0.02,
}  # fmt: skip
SUBSTEPS = 10
PROCESS_FORCE_STD = 0.05  # N per node axis per substep
#: (position std m, velocity std m/s) per node axis of the initial perturbation
PERTURBATION = {
    "linear": (0.03, 0.03), "near": (0.01, 0.01), "large": (0.08, 0.08),
    "rolling": (0.005, 0.01),
}  # fmt: skip
DIVERGE_FACTOR = 10.0
ANEES_INSIDE_RULE = 0.9

DEFAULT_SCENARIOS: dict[str, tuple[str, ...]] = {
    "x-paper": ("delta12", "cable-lengths", "all-distances"),
    "x": ("delta12", "cable-lengths", "all-distances"),
    "prism": ("cable-lengths", "all-distances"),
}
#: sensors for a structure selected with --structures but no --sensors (not in the default run)
EXTRA_SCENARIOS: dict[str, tuple[str, ...]] = {
    "icosahedron": ("all-distances",),
    "superball": ("imu", "imu+uwb", "imu+contact"),
    "prism-robot": ("imu", "imu+uwb", "imu+contact"),
}
#: ``--superball``: the setting of Caluwaerts et al., "State Estimation for Tensegrity
#: Robots" (ICRA 2016): SUPERball (6 bars) on the ground, an IMU on each bar, UWB ranges
#: to fixed base stations and the cable lengths, a UKF, while the robot moves under the
#: rolling command; position RMSE in world coordinates
SUPERBALL = {
    "structures": ["superball"],
    "sensors": ["imu+uwb"],
    "regimes": ["rolling"],
    "estimators": ["ukf", "ekf"],
    "seeds": 4,
    "steps": 100,
    "noise": [0.005],
}
DEFAULTS = {"seeds": 10, "steps": 200, "noise": [0.005]}
QUICK = {
    "structures": ["x-paper", "x"],
    "sensors": ["delta12", "all-distances"],
    "seeds": 4,
    "steps": 60,
    "noise": [0.005],
}
#: the selection flags: a preset is reported by name only when none of them is given
SELECTION_FLAGS = ("structures", "sensors", "regimes", "estimators", "seeds", "steps", "noise")

#: a row's fields (JSON and CSV; the table shows the same units): a field with a unit
#: names it (``_m``, ``_mm``, ``us_``); ``rmse``, ``rmse_tail``, ``rmse_shape``, their
#: bounds and ``rmse_smoothed``, ``rmse_shape_smoothed`` mix m and m/s (state
#: x = [z, z_dot]); fractions are in [0, 1]
ROW_FIELDS = (
    "structure",
    "sensor",
    "regime",
    "noise_m",
    "estimator",
    "rmse",
    "rmse_position_mm",
    "rmse_world_position_mm",
    "rmse_tail",
    "rmse_shape",
    "rmse_bound",
    "rmse_position_bound_mm",
    "rmse_shape_bound",
    "efficiency",
    "efficiency_position",
    "efficiency_shape",
    "efficiency_se",
    "efficiency_position_se",
    "efficiency_shape_se",
    "unobservable_dim",
    "anees",
    "anees_band",
    "anees_inside",
    "anees_inside_fraction",
    "anees_sense",
    "shape_anees",
    "shape_anees_band",
    "shape_anees_inside_fraction",
    "shape_dof",
    "unobservable_motions",
    "rmse_smoothed",
    "rmse_shape_smoothed",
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
    smooth: bool = False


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
    #: "default" / "quick" (unchanged), "quick, modified" or "custom" (see preset_name)
    preset: str = "default"
    smooth: bool = False
    backend: str = "local"  # where the runs go (``..backends``): "local" or "ray"
    address: str | None = None  # the Ray cluster (None: a local Ray instance)

    def cells(self) -> list[Cell]:
        """The cells: every scenario in each selected regime that applies to it
        (:func:`regimes_for`) and each noise level."""
        return [
            Cell(structure, sensor, regime, float(noise), self.steps)
            for structure, sensor in self.scenarios
            for regime in self.regimes
            if regime in regimes_for(structure)
            for noise in self.noise
        ]

    def to_json(self) -> dict:
        data = asdict(self)
        data["noise_m"] = data.pop("noise")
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
        data["bound"] = (
            "estimators.pcrb: covariance-form PCRB along each run's truth, mean over the "
            "runs of the rmse; efficiency = bound / rmse; null where unobservable"
        )
        return data


def regimes_for(structure: str) -> tuple[str, ...]:
    """The regimes a structure runs in: ``GROUND_REGIMES`` on the ground, else
    ``REGIMES``."""
    return GROUND_REGIMES if structure in GROUND_STRUCTURES else REGIMES


def resolve_config(args: argparse.Namespace) -> BenchConfig:
    """Merge the preset (default, ``--quick`` or ``--superball``) with the selection
    flags."""
    preset = DEFAULTS
    if getattr(args, "quick", False):
        preset = QUICK
    elif getattr(args, "superball", False):
        preset = SUPERBALL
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
        regimes=list(args.regimes or preset.get("regimes") or REGIME_CHOICES),
        estimators=list(args.estimators or preset.get("estimators") or BUILTIN_ESTIMATORS),
        seeds=int(args.seeds or preset["seeds"]),
        steps=int(args.steps or preset["steps"]),
        noise=[float(v) for v in noise],
        jobs=int(getattr(args, "jobs", None) or default_jobs()),
        preset=preset_name(args),
        backend=getattr(args, "backend", None) or "local",
        address=getattr(args, "address", None),
        smooth=bool(getattr(args, "smooth", False)),
    )


def preset_name(args: argparse.Namespace) -> str:
    """``"default"`` or ``"quick"`` when that preset ran unchanged; ``"quick, modified"``
    or ``"custom"`` when a selection flag changed it."""
    name = "default"
    if getattr(args, "quick", False):
        name = "quick"
    elif getattr(args, "superball", False):
        name = "superball"
    if any(getattr(args, flag, None) for flag in SELECTION_FLAGS):
        return "custom" if name == "default" else f"{name}, modified"
    return name


def command_line(args: argparse.Namespace) -> str:
    """The ``tenseg bench`` command line that reproduces ``args``."""
    parts = ["tenseg", "bench"]
    if getattr(args, "quick", False):
        parts.append("--quick")
    if getattr(args, "superball", False):
        parts.append("--superball")
    if getattr(args, "smooth", False):
        parts.append("--smooth")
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
    if getattr(args, "backend", None) not in (None, "local"):
        parts += ["--backend", args.backend]
    if getattr(args, "address", None):
        parts += ["--address", args.address]
    for flag in ("json", "csv", "plot"):
        value = getattr(args, flag, None)
        if value:
            parts += [f"--{flag}", str(value)]
    return " ".join(parts)


def default_jobs() -> int:
    """Worker processes when ``--jobs`` is not given: the CPU count, at most 8."""
    return max(1, min(8, os.cpu_count() or 1))
