"""The invariant-map NEES: rank from the SVD, chi-square statistics, bad input."""

import numpy as np
import pytest
from scipy.stats import chi2

from estimators import anees_band, invariant_nees, mapped_nees


def test_mapped_nees_of_a_singular_covariance_is_chi2_of_its_rank():
    rng = np.random.default_rng(0)
    m, r, M = 6, 4, 4000
    W = rng.normal(size=(m, r))
    C = W @ W.T  # rank 4
    samples = rng.normal(size=(M, r)) @ W.T
    values = np.array([mapped_nees(e, C) for e in samples])
    assert set(values[:, 1]) == {r}
    mean = values[:, 0].mean()
    lo, hi = anees_band(r, M)
    assert lo < mean < hi
    # the distribution, not only the mean: the 95 % quantile of chi2(4)
    assert abs(np.mean(values[:, 0] < chi2.ppf(0.95, r)) - 0.95) < 0.015
    assert mapped_nees(np.zeros(3), np.zeros((3, 3))) == (0.0, 0)


def test_rank_tolerance_is_relative():
    C = np.diag([1.0, 1e-6, 1e-12])
    assert mapped_nees(np.ones(3), C)[1] == 2  # 1e-12 is below 1e-9 of the largest
    assert mapped_nees(np.ones(3), C, rtol=1e-13)[1] == 3
    with pytest.raises(ValueError, match="not positive semi-definite"):
        mapped_nees(np.ones(2), np.diag([1.0, -0.1]))
    with pytest.raises(ValueError, match="error must be"):
        mapped_nees(np.ones(3), np.eye(2))
    with pytest.raises(ValueError, match="finite"):
        mapped_nees(np.array([np.nan, 0.0]), np.eye(2))


def test_invariant_nees_ignores_the_invariant_motion():
    # a planar point seen through its distance from the origin: g(x) = |x| is invariant
    # under rotations, so a pure rotation error scores 0 and the dof is 1
    def g(x):
        return np.array([np.linalg.norm(x)])

    def G(x):
        return (x / np.linalg.norm(x))[None]

    truth = np.array([1.0, 0.0])
    rotated = np.array([np.cos(1.0), np.sin(1.0)])
    P = np.diag([0.01, 100.0])
    value, dof = invariant_nees(g, G, rotated, P, truth)
    assert dof == 1 and value == pytest.approx(0.0, abs=1e-12)
    value, dof = invariant_nees(g, G, 1.1 * truth, P, truth)
    assert value == pytest.approx(0.1**2 / 0.01)
    with pytest.raises(ValueError, match="G\\(x\\)"):
        invariant_nees(g, lambda x: np.ones((2, 2)), truth, P, truth)
