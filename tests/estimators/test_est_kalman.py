import control
import numpy as np
import pytest

from estimators import LinearSystem, SteadyStateKalman, discretize
from tests.estimators.est_helpers import random_observable, spring_chain


def _random_discrete(seed=4):
    rng = np.random.default_rng(seed)
    A, B, C = random_observable(rng, n=4, m=2, p=2)
    A = 0.9 * A / np.max(np.abs(np.linalg.eigvals(A)))
    W = rng.normal(size=(4, 4))
    return LinearSystem(
        A=A,
        B=B,
        C=C,
        c=rng.normal(size=4),
        d=rng.normal(size=2),
        dt=0.1,
        Q=W @ W.T / 4 + 0.01 * np.eye(4),
        R=np.diag([0.2, 0.5]),
    )


def test_predictor_and_filter_forms_agree():
    s = _random_discrete()
    kf = SteadyStateKalman(s)
    L, P, _ = control.dlqe(s.A, np.eye(4), s.C, s.Q, s.R)
    np.testing.assert_allclose(kf.L, L, rtol=1e-10)
    np.testing.assert_allclose(s.A @ kf.K, L, rtol=1e-9, atol=1e-12)
    rng = np.random.default_rng(5)
    x_pred = np.zeros(4)  # predictor recursion x[k+1|k] = A x + B u + c + L (y - C x - d)
    for _ in range(200):
        u, y = rng.normal(size=2), rng.normal(size=2)
        kf.step(u, y)
        x_pred = s.A @ x_pred + s.B @ u + s.c + L @ (y - s.C @ x_pred - s.d)
        np.testing.assert_allclose(kf.x, x_pred, rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(s.A @ kf.x_post + s.B @ u + s.c, x_pred, rtol=1e-9, atol=1e-10)


def test_posterior_is_joseph_of_prior_and_steady():
    s = _random_discrete()
    kf = SteadyStateKalman(s)
    P, K, C, R = kf.P_prior, kf.K, s.C, s.R
    IKC = np.eye(4) - K @ C
    np.testing.assert_allclose(kf.P_posterior, IKC @ P @ IKC.T + K @ R @ K.T, rtol=1e-10)
    # steady state: predicting the posterior gives the prior back
    np.testing.assert_allclose(s.A @ kf.P_posterior @ s.A.T + s.Q, P, rtol=1e-8)
    kf.update(np.zeros(2))
    np.testing.assert_allclose(kf.P, kf.P_posterior)
    kf.predict(np.zeros(2))
    np.testing.assert_allclose(kf.P, kf.P_prior)


def test_continuous_system_is_discretised_with_van_loan():
    s = spring_chain()
    kf = SteadyStateKalman(s, dt=0.05)
    sd = discretize(s, 0.05)
    np.testing.assert_allclose(kf.discrete.Q, sd.Q)
    with pytest.raises(ValueError, match="needs dt"):
        SteadyStateKalman(s)
    with pytest.raises(ValueError, match="needs Q"):
        SteadyStateKalman(LinearSystem(A=s.A, B=s.B, C=s.C), dt=0.1)


def test_dropout_gain_is_steady_gain_of_reduced_system():
    s = _random_discrete()
    kf = SteadyStateKalman(s)
    red = SteadyStateKalman(
        LinearSystem(A=s.A, B=s.B, C=s.C[1:], c=s.c, d=s.d[1:], dt=s.dt, Q=s.Q, R=s.R[1:, 1:])
    )
    x0 = np.array([1.0, -1.0, 0.5, 0.0])
    kf.reset(x0)
    red.reset(x0)
    kf.update([np.nan, 0.7])
    red.update([0.7])
    np.testing.assert_allclose(kf.x, red.x, rtol=1e-10)
    np.testing.assert_allclose(kf.P, red.P, rtol=1e-10)
    np.testing.assert_array_equal(kf.rows, [1])
    before = kf.x.copy()
    kf.update([np.nan, np.nan])
    np.testing.assert_array_equal(kf.x, before)
    assert kf.y_res is None and kf.S is None


def test_dropout_to_undetectable_rows_falls_back_to_one_step_gain():
    # two undamped oscillators, each measured by its own sensor; losing sensor 0
    # leaves oscillator 0 unobservable on the unit circle (no DARE solution)
    A = np.zeros((4, 4))
    A[0, 1], A[1, 0], A[2, 3], A[3, 2] = 1.0, -1.0, 1.0, -4.0
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    s = discretize(LinearSystem(A=A, B=None, C=C, Q=0.01 * np.eye(4), R=0.1 * np.eye(2)), 0.1)
    kf = SteadyStateKalman(s)
    kf.update([np.nan, 0.3])
    C1, R1 = s.C[1:], s.R[1:, 1:]
    K = kf.P_prior @ C1.T @ np.linalg.inv(C1 @ kf.P_prior @ C1.T + R1)
    np.testing.assert_allclose(kf.x, K @ np.array([0.3]), rtol=1e-10)
