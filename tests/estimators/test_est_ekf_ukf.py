import numpy as np
import pytest

from estimators import EKF, UKF, anees, anees_band, as_nonlinear, nees, rmse
from tests.estimators.est_helpers import kf_reference, pendulum, simulate, spring_chain

P0 = np.diag([0.2**2, 0.3**2])
X0_MEAN = np.array([0.8, 0.0])


def _run(est, xs, ys):
    T = len(xs)
    xp, Pp = np.zeros_like(xs), np.zeros((T, *est.P.shape))
    for k in range(T):
        est.update(ys[k])
        xp[k], Pp[k] = est.x_post, est.P_post
        est.predict(np.zeros(1))
    return xp, Pp


def _monte_carlo(make, M, T, seed, filter_system=None):
    sys_ = pendulum()
    fsys = sys_ if filter_system is None else filter_system
    rng = np.random.default_rng(seed)
    errs, nees_runs = np.zeros((M, T, 2)), np.zeros((M, T))
    for i in range(M):
        x0 = rng.multivariate_normal(X0_MEAN, P0)
        xs, ys = simulate(sys_, x0, T, rng)
        est = make(fsys)
        xp, Pp = _run(est, xs, ys)
        errs[i] = xp - xs
        nees_runs[i] = nees(errs[i], Pp)
    return errs, nees_runs


@pytest.fixture(scope="module")
def ekf_mc():
    return _monte_carlo(lambda s: EKF(s, x0=X0_MEAN, P0=P0), M=50, T=150, seed=11)


@pytest.fixture(scope="module")
def ukf_mc():
    return _monte_carlo(lambda s: UKF(s, x0=X0_MEAN, P0=P0), M=50, T=150, seed=11)


def test_ekf_error_converges(ekf_mc):
    errs, _ = ekf_mc
    per_step = rmse(errs, per_step=True)
    assert per_step[-30:].mean() < 0.2 * per_step[0]


def test_ekf_anees_in_chi2_band(ekf_mc):
    _, nees_runs = ekf_mc
    a = anees(nees_runs)
    lo, hi = anees_band(2, 50)
    inside = np.mean((a >= lo) & (a <= hi))
    assert inside >= 0.85  # 0.95 expected for a consistent filter
    assert 1.7 < a.mean() < 2.3  # E[NEES] = n = 2


def test_ekf_anees_flags_an_overconfident_model():
    wrong = pendulum(q=1e-3, r=0.005**2)  # filter believes 10x less process, 16x less sensor noise
    _, nees_runs = _monte_carlo(
        lambda s: EKF(s, x0=X0_MEAN, P0=P0), M=50, T=150, seed=11, filter_system=wrong
    )
    lo, hi = anees_band(2, 50)
    assert np.mean(anees(nees_runs)[20:] > hi) > 0.9


def test_ukf_converges_and_rmse_close_to_ekf(ekf_mc, ukf_mc):
    e_ekf, _ = ekf_mc
    e_ukf, nees_ukf = ukf_mc
    r_ekf, r_ukf = rmse(e_ekf[:, 20:]), rmse(e_ukf[:, 20:])
    assert abs(r_ukf - r_ekf) < 0.15 * r_ekf
    per_step = rmse(e_ukf, per_step=True)
    assert per_step[-30:].mean() < 0.2 * per_step[0]
    assert 1.5 < anees(nees_ukf).mean() < 2.5


def test_ekf_equals_handwritten_kalman_on_linear_system():
    s = spring_chain(k=2)
    model = as_nonlinear(s, dt=0.05)
    d = model.system
    rng = np.random.default_rng(2)
    T = 100
    us, ys = rng.normal(size=(T, 1)), rng.normal(size=(T, 1))
    x0, P0_ = rng.normal(size=4), np.eye(4) * 0.5
    ref_post, ref_Ppost, ref_prior = kf_reference(
        d.A, d.B, d.c, d.C, d.d, d.Q, d.R, x0, P0_, us, ys
    )
    ekf = EKF(model, x0=x0, P0=P0_)
    ukf = UKF(model, x0=x0, P0=P0_)
    for k in range(T):
        ekf.step(us[k], ys[k])
        ukf.step(us[k], ys[k])
        np.testing.assert_allclose(ekf.x_post, ref_post[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ekf.P_post, ref_Ppost[k], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(ekf.x, ref_prior[k], rtol=1e-9, atol=1e-12)
        # the unscented transform is exact for a linear model
        np.testing.assert_allclose(ukf.x_post, ref_post[k], rtol=1e-7, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("cls", [EKF, UKF])
def test_covariance_stays_symmetric_positive_definite(cls):
    sys_ = pendulum(two_sensors=True)
    rng = np.random.default_rng(8)
    T = 10_000
    xs, ys = simulate(sys_, X0_MEAN, T, rng)
    est = cls(sys_, x0=X0_MEAN, P0=P0)
    min_eig = np.inf
    for k in range(T):
        est.step([0.0], ys[k])
        P = est.P
        assert np.array_equal(P, P.T)
        if k % 50 == 0:
            min_eig = min(min_eig, np.linalg.eigvalsh(P).min())
            np.linalg.cholesky(P)
    assert min_eig > 0
    assert np.linalg.norm(est.x_post - xs[-1]) < 0.2


def test_ukf_survives_singular_p0():
    sys_ = pendulum()
    rng = np.random.default_rng(9)
    xs, ys = simulate(sys_, X0_MEAN, 200, rng)
    v = np.array([1.0, 2.0])
    singular = np.outer(v, v) * 0.01  # rank 1
    ukf = UKF(sys_, x0=X0_MEAN + 0.05, P0=singular)
    ukf.P = singular - 1e-12 * np.eye(2)  # a slightly indefinite assignment too
    for k in range(200):
        ukf.step([0.0], ys[k])
    assert np.all(np.isfinite(ukf.x))
    np.linalg.cholesky(ukf.P)
    assert abs(ukf.x_post[0] - xs[-1][0]) < 0.1


def test_ukf_alpha_must_be_positive():
    with pytest.raises(ValueError, match="alpha"):
        UKF(pendulum(), alpha=0.0)


def test_compiled_joseph_update_matches_the_textbook_forms():
    """The EKF's one-call update equals K = P H^T S^-1 and the unexpanded Joseph form."""
    from estimators._kalman_kernels import covariance_predict, joseph_update
    from estimators._linalg import joseph

    rng = np.random.default_rng(3)
    n, k = 9, 4
    A = rng.standard_normal((n, n))
    P = A @ A.T + 0.1 * np.eye(n)
    H = rng.standard_normal((k, n))
    R = np.diag(rng.uniform(0.1, 1.0, k))
    x, res = rng.standard_normal(n), rng.standard_normal(k)
    x_post, P_post, S, SI, K, lost, healthy = joseph_update(x, P, res, H, R)
    assert lost == -1 and healthy
    S_ref = H @ P @ H.T + R
    K_ref = P @ H.T @ np.linalg.inv(S_ref)
    np.testing.assert_allclose(S, S_ref, rtol=1e-13)
    np.testing.assert_allclose(SI @ S_ref, np.eye(k), atol=1e-12)
    np.testing.assert_allclose(K, K_ref, rtol=1e-10, atol=1e-13)
    np.testing.assert_allclose(x_post, x + K_ref @ res, rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(P_post, joseph(P, K_ref, H, R), rtol=1e-10, atol=1e-12)
    assert np.array_equal(P_post, P_post.T)
    F = rng.standard_normal((n, n))
    np.testing.assert_allclose(covariance_predict(F, P, np.eye(n)), F @ P @ F.T + np.eye(n))
    with pytest.raises(np.linalg.LinAlgError):
        joseph_update(x, np.zeros((n, n)), res, H, np.zeros((k, k)))
