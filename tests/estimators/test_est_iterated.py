"""The iterated EKF (``EKF(iterations=k)``, ``"iekf"``): equal to the EKF where h is linear;
on a curved h its update lands on the posterior mode (checked against scipy's minimiser
of the MAP cost), where the EKF's single step can even raise the cost above the prior's."""

import dataclasses

import numpy as np
import pytest
import scipy.optimize

from estimators import EKF, IEKF_ITERATIONS, CallableSystem, as_nonlinear, make_estimator
from estimators.iterated import map_cost, posterior_mode
from tests.estimators.est_helpers import spring_chain


def _curved_system(r_std: float = 0.1) -> CallableSystem:
    """x (2,) held still (tiny Q); y = exp(x_0) + x_1, curved along x_0."""

    def h(x):
        return np.array([np.exp(x[0]) + x[1]])

    def H(x):
        return np.array([[np.exp(x[0]), 1.0]])

    return CallableSystem(
        dim_x=2, dim_u=0, dim_y=1,
        f=lambda x, u: x.copy(), F=lambda x, u: np.eye(2), h=h, H=H,
        Q=1e-12 * np.eye(2), R=np.array([[r_std**2]]), dt=1.0,
    )  # fmt: skip


def _cost(x, x0, P, y, system):
    return map_cost(x, x0, np.linalg.cholesky(P), y, system.h(x), np.linalg.cholesky(system.R))


def test_iterated_ekf_equals_the_ekf_on_a_linear_system():
    system = as_nonlinear(spring_chain(), 0.05)
    rng = np.random.default_rng(4)
    plain = EKF(system, x0=np.zeros(6), P0=np.eye(6))
    iterated = EKF(system, x0=np.zeros(6), P0=np.eye(6), iterations=5)
    for k in range(40):
        y = rng.normal(size=1) if k % 7 else np.array([np.nan])  # with dropouts
        u = rng.normal(size=1)
        for est in (plain, iterated):
            est.update(y)
            est.predict(u)
        np.testing.assert_allclose(iterated.x, plain.x, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(iterated.P, plain.P, rtol=1e-10, atol=1e-14)
        if iterated.y_res is not None:  # the innovation and its covariance too
            np.testing.assert_allclose(iterated.y_res, plain.y_res, rtol=1e-9, atol=1e-13)
            np.testing.assert_allclose(iterated.S, plain.S, rtol=1e-12)
            assert iterated.last_steps == 1  # one Gauss-Newton step reaches the mode


def test_iterated_update_lands_on_the_posterior_mode():
    """A reading far out on a curved h, with a wide prior: the EKF's one step, linearised
    at the prior mean, overshoots (its MAP cost above even the prior mean's); the
    iterated EKF's mean is scipy's minimiser of the cost and its cost the lowest."""
    system = _curved_system()
    x0, P0 = np.zeros(2), np.eye(2)
    y = np.array([np.exp(2.0)])
    ekf = EKF(system, x0=x0, P0=P0)
    iekf = make_estimator("iekf", system, x0=x0, P0=P0)
    assert iekf.iterations == IEKF_ITERATIONS
    ekf.update(y)
    iekf.update(y)
    best = scipy.optimize.minimize(
        lambda x: _cost(x, x0, P0, y, system), iekf.x, method="BFGS", options={"gtol": 1e-10}
    )
    np.testing.assert_allclose(iekf.x, best.x, atol=1e-6)
    assert iekf.last_steps > 1
    # its innovation is the reading's, linearised at the mode x_m
    H_m = system.H(iekf.x)
    np.testing.assert_allclose(
        iekf.y_res, y - system.h(iekf.x) - H_m @ (x0 - iekf.x), rtol=1e-12, atol=1e-12
    )
    cost_prior = _cost(x0, x0, P0, y, system)
    cost_ekf = _cost(ekf.x, x0, P0, y, system)
    cost_iekf = _cost(iekf.x, x0, P0, y, system)
    assert cost_ekf > cost_prior > cost_iekf
    # the covariance update is linearised at the mode (not at the prior, as the EKF's)
    H = system.H(iekf.x)
    expected = P0 - P0 @ H.T @ np.linalg.solve(H @ P0 @ H.T + system.R, H @ P0)
    np.testing.assert_allclose(iekf.P, expected, rtol=1e-9, atol=1e-12)
    assert np.abs(ekf.P - expected).max() > 1e-3


def test_the_search_lowers_the_cost_at_every_step_past_an_overflowing_step():
    """A reading so far out that the full Gauss-Newton step from the prior lands where h
    overflows (the EKF's mean: x_0 ~ 995, exp(995) = inf): the line search halves it
    until the cost falls, every iterate's cost is below the last, and the search ends at
    scipy's minimiser of the cost."""
    system = _curved_system()
    x0, P0, y = np.zeros(2), np.eye(2), np.array([2000.0])
    ekf = EKF(system, x0=x0, P0=P0)
    ekf.update(y)
    assert ekf.x[0] > 700  # exp overflows there
    mode, _, _, costs = posterior_mode(
        x0, P0, y, system.R, lambda x: (system.h(x), system.H(x)), IEKF_ITERATIONS
    )
    assert len(costs) > 2 and np.all(np.diff(costs) < 0)
    best = scipy.optimize.minimize(
        lambda x: _cost(x, x0, P0, y, system), mode, method="BFGS", options={"gtol": 1e-10}
    )
    np.testing.assert_allclose(mode, best.x, atol=1e-6)
    iekf = make_estimator("iekf", system, x0=x0, P0=P0)
    iekf.update(y)  # the filter takes the same search
    np.testing.assert_array_equal(iekf.x, mode)
    assert iekf.last_steps == len(costs) - 1


def test_a_round_off_indefinite_prior_is_repaired_as_the_ekf_repairs_it():
    system = _curved_system()
    P0 = np.diag([1.0, -1e-12])  # indefinite by round-off only
    ekf, iekf = EKF(system, P0=np.eye(2)), EKF(system, P0=np.eye(2), iterations=5)
    for est in (ekf, iekf):
        est.P = P0
        est.update(np.array([1.5]))
        assert est.repairs == 1
        assert np.linalg.eigvalsh(est.P)[0] > 0


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3"])
def test_iterations_must_be_a_whole_number(bad):
    with pytest.raises(ValueError, match="iterations must be a whole number"):
        EKF(_curved_system(), x0=np.ones(2), iterations=bad)


def test_only_the_ekf_takes_iterations():
    system = _curved_system()
    assert make_estimator("ekf", system, iterations=3).iterations == 3
    with pytest.raises(ValueError, match="quotient-ekf takes no iterations"):
        make_estimator("quotient-ekf", system, iterations=3)


def test_the_iterated_ekf_needs_a_positive_definite_r():
    system = dataclasses.replace(_curved_system(), R=np.zeros((1, 1)))  # a noise-free reading
    EKF(system, x0=np.ones(2))
    with pytest.raises(ValueError, match="system.R must be positive definite"):
        EKF(system, x0=np.ones(2), iterations=2)
