import numpy as np
import pytest

from estimators import (
    EKF,
    UKF,
    Estimator,
    Luenberger,
    SteadyStateKalman,
    available_estimators,
    make_estimator,
    register_estimator,
)
from tests.estimators.est_helpers import pendulum, spring_chain

X0 = np.array([0.2, 0.0])


def test_builtins_are_listed():
    assert {"luenberger", "kalman", "ekf", "ukf"} <= set(available_estimators())


@pytest.mark.parametrize(
    ("name", "cls"),
    [("luenberger", Luenberger), ("kalman", SteadyStateKalman), ("ekf", EKF), ("ukf", UKF)],
)
def test_make_from_nonlinear_system(name, cls):
    est = make_estimator(name, pendulum(), x0=X0, P0=0.1 * np.eye(2))
    assert isinstance(est, cls) and est.name == name
    np.testing.assert_array_equal(est.x, X0)
    est.step([0.0], [0.21])
    assert est.x.shape == (2,) and np.all(np.isfinite(est.x))


@pytest.mark.parametrize("name", ["luenberger", "kalman", "ekf", "ukf"])
def test_make_from_continuous_linear_system(name):
    s = spring_chain(k=2)
    est = make_estimator(name, s, dt=0.05, x0=np.ones(4))
    est.step([0.0], [1.0])
    assert est.x.shape == (4,)


def test_paper_style_luenberger_weights():
    s = spring_chain(k=2)
    est = make_estimator("luenberger", s, dt=0.01, Q=100 * np.eye(4), R=2 * np.eye(1))
    assert np.all(est.closed_loop_eigenvalues.real < 0)


def test_unknown_name_lists_choices():
    """The message lists every registered name, sorted (the built-ins, and whatever else
    is registered: tenseg_gym adds its anchored filters when imported)."""
    with pytest.raises(ValueError, match="unknown estimator 'pf'; choose one of: ") as caught:
        make_estimator("pf", pendulum())
    listed = str(caught.value).split("choose one of: ")[1].split(", ")
    assert listed == sorted(listed) == available_estimators()
    assert {"ekf", "kalman", "luenberger", "quotient-ekf", "quotient-ekf-2", "ukf"} <= set(listed)


def test_linearisation_point_required_and_register():
    with pytest.raises(ValueError, match="x_lin"):
        make_estimator("kalman", pendulum())

    def factory(system, **kw):
        return EKF(system, **kw)

    register_estimator("test-ekf", factory)
    try:
        assert isinstance(make_estimator("test-ekf", pendulum()), Estimator)
        with pytest.raises(ValueError, match="already registered"):
            register_estimator("test-ekf", factory)
    finally:
        from estimators import registry

        registry._REGISTRY.pop("test-ekf")
