"""The shape's second-order moments (``TensegritySystem.invariant_moments``) against
finite-difference Hessians and a Monte Carlo, and the second-order quotient EKF's report
(``estimators.SecondOrderQuotientEKF``)."""

from __future__ import annotations

import numpy as np
import pytest

import tenseg_gym as tg
from estimators import EKF, SecondOrderQuotientEKF, make_estimator
from tenseg_gym.sensing import CableLengthSensor, TensegritySystem, shape_map


def _system(name: str) -> TensegritySystem:
    model = tg.TensegrityModel(tg.load_structure(name))
    return TensegritySystem(model, 0.02, CableLengthSensor(), substeps=4, process_force_std=0.05)


def _state_and_covariance(system, rng):
    nodes = system.model.structure.nodes
    x = system.state(
        nodes + 0.02 * rng.standard_normal(nodes.shape), 0.1 * rng.standard_normal(nodes.shape)
    )
    L = 1e-3 * rng.standard_normal((system.dim_x, system.dim_x))
    return x, L @ L.T + 1e-8 * np.eye(system.dim_x)


def _hessians(system, x, eps=1e-4):
    """(2P, dim_x, dim_x) central second differences of the shape map."""
    n = system.dim_x
    basis = eps * np.eye(n)
    plus = x + basis[:, None, :] + basis[None, :, :]
    minus = x - basis[:, None, :] - basis[None, :, :]
    mixed1 = x + basis[:, None, :] - basis[None, :, :]
    mixed2 = x - basis[:, None, :] + basis[None, :, :]
    s = [
        shape_map(system, X.reshape(-1, n), jacobian=False)[0]
        for X in (plus, minus, mixed1, mixed2)
    ]
    H = (s[0] + s[1] - s[2] - s[3]).reshape(n, n, -1) / (4 * eps**2)
    return np.moveaxis(H, -1, 0)


@pytest.mark.parametrize("name", ["x", "prism"])
def test_moments_match_finite_difference_hessians(name):
    system = _system(name)
    x, P = _state_and_covariance(system, np.random.default_rng(1))
    s, J, b, T = system.invariant_moments(x, P)
    s_ref, J_ref = shape_map(system, x)
    np.testing.assert_array_equal(s, s_ref)
    np.testing.assert_array_equal(J, J_ref)
    H = _hessians(system, x)
    b_fd = 0.5 * np.einsum("pij,ji->p", H, P)
    HP = H @ P
    T_fd = 0.5 * np.einsum("pij,qji->pq", HP, HP)
    np.testing.assert_allclose(b, b_fd, rtol=1e-4, atol=1e-5 * np.abs(b_fd).max())
    np.testing.assert_allclose(T, T_fd, rtol=1e-4, atol=1e-5 * np.abs(T_fd).max())


def test_moments_match_a_monte_carlo_of_the_shape():
    """E[s] and Cov[s] of 200 000 draws of x ~ N(x, P) against s(x) + b and J P J^T + T."""
    system = _system("prism")
    x, _ = _state_and_covariance(system, np.random.default_rng(2))
    # 5 cm / 5 cm/s per node axis: wide enough for the second order to show in the mean
    P = system.state_covariance(0.05, 0.05)
    s, J, b, T = system.invariant_moments(x, P)
    draws = np.random.default_rng(3).multivariate_normal(x, P, size=200_000)
    S = shape_map(system, draws, jacobian=False)[0]
    linear_cov = J @ P @ J.T
    sd = np.sqrt(np.diag(linear_cov + T))
    sampling = 5 * sd / np.sqrt(draws.shape[0])  # 5 standard errors of the mean
    assert np.all(np.abs(S.mean(axis=0) - (s + b)) < sampling + 0.05 * np.abs(b))
    assert np.max(np.abs(b) / sampling) > 3  # the offset is seen above the sampling error
    cov = np.cov(S.T)
    np.testing.assert_allclose(cov, linear_cov + T, atol=0.05 * np.abs(linear_cov + T).max())


def test_second_order_report_carries_the_moments():
    system = _system("prism")
    x_eq = system.reference_state
    est = make_estimator("quotient-ekf-2", system, x0=x_eq, P0=system.state_covariance(0.02, 0.05))
    assert isinstance(est, SecondOrderQuotientEKF)
    rng = np.random.default_rng(4)
    y = system.h(x_eq) + 0.002 * rng.standard_normal(system.dim_y)
    est.update(y)
    x, P = est.x, est.P
    _, N, A = system.canonical(x)
    Pi = np.eye(system.dim_x) - N @ A
    s, J, b, T = system.invariant_moments(x, Pi @ P @ Pi.T)
    s_r, J_r = system.invariant(est.x_post)
    U = np.linalg.svd(J_r, full_matrices=False)[0][:, : np.linalg.matrix_rank(J_r)]
    # on the range of the shape's Jacobian, the report's first-order moments are the
    # second-order ones of the filter's own Gaussian
    np.testing.assert_allclose(U.T @ s_r, U.T @ (s + b), atol=1e-9)
    reported = U.T @ J_r @ est.P_post @ J_r.T @ U
    wanted = U.T @ (J @ P @ J.T + T) @ U
    np.testing.assert_allclose(reported, wanted, atol=2e-3 * np.abs(wanted).max())
    # the filter's own moments are not replaced
    assert not np.allclose(est.x_post, est.x)
    np.testing.assert_allclose(system.canonical(est.x_post)[0], est.x_post, atol=1e-12)


def test_second_order_report_needs_invariant_moments():
    system = _system("x")

    class Bare:  # the system without its invariant
        def __init__(self, inner):
            self._inner = inner
            for attr in ("dim_x", "dim_u", "dim_y", "dt", "Q", "R"):
                setattr(self, attr, getattr(inner, attr))

        def f(self, x, u):
            return self._inner.f(x, u)

        def F(self, x, u):
            return self._inner.F(x, u)

        def h(self, x):
            return self._inner.h(x)

        def H(self, x):
            return self._inner.H(x)

        def canonical(self, x):
            return self._inner.canonical(x)

    EKF(Bare(system))  # a valid system otherwise
    with pytest.raises(TypeError, match="invariant_moments"):
        SecondOrderQuotientEKF(Bare(system))
