"""Estimator cost: microseconds per predict+update, beside a bare NumPy floor.

Run from the repository root::

    python benchmarks/estimator_speed.py            # full run, prints a table
    python benchmarks/estimator_speed.py --quick    # fewer repetitions
    python benchmarks/estimator_speed.py --json out.json

Systems: ``TensegritySystem(model, dt=0.01, sensor=CableLengthSensor(), substeps=1,
process_force_std=0.2)`` for
"x" (12 states) and "icosahedron" (66 states); the EKF is also timed with substeps=10
(then f is 10 kernel steps). Rows:

* ``floor``: bare NumPy predict+update with F, H, Q, R of the system at its reference
  state: x = F x; P = F P F^T + Q; S = H P H^T + R; K = P H^T S^-1 (solve);
  x += K (y - H x); P = (I - K H) P (I - K H)^T + K R K^T.
* ``model f+F``: the system's fused ``f_and_F`` alone (what the EKF's predict must pay
  for), and ``model h+H`` (``h_and_H``).
* ``luenberger``, ``kalman``, ``ekf``, ``ukf`` from ``make_estimator``. The steady-state
  designs need a detectable pair; cable lengths cannot see the rigid rotation (a
  marginally stable mode), so these two rows use NodeDistanceSensor on the cable pairs
  (same state, linear sensor) and say so in the sensor column.

BLAS runs on one thread (set here unless the environment says otherwise). The ratio
column is us/step divided by the floor of the same structure and run. The
cases of a structure are timed in interleaved rounds (best round per case,
``timing.interleaved``), so that machine load hits the floor and the estimators alike.
"""

from __future__ import annotations

import os

# one BLAS thread for NumPy's and for numba's (scipy's) BLAS alike, set before either
# loads: on 2 shared cores threading small products only adds noise to the ratios
for _variable in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_variable, "1")

import argparse  # noqa: E402

import numpy as np  # noqa: E402
from timing import interleaved  # noqa: E402

import tenseg_gym as tg  # noqa: E402
from estimators import make_estimator  # noqa: E402
from tenseg_gym import outputs  # noqa: E402
from tenseg_gym.sensing import CableLengthSensor, NodeDistanceSensor, TensegritySystem  # noqa: E402


def _floor(system):
    x0 = system.reference_state
    u0 = np.zeros(system.dim_u)
    F, H, Q, R = system.F(x0, u0), system.H(x0), system.Q, system.R
    y = system.h(x0)
    eye = np.eye(system.dim_x)
    state = {"x": x0.copy(), "P": 1e-4 * eye}

    def step():
        x, P = state["x"], state["P"]
        x = F @ x
        P = F @ P @ F.T + Q
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        x = x + K @ (y - H @ x)
        IKH = eye - K @ H
        state["x"], state["P"] = x, IKH @ P @ IKH.T + K @ R @ K.T

    return step


def _estimator_step(name, system, x_lin=None):
    x0 = system.reference_state
    kw = {"x_lin": x_lin} if x_lin is not None else {"P0": 1e-4 * np.eye(system.dim_x)}
    est = make_estimator(name, system, x0=x0, **kw)
    u = np.zeros(system.dim_u)
    rng = np.random.default_rng(0)
    ys = system.h(x0) + 1e-3 * rng.standard_normal((64, system.dim_y))
    count = [0]

    def step():
        count[0] += 1
        est.step(u, ys[count[0] % 64])

    return step


def _model_step(system, which):
    x0 = system.reference_state
    u = np.zeros(system.dim_u)
    rng = np.random.default_rng(1)
    xs = x0 + 1e-6 * rng.standard_normal((64, system.dim_x))  # defeat f/F caching
    count = [0]

    def fF():
        count[0] += 1
        system.f_and_F(xs[count[0] % 64], u)

    def hH():
        count[0] += 1
        system.h_and_H(xs[count[0] % 64])

    return fF if which == "f+F" else hH


def run(quick: bool = False) -> list[dict]:
    repeat = 3 if quick else 15
    rows = []
    for name in ("x", "icosahedron"):
        model = tg.TensegrityModel(tg.load_structure(name))
        noise = {"process_force_std": 0.2}
        system = TensegritySystem(model, 0.01, CableLengthSensor(), substeps=1, **noise)
        system10 = TensegritySystem(model, 0.01, CableLengthSensor(), substeps=10, **noise)
        cable_pairs = [
            (int(model.pi[k]), int(model.pj[k])) for k in np.flatnonzero(model.one_sided)
        ]
        linear = TensegritySystem(
            model, 0.01, NodeDistanceSensor(pairs=cable_pairs), substeps=1, **noise
        )
        number = (100 if quick else 400) if name == "x" else (20 if quick else 80)
        slow = max(number // 10, 3)
        cases = [
            ("floor (numpy)", "cable-length", 1, _floor(system), number),
            ("model f+F", "cable-length", 1, _model_step(system, "f+F"), number),
            ("model h+H", "cable-length", 1, _model_step(system, "h+H"), number),
            ("luenberger", "node-distance", 1,
             _estimator_step("luenberger", linear, linear.reference_state), number),
            ("kalman", "node-distance", 1,
             _estimator_step("kalman", linear, linear.reference_state), number),
            ("ekf", "cable-length", 1, _estimator_step("ekf", system), number),
            ("ukf", "cable-length", 1, _estimator_step("ukf", system), slow),
            ("model f+F", "cable-length", 10, _model_step(system10, "f+F"), slow),
            ("ekf", "cable-length", 10, _estimator_step("ekf", system10), slow),
        ]  # fmt: skip
        times = [1e6 * t for t in interleaved([(c[3], c[4]) for c in cases], repeat)]
        floor = times[0]
        for (label, sensor, substeps, _, _), us in zip(cases, times, strict=True):
            rows.append(
                {
                    "structure": name,
                    "states": system.dim_x,
                    "estimator": label,
                    "sensor": sensor,
                    "substeps": substeps,
                    "us_per_step": us,
                    "ratio_to_floor": us / floor,
                }
            )
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--json", metavar="FILE", help="also write the rows as JSON")
    args = parser.parse_args(argv)
    try:
        if args.json:
            outputs.check_output_file(args.json, "--json")
    except outputs.OutputPathError as exc:
        parser.error(str(exc))
    rows = run(quick=args.quick)
    head = f"{'structure':<12} {'states':>6} {'estimator':<14} {'sensor':<13} {'sub':>3}"
    print(f"{head} {'us/step':>10} {'x floor':>8}")
    for r in rows:
        print(
            f"{r['structure']:<12} {r['states']:>6} {r['estimator']:<14} {r['sensor']:<13} "
            f"{r['substeps']:>3} {r['us_per_step']:>10.1f} {r['ratio_to_floor']:>8.2f}"
        )
    if args.json:
        outputs.write_json(args.json, rows)


if __name__ == "__main__":
    main()
