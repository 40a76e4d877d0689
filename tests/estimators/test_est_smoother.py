"""The RTS smoother: equal to a textbook RTS on a linear system, better than the filter."""

import numpy as np
import pytest

from estimators import EKF, UKF, LinearSystem, SmootherLog, as_nonlinear, discretize, smooth

from .est_helpers import pendulum, simulate, spring_chain


def _textbook_rts(A, C, Q, R, x0, P0, ys):
    """Kalman filter (update, then predict) and Rauch-Tung-Striebel smoother written
    from the equations: G_k = P_k|k A^T P_k+1|k^-1, x_k|N = x_k|k + G_k (x_k+1|N -
    x_k+1|k), P_k|N = P_k|k + G_k (P_k+1|N - P_k+1|k) G_k^T."""
    x, P = x0.copy(), P0.copy()
    xf, Pf, xp, Pp = [], [], [], []
    for k, y in enumerate(ys):
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x)
        P = (np.eye(len(x)) - K @ C) @ P
        xf.append(x.copy())
        Pf.append(P.copy())
        if k + 1 < len(ys):
            x = A @ x
            P = A @ P @ A.T + Q
            xp.append(x.copy())
            Pp.append(P.copy())
    xs, Ps = [None] * len(ys), [None] * len(ys)
    xs[-1], Ps[-1] = xf[-1], Pf[-1]
    for k in range(len(ys) - 2, -1, -1):
        G = Pf[k] @ A.T @ np.linalg.inv(Pp[k])
        xs[k] = xf[k] + G @ (xs[k + 1] - xp[k])
        Ps[k] = Pf[k] + G @ (Ps[k + 1] - Pp[k]) @ G.T
    return np.array(xs), np.array(Ps)


def _run(est, ys, u):
    log = SmootherLog()
    filtered = []
    for k, y in enumerate(ys):
        est.update(y)
        log.after_update(est)
        filtered.append(est.x_post.copy())
        if k + 1 < len(ys):
            est.predict(u)
            log.after_predict(est)
    return np.array(filtered), log.smooth()


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_smoother_equals_textbook_rts_on_a_linear_system(kind):
    continuous = spring_chain(k=2)
    lin = discretize(continuous, 0.1)
    lin = LinearSystem(A=lin.A, B=lin.B, C=lin.C, dt=0.1, Q=lin.Q + 1e-4 * np.eye(4), R=lin.R)
    rng = np.random.default_rng(3)
    system = as_nonlinear(lin)
    _, ys = simulate(system, np.ones(4), 60, rng)
    x0, P0 = np.zeros(4), np.eye(4)
    est = EKF(system, x0=x0, P0=P0) if kind == "ekf" else UKF(system, x0=x0, P0=P0)
    _, (xs, Ps) = _run(est, ys, np.zeros(1))
    ref_x, ref_P = _textbook_rts(lin.A, lin.C, lin.Q, lin.R, x0, P0, ys)
    np.testing.assert_allclose(xs, ref_x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(Ps, ref_P, rtol=0, atol=1e-10)


@pytest.mark.parametrize("kind", ["ekf", "ukf"])
def test_smoothed_rmse_below_filtered_on_a_pendulum(kind):
    system = pendulum(q=1e-3, r=0.05**2)
    rng = np.random.default_rng(11)
    truth, ys = simulate(system, np.array([0.8, 0.0]), 200, rng)
    P0 = np.diag([0.1, 0.1])
    x0 = np.array([0.5, 0.0])
    est = EKF(system, x0=x0, P0=P0) if kind == "ekf" else UKF(system, x0=x0, P0=P0)
    filtered, (xs, _) = _run(est, ys, np.zeros(1))
    rmse_f = np.sqrt(np.mean(np.sum((filtered - truth) ** 2, axis=1)))
    rmse_s = np.sqrt(np.mean(np.sum((xs - truth) ** 2, axis=1)))
    assert rmse_s < 0.8 * rmse_f, (rmse_s, rmse_f)


def test_smooth_rejects_bad_input():
    xf = np.zeros((3, 2))
    Pf = np.broadcast_to(np.eye(2), (3, 2, 2))
    xp = np.zeros((2, 2))
    Pp = np.broadcast_to(np.eye(2), (2, 2, 2))
    C = np.broadcast_to(np.eye(2), (2, 2, 2))
    smooth(xf, Pf, xp, Pp, C)  # fits
    with pytest.raises(ValueError, match="x_predicted must have shape"):
        smooth(xf, Pf, np.zeros((3, 2)), Pp, C)
    with pytest.raises(ValueError, match="cross contains NaN"):
        smooth(xf, Pf, xp, Pp, np.full((2, 2, 2), np.nan))
    with pytest.raises(ValueError, match="not positive definite"):
        smooth(xf, Pf, xp, -np.broadcast_to(np.eye(2), (2, 2, 2)), C)
    log = SmootherLog()
    with pytest.raises(ValueError, match="nothing recorded"):
        log.smooth()
