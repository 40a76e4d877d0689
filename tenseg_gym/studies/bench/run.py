"""``tenseg bench`` execution: set up each cell, simulate the truth, run the estimators,
aggregate the metrics (defined in :mod:`.config`), on a backend of :mod:`..backends`
(this process, a process pool, or Ray tasks)."""

from __future__ import annotations

import math
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

from estimators import (
    LinearModel,
    LinearSystem,
    SmootherLog,
    anees_band,
    discretize,
    is_diverged,
    mapped_nees,
    nees,
    pcrb,
)

from ...physics import Ground, TensegrityModel, find_equilibrium, load_structure
from ...sensing import (
    TensegritySystem,
    build_estimator,
    make_sensor,
    rollout,
    rotation_directions,
    sees_rotation,
    shape_map,
    shape_nees,
)
from ..backends import open_backend
from .config import (
    ANEES_INSIDE_RULE,
    DIVERGE_FACTOR,
    GROUND_STRUCTURES,
    PERTURBATION,
    PROCESS_FORCE_STD,
    ROLLING_COMMAND,
    ROW_FIELDS,
    SAMPLE_TIME,
    SMOOTHABLE,
    STRUCTURES,
    SUBSTEPS,
    BenchConfig,
    Cell,
    Task,
)


@dataclass
class RunResult:
    """One estimator on one run; arrays have T+1 entries (NaN after a failure)."""

    error_norm: np.ndarray  # (T+1,) ||x_hat - x||
    sq_error: np.ndarray  # (T+1,) ||x_hat - x||^2
    sq_position: np.ndarray  # (T+1,) mean over nodes of ||r_hat_i - r_i||^2, m^2
    sq_shape: np.ndarray  # (T+1,) mean over node pairs of the squared shape error
    #: (T+1,) mean over nodes of the squared world position error, m^2 (None when the
    #: state has no centre of mass)
    sq_world: np.ndarray | None
    nees: np.ndarray | None  # (T+1,)
    shape_nees: np.ndarray | None  # (T+1,) NEES of the shape (tenseg_gym.sensing.shape_nees)
    shape_dof: int  # its degrees of freedom (rank of the mapped covariance)
    sq_error_smoothed: np.ndarray | None  # (T+1,) ||x_smoothed - x||^2 (--smooth)
    sq_shape_smoothed: np.ndarray | None  # (T+1,) as sq_shape, of the smoothed estimates
    nis: np.ndarray | None  # (T+1,)
    diverged: bool
    seconds: float  # wall time of update + predict
    timed_steps: int


@dataclass
class BoundResult:
    """The PCRB of one run's truth, in the units of the matching RunResult arrays; +inf
    at the steps where the quantity sees an undetectable direction."""

    sq_state: np.ndarray  # (T+1,) trace B_k
    sq_position: np.ndarray  # (T+1,) mean over nodes of the node-position bound, m^2
    sq_shape: np.ndarray  # (T+1,) mean over node pairs of the shape bound
    undetectable: int  # dimension of the undetectable directions (0: observable)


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
    bound: BoundResult | None = None
    bound_error: str | None = None
    unobservable_motions: str | None = None


# ------------------------------------------------------------------- scenario setup
class LinearPlant(LinearModel):
    """The linear regime's plant for :func:`~tenseg_gym.sensing.build_estimator`: the
    discrete linearisation as a :class:`~estimators.LinearModel` (f, F, h, H, Q, R, dt,
    ``linearize``), plus ``continuous_linearization`` returning the continuous
    linearisation at the same point (for the paper's Luenberger observer). It implements
    the :class:`~tenseg_gym.sensing.EstimationPlant` protocol, as a TensegritySystem does.
    """

    def __init__(self, discrete: LinearSystem, continuous: LinearSystem) -> None:
        super().__init__(discrete)
        self._continuous = continuous

    def continuous_linearization(self, x=None, u=None) -> LinearSystem:
        """The continuous linearisation (the point is fixed: x, u are ignored)."""
        return self._continuous


@dataclass
class _Setup:
    model: Any
    system: Any  # TensegritySystem
    plant: Any  # what the estimators are built on (system, or LinearPlant)
    linear: Any | None  # discrete LinearSystem of the linear regime
    r_ref: np.ndarray  # (n, dim) reference / linearisation positions
    x_ref: np.ndarray  # (dim_x,)
    P0: np.ndarray  # (dim_x, dim_x)
    scales: tuple[float, float]
    position_jacobian: np.ndarray  # (n*dim, dim_x) / sqrt(n): x -> node positions rel. com
    rotation_blind: bool  # the sensor cannot see a rigid rotation (length readings)
    shape_jacobian: np.ndarray | None  # linear regime: ds/dx at x_ref / sqrt(pairs)
    unobservable_motions: str  # the rigid motions the sensor cannot see ("" for none)
    estimators: dict[str, Any] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)


_SETUPS: dict[Cell, _Setup] = {}


def _setup(cell: Cell) -> _Setup:
    """Model, plant, P0 of a cell (cached per process)."""
    if cell in _SETUPS:
        return _SETUPS[cell]
    structure = load_structure(cell.structure)
    on_ground = cell.structure in GROUND_STRUCTURES
    if on_ground:
        model = TensegrityModel(structure, gravity=9.81, ground=Ground())
    else:
        model = TensegrityModel(structure)
    if cell.regime == "rolling" and not on_ground:
        raise ValueError(f"the rolling regime needs a robot on the ground, not {cell.structure}")
    system = TensegritySystem(
        model,
        SAMPLE_TIME[cell.structure],
        make_sensor(cell.sensor, noise_std=cell.noise),
        substeps=SUBSTEPS,
        process_force_std=PROCESS_FORCE_STD,
    )
    if cell.regime == "linear":
        if on_ground:
            raise ValueError("the linear regime is for the free structures (no contact)")
        r_ref = np.array(structure.nodes, dtype=float)
    else:
        r_ref = find_equilibrium(model)  # on the ground: resting on its lowest face
    zeros = np.zeros_like(r_ref)
    x_ref = system.state(r_ref, zeros)
    s_r, s_v = PERTURBATION[cell.regime]
    P0 = system.state_covariance(s_r, s_v)
    linear = plant = None
    if cell.regime == "linear":
        continuous = system.continuous_linearization(x_ref)
        linear = discretize(continuous, system.dt)  # exact ZOH; Van Loan for Qd
        plant = LinearPlant(linear, continuous)
    else:
        plant = system
    position_jacobian = np.zeros((model.n_nodes * model.dim, system.dim_x))
    position_jacobian[:, : model.n_z] = model.position_map / math.sqrt(model.n_nodes)
    blind = not sees_rotation(system, x_ref)
    pairs = model.n_nodes * (model.n_nodes - 1) // 2
    shape_jacobian = None
    if linear is not None:  # the linear plant's shape: linearised at its point, as it is
        shape_jacobian = shape_map(system, x_ref)[1] / math.sqrt(pairs)
    setup = _Setup(
        model, system, plant, linear, r_ref, x_ref, P0, (s_r, s_v), position_jacobian, blind,
        shape_jacobian, unobservable_motions(system, x_ref),
    )  # fmt: skip
    _SETUPS[cell] = setup
    return setup


def unobservable_motions(system: TensegritySystem, x: np.ndarray, rtol: float = 1e-7) -> str:
    """The rigid motions (``TensegritySystem.rigid_motion_directions``) whose tangent at x
    (dim_x,) the sensor's H does not see, e.g. "rotation x, rotation y, rotation z"; ""
    when it sees them all."""
    D, _, names = system.rigid_motion_directions(x)
    H = system.H(x)
    scale = rtol * np.linalg.norm(H)
    blind = [
        name
        for name, column in zip(names, D.T, strict=True)
        if np.linalg.norm(H @ column) <= scale * np.linalg.norm(column)
    ]
    return ", ".join(blind)


def _short(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) <= 120 else text[:117] + "..."


def _estimator(setup: _Setup, name: str):
    """The estimator ``name`` for a cell (cached), or raise with the build failure."""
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
def rolling_command(model: TensegrityModel, steps: int, dt: float) -> np.ndarray:
    """(steps, k) m: the open-loop rest-length changes of the ``rolling`` regime
    (``ROLLING_COMMAND``): cable c (of k actuated) at time t = step dt contracts by
    amplitude rho_c 0.5 (1 - cos(2 pi (t / period - c / k))), faded in linearly over the
    ramp. It moves SUPERball about 0.3 m in 5 s, rocking it over its edges (not the
    scripted gait's punctuated rolling: tenseg_gym does not import agents)."""
    rho = model.rest_length[model.actuated]
    k = rho.size
    t = np.arange(steps)[:, None] * dt
    phase = 2.0 * np.pi * (t / ROLLING_COMMAND["period_s"] - np.arange(k)[None, :] / k)
    ramp = np.minimum(1.0, t / ROLLING_COMMAND["ramp_s"])
    return -ROLLING_COMMAND["amplitude"] * rho[None, :] * 0.5 * (1.0 - np.cos(phase)) * ramp


def _truth(setup: _Setup, cell: Cell, rng: np.random.Generator):
    """True states x (T+1, dim_x), readings y (T+1, dim_y), positions r (T+1, n, dim),
    controls u (T, dim_u) m."""
    system, model = setup.system, setup.model
    s_r, s_v = setup.scales
    shape = setup.r_ref.shape
    r0 = setup.r_ref + s_r * rng.standard_normal(shape)
    v0 = s_v * rng.standard_normal(shape)
    T = cell.steps
    controls = np.zeros((T, system.dim_u))
    if model.ground is not None:  # lifted: no node starts deeper than at rest (as the envs)
        extra = model.penetration(r0) - np.maximum(model.penetration(setup.r_ref), 0.0)
        r0[:, -1] += max(0.0, float(extra.max()))
        if cell.regime == "rolling":
            controls = rolling_command(model, T, system.dt)
    if setup.linear is None:
        out = rollout(system, r0, v0, T, rng, controls=controls)
        return out.x, out.y, out.r, controls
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
    return x, y, r, controls


def _slack_fraction(model, r: np.ndarray) -> float | None:
    """Fraction of steps with at least one slack cable; None without one-sided members."""
    if not model.one_sided.any():
        return None
    lengths = np.linalg.norm(r[:, model.pj] - r[:, model.pi], axis=-1)
    slack = (lengths < model.rest_length) & model.one_sided
    return float(slack.any(axis=1).mean())


def _shape_nees(setup: _Setup, estimate: np.ndarray, P: np.ndarray, truth: np.ndarray):
    """(shape NEES, dof) at one step; (NaN, 0) where it cannot be formed."""
    try:
        if setup.shape_jacobian is not None:  # linear regime: the linearised shape map
            G = setup.shape_jacobian
            return mapped_nees(G @ (estimate - truth), G @ P @ G.T)
        return shape_nees(setup.system, estimate, P, truth)
    except ValueError:
        return math.nan, 0


def _run_estimator(
    est,
    setup: _Setup,
    x: np.ndarray,
    y: np.ndarray,
    smooth: bool = False,
    controls: np.ndarray | None = None,
) -> RunResult:
    """Run one estimator over a truth trajectory and score it (and its RTS smoother);
    it predicts with the truth's controls (T, dim_u) m (None: zeros)."""
    T1, n = x.shape
    model = setup.model
    n_z = model.n_z
    est.reset(setup.x_ref, setup.P0)
    estimates = np.full((T1, n), np.nan)
    nees = np.full(T1, np.nan)
    shape = np.full(T1, np.nan)
    shape_dof = 0
    nis = np.full(T1, np.nan)
    log = SmootherLog() if smooth and est.name in SMOOTHABLE else None
    has_cov = est.P_post is not None
    u = np.zeros(est.dim_u)
    if controls is None:
        controls = np.zeros((T1 - 1, est.dim_u))
    try:  # one untimed step first: us_per_step never includes compiling or loading kernels
        est.update(y[0])
        est.predict(u)
    except Exception:  # noqa: BLE001 - the timed loop below meets the same failure
        pass
    est.reset(setup.x_ref, setup.P0)
    seconds, timed, failed = 0.0, 0, False
    for k in range(T1):
        try:
            t0 = time.perf_counter()
            est.update(y[k])
            t1 = time.perf_counter()
            xk = np.array(est.x_post, dtype=float)
            P = est.P_post
            res, S = est.y_res, est.S
            if log is not None:
                log.after_update(est)
            if k + 1 < T1:
                t2 = time.perf_counter()
                est.predict(controls[k])
                seconds += (t1 - t0) + (time.perf_counter() - t2)
                timed += 1
                if log is not None:
                    log.after_predict(est)
        except Exception:  # noqa: BLE001 - a failing estimator is a diverged run
            failed = True
            break
        if not np.all(np.isfinite(xk)):
            failed = True
            break
        estimates[k] = xk
        e = xk - x[k]
        if P is not None:
            nees[k] = _normalised_square(e, P)
            shape[k], dof = _shape_nees(setup, xk, P, x[k])
            shape_dof = max(shape_dof, dof)
        if res is not None and S is not None:
            nis[k] = _normalised_square(np.asarray(res, float), np.asarray(S, float))
    errors = estimates - x
    sq = np.sum(errors**2, axis=1)
    e_pos = errors[:, :n_z] @ model.position_map.T
    sq_pos = np.sum(e_pos**2, axis=1) / model.n_nodes
    if setup.shape_jacobian is not None:
        sq_shape = np.sum((errors @ setup.shape_jacobian.T) ** 2, axis=1)
    else:
        sq_shape = _shape_errors(setup.system, estimates, x)
    sq_world = None
    if setup.system.include_com:  # node positions in the world, centre of mass included
        sq_world = np.full(T1, np.nan)
        for k in np.flatnonzero(np.isfinite(estimates).all(axis=1)):
            r_hat, _ = setup.system.positions(estimates[k])
            r_true, _ = setup.system.positions(x[k])
            sq_world[k] = np.sum((r_hat - r_true) ** 2) / model.n_nodes
    scale = math.sqrt(np.trace(setup.P0)) + float(np.linalg.norm(x - setup.x_ref, axis=1).max())
    diverged = failed or is_diverged(errors, DIVERGE_FACTOR * scale)
    sq_smoothed = sq_shape_smoothed = None
    if log is not None and not failed:
        smoothed = log.smooth()[0]
        sq_smoothed = np.sum((smoothed - x) ** 2, axis=1)
        if setup.shape_jacobian is not None:
            sq_shape_smoothed = np.sum(((smoothed - x) @ setup.shape_jacobian.T) ** 2, axis=1)
        else:
            sq_shape_smoothed = _shape_errors(setup.system, smoothed, x)
    return RunResult(
        error_norm=np.sqrt(sq),
        sq_error=sq,
        sq_position=sq_pos,
        sq_shape=sq_shape,
        sq_world=sq_world,
        nees=nees if has_cov else None,
        shape_nees=shape if has_cov else None,
        shape_dof=shape_dof,
        sq_error_smoothed=sq_smoothed,
        sq_shape_smoothed=sq_shape_smoothed,
        nis=nis if has_cov else None,
        diverged=bool(diverged),
        seconds=seconds,
        timed_steps=timed,
    )


def _shape_errors(system: TensegritySystem, estimates: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(T+1,) mean over node pairs of (d_hat - d)^2 + (d_dot_hat - d_dot)^2 (m^2 and
    m^2/s^2; ``shape_map``); NaN where the estimate is missing or degenerate."""
    out = np.full(x.shape[0], np.nan)
    valid = np.flatnonzero(np.isfinite(estimates).all(axis=1))
    if valid.size == 0:
        return out
    try:
        s_hat = shape_map(system, estimates[valid], jacobian=False)[0]
    except ValueError:  # two estimated nodes coincide: no shape error to report
        return out
    s_true = shape_map(system, x[valid], jacobian=False)[0]
    out[valid] = 2.0 * np.mean((s_hat - s_true) ** 2, axis=1)  # 2P entries, per pair
    return out


def _bound(setup: _Setup, x: np.ndarray, y: np.ndarray) -> BoundResult:
    """The PCRB along one run's truth x (T+1, dim_x) with its readings' dropouts y
    (``estimators.pcrb`` on the plant; the rigid rotations given as unobservable in the
    nonlinear regimes when the sensor cannot see them)."""
    system = setup.system
    pairs = system.model.n_nodes * (system.model.n_nodes - 1) // 2
    scale = 1.0 / math.sqrt(pairs)

    def shape_jacobian(state: np.ndarray) -> np.ndarray:
        return scale * shape_map(system, state)[1]

    def rotations(state: np.ndarray) -> np.ndarray:
        return rotation_directions(system, state)

    # the linear plant's own test finds its unobservable directions exactly; along a noisy
    # nonlinear run a symmetry must be given (see estimators.pcrb)
    given = rotations if setup.rotation_blind and setup.linear is None else None
    shape = shape_jacobian if setup.shape_jacobian is None else setup.shape_jacobian
    result = pcrb(
        setup.plant,
        x,
        setup.P0,
        measurements=y,
        maps={"position": setup.position_jacobian, "shape": shape},
        unobservable=given,
    )
    return BoundResult(
        sq_state=result.mse,
        sq_position=result.maps["position"],
        sq_shape=result.maps["shape"],
        undetectable=int(result.undetectable.max()),
    )


def _normalised_square(v: np.ndarray, M: np.ndarray) -> float:
    """v^T M^-1 v (:func:`estimators.nees`), NaN when M is not positive definite."""
    try:
        return nees(v, 0.5 * (M + M.T))
    except ValueError:
        return math.nan


def run_task(task: Task) -> TaskResult:
    """Simulate run ``task.seed`` of ``task.cell`` and score every estimator on it."""
    cell = task.cell
    result = TaskResult(task.cell_index, task.seed)
    try:
        setup = _setup(cell)
        rng = np.random.default_rng([task.seed, zlib.crc32(cell.key().encode())])
        x, y, r, controls = _truth(setup, cell, rng)
    except Exception as exc:  # noqa: BLE001 - a broken scenario becomes error rows
        message = f"scenario failed: {_short(exc)}"
        result.errors = {name: message for name in task.estimators}
        return result
    result.slack_fraction = _slack_fraction(setup.model, r)
    result.unobservable_motions = setup.unobservable_motions
    result.dim_x, result.dim_y = setup.system.dim_x, setup.system.dim_y
    try:
        result.bound = _bound(setup, x, y)
    except Exception as exc:  # noqa: BLE001 - a failed bound leaves the metrics without one
        result.bound_error = f"bound failed: {_short(exc)}"
    for name in task.estimators:
        try:
            est = _estimator(setup, name)
        except ValueError as exc:
            result.errors[name] = str(exc)
            continue
        result.runs[name] = _run_estimator(est, setup, x, y, task.smooth, controls)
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


#: internal field (SI) -> (row field, factor): the row's units, named in its fields
_ROW_UNITS = {
    "noise": ("noise_m", 1.0),
    "rmse_position": ("rmse_position_mm", 1e3),
    "rmse_world_position": ("rmse_world_position_mm", 1e3),
    "rmse_position_bound": ("rmse_position_bound_mm", 1e3),
}


def aggregate(cell: Cell, estimator: str, results: Sequence[TaskResult]) -> dict:
    """The row of ``estimator`` in ``cell`` from its M task results (see module
    docstring), its fields :data:`ROW_FIELDS` in the units they name."""
    metrics = _aggregate_si(cell, estimator, results)
    for internal, (field_name, factor) in _ROW_UNITS.items():
        value = metrics.pop(internal, None)
        metrics[field_name] = None if value is None else value * factor
    return {key: metrics.get(key) for key in ROW_FIELDS}


def _aggregate_si(cell: Cell, estimator: str, results: Sequence[TaskResult]) -> dict:
    """:func:`aggregate`'s metrics, with positions in m under their internal names."""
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
    bounds = [r.bound for r in results if estimator in r.runs]
    if errors and not runs:
        row["error"] = errors[0]
        return row
    if errors:
        row["error"] = f"{len(results) - len(runs)} runs failed: {errors[0]}"
    bound_errors = sorted({r.bound_error for r in results if r.bound_error})
    if bound_errors and row["error"] is None:  # the metrics stand; the bound fields are null
        row["error"] = bound_errors[0]
    row["diverged_fraction"] = _clean(sum(run.diverged for run in runs) / len(results))
    timed = sum(run.timed_steps for run in runs)
    row["us_per_step"] = _clean(1e6 * sum(run.seconds for run in runs) / max(timed, 1))
    ok = [run for run in runs if not run.diverged]
    if not ok:
        return row
    row["rmse"] = _clean(np.sqrt(np.mean([run.sq_error for run in ok])))
    row["rmse_position"] = _clean(np.sqrt(np.mean([run.sq_position for run in ok])))
    row["rmse_shape"] = _clean(np.sqrt(np.mean([run.sq_shape for run in ok])))
    if ok[0].sq_world is not None:
        row["rmse_world_position"] = _clean(np.sqrt(np.mean([run.sq_world for run in ok])))
    half = cell.steps // 2
    row["rmse_tail"] = _clean(np.sqrt(np.mean([run.sq_error[half:] for run in ok])))
    ok_bounds = [b for run, b in zip(runs, bounds, strict=True) if not run.diverged]
    if all(b is not None for b in ok_bounds):  # the bound over the same runs as the rmse
        row["unobservable_dim"] = max(b.undetectable for b in ok_bounds)
        for metric, attr, error_attr in (
            ("", "sq_state", "sq_error"),
            ("_position", "sq_position", "sq_position"),
            ("_shape", "sq_shape", "sq_shape"),
        ):
            per_run_bound = np.array([np.mean(getattr(b, attr)) for b in ok_bounds])
            bound = _clean(np.sqrt(per_run_bound.mean()))
            row[f"rmse{metric}_bound"] = bound
            error = row[f"rmse{metric}"]
            if bound is not None and error:
                efficiency = bound / error
                row[f"efficiency{metric}"] = _clean(efficiency)
                per_run_error = np.array([np.mean(getattr(run, error_attr)) for run in ok])
                row[f"efficiency{metric}_se"] = _efficiency_se(
                    efficiency, per_run_bound, per_run_error
                )
    if ok[0].nees is not None and row["dim_x"]:
        per_step = np.mean([run.nees for run in ok], axis=0)  # ANEES_k, (T+1,)
        low, high = anees_band(row["dim_x"], len(ok))
        finite = np.isfinite(per_step)
        inside = float(np.mean((per_step >= low) & (per_step <= high) & finite))
        row["anees"] = _clean(np.mean(per_step[finite])) if finite.any() else None
        row["anees_band"] = [low, high]
        row["anees_inside_fraction"] = inside
        row["anees_inside"] = bool(inside >= ANEES_INSIDE_RULE)
    motions = next(
        (r.unobservable_motions for r in results if r.unobservable_motions is not None), None
    )
    if motions is not None:
        row["unobservable_motions"] = motions
        row["anees_sense"] = "shape" if motions else "both"
    if ok[0].shape_nees is not None and ok[0].shape_dof:
        per_step = np.mean([run.shape_nees for run in ok], axis=0)
        dof = max(run.shape_dof for run in ok)
        low, high = anees_band(dof, len(ok))
        finite = np.isfinite(per_step)
        row["shape_anees"] = _clean(np.mean(per_step[finite])) if finite.any() else None
        row["shape_anees_band"] = [low, high]
        row["shape_anees_inside_fraction"] = float(
            np.mean((per_step >= low) & (per_step <= high) & finite)
        )
        row["shape_dof"] = dof
    smoothed = [run for run in ok if run.sq_error_smoothed is not None]
    if smoothed:
        row["rmse_smoothed"] = _clean(np.sqrt(np.mean([run.sq_error_smoothed for run in smoothed])))
        row["rmse_shape_smoothed"] = _clean(
            np.sqrt(np.mean([run.sq_shape_smoothed for run in smoothed]))
        )
    if ok[0].nis is not None:
        values = np.concatenate([run.nis for run in ok])
        values = values[np.isfinite(values)]
        row["nis"] = _clean(values.mean()) if values.size else None
        row["nis_dof"] = results[0].dim_y
    return row


def _efficiency_se(efficiency: float, bounds: np.ndarray, errors: np.ndarray) -> float | None:
    """Monte Carlo standard error of efficiency = sqrt(mean b_m / mean s_m) from M
    independent runs' mean square bound b_m and error s_m (delta method on the log:
    var(log efficiency) = var(b_m / mean b - s_m / mean s) / (4 M)); None for M < 2."""
    if errors.size < 2 or not (np.isfinite(errors).all() and errors.mean() > 0):
        return None
    spread = bounds / bounds.mean() - errors / errors.mean()
    return _clean(0.5 * efficiency * np.std(spread, ddof=1) / math.sqrt(errors.size))


def _execute(
    tasks: list[Task], jobs: int, progress: bool, backend: str = "local", address: str | None = None
) -> tuple[list[TaskResult], bool]:
    """Run tasks on the backend (:mod:`..backends`: this process when ``jobs == 1``, a
    process pool, or Ray tasks) with a progress bar, input order kept.

    Returns (the finished results, complete). Ctrl-C stops the workers at once
    (``Pool.terminate``, ``ray.cancel``) and returns what had finished, with complete =
    False.
    """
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
    complete = True
    # expensive (large) structures first, for a better balance at the end
    order = sorted(range(len(tasks)), key=lambda i: (-STRUCTURES.index(tasks[i].cell.structure), i))
    if backend == "local" and jobs <= 1:
        order = list(range(len(tasks)))
    pool = open_backend(backend, jobs=min(jobs, max(1, len(tasks))), address=address)
    with bar:
        job = bar.add_task("tenseg bench", total=len(tasks))
        try:
            with pool:
                for position, result in pool.imap_unordered(run_task, [tasks[i] for i in order]):
                    results[order[position]] = result
                    bar.advance(job)
        except KeyboardInterrupt:
            complete = False
    return [r for r in results if r is not None], complete


def _bound_curve(values: list[np.ndarray]) -> np.ndarray | None:
    """(T+1,) sqrt of the mean over runs of a bound, or None where it is infinite."""
    curve = np.sqrt(np.mean(values, axis=0))
    return curve if np.isfinite(curve).all() else None


def compile_kernels(cells: Sequence[Cell], estimators: Sequence[str]) -> None:
    """Compile (or load from numba's cache) every kernel the cells' estimators use, in
    this process, before any timing and before the worker processes start (they inherit
    them): a 2-step run of the small X structure per (sensor, regime) of the cells (the
    kernels depend on argument types only, not on the structure's size)."""
    pairs = sorted({
        (cell.sensor, cell.regime, cell.structure in GROUND_STRUCTURES) for cell in cells
    })  # fmt: skip
    for sensor, regime, on_ground in pairs:  # the ground's kernels are another compilation
        small = "prism-robot" if on_ground else "x"
        run_task(Task(0, Cell(small, sensor, regime, 0.005, 2), 0, tuple(estimators)))


def run_bench(config: BenchConfig, progress: bool = True) -> dict:
    """Run the benchmark; returns ``{"config": ..., "rows": [...], "curves": ...}``.

    ``config["complete"]`` is False when Ctrl-C stopped the run: the rows then cover
    the runs that had finished (``runs`` per row; cells with none are left out).

    ``curves[label]`` (for plots; not written to JSON) holds ``cell``, ``dt`` (s), ``state`` and
    ``shape``: estimator -> (M, T+1) error norms of x and RMS shape errors per node
    pair, and ``bound_state``, ``bound_shape``: (T+1,) the matching PCRB (root of the
    mean over runs), None when infinite (orientation unobservable) or not computed.
    """
    cells = config.cells()
    tasks = [
        Task(i, cell, seed, tuple(config.estimators), config.smooth)
        for i, cell in enumerate(cells)
        for seed in range(config.seeds)
    ]
    compile_kernels(cells, config.estimators)
    start = time.perf_counter()
    results, complete = _execute(tasks, config.jobs, progress, config.backend, config.address)
    elapsed = time.perf_counter() - start
    by_cell: dict[int, list[TaskResult]] = {}
    for result in results:
        by_cell.setdefault(result.cell_index, []).append(result)
    rows, curves = [], {}
    for i, cell in enumerate(cells):
        group = sorted(by_cell.get(i, []), key=lambda r: r.seed)
        if not group:
            continue  # interrupted before any run of this cell finished
        state, shape = {}, {}
        for name in config.estimators:
            rows.append(aggregate(cell, name, group))
            runs = [r.runs[name] for r in group if name in r.runs]
            if runs:
                state[name] = np.array([run.error_norm for run in runs])
                shape[name] = np.sqrt(np.array([run.sq_shape for run in runs]))
        bounds = [r.bound for r in group]
        bounded = bool(bounds) and all(b is not None for b in bounds)
        curves[cell.label()] = {
            "cell": cell,
            "dt": SAMPLE_TIME[cell.structure],
            "state": state,
            "shape": shape,
            "bound_state": _bound_curve([b.sq_state for b in bounds]) if bounded else None,
            "bound_shape": _bound_curve([b.sq_shape for b in bounds]) if bounded else None,
        }
    data = config.to_json()
    data["elapsed_s"] = round(elapsed, 2)
    data["complete"] = complete
    data["finished_runs"] = len(results)
    return {"config": data, "rows": rows, "curves": curves}
