import numpy as np
import pytest

from estimators import EKF, UKF, CallableSystem, Luenberger, SteadyStateKalman
from tests.estimators.est_helpers import pendulum

X0 = np.array([0.3, -0.1])
P0 = np.diag([0.05, 0.2])


def _reduced(sys_, rows):
    rows = np.asarray(rows)
    return CallableSystem(
        dim_x=2, dim_u=1, dim_y=rows.size, f=sys_.f, F=sys_.F,
        h=lambda x: sys_.h(x)[rows], H=lambda x: sys_.H(x)[rows],
        Q=sys_.Q, R=sys_.R[np.ix_(rows, rows)], dt=sys_.dt,
    )  # fmt: skip


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_partial_nan_uses_only_finite_rows(cls):
    sys_ = pendulum(two_sensors=True)
    full = cls(sys_, x0=X0, P0=P0)
    red = cls(_reduced(sys_, [1]), x0=X0, P0=P0)
    for y in ([np.nan, 0.4], [np.nan, 0.35]):
        full.step([0.1], y)
        red.step([0.1], [y[1]])
        np.testing.assert_allclose(full.x_post, red.x_post, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(full.P_post, red.P_post, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(full.y_res, red.y_res, rtol=1e-12)
        assert full.S.shape == (1, 1)
        np.testing.assert_array_equal(full.rows, [1])


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_all_nan_skips_update(cls):
    est = cls(pendulum(two_sensors=True), x0=X0, P0=P0)
    est.step([0.0], [0.2, 0.1])
    x, P = est.x.copy(), est.P.copy()
    est.update([np.nan, np.nan])
    np.testing.assert_array_equal(est.x, x)
    np.testing.assert_array_equal(est.P, P)
    np.testing.assert_array_equal(est.x_post, x)
    assert est.y_res is None and est.S is None and est.rows is None


def _all_estimators():
    sys_ = pendulum(two_sensors=True)
    lin = sys_.linearize(X0, [0.0])
    return [
        EKF(sys_),
        UKF(sys_),
        SteadyStateKalman(lin),
        Luenberger(lin),
    ]


@pytest.mark.parametrize("est", _all_estimators(), ids=lambda e: e.name)
def test_bad_shapes_and_values_raise_clear_errors(est):
    with pytest.raises(ValueError, match=r"expected shape \(1,\)|must have shape \(1,\)"):
        est.predict([0.0, 1.0])
    with pytest.raises(ValueError, match=r"u is required: expected shape \(1,\)"):
        est.predict(None)
    with pytest.raises(ValueError, match="u contains NaN"):
        est.predict([np.nan])
    with pytest.raises(ValueError, match="u contains NaN or inf"):
        est.predict([np.inf])
    with pytest.raises(ValueError, match=r"y must have shape \(2,\), got shape \(3,\)"):
        est.update([0.0, 1.0, 2.0])
    with pytest.raises(ValueError, match=r"y must have shape \(2,\), got shape \(2, 1\)"):
        est.update(np.zeros((2, 1)))
    with pytest.raises(ValueError, match="inf"):
        est.update([np.inf, 0.0])
    with pytest.raises(ValueError, match=r"x0 must have shape \(2,\)"):
        est.reset(np.zeros(3))
    est.predict(0.5)  # scalar allowed when dim_u == 1
    assert np.all(np.isfinite(est.x))


def test_p0_validation():
    sys_ = pendulum()
    with pytest.raises(ValueError, match=r"P0 must have shape \(2, 2\)"):
        EKF(sys_, P0=np.eye(3))
    with pytest.raises(ValueError, match="P0 must be symmetric"):
        EKF(sys_, P0=np.array([[1.0, 0.5], [0.0, 1.0]]))


def test_system_type_error_is_clear():
    with pytest.raises(ValueError, match="expected a NonlinearSystem"):
        EKF(object())
    with pytest.raises(ValueError, match="needs a LinearSystem"):
        SteadyStateKalman(pendulum())


def test_dim_u_zero_accepts_none():
    base = pendulum()
    sys0 = CallableSystem(
        dim_x=2, dim_u=0, dim_y=1, f=lambda x, u: base.f(x, [0.0]),
        F=lambda x, u: base.F(x, [0.0]), h=base.h, H=base.H, Q=base.Q, R=base.R, dt=base.dt,
    )  # fmt: skip
    ekf = EKF(sys0, x0=X0)
    ekf.step(None, [0.2])
    ekf.predict(np.zeros(0))
    with pytest.raises(ValueError, match=r"u must have shape \(0,\)"):
        ekf.predict([1.0])


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_finite_check_is_exact_when_the_fast_path_overflows():
    """The one-dot-product finite check falls back to the entry-wise one: huge finite
    entries (whose squares overflow) pass, a single inf or NaN among them does not."""
    from estimators._checks import all_finite, as_vector

    huge = np.array([1e308, 1e308, -1e308, 1e308])
    assert not np.isfinite(huge @ huge) and all_finite(huge)
    matrix = np.full((3, 3), -1e200)
    assert all_finite(matrix)
    matrix[1, 2] = np.inf
    assert not all_finite(matrix)
    np.testing.assert_array_equal(as_vector(huge, 4, "y"), huge)
    for bad in (np.inf, np.nan):
        values = huge.copy()
        values[2] = bad
        assert not all_finite(values)
        with pytest.raises(ValueError, match="y contains NaN or inf"):
            as_vector(values, 4, "y")
    with_nan = huge.copy()
    with_nan[1] = np.nan
    assert np.isnan(as_vector(with_nan, 4, "y", allow_nan=True)[1])  # a dropout
    with_nan[3] = -np.inf
    with pytest.raises(ValueError, match=r"\+-inf"):
        as_vector(with_nan, 4, "y", allow_nan=True)


def test_fused_system_calls_with_wrong_shapes_raise_clear_errors():
    """A system's own f_and_F / h_and_H feed a compiled update without bounds checks:
    the EKF checks their shapes and dtype first."""
    base = pendulum()

    class Fused:
        def __init__(self, bad: str) -> None:
            self.bad = bad
            for name in ("dim_x", "dim_u", "dim_y", "dt", "Q", "R", "f", "F", "h", "H"):
                setattr(self, name, getattr(base, name))

        def f_and_F(self, x, u):
            F = self.F(x, u)
            return self.f(x, u), (F[:1] if self.bad == "F" else F)

        def h_and_H(self, x):
            H = np.asarray(self.H(x), dtype=float)
            return self.h(x), (H.astype(np.float32) if self.bad == "H" else H)

    est = EKF(Fused("F"), x0=np.zeros(2))
    with pytest.raises(ValueError, match=r"f_and_F\(x, u\) returned a Jacobian of shape"):
        est.predict(np.zeros(1))
    est = EKF(Fused("H"), x0=np.zeros(2))
    with pytest.raises(ValueError, match=r"h_and_H\(x\) returned a Jacobian of dtype float32"):
        est.update(np.zeros(base.dim_y))


def test_complex_readings_and_controls_are_refused():
    system = pendulum()
    ekf = EKF(system)
    with pytest.raises(ValueError, match="y must be real"):
        ekf.update(np.full(system.dim_y, 0.1 + 0.2j))
    with pytest.raises(ValueError, match="must be real"):
        ekf.predict(np.full(system.dim_u, 1j))
