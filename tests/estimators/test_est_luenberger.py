import numpy as np
import pytest
from scipy.linalg import expm, solve_continuous_are

from estimators import LinearSystem, Luenberger, discretize, observer_gain
from tests.estimators.est_helpers import random_observable, spring_chain


def _care_gain(A, C, Q, R):
    P = solve_continuous_are(A.T, C.T, Q, R)
    return P @ C.T @ np.linalg.inv(R), P


def test_gain_matches_scipy_care_random_system():
    A, _, C = random_observable(np.random.default_rng(3), n=5, m=1, p=2)
    Q, R = 100 * np.eye(5), 2 * np.eye(2)
    L, P = observer_gain(A, C, Q, R)
    L_ref, P_ref = _care_gain(A, C, Q, R)
    np.testing.assert_allclose(L, L_ref, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(P, P_ref, rtol=1e-8, atol=1e-10)


def test_gain_matches_care_on_spring_chain_and_is_stable():
    s = spring_chain(k=3)
    Q, R = 100 * np.eye(6), 2 * np.eye(1)
    obs = Luenberger(s, Q=Q, R=R, dt=0.01)
    L_ref, _ = _care_gain(s.A, s.C, Q, R)
    np.testing.assert_allclose(obs.L, L_ref, rtol=1e-8, atol=1e-10)
    assert np.all(obs.closed_loop_eigenvalues.real < 0)
    assert obs.P is None


def _chain_with_offset():
    base = spring_chain(k=2)
    return LinearSystem(A=base.A, B=base.B, C=base.C, c=np.array([0.0, 0.0, 0.5, -0.2]))


def test_error_follows_closed_loop_dynamics_at_rest():
    s = _chain_with_offset()
    dt, T = 0.01, 3000
    obs = Luenberger(s, Q=100 * np.eye(4), R=2 * np.eye(1), dt=dt)
    x_eq = np.linalg.solve(s.A, -s.c)  # plant at rest: A x + c = 0, u = 0
    e0 = np.full(4, 0.03)
    obs.reset(x_eq - e0)
    for _ in range(T):
        obs.step([0.0], s.C @ x_eq)
    e_ref = expm((s.A - obs.L @ s.C) * dt * T) @ e0
    np.testing.assert_allclose(x_eq - obs.x, e_ref, atol=1e-12)
    assert np.linalg.norm(x_eq - obs.x) < 1e-6 * np.linalg.norm(e0)


def _residual_error(dt, t_end=20.0):
    s = _chain_with_offset()
    obs = Luenberger(s, Q=100 * np.eye(4), R=2 * np.eye(1), dt=dt)
    plant = discretize(s, dt)
    x = np.full(4, 0.03)
    for k in range(int(round(t_end / dt))):
        u = np.array([np.sin(2.0 * k * dt)])
        obs.step(u, s.C @ x)
        x = plant.A @ x + plant.B @ u + plant.c
    return np.linalg.norm(x - obs.x), np.linalg.norm(x)


def test_error_on_moving_plant_shrinks_with_sample_time():
    # a moving plant seen through a held (ZOH) measurement leaves an O(dt) error
    e1, size = _residual_error(0.01)
    e2, _ = _residual_error(0.005)
    assert e1 < 0.05 * size
    assert 0.35 < e2 / e1 < 0.65


def test_discrete_system_uses_dlqe_predictor_gain():
    s = discretize(spring_chain(k=2), 0.05)
    obs = Luenberger(s, Q=np.eye(4), R=np.eye(1))
    assert np.all(np.abs(obs.closed_loop_eigenvalues) < 1)
    x = np.ones(4)
    for _ in range(600):
        obs.step(np.zeros(1), s.C @ x)
        x = s.A @ x + s.c
    assert np.linalg.norm(x - obs.x) < 1e-6


def test_given_gain_and_errors():
    s = spring_chain(k=2)
    L = np.ones((4, 1))
    np.testing.assert_array_equal(Luenberger(s, dt=0.1, L=L).L, L)
    with pytest.raises(ValueError, match=r"L must have shape \(4, 1\)"):
        Luenberger(s, dt=0.1, L=np.ones((4, 2)))
    with pytest.raises(ValueError, match="needs dt"):
        Luenberger(s)
    with pytest.raises(ValueError, match="needs Q"):
        Luenberger(LinearSystem(A=s.A, B=s.B, C=s.C), dt=0.1)


def test_partial_dropout_feeds_back_only_finite_rows():
    base = spring_chain(k=2)
    C2 = np.vstack([base.C, np.eye(4)[1:2]])
    s = LinearSystem(A=base.A, B=base.B, C=C2, Q=base.Q, R=np.eye(2))
    full = Luenberger(s, dt=0.05)
    reduced = Luenberger(
        LinearSystem(A=s.A, B=s.B, C=C2[:1], R=np.eye(1)), dt=0.05, L=full.L[:, :1]
    )
    x0 = np.array([0.1, 0.2, -0.1, 0.0])
    full.reset(x0)
    reduced.reset(x0)
    full.step([0.2], [0.5, np.nan])
    reduced.step([0.2], [0.5])
    np.testing.assert_allclose(full.x, reduced.x, rtol=1e-12)
    before = full.x.copy()
    full.update([np.nan, np.nan])  # open loop for this interval
    full.predict([0.0])
    open_loop = discretize(LinearSystem(A=s.A, B=s.B, C=s.C), 0.05)
    np.testing.assert_allclose(full.x, open_loop.A @ before, rtol=1e-12)


def test_undetectable_pair_raises_instead_of_returning_bogus_gain():
    A = np.zeros((4, 4))
    A[0, 1], A[1, 0], A[2, 3], A[3, 2] = 1.0, -1.0, 1.0, -4.0
    C = np.array([[0.0, 0, 1.0, 0]])  # oscillator 0 unobservable, undamped
    with pytest.raises(ValueError, match="not detectable"):
        observer_gain(A, C, np.eye(4), np.eye(1))
    sd = discretize(LinearSystem(A=A, B=None, C=C, Q=np.eye(4), R=np.eye(1)), 0.1)
    with pytest.raises(ValueError, match="not detectable"):
        Luenberger(sd)
