"""The stable time step: a bound that never underestimates, and checks that use it."""

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics.stability import STABILITY_LIMIT, fastest_rate, max_stable_step
from tenseg_gym.sensing import CableLengthSensor, TensegritySystem
from tests.tensegrity_helpers import LIBRARY


@pytest.mark.parametrize("name", LIBRARY)
@pytest.mark.parametrize("damping", ["axial", "vector"])
def test_the_rate_bound_is_above_every_eigenvalue(name, damping):
    model = tg.TensegrityModel(tg.load_structure(name), damping=damping)
    true = np.abs(np.linalg.eigvals(model.linearize(model.structure.nodes).A)).max()
    bound = fastest_rate(model)
    assert true <= bound <= 2.0 * true  # never below, and not wildly above


def test_rk4_is_stable_inside_the_limit_and_refused_beyond_the_true_one():
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s, damping="axial")
    true_limit = (
        STABILITY_LIMIT["rk4"] / np.abs(np.linalg.eigvals(model.linearize(s.nodes).A)).max()
    )
    r0 = s.nodes + 0.01 * np.random.default_rng(0).standard_normal(s.nodes.shape)
    inside = tg.simulate(model, r0, None, 2.0, 0.95 * max_stable_step(model))
    assert np.abs(inside.r).max() < 2.0
    with pytest.raises(ValueError, match="stability limit"):
        tg.simulate(model, r0, None, 2.0, 1.5 * true_limit)


def test_checks_name_the_largest_stable_step():
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s)
    limit = max_stable_step(model)
    with pytest.raises(ValueError, match=f"use at most {limit:.4g} s"):
        tg.simulate(model, s.nodes, None, 1.0, 0.03)
    with pytest.raises(ValueError, match="stability limit"):
        TensegritySystem(model, 0.02, CableLengthSensor(), substeps=1)
    TensegritySystem(model, 0.02, CableLengthSensor(), substeps=2)  # 10 ms: fine
    with pytest.raises(ValueError, match="frame_skip"):
        gym.make("TensegGym/Prism-v0", frame_skip=1)
    with pytest.raises(ValueError, match="whole number"):
        gym.make("TensegGym/Prism-v0", frame_skip=1.9)
    # the adaptive integrator chooses its own steps
    tg.simulate(model, s.nodes, None, 0.1, 0.03, integrator="adaptive")


def test_simulate_stops_on_a_state_that_blows_up():
    """A structure that is stable at the reference but made unstable by a huge push: the
    check of the step passes, the run diverges, and simulate says so."""
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s)
    v0 = np.zeros_like(s.nodes)
    v0[0] = [1e9, 0, 0]
    with pytest.raises(RuntimeError, match="diverged at t ="):
        tg.simulate(model, s.nodes, v0, 0.5, 1e-3)


def test_controls_that_leave_a_rest_length_non_positive_are_refused_everywhere():
    s = tg.load_structure("x")
    model = tg.TensegrityModel(s)
    u = np.zeros(model.n_controls)
    u[1] = -model.rest_length[model.actuated[1]] - 0.1
    table = np.zeros((100, model.n_controls))
    table[50] = u
    with pytest.raises(ValueError, match="rest lengths must stay > 0"):
        tg.simulate(model, s.nodes, None, 0.1, 1e-3, controls=table)
    system = TensegritySystem(model, 0.02, CableLengthSensor(), substeps=10)
    with pytest.raises(ValueError, match="rest lengths must stay > 0"):
        system.f_and_F(system.reference_state, u)  # the EKF's unchecked fast path
