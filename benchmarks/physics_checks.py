"""The physics checks' measured figures, as the README quotes them.

    python benchmarks/physics_checks.py

Prints: equilibrium residuals of the prestressed library structures; the largest
relative error of the analytic A, B against central finite differences over every
library structure, both ``pairs`` and both ``damping`` options; the energy drift of the
undamped two-sided structures under RK4 (10 s at dt = 1 ms and 0.25 ms); the angular
momentum left after 2 s with axial and with vector damping. The tests assert the
limits; this script shows the values.
"""

from __future__ import annotations

import itertools

import numpy as np

import tenseg_gym as tg
from tenseg_gym.physics.form_finding import structure_residual


def fd_error(model: tg.TensegrityModel, r, v, u, eps: float = 1e-6) -> float:
    lin = model.linearize(r, v, u)
    x0, n, k = lin.x0, lin.x0.size, u.size
    A = np.zeros((n, n))
    B = np.zeros((n, k))
    for c in range(n):
        e = np.zeros(n)
        e[c] = eps
        A[:, c] = model.minimal_derivative(x0 + e, u) - model.minimal_derivative(x0 - e, u)
    for c in range(k):
        e = np.zeros(k)
        e[c] = eps
        B[:, c] = model.minimal_derivative(x0, u + e) - model.minimal_derivative(x0, u - e)
    A /= 2 * eps
    B /= 2 * eps
    return max(
        np.linalg.norm(lin.A - A) / np.linalg.norm(lin.A),
        np.linalg.norm(lin.B - B) / np.linalg.norm(lin.B),
    )


def energy_drift(name: str, dt: float, rng: np.random.Generator) -> float:
    s = tg.load_structure(name).with_members(kind="spring", damping=0.0)
    model = tg.TensegrityModel(s)
    r0 = s.nodes + 0.02 * rng.standard_normal(s.nodes.shape)
    v0 = 0.1 * rng.standard_normal(s.nodes.shape)
    tr = tg.simulate(model, r0, v0, 10.0, dt, record_every=int(round(0.01 / dt)))
    energy = np.array([model.energy(r, v) for r, v in zip(tr.r, tr.v, strict=True)])
    return float(np.abs(energy - energy[0]).max() / energy[0])


def main() -> None:
    rng = np.random.default_rng(0)
    print("equilibrium residual (N):")
    for name in ["x", "prism", "icosahedron", "tower-10"]:
        s = tg.load_structure(name)
        residual = structure_residual(s)
        print(f"  {name:12s} {residual:.2e}")
    worst = 0.0
    for name, pairs, damping in itertools.product(
        ["x-paper", "x", "prism", "icosahedron", "tower-2"], ["all", "members"], ["axial", "vector"]
    ):
        s = tg.load_structure(name)
        model = tg.TensegrityModel(s, pairs=pairs, damping=damping)
        r = s.nodes + 0.03 * rng.standard_normal(s.nodes.shape)
        v = 0.15 * rng.standard_normal(s.nodes.shape)
        worst = max(worst, fd_error(model, r, v, 0.01 * rng.standard_normal(model.n_controls)))
    print(f"analytic A, B vs finite differences: largest relative error {worst:.1e}")
    print("relative energy drift, undamped two-sided, RK4, 10 s:")
    for name in ["x-paper", "x", "prism", "icosahedron"]:
        coarse = energy_drift(name, 1e-3, rng)
        fine = energy_drift(name, 2.5e-4, rng)
        print(f"  {name:12s} dt = 1 ms: {coarse:.1e}   dt = 0.25 ms: {fine:.1e}")
    print("angular momentum after 2 s / at start (RK4, dt = 1 ms, with a spin):")
    for name in ["x", "prism", "icosahedron"]:
        s = tg.load_structure(name)
        r0 = s.nodes + 0.03 * rng.standard_normal(s.nodes.shape)
        nodes3 = np.c_[s.nodes, np.zeros(len(s.nodes))] if s.dim == 2 else s.nodes
        v0 = np.cross(nodes3, [0, 0, 2.0])[:, : s.dim]
        kept = []
        for damping in ["axial", "vector"]:
            model = tg.TensegrityModel(s, damping=damping)
            tr = tg.simulate(model, r0, v0, 2.0, 1e-3, record_every=2000)
            start = model.angular_momentum(tr.r[0], tr.v[0])
            kept.append(
                np.linalg.norm(model.angular_momentum(tr.r[-1], tr.v[-1])) / np.linalg.norm(start)
            )
        print(f"  {name:12s} axial {kept[0]:.9f}   vector {kept[1]:.3f}")


if __name__ == "__main__":
    main()
