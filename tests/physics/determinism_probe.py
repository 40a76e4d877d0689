"""Numbers that must not depend on the BLAS kernel; prints them as JSON.

Run as ``python -m tests.physics.determinism_probe`` from the repository root
(``tests/physics/test_determinism.py`` runs it under
every OpenBLAS kernel the CPU supports and compares): the paper study (eigenvalues and
error curve), one ``linear`` bench cell (RMSE of every estimator), and for every library
structure, both ``pairs`` and both orderings, the z -> r -> z round-trip error and the
finite-difference error of the analytic Jacobian A; the resting equilibria of the robots
on the ground; free equilibria of a large structure (find_equilibrium's sparse path).
"""

from __future__ import annotations

import ctypes
import glob
import itertools
import json
import os

import numpy as np

import tenseg_gym as tg
from tenseg_gym.studies.bench import BenchConfig, run_bench
from tenseg_gym.studies.paper import run_paper_study

STRUCTURES = ["x-paper", "x", "prism", "icosahedron", "tower-2"]
#: robots whose resting equilibrium on the ground is compared
RESTING = ["superball", "prism-robot"]


def openblas_core() -> str | None:
    """The kernel OpenBLAS chose (``OPENBLAS_CORETYPE`` or the CPU's), None if unknown."""
    folder = os.path.join(os.path.dirname(np.__file__), "..", "numpy.libs")
    for path in glob.glob(os.path.join(folder, "*openblas*")):
        lib = ctypes.CDLL(path)
        for name in ("scipy_openblas_get_corename64_", "openblas_get_corename64_"):
            function = getattr(lib, name, None)
            if function is not None:
                function.restype = ctypes.c_char_p
                return function().decode()
    return None


def jacobian_error(model: tg.TensegrityModel, rng: np.random.Generator) -> float:
    """max relative |A - A_fd| / |A| at a perturbed state (central differences)."""
    s = model.structure
    r = s.nodes + 0.03 * rng.standard_normal(s.nodes.shape)
    v = 0.15 * rng.standard_normal(s.nodes.shape)
    lin = model.linearize(r, v)
    n, eps = len(lin.x0), 1e-6
    A_fd = np.empty((n, n))
    for c in range(n):
        e = np.zeros(n)
        e[c] = eps
        A_fd[:, c] = (
            model.minimal_derivative(lin.x0 + e) - model.minimal_derivative(lin.x0 - e)
        ) / (2 * eps)
    return float(np.linalg.norm(lin.A - A_fd) / np.linalg.norm(lin.A))


def round_trip_error(model: tg.TensegrityModel, rng: np.random.Generator) -> float:
    """max |z(r(z)) - z| and |r(z(r)) - r| (m) at a perturbed configuration."""
    s = model.structure
    r = s.nodes + 0.03 * rng.standard_normal(s.nodes.shape)
    z = model.z(r)
    back = model.node_positions(z, model.com(r))
    return float(max(np.abs(back - r).max(), np.abs(model.z(back) - z).max()))


def free_equilibria() -> dict:
    """find_equilibrium's large-structure path (tower-7, 72 coordinates) from a perturbed
    start."""
    s = tg.load_structure("tower-7")
    r0 = s.nodes + 0.02 * np.random.default_rng(5).standard_normal(s.nodes.shape)
    return {"tower-7": tg.find_equilibrium(tg.TensegrityModel(s, pairs="members"), r0).tolist()}


def probe() -> dict:
    study = run_paper_study()
    config = BenchConfig(
        scenarios=[("x", "cable-lengths")],
        regimes=["linear"],
        estimators=["luenberger", "kalman", "ekf", "ukf"],
        seeds=2,
        steps=40,
        noise=[0.005],
        jobs=1,
        preset="determinism",
    )
    rows = run_bench(config, progress=False)["rows"]
    models = {}
    for name, pairs, ordering in itertools.product(
        STRUCTURES, ["all", "members"], ["node-major", "axis-major"]
    ):
        model = tg.TensegrityModel(tg.load_structure(name), pairs=pairs, ordering=ordering)
        rng = np.random.default_rng(7)
        models[f"{name}|{pairs}|{ordering}"] = {
            "round_trip": round_trip_error(model, rng),
            "jacobian": jacobian_error(model, rng),
            "N_sum": float(model.N.sum()),
            "N_weighted": float(np.sum(model.N * np.random.default_rng(1).random(model.N.shape))),
        }
    resting = {}
    for name in RESTING:
        model = tg.TensegrityModel(tg.load_structure(name), gravity=9.81, ground=tg.Ground())
        resting[name] = tg.find_equilibrium(model).ravel().tolist()
    return {
        "core": openblas_core(),
        "resting": resting,
        "free": free_equilibria(),
        "paper": {
            "open_loop": [[v.real, v.imag] for v in study.open_loop_eigenvalues],
            "closed_loop": [[v.real, v.imag] for v in study.closed_loop_eigenvalues],
            "error_norm": study.error_norm.tolist(),
        },
        "bench": {row["estimator"]: [row["rmse"], row["rmse_position_mm"]] for row in rows},
        "models": models,
    }


if __name__ == "__main__":
    print(json.dumps(probe()))
