"""Dynamics against independent checks: energy, momentum, and two formulations."""

import itertools

import numpy as np
import pytest

import tenseg_gym as tg
from tests.tensegrity_helpers import perturbed_state


def undamped_two_sided(name):
    return tg.load_structure(name).with_members(kind="spring", damping=0.0)


def relative_energy_drift(model, trajectory):
    energy = np.array([model.energy(r, v) for r, v in zip(trajectory.r, trajectory.v, strict=True)])
    return np.abs(energy - energy[0]).max() / energy[0]


def test_energy_conserved_x_paper_rk4_dt_1ms_10s(rng):
    s = undamped_two_sided("x-paper")
    model = tg.TensegrityModel(s)
    r0, v0 = perturbed_state(s, rng, 0.05)
    tr = tg.simulate(model, r0, v0, 10.0, 1e-3, record_every=50)
    assert tr.r.shape == (201, 4, 2)
    assert relative_energy_drift(model, tr) <= 1e-6


@pytest.mark.parametrize("name", ["x", "prism", "icosahedron"])
def test_energy_conserved_library_rk4(name, rng):
    # Stiff bars: omega_max * dt sets RK4's energy error (~ (omega dt)^6 per step);
    # dt = 0.25 ms keeps omega dt ~ 0.035 for the 2000 N/m, 0.2 kg bars.
    s = undamped_two_sided(name)
    model = tg.TensegrityModel(s)
    r0, v0 = perturbed_state(s, rng, 0.02)
    tr = tg.simulate(model, r0, v0, 10.0, 2.5e-4, record_every=400)
    assert relative_energy_drift(model, tr) <= 1e-6


def test_symplectic_euler_energy_bounded(rng):
    s = undamped_two_sided("x-paper")
    model = tg.TensegrityModel(s)
    r0, v0 = perturbed_state(s, rng, 0.05)
    tr = tg.simulate(model, r0, v0, 100.0, 1e-3, integrator="symplectic-euler", record_every=100)
    energy = np.array([model.energy(r, v) for r, v in zip(tr.r, tr.v, strict=True)])
    first, last = energy[: len(energy) // 10], energy[-len(energy) // 10 :]
    # oscillates at O(dt) but does not drift: the last tenth looks like the first
    assert abs(last.mean() - first.mean()) < 0.2 * np.ptp(energy) + 1e-12
    assert np.ptp(energy) / energy[0] < 1e-2


@pytest.mark.parametrize("name", ["x", "prism", "icosahedron"])
def test_momentum(name, rng):
    s = tg.load_structure(name)
    r0, v0 = perturbed_state(s, rng, 0.03)
    nodes3 = np.c_[s.nodes, np.zeros(len(s.nodes))] if s.dim == 2 else s.nodes
    v0 = v0 + np.cross(nodes3, [0, 0, 2.0])[:, : s.dim]  # add a spin
    axial = tg.TensegrityModel(s, damping="axial")
    vector = tg.TensegrityModel(s, damping="vector")
    ta = tg.simulate(axial, r0, v0, 2.0, 1e-3, record_every=100)
    tv = tg.simulate(vector, r0, v0, 2.0, 1e-3, record_every=100)
    p0 = axial.linear_momentum(v0)
    L0 = axial.angular_momentum(r0, v0)
    for tr, model in ((ta, axial), (tv, vector)):
        p = np.array([model.linear_momentum(v) for v in tr.v])
        np.testing.assert_allclose(p, np.broadcast_to(p0, p.shape), atol=1e-10)
    La = np.array([axial.angular_momentum(r, v) for r, v in zip(ta.r, ta.v, strict=True)])
    Lv = np.array([vector.angular_momentum(r, v) for r, v in zip(tv.r, tv.v, strict=True)])
    scale = np.linalg.norm(L0)
    assert scale > 0.01
    # axial damping: central pair forces, no torque: L conserved. RK4 keeps linear
    # invariants to round-off but a quadratic one (L) only to its truncation error,
    # so the drift is small and shrinks like dt^4 when dt is halved.
    drift = np.abs(La - L0).max()
    assert drift <= 1e-7 * scale
    fine = tg.simulate(axial, r0, v0, 2.0, 5e-4, record_every=200)
    La_fine = np.array([axial.angular_momentum(r, v) for r, v in zip(fine.r, fine.v, strict=True)])
    assert np.abs(La_fine - L0).max() <= drift / 8
    # vector damping damps relative rotation too: L decays
    assert np.linalg.norm(Lv[-1]) < 0.9 * scale


def minimal_form_trajectory(model, r0, v0, t_final, dt):
    return tg.simulate(model, r0, v0, t_final, dt, form="node-distance", record_every=10)


@pytest.mark.parametrize("name", ["x-paper", "x", "prism"])
def test_node_distance_form_equals_node_position_form(name, rng):
    s = tg.load_structure(name)
    push = 0.3 * rng.standard_normal(s.nodes.shape)
    model = tg.TensegrityModel(s, gravity=9.81, external_forces=push)
    r0, v0 = perturbed_state(s, rng, 0.05)
    position_form = tg.simulate(model, r0, v0, 1.0, 1e-3, record_every=10)
    distance_form = minimal_form_trajectory(model, r0, v0, 1.0, 1e-3)
    np.testing.assert_allclose(distance_form.r, position_form.r, atol=1e-9)
    np.testing.assert_allclose(distance_form.v, position_form.v, atol=1e-8)
    # the centre of mass falls with g and is pushed by the sum of forces
    com_end = model.com(position_form.r[-1])
    expected = model.com(r0) + model.com(v0) + 0.5 * model.com_acceleration()
    np.testing.assert_allclose(com_end, expected, atol=1e-9)


def test_orderings_and_pairs_give_the_same_motion(rng):
    s = tg.load_structure("prism")
    r0, v0 = perturbed_state(s, rng, 0.1)  # large enough that some cables go slack
    runs = []
    slack_seen = False
    for pairs, ordering in itertools.product(["all", "members"], ["node-major", "axis-major"]):
        model = tg.TensegrityModel(s, pairs=pairs, ordering=ordering)
        tr = minimal_form_trajectory(model, r0, v0, 0.5, 1e-3)
        runs.append(tr.r)
        lengths = np.linalg.norm(tr.r[:, model.pj] - tr.r[:, model.pi], axis=-1)
        slack_seen |= bool(np.any((lengths < model.rest_length) & model.one_sided))
    for other in runs[1:]:
        np.testing.assert_allclose(other, runs[0], atol=1e-10)
    assert slack_seen, "the test should exercise slack cables"


def test_integrators_agree(rng):
    s = tg.load_structure("x")
    model = tg.TensegrityModel(s)
    r0, v0 = perturbed_state(s, rng, 0.02)
    rk4 = tg.simulate(model, r0, v0, 0.5, 1e-4, record_every=50)
    adaptive = tg.simulate(model, r0, v0, 0.5, 1e-4, integrator="adaptive", record_every=50)
    euler = tg.simulate(model, r0, v0, 0.5, 1e-5, integrator="symplectic-euler", record_every=500)
    np.testing.assert_allclose(rk4.r, adaptive.r, atol=1e-8)
    np.testing.assert_allclose(euler.r, rk4.r, atol=1e-4)


def test_controls_change_rest_lengths(rng):
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s)
    u = np.full(model.n_controls, -0.05)
    const = tg.simulate(model, s.nodes, None, 0.2, 1e-3, controls=u)
    table = tg.simulate(model, s.nodes, None, 0.2, 1e-3, controls=np.tile(u, (200, 1)))
    func = tg.simulate(model, s.nodes, None, 0.2, 1e-3, controls=lambda t: u)
    np.testing.assert_array_equal(const.r, table.r)
    np.testing.assert_array_equal(const.r, func.r)
    assert np.abs(const.r[-1] - s.nodes).max() > 1e-3  # shortened cables moved the nodes
    with pytest.raises(ValueError, match="controls must be"):
        tg.simulate(model, s.nodes, None, 0.2, 1e-3, controls=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="dt must be"):
        tg.simulate(model, s.nodes, None, 0.2, -1.0)
