"""Estimators fail loudly, not silently: the UKF's numerics from a diffuse prior, absurd
readings rejected as dropouts and counted, covariance health (repair or a clear error)."""

import numpy as np
import pytest
from filterpy.kalman import unscented_transform

from estimators import EKF, UKF, CallableSystem, LinearModel, LinearSystem, make_estimator
from estimators._kalman_kernels import positive_definite
from estimators.base import INDEFINITE_RTOL
from estimators.ukf import DIFFUSE_SHRINK, centred_transform
from tests.estimators.est_helpers import pendulum, simulate

X0 = np.array([0.3, -0.1])
P0 = np.diag([0.05, 0.2])


# --------------------------------------------------------------- the unscented transform
@pytest.mark.parametrize("alpha", [1.0, 0.3, 1e-3])
def test_centred_transform_equals_filterpys(alpha):
    from filterpy.kalman import MerweScaledSigmaPoints

    rng = np.random.default_rng(0)
    n = 4
    A = rng.standard_normal((n, n))
    P = A @ A.T + 0.1 * np.eye(n)
    points = MerweScaledSigmaPoints(n, alpha=alpha, beta=2.0, kappa=0.0)
    sigmas = points.sigma_points(rng.standard_normal(n), P)
    Y = np.column_stack([np.sin(sigmas[:, 0]) + sigmas[:, 1] ** 2, np.exp(0.3 * sigmas[:, 2])])
    noise = np.diag([0.1, 0.2])
    mean, cov, D, m = centred_transform(Y, points.Wm[1], 2.0 - alpha**2, noise)
    ref_mean, ref_cov = unscented_transform(Y, points.Wm, points.Wc, noise)
    np.testing.assert_allclose(mean, ref_mean, rtol=1e-9, atol=1e-12)
    # filterpy's form cancels O(1/alpha^2) terms; the centred form does not
    np.testing.assert_allclose(cov, ref_cov, rtol=1e-6 if alpha < 0.01 else 1e-11)
    assert np.all(np.linalg.eigvalsh(cov - noise) >= -1e-12 * np.abs(cov).max())


def _redundant_linear(p0: float) -> tuple[LinearModel, np.ndarray]:
    """x = [position (3), velocity (3)], positions read twice at 1 cm: S = H P H^T + R has
    the condition number ~P0/R of a diffuse start with redundant sensors."""
    dt = 0.02
    A = np.block([[np.eye(3), dt * np.eye(3)], [np.zeros((3, 3)), np.eye(3)]])
    C = np.vstack([np.hstack([np.eye(3), np.zeros((3, 3))])] * 2)
    C[3:, :3] = np.array([[1.0, 1.0, 0.0], [0.0, 1.0, 1.0], [1.0, 0.0, 1.0]])
    system = LinearSystem(A=A, B=None, C=C, dt=dt, Q=1e-12 * np.eye(6), R=1e-4 * np.eye(6))
    return LinearModel(system), p0 * np.eye(6)


def test_ukf_first_update_from_a_diffuse_prior_is_the_exact_kalman_posterior():
    # before: P - K S K^T with an explicit inverse of S (cond ~1e10) put the position
    # variances ~1e3 times too high on the X tensegrity, indefinite elsewhere
    model, P0_ = _redundant_linear(1e6)
    y = np.array([0.1, -0.2, 0.3, -0.1, 0.1, 0.4])
    C, R = model.system.C, model.system.R
    # the information form is exact and well conditioned here (P0^-1 = 1e-6 I)
    exact = np.linalg.inv(np.linalg.inv(P0_) + C.T @ np.linalg.solve(R, C))
    x_exact = exact @ C.T @ np.linalg.solve(R, y)
    for est in (EKF(model, P0=P0_), UKF(model, P0=P0_)):
        est.update(y)
        # the covariance form cancels 1e6 down to 4e-5: ~eps * 1e6 / 4e-5 = 3e-6 relative
        np.testing.assert_allclose(est.P_post[:3, :3], exact[:3, :3], rtol=1e-4)
        np.testing.assert_allclose(est.P_post[3:, 3:], exact[3:, 3:], rtol=1e-12)
        np.testing.assert_allclose(est.x_post, x_exact, rtol=1e-6, atol=1e-12)
        assert est.repairs == 0 and positive_definite(est.P)


def test_ukf_linearises_the_predicts_of_a_diffuse_start_only():
    sys_ = pendulum(two_sensors=True)
    rng = np.random.default_rng(4)
    xs, ys = simulate(sys_, X0, 50, rng)
    diffuse = UKF(sys_, x0=[0.0, 0.0], P0=1e6 * np.eye(2))
    normal = UKF(sys_, x0=X0, P0=P0)
    for k in range(50):
        diffuse.step([0.0], ys[k])
        normal.step([0.0], ys[k])
    assert normal.diffuse_steps == 0
    assert 1 <= diffuse.diffuse_steps <= 3  # until the data have reached every direction
    assert np.linalg.norm(diffuse.x_post - normal.x_post) < 0.05
    assert DIFFUSE_SHRINK == 1e4


def test_ukf_rejects_negative_mean_shift_weight():
    with pytest.raises(ValueError, match="beta must be >= alpha"):
        UKF(pendulum(), alpha=2.0, beta=2.0)
    with pytest.raises(ValueError, match="kappa"):
        UKF(pendulum(), kappa=-2.0)


# ------------------------------------------------------------------ absurd readings
def _lin_pendulum():
    sys_ = pendulum(two_sensors=True)
    return sys_, sys_.linearize(X0, [0.0])


def _estimator(name, bound):
    sys_, lin = _lin_pendulum()
    if name in ("ekf", "ukf"):
        return make_estimator(name, sys_, x0=X0, P0=P0, measurement_bound=bound)
    return make_estimator(name, lin, x0=X0, measurement_bound=bound)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # all_finite's
@pytest.mark.parametrize("name", ["ekf", "ukf", "kalman", "luenberger"])
@pytest.mark.parametrize("absurd", [1e6, -1e300])
def test_absurd_reading_is_a_counted_dropout(name, absurd):
    sys_, _ = _lin_pendulum()
    rng = np.random.default_rng(5)
    xs, ys = simulate(sys_, X0, 60, rng)
    glitch, dropped = ys.copy(), ys.copy()
    glitch[20, 1] = absurd
    dropped[20, 1] = np.nan
    bound = [10.0, 10.0]  # rad and a sine plus rad/s: |y| <= 10 is physical
    est, ref, full = _estimator(name, bound), _estimator(name, bound), _estimator(name, bound)
    for k in range(60):
        est.step([0.0], glitch[k])
        ref.step([0.0], dropped[k])
        full.step([0.0], ys[k])
        if k == 20:
            np.testing.assert_array_equal(est.rejected_rows, [1])
            np.testing.assert_array_equal(est.rows, [0])
        elif k == 21:
            assert est.rejected_rows.size == 0
    assert est.rejected == 1 and ref.rejected == 0
    assert np.all(np.isfinite(est.x))
    np.testing.assert_allclose(est.x, ref.x, rtol=1e-12, atol=1e-14)  # exactly the dropout
    assert np.linalg.norm(est.x - full.x) < 0.05  # and close to the run that had the reading
    est.reset(X0)
    assert est.rejected == 0


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_a_model_that_blows_up_at_an_absurd_estimate_is_not_blamed_blindly():
    sys_ = pendulum()

    def f(x, u):  # overflows for an absurd state, as a stiff model does
        return sys_.f(x, u) * np.exp(min(abs(x[1]), 1e3))

    blowing = CallableSystem(
        dim_x=2, dim_u=1, dim_y=1, f=f, F=sys_.F, h=sys_.h, H=sys_.H, Q=sys_.Q, R=sys_.R,
        dt=sys_.dt,
    )  # fmt: skip
    est = EKF(blowing, x0=[0.0, 1e300], P0=P0)
    with pytest.raises(
        ValueError, match=r"system.f\(x, u\) contains NaN or inf.*max\|x\| = 1e\+300"
    ):
        est.predict([0.0])


def test_measurement_bound_validation_and_system_default():
    sys_ = pendulum(two_sensors=True)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        EKF(sys_, measurement_bound=[1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="> 0"):
        EKF(sys_, measurement_bound=[1.0, 0.0])
    with pytest.raises(ValueError, match="> 0"):
        EKF(sys_, measurement_bound=np.nan)
    assert EKF(sys_, measurement_bound=np.inf).measurement_bound is None

    class Bounded(CallableSystem):
        measurement_bound = np.array([5.0, 5.0])

    fields = {k: getattr(sys_, k) for k in ("dim_x", "dim_u", "dim_y", "f", "F", "h", "H")}
    bounded = Bounded(**fields, Q=sys_.Q, R=sys_.R, dt=sys_.dt, G=sys_.G)
    for name in ("ekf", "ukf"):
        est = make_estimator(name, bounded, x0=X0, P0=P0)
        np.testing.assert_array_equal(est.measurement_bound, [5.0, 5.0])
        est.update([0.3, 6.0])
        assert est.rejected == 1


# -------------------------------------------------------------- covariance health
@pytest.mark.parametrize("cls", [EKF, UKF])
def test_prior_too_large_for_double_precision_is_a_clear_error(cls):
    model, _ = _redundant_linear(1.0)
    est = cls(model, P0=1e200 * np.eye(6))
    with pytest.raises(ValueError, match="lost in round-off.*smaller P0"):
        est.update(np.zeros(6))


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_diffuse_but_representable_prior_stays_positive_definite(cls):
    model, P0_ = _redundant_linear(1e10)
    rng = np.random.default_rng(1)
    est = cls(model, P0=P0_)
    x = np.array([0.1, 0.2, -0.1, 0.5, -0.3, 0.2])
    for _ in range(50):
        y = model.h(x) + 0.01 * rng.standard_normal(6)
        est.step(None, y)
        assert positive_definite(est.P)
        x = model.f(x, np.zeros(0))
    assert np.linalg.norm(est.x - x) < 0.05


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_round_off_indefinite_P_is_repaired_and_counted(cls):
    sys_ = pendulum(q=0.0)  # no process noise to hide the defect
    est = cls(sys_, x0=X0, P0=P0)
    v = np.array([1.0, 2.0]) / np.sqrt(5)
    bad = np.outer(v, v) * 0.1 - 1e-12 * np.eye(2)  # min eigenvalue -1e-12: round-off
    est.kf.P = bad  # as if a step had produced it
    est.predict([0.0])
    assert est.repairs == 1
    assert positive_definite(est.P)


@pytest.mark.parametrize("cls", [EKF, UKF])
def test_grossly_indefinite_P_is_an_error_not_a_repair(cls):
    sys_ = pendulum()
    est = cls(sys_, x0=X0, P0=P0)
    est.kf.P = np.diag([0.1, -0.01])  # nothing round-off could do
    with pytest.raises(ValueError, match=f"{cls.name}: the covariance P .* indefinite beyond"):
        est.predict([0.0])
    assert INDEFINITE_RTOL == 1e-8


def test_non_finite_covariance_is_an_error():
    est = EKF(pendulum(), x0=X0, P0=P0)
    est.kf.P = np.array([[np.inf, 0.0], [0.0, 1.0]])
    with pytest.raises(ValueError, match="NaN or inf: the filter diverged"):
        est.predict([0.0])


def test_positive_definite_kernel_agrees_with_cholesky():
    rng = np.random.default_rng(2)
    for _ in range(50):
        n = int(rng.integers(1, 8))
        A = rng.standard_normal((n, n))
        P = A @ A.T + rng.uniform(-1.0, 1.0) * np.eye(n)
        try:
            np.linalg.cholesky(P)
            expected = True
        except np.linalg.LinAlgError:
            expected = False
        assert positive_definite(P) == expected
    assert not positive_definite(np.array([[np.nan]]))
    assert not positive_definite(np.zeros((2, 2)))
