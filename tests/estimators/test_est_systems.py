import numpy as np
import pytest
from scipy.integrate import quad_vec
from scipy.linalg import expm
from scipy.signal import cont2discrete

from estimators import LinearSystem, NonlinearSystem, as_nonlinear, discretize, van_loan, zoh
from tests.estimators.est_helpers import pendulum, spring_chain


def test_zoh_matches_cont2discrete_and_affine_term():
    rng = np.random.default_rng(0)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 2))
    C, c = rng.normal(size=(1, 3)), rng.normal(size=3)
    dt = 0.07
    Ad, Bd, cd = zoh(A, B, c, dt)
    ref = cont2discrete((A, B, C, np.zeros((1, 2))), dt, method="zoh")
    np.testing.assert_allclose(Ad, ref[0], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(Bd, ref[1], rtol=1e-12, atol=1e-12)
    # affine term = integral_0^dt expm(A s) ds @ c
    cd_ref = quad_vec(lambda s: expm(A * s) @ c, 0.0, dt)[0]
    np.testing.assert_allclose(cd, cd_ref, rtol=1e-10, atol=1e-12)


def test_discretize_keeps_C_R_and_sets_dt():
    sys_c = spring_chain()
    sys_d = discretize(sys_c, 0.1)
    assert sys_d.dt == 0.1 and sys_d.is_discrete
    np.testing.assert_array_equal(sys_d.C, sys_c.C)
    np.testing.assert_array_equal(sys_d.R, sys_c.R)
    with pytest.raises(ValueError, match="already discrete"):
        discretize(sys_d, 0.1)


def test_van_loan_scalar_closed_form():
    a, q, dt = -0.7, 3.0, 0.4
    Qd = van_loan([[a]], [[q]], dt)
    assert Qd[0, 0] == pytest.approx(q * (np.exp(2 * a * dt) - 1) / (2 * a), rel=1e-12)


def test_van_loan_matches_integral_and_small_dt_limit():
    rng = np.random.default_rng(1)
    A = rng.normal(size=(3, 3))
    W = rng.normal(size=(3, 3))
    Q = W @ W.T
    dt = 0.3
    ref = quad_vec(lambda s: expm(A * s) @ Q @ expm(A * s).T, 0.0, dt, epsabs=1e-13)[0]
    np.testing.assert_allclose(van_loan(A, Q, dt), ref, rtol=1e-9, atol=1e-12)
    small = 1e-5
    np.testing.assert_allclose(
        van_loan(A, Q, small), Q * small, atol=1e-4 * np.abs(Q).max() * small
    )


def test_linear_system_shape_errors_name_expected_shape():
    with pytest.raises(ValueError, match=r"B must have shape \(2, 1\)"):
        LinearSystem(A=np.eye(2), B=np.ones((3, 1)), C=np.eye(2))
    with pytest.raises(ValueError, match=r"C must be a 2-D \(p, 2\)"):
        LinearSystem(A=np.eye(2), B=None, C=np.ones(2))
    with pytest.raises(ValueError, match=r"c must have shape \(2,\)"):
        LinearSystem(A=np.eye(2), B=None, C=np.eye(2), c=np.ones(3))
    with pytest.raises(ValueError, match="positive semi-definite"):
        LinearSystem(A=np.eye(2), B=None, C=np.eye(2), Q=-np.eye(2))
    with pytest.raises(ValueError, match="NaN or inf"):
        LinearSystem(A=np.array([[np.nan]]), B=None, C=np.eye(1))
    s = LinearSystem(A=np.eye(2), B=None, C=np.eye(1, 2))
    assert (s.dim_x, s.dim_u, s.dim_y) == (2, 0, 1)


def test_callable_linearize_is_first_order_and_affine_exact():
    sys_ = pendulum()
    assert isinstance(sys_, NonlinearSystem)
    x0, u0 = np.array([0.4, -0.2]), np.array([0.1])
    lin = sys_.linearize(x0, u0)
    np.testing.assert_allclose(lin.A @ x0 + lin.B @ u0 + lin.c, sys_.f(x0, u0), atol=1e-14)
    np.testing.assert_allclose(lin.C @ x0 + lin.d, sys_.h(x0), atol=1e-14)
    dx = np.array([1e-4, -2e-4])
    err = lin.A @ (x0 + dx) + lin.B @ u0 + lin.c - sys_.f(x0 + dx, u0)
    assert np.linalg.norm(err) < 1e-7


def test_as_nonlinear_view_of_linear_system():
    sys_c = spring_chain()
    model = as_nonlinear(sys_c, dt=0.05)
    sys_d = discretize(sys_c, 0.05)
    x, u = np.arange(6.0), np.array([0.3])
    np.testing.assert_allclose(model.f(x, u), sys_d.A @ x + sys_d.B @ u + sys_d.c)
    np.testing.assert_allclose(model.H(x), sys_d.C)
    np.testing.assert_allclose(model.Q, sys_d.Q)
    with pytest.raises(ValueError, match="needs dt"):
        as_nonlinear(sys_c)
