"""Estimation on a tensegrity fails loudly, not silently: the UKF from a diffuse prior,
sensor bounds that turn absurd readings into counted dropouts, refused non-positive rest
lengths and a prior too large for double precision."""

import numpy as np
import pytest

import tenseg_gym as tg
from estimators import EKF, UKF
from tenseg_gym.sensing import (
    CableLengthSensor,
    NodeDistanceSensor,
    NodePositionSensor,
    TensegritySystem,
    build_estimator,
    measurement_bound,
)
from tenseg_gym.sensing.rollout import rollout

DT, SUBSTEPS = 0.02, 10  # the envs' sample time and substeps


def _x_all_distances(**options):
    model = tg.TensegrityModel(tg.load_structure("x"))
    sensor = NodeDistanceSensor(pairs="all")
    return TensegritySystem(model, DT, sensor, substeps=SUBSTEPS, **options)


def _truth(system, seed, steps):
    rng = np.random.default_rng(seed)
    nodes = system.model.structure.nodes
    r0 = nodes + 0.02 * rng.standard_normal(nodes.shape)
    v0 = 0.1 * rng.standard_normal(nodes.shape)
    return rollout(system, r0, v0, steps, rng)


def _node_error(system, x_est, x_true):
    """Largest node position error (m), positions relative to the centre of mass."""
    r_est, _ = system.positions(x_est)
    r_true, _ = system.positions(x_true)
    return float(np.abs(r_est - r_true).max())


# ---------------------------------------------------------------- diffuse prior
@pytest.mark.parametrize("seed", [2, 13, 15])  # seeds on which the UKF used to end ~0.7 m off
def test_ukf_converges_from_a_diffuse_prior_like_the_ekf(seed):
    """P0 = 1e6 I, all node-distance vectors read at 1 cm, no process noise: after 500
    steps every node is within 1 cm of the truth (relative to the centre of mass)."""
    system = _x_all_distances()
    T = 500
    truth = _truth(system, seed, T)
    P0 = 1e6 * np.eye(system.dim_x)
    errors = {}
    for cls in (EKF, UKF):
        est = cls(system, x0=system.reference_state, P0=P0)
        for k in range(T):
            est.step(truth.u[k], truth.y[k])
        est.update(truth.y[T])
        errors[cls.name] = _node_error(system, est.x, truth.x[T])
        e = est.x - truth.x[T]
        assert e @ np.linalg.solve(est.P, e) < 100, "the covariance must cover the error"
        assert est.repairs == 0
    assert errors["ekf"] < 0.01 and errors["ukf"] < 0.01, errors
    assert est.diffuse_steps == 2  # the two predicts before the velocities were seen


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_prior_too_large_for_double_precision_is_refused(cls):
    system = _x_all_distances()
    truth = _truth(system, 0, 2)
    est = cls(system, x0=system.reference_state, P0=1e200 * np.eye(system.dim_x))
    with pytest.raises(ValueError, match="lost in round-off.*start from a smaller P0"):
        est.step(truth.u[0], truth.y[0])


# -------------------------------------------------------------- absurd readings
def test_every_sensor_declares_a_physical_range():
    model = tg.TensegrityModel(tg.load_structure("x"))
    size = np.hypot(0.5, 0.8)  # the X's diagonal, its largest node distance
    omega = np.sqrt(2 * 2000.0 / 0.2)  # the bars: stiffness 2000 N/m, nodes 0.2 kg
    distances = NodeDistanceSensor(pairs="all", rates=True)
    bound = distances.reading_bound(model)
    assert bound.shape == (distances.dim(model),) == (24,)
    np.testing.assert_allclose(bound[:12], 10 * size)
    np.testing.assert_allclose(bound[12:], 10 * size * omega)
    np.testing.assert_allclose(CableLengthSensor().reading_bound(model), np.full(4, 10 * size))
    np.testing.assert_allclose(NodePositionSensor().reading_bound(model), np.full(8, 1e3 * size))
    # readings of a real run are far inside
    system = _x_all_distances()
    truth = _truth(system, 0, 50)
    assert np.all(np.abs(truth.y) < 0.2 * system.sensor.reading_bound(system.model))
    np.testing.assert_array_equal(measurement_bound(system), bound[:12])


@pytest.mark.parametrize("name", ["ekf", "ukf", "kalman", "luenberger"])
def test_absurd_readings_are_counted_dropouts(name):
    """Readings of 1e6 m and 1e300 m from a 1 m structure: rejected like NaN dropouts and
    counted; the estimate is finite and equals the run in which they were missing."""
    system = _x_all_distances(process_force_std=0.02)
    T = 80
    truth = _truth(system, 1, T)
    glitch, dropped = truth.y.copy(), truth.y.copy()
    glitch[20, 3], dropped[20, 3] = 1e6, np.nan
    glitch[40, 5], dropped[40, 5] = -1e300, np.nan
    x_eq = system.reference_state
    P0 = system.state_covariance(0.02, 0.1)
    runs = {}
    for label, ys in (("glitch", glitch), ("dropped", dropped), ("full", truth.y)):
        est = build_estimator(name, system, x_eq, P0)
        with np.errstate(over="ignore"):  # the finite check squares 1e300 (and says so)
            for k in range(T):
                est.step(truth.u[k], ys[k])
                if label == "glitch" and k in (20, 40):
                    np.testing.assert_array_equal(est.rejected_rows, [3 if k == 20 else 5])
        runs[label] = est
    assert runs["glitch"].rejected == 2 and runs["dropped"].rejected == 0
    x = runs["glitch"].x
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(x, runs["dropped"].x, rtol=1e-10, atol=1e-12)
    assert _node_error(system, x, runs["full"].x) < 2e-3


def test_the_bound_can_be_switched_off():
    system = _x_all_distances()
    est = build_estimator("ekf", system, system.reference_state, np.eye(system.dim_x))
    assert est.measurement_bound is not None
    est = build_estimator(
        "ekf", system, system.reference_state, np.eye(system.dim_x), measurement_bound=np.inf
    )
    assert est.measurement_bound is None


# ---------------------------------------------------------- non-positive rest lengths
def test_the_sampled_system_refuses_a_control_that_leaves_a_rest_length_non_positive():
    model = tg.TensegrityModel(tg.load_structure("x"))
    u = np.zeros(model.n_controls)
    u[1] = -model.rest_length[model.actuated[1]] - 0.1
    system = TensegritySystem(model, DT, substeps=SUBSTEPS)
    for call in (
        lambda: system.f(system.reference_state, u),
        lambda: system.f_batch(system.reference_state[None], u),
        lambda: system.linearize(system.reference_state, u),
    ):
        with pytest.raises(ValueError, match=r"member 1 \(n1-n3.*rest lengths must stay > 0"):
            call()
