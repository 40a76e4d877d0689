"""Physics throughput of ``tenseg_gym.physics.simulate`` against MuJoCo, and its scaling in members.

What it measures
----------------
1. Steps per second of :func:`tenseg_gym.physics.simulate` (RK4, dt = 1e-3 s) on x-paper, prism,
   icosahedron and tower-10, and of MuJoCo (the ``bench`` extra) on the same structure
   built as point masses joined by spatial-tendon springs, integrated with MuJoCo's RK4
   at the same time step. Both sides use axial damping (MuJoCo's tendon damping acts on
   the tendon length rate), so x-paper is run with ``damping="axial"`` rather than its
   default vector damping. The ratio tenseg / MuJoCo is printed; the target is >= 10x.
2. A correctness check: from the same perturbed rest state (nodes + 1 cm random
   displacement, zero velocity) both run for 1 s and the largest node-position
   difference is printed.
3. Cost per step of ``simulate`` over tower-K (pairs="members"), with a straight-line
   fit cost = a + b * members and its R^2.

The MuJoCo model (:func:`tenseg_gym.physics.export.to_mjcf`): one body per node carrying
the node mass (explicit ``<inertial>`` with a negligible rotational inertia; no geom, so
nothing to collide or to place) and a site at its origin; one ``<spatial>`` tendon per
member between the two sites with ``stiffness``, ``damping`` and ``springlength`` = rest
length (one-sided cables use the dead-band form ``springlength="0 rho"``: no spring
force while 0 <= L <= rho). The nodes move on slide joints (x, y, z; x, y in 2-D: exactly
a point mass) or, in 3-D, on a free joint; both are timed and the faster is used for the
ratio. Gravity is zero; contacts and the constraint solver are disabled. Caveat found
while building it: MuJoCo's dead band only removes the *spring* force, tendon damping
still acts on a slack cable, whereas tenseg's slack cable carries no force at all; the
check reports the smallest cable stretch to show that no cable goes slack in it.

MuJoCo is timed two ways: ``mujoco.mj_step`` in a Python loop (one Python call per step)
and ``mujoco.rollout`` (the stepping loop in C, single thread, in chunks); the faster is
used for the ratio. Section 1 is timed in 5 interleaved rounds (tenseg, then each MuJoCo
joint and way, each from the same state; each round's ratio against that round's fastest
MuJoCo configuration; the median ratio and its range reported); section 3's timings are
the best of 3 runs; every run lasts >= 0.5 s after a warm-up (numba's JIT and cache load
are not timed); ``simulate`` records only the first and last state.

4. The contact scene: SUPERball (``superball``: 12 nodes of 1.75 kg, 31 mm spheres, 24
   cables) under gravity on a ``Ground`` plane, resting (the ``find_equilibrium``
   resting state) and rolling (that state with the rigid velocity of rolling at 1 m/s
   over the ground), against MuJoCo on the same scene: one free-joint body per node with
   a sphere geom of the node radius, a plane, the same tendons, gravity, contacts on
   (spheres touch only the plane), RK4 at the same step. Timed in interleaved rounds
   (tenseg, MuJoCo mj_step, MuJoCo rollout, tenseg, ...; each round's ratio is against
   the faster MuJoCo way; median and spread reported).
   Agreement check: after 2 s at rest, the centre-of-mass height and the sum of the
   contact normal forces of both (MuJoCo's soft contacts and ours differ in law, so
   this is qualitative: heights within a few mm, both sums at the weight).

Run from the repository root::

    python benchmarks/physics.py               # full run (about a minute)
    python benchmarks/physics.py --quick       # smoke run, a few seconds
    python benchmarks/physics.py --all-k --kmax 50 --json bench.json
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from timing import best_rate, interleaved_rates

import tenseg_gym as tg
from tenseg_gym import outputs
from tenseg_gym.physics.export import to_mjcf

try:
    import mujoco
    from mujoco import rollout as mj_rollout
except ImportError:  # the "bench" extra is not installed
    mujoco = None
    mj_rollout = None

DT = 1e-3
STRUCTURES = ("x-paper", "prism", "icosahedron", "tower-10")
TARGET_RATIO = 10.0
DEFAULT_K = (1, 2, 5, 10, 20, 30, 40, 50)
QUICK_K = (1, 5, 10, 20)
PERTURBATION = 0.01  # m, standard deviation of the initial node displacement
CHECK_TIME = 1.0  # s, length of the correctness run
ROLLOUT_CHUNK = 2000  # steps per mujoco.rollout call (bounds the state-history memory)
# timing.best_rate: a warm-up of 100 steps, then timed runs of at least 100 steps
STEPS = {"warmup": 100, "start": 100}


# ---------------------------------------------------------------------- the systems
def perturbed_state(structure: tg.Structure, seed: int = 0) -> np.ndarray:
    """Reference node positions plus a PERTURBATION-sized Gaussian displacement, (n, dim)."""
    rng = np.random.default_rng(seed)
    return structure.nodes + PERTURBATION * rng.standard_normal(structure.nodes.shape)


def tenseg_runner(model: tg.TensegrityModel, r0: np.ndarray) -> Callable[[int], None]:
    """``run(n)``: n RK4 steps of ``simulate`` from r0 at rest, recording only the ends."""

    def run(n: int) -> None:
        tg.simulate(model, r0, None, n * DT, DT, integrator="rk4", record_every=n)

    return run


# --------------------------------------------------------------------------- MuJoCo
def build_mjcf(structure: tg.Structure, joint: str = "slide") -> str:
    """MJCF of ``structure`` as point masses joined by spatial-tendon springs, RK4 at DT
    (the library's :func:`tenseg_gym.physics.export.to_mjcf`, no ground, no gravity)."""
    return to_mjcf(structure, joint=joint, timestep=DT, integrator="RK4")


def mujoco_model(structure: tg.Structure, joint: str) -> Any:
    """Compiled ``mujoco.MjModel`` of :func:`build_mjcf`."""
    return mujoco.MjModel.from_xml_string(build_mjcf(structure, joint))


def mujoco_set_state(mj_model: Any, data: Any, structure: tg.Structure, r0: np.ndarray) -> None:
    """Put the nodes of ``data`` at r0 (n, dim) at rest."""
    mujoco.mj_resetData(mj_model, data)
    n, dim = r0.shape
    if mj_model.nq == n * dim:  # slide joints: qpos is the displacement from the body pos
        data.qpos[:] = (r0 - structure.nodes).ravel()
    else:  # free joints: (x, y, z, quaternion) per node
        qpos = data.qpos.reshape(n, 7)
        qpos[:, :3] = r0
        qpos[:, 3:] = (1.0, 0.0, 0.0, 0.0)
    data.qvel[:] = 0.0
    mujoco.mj_forward(mj_model, data)


def mujoco_positions(mj_model: Any, data: Any, dim: int) -> np.ndarray:
    """Current node positions (n, dim) (the tendon sites)."""
    mujoco.mj_kinematics(mj_model, data)
    return data.site_xpos[:, :dim].copy()


def full_state(mj_model: Any, data: Any) -> np.ndarray:
    """The mjSTATE_FULLPHYSICS vector of ``data``."""
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(mj_model, spec))
    mujoco.mj_getState(mj_model, data, state, spec)
    return state


def mj_step_runner(mj_model: Any, data: Any) -> Callable[[int], None]:
    """``run(n)``: n calls of ``mujoco.mj_step`` in a Python loop."""
    step = mujoco.mj_step

    def run(n: int) -> None:
        for _ in range(n):
            step(mj_model, data)

    return run


def rollout_runner(mj_model: Any, data: Any, roller: Any) -> Callable[[int], None]:
    """``run(n)``: n steps with ``mujoco.rollout`` (single thread), in chunks."""
    initial = full_state(mj_model, data)[None, :]
    buffer = np.empty((1, ROLLOUT_CHUNK, initial.shape[1]))

    def run(n: int) -> None:
        state = initial
        done = 0
        while done < n:
            chunk = min(ROLLOUT_CHUNK, n - done)
            out = buffer[:, :chunk]
            roller.rollout(mj_model, data, state, nstep=chunk, state=out)
            state = out[:, -1]
            done += chunk

    return run


# ---------------------------------------------------------------- contact scene
CONTACT_STRUCTURE = "superball"
CONTACT_ROUNDS = 5
#: interleaved rounds of the free structures' speed section (section 1)
SPEED_ROUNDS = 5
CONTACT_CHECK_TIME = 2.0  # s
ROLL_SPEED = 1.0  # m/s of the centre of mass in the rolling scene


def contact_scene(structure: tg.Structure) -> tuple[tg.TensegrityModel, dict[str, tuple]]:
    """The model on the ground and the (r0, v0) of the resting and rolling scenes."""
    model = tg.TensegrityModel(structure, pairs="members", gravity=9.81, ground=tg.Ground())
    r_rest = tg.find_equilibrium(model)
    com = model.com(r_rest)
    height = com[2] - model.ground.height
    spin = np.array([0.0, ROLL_SPEED / height, 0.0])  # rolling along +x
    v_roll = np.array([ROLL_SPEED, 0.0, 0.0]) + np.cross(spin, r_rest - com)
    return model, {"resting": (r_rest, np.zeros_like(r_rest)), "rolling": (r_rest, v_roll)}


def build_contact_mjcf(model: tg.TensegrityModel) -> str:
    """MJCF of the contact scene (:func:`tenseg_gym.physics.export.to_mjcf` with a ground
    plane): free-joint node bodies with sphere end caps that touch the plane, not each
    other; MuJoCo's friction is the ground's kinetic coefficient."""
    ground = model.ground
    return to_mjcf(
        model.structure,
        joint="free",
        timestep=0.001,
        integrator="RK4",
        ground={"friction": ground.kinetic_friction, "height": ground.height},
        gravity=float(-model.gravity[2]),
    )


def _mujoco_contact_data(mj_model: Any, r0: np.ndarray, v0: np.ndarray) -> Any:
    data = mujoco.MjData(mj_model)
    n = r0.shape[0]
    qpos = data.qpos.reshape(n, 7)
    qpos[:, :3] = r0
    qpos[:, 3:] = (1.0, 0.0, 0.0, 0.0)
    qvel = data.qvel.reshape(n, 6)
    qvel[:, :3] = v0  # free joint: linear velocity in the world frame first
    qvel[:, 3:] = 0.0
    mujoco.mj_forward(mj_model, data)
    return data


def _mujoco_normal_sum(mj_model: Any, data: Any) -> float:
    force = np.zeros(6)
    total = 0.0
    for c in range(data.ncon):
        mujoco.mj_contactForce(mj_model, data, c, force)
        total += force[0]  # the normal component, in the contact frame
    return total


def contact_benchmark(min_seconds: float, rounds: int) -> dict[str, Any]:
    """Steps/s of both on the resting and rolling scenes in interleaved rounds, and the
    resting-state agreement check."""
    structure = tg.load_structure(CONTACT_STRUCTURE)
    model, scenes = contact_scene(structure)
    mj_model = mujoco.MjModel.from_xml_string(build_contact_mjcf(model))
    result: dict[str, Any] = {"structure": structure.name, "rounds": rounds, "scenes": {}}
    for name, (r0, v0) in scenes.items():

        def tenseg_run(n: int, r0=r0, v0=v0) -> None:
            tg.simulate(model, r0, v0, n * DT, DT, integrator="rk4", record_every=n)

        def fresh_step(r0=r0, v0=v0):
            return mj_step_runner(mj_model, _mujoco_contact_data(mj_model, r0, v0))

        with mj_rollout.Rollout(nthread=0) as roller:

            def fresh_rollout(r0=r0, v0=v0, roller=roller):
                return rollout_runner(mj_model, _mujoco_contact_data(mj_model, r0, v0), roller)

            tenseg_rates, step_rates, rollout_rates = interleaved_rates(
                [lambda run=tenseg_run: run, fresh_step, fresh_rollout],
                rounds, min_seconds, **STEPS,
            )  # fmt: skip
        # per round, the faster of MuJoCo's two ways of stepping
        mj_rates = np.maximum(step_rates, rollout_rates).tolist()
        ratios = np.array(tenseg_rates) / np.array(mj_rates)
        result["scenes"][name] = {
            "tenseg_steps_per_s": tenseg_rates,
            "mujoco_mj_step_steps_per_s": step_rates,
            "mujoco_rollout_steps_per_s": rollout_rates,
            "mujoco_steps_per_s": mj_rates,
            "ratios": ratios.tolist(),
            "ratio_median": float(np.median(ratios)),
            "ratio_min": float(ratios.min()),
            "ratio_max": float(ratios.max()),
            "meets_target": bool(np.median(ratios) >= TARGET_RATIO),
        }
    # agreement at rest
    r0, v0 = scenes["resting"]
    steps = int(round(CONTACT_CHECK_TIME / DT))
    traj = tg.simulate(model, r0, v0, CONTACT_CHECK_TIME, DT, record_every=steps)
    normal, _ = model.contact_forces(traj.r[-1], traj.v[-1], traj.contact_state)
    data = _mujoco_contact_data(mj_model, r0, v0)
    for _ in range(steps):
        mujoco.mj_step(mj_model, data)
    r_mj = data.xpos[1:].copy()
    weight = float(model.masses.sum() * 9.81)
    result["agreement"] = {
        "weight_N": weight,
        "tenseg_normal_sum_N": float(normal.sum()),
        "mujoco_normal_sum_N": _mujoco_normal_sum(mj_model, data),
        "tenseg_com_height_m": float(model.com(traj.r[-1])[2]),
        "mujoco_com_height_m": float(model.com(r_mj)[2]),
        "tenseg_contacts": int(model.in_contact(traj.r[-1]).sum()),
        "mujoco_contacts": int(data.ncon),
    }
    return result


def print_contact(result: dict[str, Any]) -> None:
    print(
        f"\nContact scene: {result['structure']} on a plane, gravity, RK4 dt = {DT:g} s, "
        f"{result['rounds']} interleaved rounds"
    )
    header = (
        f"{'scene':<9} {'tenseg steps/s':>15} {'MuJoCo steps/s':>15} {'ratio (min-max)':>22}  >=10x"
    )
    print(header)
    print("-" * len(header))
    for name, res in result["scenes"].items():
        spread = f"{res['ratio_median']:.1f}x ({res['ratio_min']:.1f}-{res['ratio_max']:.1f})"
        print(
            f"{name:<9} {np.median(res['tenseg_steps_per_s']):>15.0f} "
            f"{np.median(res['mujoco_steps_per_s']):>15.0f} {spread:>22}  "
            f"{'yes' if res['meets_target'] else 'NO'}"
        )
    a = result["agreement"]
    print(
        f"after {CONTACT_CHECK_TIME:g} s at rest: normal force sum tenseg "
        f"{a['tenseg_normal_sum_N']:.2f} N, "
        f"MuJoCo {a['mujoco_normal_sum_N']:.2f} N (weight {a['weight_N']:.2f} N); COM height "
        f"tenseg {a['tenseg_com_height_m']:.4f} m, MuJoCo {a['mujoco_com_height_m']:.4f} m; "
        f"contacts {a['tenseg_contacts']} / {a['mujoco_contacts']}"
    )


# ----------------------------------------------------------------------- benchmarks
def correctness(structure: tg.Structure, joints: list[str]) -> dict[str, Any]:
    """Max node-position difference between simulate and MuJoCo after CHECK_TIME s."""
    model = tg.TensegrityModel(structure, pairs="members", damping="axial")
    r0 = perturbed_state(structure)
    n_steps = int(round(CHECK_TIME / DT))
    trajectory = tg.simulate(model, r0, None, CHECK_TIME, DT, integrator="rk4")
    r_tenseg = trajectory.r[-1]
    result: dict[str, Any] = {
        "steps": n_steps,
        "max_displacement_m": float(np.abs(trajectory.r - r0).max()),
    }
    cables = model.one_sided
    if cables.any():
        lengths = np.linalg.norm(
            trajectory.r[:, model.pj[cables]] - trajectory.r[:, model.pi[cables]], axis=2
        )
        result["min_cable_stretch_m"] = float((lengths - model.rest_length[cables]).min())
    for joint in joints:
        mj_model = mujoco_model(structure, joint)
        data = mujoco.MjData(mj_model)
        mujoco_set_state(mj_model, data, structure, r0)
        start = mujoco_positions(mj_model, data, structure.dim)
        initial = full_state(mj_model, data)
        for _ in range(n_steps):
            mujoco.mj_step(mj_model, data)
        r_mujoco = mujoco_positions(mj_model, data, structure.dim)
        with mj_rollout.Rollout(nthread=0) as roller:
            states, _ = roller.rollout(mj_model, data, initial[None, :], nstep=n_steps)
        result[joint] = {
            "initial_diff_m": float(np.abs(start - r0).max()),
            "final_diff_m": float(np.abs(r_mujoco - r_tenseg).max()),
            "rollout_vs_mj_step": float(np.abs(states[0, -1] - full_state(mj_model, data)).max()),
        }
    return result


def speed(
    structure: tg.Structure, joints: list[str], min_seconds: float, rounds: int
) -> dict[str, Any]:
    """Steps/s of simulate and of each MuJoCo configuration on ``structure``, timed in
    ``rounds`` interleaved rounds (tenseg, then every MuJoCo joint and way of stepping,
    each from the same perturbed state; then the next round): each round's ratio is
    tenseg over that round's fastest MuJoCo configuration, so load that comes and goes
    hits both sides of a ratio; the median ratio and its spread are reported, and each
    configuration's best round."""
    model = tg.TensegrityModel(structure, pairs="members", damping="axial")
    r0 = perturbed_state(structure)
    tenseg_run = tenseg_runner(model, r0)
    configs: list[tuple[str, str, Callable[[], Callable[[int], None]]]] = []
    rollers = []
    if mujoco is not None:
        for joint in joints:
            mj_model = mujoco_model(structure, joint)
            data = mujoco.MjData(mj_model)
            roller = mj_rollout.Rollout(nthread=0)
            rollers.append(roller)

            def fresh_step(mj_model=mj_model, data=data):
                mujoco_set_state(mj_model, data, structure, r0)
                return mj_step_runner(mj_model, data)

            def fresh_rollout(mj_model=mj_model, data=data, roller=roller):
                mujoco_set_state(mj_model, data, structure, r0)
                return rollout_runner(mj_model, data, roller)

            configs += [(joint, "mj_step", fresh_step), (joint, "rollout", fresh_rollout)]
    try:
        tenseg_rates, *config_rates = interleaved_rates(
            [lambda: tenseg_run] + [fresh for _, _, fresh in configs],
            rounds, min_seconds, **STEPS,
        )  # fmt: skip
    finally:
        for roller in rollers:
            roller.close()
    rates = {(j, m): rate for (j, m, _), rate in zip(configs, config_rates, strict=True)}
    result: dict[str, Any] = {
        "nodes": structure.n_nodes,
        "members": structure.n_members,
        "rounds": rounds,
        "tenseg": max(tenseg_rates),
        "tenseg_steps_per_s": tenseg_rates,
        "mujoco": {},
    }
    if not configs:
        return result
    for (joint, method), values in rates.items():
        entry = result["mujoco"].setdefault(joint, {})
        entry[method] = max(values)
        entry[f"{method}_steps_per_s"] = values
    best_joint, best_method = max(rates, key=lambda key: max(rates[key]))
    best = max(rates[best_joint, best_method])
    result["mujoco_best"] = {"joint": best_joint, "method": best_method, "steps_per_s": best}
    mujoco_per_round = np.max(np.array(list(rates.values())), axis=0)
    ratios = np.array(tenseg_rates) / mujoco_per_round
    result["ratios"] = ratios.tolist()
    result["ratio"] = float(np.median(ratios))
    result["ratio_min"] = float(ratios.min())
    result["ratio_max"] = float(ratios.max())
    result["meets_target"] = bool(result["ratio"] >= TARGET_RATIO)
    return result


def scaling(ks: list[int], min_seconds: float, repeats: int) -> dict[str, Any]:
    """Microseconds per simulate step over tower-K (pairs="members") and a linear fit."""
    rows = []
    for k in ks:
        structure = tg.load_structure(f"tower-{k}")
        model = tg.TensegrityModel(structure, pairs="members", damping="axial")
        run = tenseg_runner(model, perturbed_state(structure))
        rate = best_rate(run, min_seconds, repeats, **STEPS)
        us = 1e6 / rate
        rows.append(
            {
                "K": k,
                "nodes": structure.n_nodes,
                "members": structure.n_members,
                "us_per_step": us,
                "ns_per_step_per_member": 1e3 * us / structure.n_members,
            }
        )
    result: dict[str, Any] = {"rows": rows}
    if len(rows) >= 2:
        members = np.array([row["members"] for row in rows], dtype=float)
        cost = np.array([row["us_per_step"] for row in rows])
        slope, intercept = np.polyfit(members, cost, 1)
        residual = cost - (intercept + slope * members)
        r2 = 1.0 - float(residual @ residual) / float(((cost - cost.mean()) ** 2).sum())
        result["fit"] = {
            "intercept_us": float(intercept),
            "slope_us_per_member": float(slope),
            "r2": r2,
        }
    return result


# -------------------------------------------------------------------------- report
def print_speed(results: dict[str, dict[str, Any]], joints: list[str]) -> None:
    rounds = next(iter(results.values()))["rounds"] if results else 0
    print(
        f"\nSteps per second, RK4, dt = {DT:g} s ({rounds} interleaved rounds of runs >= the "
        "minimum time; rates: the best round; ratio: the median of the rounds' ratios, with "
        "their range)"
    )
    columns = [f"mj {joint}/{method}" for joint in joints for method in ("mj_step", "rollout")]
    header = f"{'structure':<12} {'nodes':>5} {'members':>7} {'tenseg':>10}"
    header += "".join(f" {c:>16}" for c in columns)
    header += f" {'best MuJoCo':>12} {'ratio (min-max)':>20}  >=10x"
    print(header)
    print("-" * len(header))
    for name, res in results.items():
        line = f"{name:<12} {res['nodes']:>5} {res['members']:>7} {res['tenseg']:>10.0f}"
        for joint in joints:
            for method in ("mj_step", "rollout"):
                value = res["mujoco"].get(joint, {}).get(method)
                line += f" {value:>16.0f}" if value is not None else f" {'-':>16}"
        if "ratio" in res:
            best = res["mujoco_best"]["steps_per_s"]
            verdict = "yes" if res["meets_target"] else "NO"
            spread = f"{res['ratio']:.2f}x ({res['ratio_min']:.2f}-{res['ratio_max']:.2f})"
            line += f" {best:>12.0f} {spread:>20}  {verdict}"
        print(line)


def print_correctness(results: dict[str, dict[str, Any]], joints: list[str]) -> None:
    print(
        f"\nCorrectness: nodes + {PERTURBATION * 100:g} cm Gaussian displacement, zero "
        f"velocity, {CHECK_TIME:g} s of RK4 at dt = {DT:g} s; max |r_mujoco - r_tenseg| in m"
    )
    header = f"{'structure':<12} {'max motion':>11} {'min cable stretch':>18}"
    header += "".join(f" {'diff ' + joint:>12}" for joint in joints)
    header += f" {'rollout=step':>13}"
    print(header)
    print("-" * len(header))
    for name, res in results.items():
        stretch = res.get("min_cable_stretch_m")
        stretch_text = f"{stretch:.4f}" if stretch is not None else "no cables"
        line = f"{name:<12} {res['max_displacement_m']:>11.4f} {stretch_text:>18}"
        rollout_diff = 0.0
        for joint in joints:
            entry = res.get(joint)
            line += f" {entry['final_diff_m']:>12.2e}" if entry else f" {'-':>12}"
            if entry:
                rollout_diff = max(rollout_diff, entry["rollout_vs_mj_step"])
        line += f" {rollout_diff:>13.1e}"
        print(line)


def print_scaling(result: dict[str, Any]) -> None:
    print('\nCost per simulate step over tower-K (pairs="members", RK4)')
    header = f"{'K':>3} {'nodes':>6} {'members':>8} {'us/step':>10} {'ns/step/member':>15}"
    print(header)
    print("-" * len(header))
    for row in result["rows"]:
        print(
            f"{row['K']:>3} {row['nodes']:>6} {row['members']:>8} {row['us_per_step']:>10.2f}"
            f" {row['ns_per_step_per_member']:>15.1f}"
        )
    fit = result.get("fit")
    if fit:
        print(
            f"fit: cost = {fit['intercept_us']:.3f} us + {1e3 * fit['slope_us_per_member']:.2f}"
            f" ns * members   R^2 = {fit['r2']:.5f}"
        )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer steps and K: a smoke run")
    parser.add_argument("--json", type=Path, metavar="FILE", help="write all numbers to FILE")
    parser.add_argument("--kmax", type=int, default=50, help="largest tower-K (default 50)")
    parser.add_argument("--all-k", action="store_true", help="every K = 1..kmax")
    parser.add_argument(
        "--joint",
        choices=("slide", "free", "both"),
        default="both",
        help="MuJoCo node joints in 3-D (default both; the faster is used for the ratio)",
    )
    parser.add_argument("--min-time", type=float, help="seconds per timing run (default 0.5)")
    parser.add_argument(
        "--repeats",
        type=int,
        help="interleaved rounds of the speed section (default 5) and timing runs of the "
        "scaling section, best taken (default 3)",
    )
    parser.add_argument(
        "--contact-only", action="store_true", help="only the contact scene (section 4)"
    )
    args = parser.parse_args(argv)
    try:
        if args.json:
            outputs.check_output_file(args.json, "--json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    if args.kmax < 1:
        parser.error("--kmax must be >= 1")

    min_seconds = args.min_time or (0.05 if args.quick else 0.5)
    repeats = args.repeats or (1 if args.quick else 3)
    speed_rounds = args.repeats or (1 if args.quick else SPEED_ROUNDS)
    if args.all_k:
        ks = list(range(1, args.kmax + 1))
    else:
        ks = [k for k in (QUICK_K if args.quick else DEFAULT_K) if k <= args.kmax]
        ks = ks if args.kmax in ks or args.quick else [*ks, args.kmax]
    joints_3d = ["slide", "free"] if args.joint == "both" else [args.joint]

    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None  # not on Windows
    print("tenseg-gym physics benchmark")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, "
        f"mujoco {mujoco.__version__ if mujoco else 'not installed (pip install .[bench])'}, "
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
        f"load {'n/a' if load is None else f'{load:.1f}'} at the start, {stamp}"
    )
    print(
        "Both sides: point masses, RK4, dt = 1e-3 s, no gravity, axial damping "
        "(MuJoCo tendon damping acts on the length rate; x-paper is run with axial "
        "instead of its default vector damping)."
    )

    report: dict[str, Any] = {
        "date": stamp,
        "load_at_start": load,
        "dt": DT,
        "integrator": "rk4",
        "damping": "axial",
        "min_seconds": min_seconds,
        "repeats": repeats,
        "speed_rounds": speed_rounds,
        "mujoco_version": mujoco.__version__ if mujoco else None,
        "speed": {},
        "correctness": {},
    }
    if mujoco is not None:
        rounds = 2 if args.quick else CONTACT_ROUNDS
        report["contact"] = contact_benchmark(min_seconds, rounds)
        print_contact(report["contact"])
    if args.contact_only:
        if args.json:
            outputs.write_json(args.json, report, indent=2)
        return 0
    joints_of = {}
    for name in STRUCTURES:
        structure = tg.load_structure(name)
        joints = [] if mujoco is None else (joints_3d if structure.dim == 3 else ["slide"])
        joints_of[name] = joints
        report["speed"][name] = speed(structure, joints, min_seconds, speed_rounds)
        if mujoco is not None:
            report["correctness"][name] = correctness(structure, joints)
    all_joints = ["slide"] + (["free"] if "free" in joints_3d and mujoco else [])
    print_speed(report["speed"], all_joints if mujoco else [])
    if mujoco is not None:
        print_correctness(report["correctness"], all_joints)
        for name, res in report["speed"].items():
            best = res["mujoco_best"]
            print(f"  {name}: best MuJoCo = {best['joint']} joints via {best['method']}")

    report["scaling"] = scaling(ks, min_seconds, repeats)
    print_scaling(report["scaling"])

    if args.json:
        outputs.write_json(args.json, report, indent=2)
        print(f"\nwrote {args.json}")
    met = all(res.get("meets_target", False) for res in report["speed"].values())
    print(f"\ntarget >= {TARGET_RATIO:g}x MuJoCo on every structure: {'met' if met else 'NOT met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
