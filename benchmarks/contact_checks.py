"""The figures behind the contact tests, printed: what ``tests/physics/test_contact.py``
asserts, with the measured values (README, "Gravity and ground contact").

1. A two-node bar (1 kg nodes, 10 mm spheres, mu_s = 0.5, mu_k = 0.4) sliding at
   v0 = 1 m/s: stopping distance against v0^2 / (2 mu_k g).
2. The bar on a slope (tilted gravity) at 0.8 atan(mu_s): largest drift over 10 s; at
   1.3 atan(mu_s): acceleration against g (sin - mu_k cos).
3. SUPERball dropped from 0.2 m, 4 s: normal force sum against the weight, deepest
   penetration against M g / k, largest energy rise between 10 ms samples.
4. SUPERball resting for 10 s: centre-of-mass drift, free and with one side's cables
   held 5 cm shorter (drift after the first 2 s).

Run from the repository root: ``python benchmarks/contact_checks.py`` (about a minute).
"""

from __future__ import annotations

import numpy as np

import tenseg_gym as tg

G = 9.81


def bar_model(gravity: np.ndarray | float) -> tg.TensegrityModel:
    structure = tg.structure_from_dict(
        {
            "name": "bar",
            "dim": 3,
            "node_mass": 1.0,
            "node_radius": 0.01,
            "nodes": {"a": [0.0, 0.0, 0.01], "b": [0.5, 0.0, 0.01]},
            "pair_groups": {"bar": [["a", "b"]]},
            "builders": {
                "bar": {"kind": "bar", "stiffness": 1e4, "damping": 5.0, "rest_length": 0.5}
            },
        }
    )
    ground = tg.Ground(static_friction=0.5, kinetic_friction=0.4)
    return tg.TensegrityModel(structure, gravity=gravity, ground=ground)


def sliding() -> None:
    model = bar_model(G)
    r0 = model.structure.nodes.copy()
    r0[:, 2] -= G / model.ground.stiffness
    v0 = np.zeros_like(r0)
    v0[:, 0] = 1.0
    state = model.initial_contact_state(r0)
    state[:, 3] = 0.0
    traj = tg.simulate(model, r0, v0, 1.0, 1e-4, contact_state=state, record_every=10)
    distance = model.com(traj.r[-1])[0] - model.com(r0)[0]
    expected = 1.0 / (2 * model.ground.kinetic_friction * G)
    print(f"sliding bar: stops after {distance:.5f} m, v0^2/(2 mu_k g) = {expected:.5f} m "
          f"({100 * (distance / expected - 1):+.2f} %)")  # fmt: skip


def slope() -> None:
    mu_s, mu_k = 0.5, 0.4
    for factor, t_final, dt in ((0.8, 10.0, 1e-3), (1.3, 1.0, 1e-4)):
        angle = factor * np.arctan(mu_s)
        gravity = G * np.array([np.sin(angle), 0.0, -np.cos(angle)])
        model = bar_model(gravity)
        r0 = model.structure.nodes.copy()
        r0[:, 2] -= G * np.cos(angle) / model.ground.stiffness
        traj = tg.simulate(model, r0, None, t_final, dt, record_every=int(round(0.01 / dt)))
        if factor < 1:
            drift = np.linalg.norm(traj.r[:, :, :2] - r0[:, :2], axis=-1).max()
            print(f"slope at {factor} atan(mu_s): largest drift in 10 s {drift * 1e3:.4f} mm")
        else:
            t, x = traj.t, model.com(traj.r)[:, 0]
            half = t >= 0.5
            acceleration = 2 * np.polyfit(t[half], x[half], 2)[0]
            expected = G * (np.sin(angle) - mu_k * np.cos(angle))
            error = 100 * (acceleration / expected - 1)
            print(f"slope at {factor} atan(mu_s): acceleration {acceleration:.4f} m/s^2, "
                  f"g (sin - mu_k cos) = {expected:.4f} ({error:+.2f} %)")  # fmt: skip


def robot() -> None:
    s = tg.load_structure("superball")
    model = tg.TensegrityModel(s, gravity=G, ground=tg.Ground())
    weight = model.masses.sum() * G
    r0 = s.nodes - s.nodes.min(axis=0) * [0, 0, 1] + [0, 0, s.node_radius[0] + 0.2]
    traj = tg.simulate(model, r0, None, 4.0, 1e-3, record_every=10)
    states = zip(traj.r, traj.v, traj.contact_states, strict=True)
    energies = np.array([model.energy(r, v, None, c) for r, v, c in states])
    normal, _ = model.contact_forces(traj.r[-1], traj.v[-1], traj.contact_state)
    print(f"SUPERball drop from 0.2 m, 4 s: normal sum {normal.sum():.4f} N vs weight "
          f"{weight:.4f} N ({100 * (normal.sum() / weight - 1):+.4f} %); deepest "
          f"{model.penetration(traj.r[-1]).max() * 1e3:.3f} mm (bound M g / k = "
          f"{weight / model.ground.stiffness * 1e3:.3f} mm); largest energy rise between "
          f"samples {np.diff(energies).max():.2e} J (energy {energies[0]:.2f} -> "
          f"{energies[-1]:.2f} J)")  # fmt: skip
    r_rest = tg.find_equilibrium(model)
    for held in (False, True):
        u = np.zeros(model.n_controls)
        if held:
            u[s.nodes[model.pi[model.actuated], 0] > 0] = -0.05
        traj = tg.simulate(model, r_rest, None, 10.0, 1e-3, controls=u, record_every=500)
        com = model.com(traj.r)
        start = 4 if held else 0
        drift = np.linalg.norm(com[start:, :2] - com[start, :2], axis=1).max()
        label = "one side's cables held 5 cm shorter, after 2 s" if held else "free"
        print(f"SUPERball at rest 10 s ({label}): COM drift {drift * 1e3:.4f} mm")


if __name__ == "__main__":
    sliding()
    slope()
    robot()
