"""Test systems shared by the estimator tests (no tensegrity)."""

from __future__ import annotations

import numpy as np

from estimators import CallableSystem, LinearSystem

G_OVER_L = 9.81
DAMPING = 0.3


def random_observable(rng: np.random.Generator, n: int = 4, m: int = 2, p: int = 2):
    """A random continuous (A, B, C) triple; retried until observable."""
    while True:
        A = rng.normal(size=(n, n))
        B = rng.normal(size=(n, m))
        C = rng.normal(size=(p, n))
        O = np.vstack([C @ np.linalg.matrix_power(A, k) for k in range(n)])
        if np.linalg.matrix_rank(O) == n:
            return A, B, C


def spring_chain(k: int = 3, stiffness: float = 2.0, damping: float = 0.1) -> LinearSystem:
    """k unit masses in a chain of springs to a wall; first mass position measured."""
    K = np.zeros((k, k))
    for i in range(k):
        K[i, i] = 2 * stiffness if i < k - 1 else stiffness
        if i + 1 < k:
            K[i, i + 1] = K[i + 1, i] = -stiffness
    A = np.block([[np.zeros((k, k)), np.eye(k)], [-K, -damping * np.eye(k)]])
    B = np.vstack([np.zeros((k, 1)), np.eye(k)[:, :1]])
    C = np.zeros((1, 2 * k))
    C[0, 0] = 1.0
    return LinearSystem(A=A, B=B, C=C, Q=0.01 * np.eye(2 * k), R=np.array([[1e-3]]))


def pendulum(dt: float = 0.05, q: float = 1e-2, r: float = 0.02**2, two_sensors: bool = False):
    """Damped pendulum, explicit Euler step, angle (and optionally sin-angle) measured.

    x = [theta (rad), omega (rad/s)], u = [torque / (m l^2)] (rad/s^2).
    """

    def f(x, u):
        th, om = x
        return np.array([th + dt * om, om + dt * (-G_OVER_L * np.sin(th) - DAMPING * om + u[0])])

    def F(x, u):
        th = x[0]
        return np.array([[1.0, dt], [-dt * G_OVER_L * np.cos(th), 1.0 - dt * DAMPING]])

    def G(x, u):
        return np.array([[0.0], [dt]])

    if two_sensors:

        def h(x):
            return np.array([x[0], np.sin(x[0]) + 0.5 * x[1]])

        def H(x):
            return np.array([[1.0, 0.0], [np.cos(x[0]), 0.5]])

        R = np.diag([r, 4 * r])
    else:

        def h(x):
            return np.array([x[0]])

        def H(x):
            return np.array([[1.0, 0.0]])

        R = np.array([[r]])
    # white angular acceleration noise of spectral density q (rad^2/s^3)
    Q = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    return CallableSystem(
        dim_x=2, dim_u=1, dim_y=R.shape[0], f=f, F=F, h=h, H=H, Q=Q, R=R, dt=dt, G=G
    )


def simulate(system, x0, T, rng, u=None):
    """Truth (T, n) and measurements (T, p) with the system's own Q and R."""
    n, p = system.dim_x, system.dim_y
    lq = np.linalg.cholesky(system.Q)
    lr = np.linalg.cholesky(system.R)
    xs, ys = np.zeros((T, n)), np.zeros((T, p))
    x = np.array(x0, dtype=float)
    for k in range(T):
        uk = np.zeros(system.dim_u) if u is None else u[k]
        xs[k] = x
        ys[k] = system.h(x) + lr @ rng.normal(size=p)
        x = system.f(x, uk) + lq @ rng.normal(size=n)
    return xs, ys


def kf_reference(A, B, c, C, d, Q, R, x0, P0, us, ys):
    """Plain numpy Kalman filter, update then predict; returns priors and posteriors."""
    x, P = x0.copy(), P0.copy()
    xs_post, Ps_post, xs_prior = [], [], []
    for u, y in zip(us, ys, strict=True):
        S = C @ P @ C.T + R
        K = P @ C.T @ np.linalg.inv(S)
        x = x + K @ (y - C @ x - d)
        IKH = np.eye(len(x)) - K @ C
        P = IKH @ P @ IKH.T + K @ R @ K.T
        xs_post.append(x.copy())
        Ps_post.append(P.copy())
        x = A @ x + B @ u + c
        P = A @ P @ A.T + Q
        xs_prior.append(x.copy())
    return np.array(xs_post), np.array(Ps_post), np.array(xs_prior)
