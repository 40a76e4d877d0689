"""The posterior Cramér-Rao bound: the Kalman covariance on a linear-Gaussian model, the
inverse Fisher information of a static parameter, unobservable directions, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from estimators import EKF, CallableSystem, LinearSystem, as_nonlinear, discretize, pcrb
from tests.estimators.est_helpers import kf_reference, simulate, spring_chain


def _chain(two_outputs: bool = False) -> LinearSystem:
    """The spring chain, discretised at 0.05 s; optionally also the last mass's velocity."""
    s = discretize(spring_chain(k=3), 0.05)
    if not two_outputs:
        return s
    C = np.vstack([s.C, np.eye(6)[5]])
    return LinearSystem(A=s.A, B=s.B, C=C, c=s.c, dt=s.dt, Q=s.Q, R=np.diag([1e-3, 4e-3]))


def _kalman_covariances(s: LinearSystem, P0: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Time-varying Kalman posterior covariances (T+1, n, n); NaN rows of y dropped."""
    P, out = P0.copy(), []
    for k, yk in enumerate(y):
        if k:
            P = s.A @ P @ s.A.T + s.Q
        rows = np.flatnonzero(np.isfinite(yk))
        if rows.size:
            C, R = s.C[rows], s.R[np.ix_(rows, rows)]
            K = P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
            IKC = np.eye(P.shape[0]) - K @ C
            P = IKC @ P @ IKC.T + K @ R @ K.T
        out.append(P)
    return np.array(out)


def _assert_close(B: np.ndarray, P: np.ndarray, tol: float = 1e-10) -> None:
    """|B - P| <= tol * max|P| at every step (entry-wise, relative to the step's scale)."""
    for k in range(P.shape[0]):
        scale = np.abs(P[k]).max()
        assert np.abs(B[k] - P[k]).max() <= tol * scale, k


def test_linear_gaussian_bound_is_the_kalman_covariance_at_every_step(rng):
    s = _chain()
    model = as_nonlinear(s)
    P0 = np.diag([0.1, 0.2, 0.3, 0.05, 0.05, 0.05])
    us = rng.normal(size=(80, 1))
    x, y = simulate(model, np.ones(6), 80, rng, u=us)
    result = pcrb(s, x, P0, controls=us[:79])
    _, Ps, _ = kf_reference(s.A, s.B, s.c, s.C, s.d, s.Q, s.R, np.zeros(6), P0, us, y)
    _assert_close(result.B, Ps)
    np.testing.assert_allclose(result.mse, np.trace(Ps, axis1=1, axis2=2), rtol=1e-10)
    assert result.observable and result.runs == 1
    # and the package's EKF on the same model carries the same covariance
    ekf = EKF(model, x0=np.zeros(6), P0=P0)
    P_ekf = []
    for k in range(80):
        ekf.update(y[k])
        P_ekf.append(ekf.P_post.copy())
        ekf.predict(us[k])
    _assert_close(result.B, np.array(P_ekf))


def test_linear_bound_with_dropouts_and_several_runs(rng):
    s = _chain(two_outputs=True)
    P0 = 0.1 * np.eye(6)
    T1 = 60
    y = rng.normal(size=(3, T1, 2))
    y[:, 5:9, 0] = np.nan  # the position reading drops out
    y[:, 20:23, :] = np.nan  # every reading drops out
    y[1, 40, 1] = np.nan  # one run misses one more
    x = rng.normal(size=(3, T1, 6))
    result = pcrb(s, x, P0, measurements=y)
    expected = np.mean([_kalman_covariances(s, P0, y[m]) for m in range(3)], axis=0)
    _assert_close(result.B, expected)
    assert result.runs == 3


def _static_parameter(sigma: float) -> CallableSystem:
    """theta[k+1] = theta[k] (Q = 0, singular), y = g(theta) + v, g = theta + theta^3 / 2."""
    return CallableSystem(
        dim_x=1,
        dim_u=0,
        dim_y=1,
        f=lambda x, u: x.copy(),
        F=lambda x, u: np.eye(1),
        h=lambda x: x + 0.5 * x**3,
        H=lambda x: np.array([[1.0 + 1.5 * x[0] ** 2]]),
        Q=np.zeros((1, 1)),
        R=np.array([[sigma**2]]),
        dt=1.0,
    )


def test_static_parameter_bound_is_the_inverse_fisher_information():
    sigma, T1 = 0.1, 50
    system = _static_parameter(sigma)
    thetas = np.array([-0.7, 0.2, 1.3])
    x = np.repeat(thetas[:, None, None], T1, axis=1)  # (3, T+1, 1)
    k = np.arange(1, T1 + 1)
    fisher = (1.0 + 1.5 * thetas[:, None] ** 2) ** 2 / sigma**2 * k  # (3, T+1), y[0..k]
    P0 = 0.3**2
    result = pcrb(system, x, [[P0]])
    expected = np.mean(1.0 / (1.0 / P0 + fisher), axis=0)  # the mean of the per-run bounds
    np.testing.assert_allclose(result.B[:, 0, 0], expected, rtol=1e-8)
    np.testing.assert_allclose(result.mse, expected, rtol=1e-8)
    # an uninformative prior leaves the inverse Fisher information itself
    flat = pcrb(system, x[1], [[1e8]])
    np.testing.assert_allclose(flat.B[:, 0, 0], 1.0 / fisher[1], rtol=1e-8)


def _range_only(q: float) -> CallableSystem:
    """A point p in the plane, p[k+1] = p[k] + w, read by its range |p|: rotation-blind."""
    return CallableSystem(
        dim_x=2,
        dim_u=0,
        dim_y=1,
        f=lambda x, u: x.copy(),
        F=lambda x, u: np.eye(2),
        h=lambda x: np.array([np.hypot(*x)]),
        H=lambda x: (x / np.hypot(*x))[None],
        Q=q * np.eye(2),
        R=np.array([[0.01**2]]),
        dt=1.0,
    )


def _radius_jacobian(x: np.ndarray) -> np.ndarray:
    return (x / np.hypot(*x))[None]


def _rotation(x: np.ndarray) -> np.ndarray:
    return np.array([[-x[1]], [x[0]]])


def test_unobservable_rotation_gives_an_infinite_world_bound_and_a_finite_radius():
    sigma = 0.01
    system = _range_only(0.0)
    x = np.tile([0.6, 0.8], (30, 1))  # a static point at radius 1
    result = pcrb(system, x, 0.2**2 * np.eye(2), maps={"radius": _radius_jacobian, "p": np.eye(2)})
    assert not result.observable and result.undetectable.tolist() == [1]
    assert result.B is None
    assert np.isinf(result.mse).all()
    assert np.isinf(result.maps["p"]).all()
    # the radius is seen: its bound is the scalar one, 1 / (1 / s^2 + (k + 1) / sigma^2)
    expected = 1.0 / (1.0 / 0.2**2 + np.arange(1, 31) / sigma**2)
    np.testing.assert_allclose(result.maps["radius"], expected, rtol=1e-8)


def _random_walk_radius_bound(P0: float, q: float, r: float, steps: int) -> np.ndarray:
    """The scalar Kalman covariance of a random walk (q per step) read with noise r."""
    b, out = P0, []
    for k in range(steps):
        b = b + q if k else b
        b = b * r / (b + r)
        out.append(b)
    return np.array(out)


def test_a_symmetry_along_a_noisy_run_is_given_and_carried_exactly(rng):
    q, steps = 1e-4, 40
    system = _range_only(q)
    x = np.array([0.6, 0.8]) + np.cumsum(np.sqrt(q) * rng.normal(size=(steps, 2)), axis=0)
    maps = {"radius": _radius_jacobian}
    P0 = 0.04 * np.eye(2)
    found = pcrb(system, x, P0, maps=maps)
    # F = I carries the rotation direction at p[k] to p[k], not to p[k+1]: along a noisy
    # path the linearised pair sees it weakly, so it is not found ...
    assert found.observable
    given = pcrb(system, x, P0, maps=maps, unobservable=_rotation)
    assert given.B is None and np.isinf(given.mse).all()
    assert given.undetectable.tolist() == [1]
    # ... and given, it is carried exactly: the radius, a random walk of q per step read
    # with 0.01^2, has the scalar bound to second order in the step (|w| / |p|)^2 ~ 1e-4
    radius = _random_walk_radius_bound(0.04, q, 0.01**2, steps)
    np.testing.assert_allclose(given.maps["radius"], radius, rtol=2e-4)
    assert np.abs(found.maps["radius"] / radius - 1).max() > 0.01  # the artefact, unfixed
    # the prior along the rotation does not leak into the radius
    U0 = _rotation(x[0])
    wide = pcrb(system, x, P0 + U0 @ U0.T, maps=maps, unobservable=_rotation)
    np.testing.assert_allclose(wide.maps["radius"], given.maps["radius"], rtol=1e-9)


def _diagonal(a2: float) -> LinearSystem:
    """x1 read, x2 not: x2 decays with a2 per step (|a2| < 1: detectable) or not."""
    return LinearSystem(
        A=np.diag([0.9, a2]),
        B=None,
        C=np.array([[1.0, 0.0]]),
        dt=1.0,
        Q=np.diag([0.01, 0.01]),
        R=np.array([[0.1]]),
    )


def test_a_damped_unobservable_mode_keeps_a_finite_bound():
    x = np.zeros((100, 2))
    P0 = np.eye(2)
    stable = pcrb(_diagonal(0.5), x, P0)
    assert stable.observable and np.isfinite(stable.mse).all()
    y = np.zeros((100, 1))
    _assert_close(stable.B, _kalman_covariances(_diagonal(0.5), P0, y))
    # the bound of x2 is its stationary variance q / (1 - a^2): set by Q, not by P0
    np.testing.assert_allclose(stable.B[-1, 1, 1], 0.01 / (1 - 0.25), rtol=1e-10)
    # a slower decay, 0.9^29 = 0.047 over 30 steps: forgotten for detect_tol = 0.1, not 0.01
    assert pcrb(_diagonal(0.9), x[:30], P0).observable
    assert pcrb(_diagonal(0.9), x[:30], P0, detect_tol=0.01).undetectable.tolist() == [1]
    marginal = pcrb(_diagonal(1.0), x, P0, maps={"x1": [[1.0, 0.0]], "x2": [[0.0, 1.0]]})
    assert marginal.B is None and np.isinf(marginal.mse).all()
    assert np.isfinite(marginal.maps["x1"]).all() and np.isinf(marginal.maps["x2"]).all()
    np.testing.assert_allclose(marginal.maps["x1"], stable.B[:, 0, 0], rtol=1e-10)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"trajectories": np.zeros((10, 5))}, "trajectories must have shape"),
        ({"trajectories": np.zeros((2, 10, 6, 1))}, "trajectories must have shape"),
        ({"P0": np.eye(5)}, "P0 must have shape"),
        ({"P0": -np.eye(6)}, "P0 must be positive semi-definite"),
        ({"controls": np.zeros((10, 1))}, r"controls must have shape \(9, 1\)"),
        ({"measurements": np.zeros((10, 2))}, r"measurements must have shape \(10, 1\)"),
        ({"measurements": np.full((10, 1), np.inf)}, "NaN marks a dropout"),
        ({"maps": {"bad": np.eye(5)}}, "map 'bad' must give a"),
        ({"maps": {"bad": lambda x: np.full((1, 6), np.nan)}}, "map 'bad' gave"),
        ({"unobservable": lambda x: np.ones((5, 1))}, r"unobservable\(x\) must give"),
        ({"rtol": 0.0}, "rtol"),
        ({"detect_tol": -1.0}, "detect_tol"),
    ],
)
def test_bad_input_names_what_is_wrong(kwargs, message):
    args = {"trajectories": np.zeros((10, 6)), "P0": np.eye(6)} | kwargs
    with pytest.raises(ValueError, match=message):
        pcrb(_chain(), **args)


def test_non_finite_trajectory_names_run_and_step():
    x = np.zeros((2, 10, 6))
    x[1, 4, 2] = np.nan
    with pytest.raises(ValueError, match=r"run 1, step 4"):
        pcrb(_chain(), x, np.eye(6))
    with pytest.raises(ValueError, match="NonlinearSystem"):
        pcrb(object(), np.zeros((10, 6)), np.eye(6))
    with pytest.raises(ValueError, match="discretised"):
        pcrb(spring_chain(k=3), np.zeros((10, 6)), np.eye(6))
