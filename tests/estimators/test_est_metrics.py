import numpy as np
import pytest
from scipy.stats import chi2

from estimators import anees, anees_band, is_diverged, nees, nis, rmse


def test_anees_band_matches_chi2():
    for n, M in [(2, 50), (12, 1), (6, 100)]:
        lo, hi = anees_band(n, M)
        assert lo == pytest.approx(chi2.ppf(0.025, M * n) / M, rel=1e-12)
        assert hi == pytest.approx(chi2.ppf(0.975, M * n) / M, rel=1e-12)
    lo99, hi99 = anees_band(2, 50, confidence=0.99)
    assert lo99 < anees_band(2, 50)[0] and hi99 > anees_band(2, 50)[1]
    with pytest.raises(ValueError):
        anees_band(0, 10)
    with pytest.raises(ValueError):
        anees_band(2, 10, confidence=1.5)


def test_nees_of_consistent_gaussian_sample_is_in_band():
    rng = np.random.default_rng(0)
    n, M, T = 3, 200, 5
    W = rng.normal(size=(n, n))
    P = W @ W.T + np.eye(n)
    e = rng.multivariate_normal(np.zeros(n), P, size=(M, T))
    Ps = np.broadcast_to(P, (T, n, n))
    runs = np.array([nees(e[i], Ps) for i in range(M)])
    assert runs.shape == (M, T)
    lo, hi = anees_band(n, M)
    a = anees(runs)
    assert a.shape == (T,)
    assert np.all((a > lo) & (a < hi))
    # an overconfident covariance fails
    assert np.all(anees(np.array([nees(e[i], Ps / 3) for i in range(M)])) > hi)


def test_nees_and_nis_values_and_shapes():
    P = np.diag([4.0, 1.0])
    assert nees([2.0, 1.0], P) == pytest.approx(2.0)
    assert nis(np.array([3.0]), np.array([[9.0]])) == pytest.approx(1.0)
    out = nis(np.ones((4, 2)), np.broadcast_to(np.eye(2), (4, 2, 2)))
    np.testing.assert_allclose(out, 2.0)
    with pytest.raises(ValueError, match=r"innovation must be \(k,\) with S \(k, k\)"):
        nis(np.ones(2), np.eye(3))
    with pytest.raises(ValueError, match="positive definite"):
        nees(np.ones(2), -np.eye(2))


def test_rmse_and_anees_shapes():
    e = np.zeros((2, 3, 2))
    e[:, :, 0] = 3.0
    e[:, :, 1] = 4.0
    assert rmse(e) == pytest.approx(5.0)
    assert rmse(e[0]) == pytest.approx(5.0)
    np.testing.assert_allclose(rmse(e, per_step=True), [5.0, 5.0, 5.0])
    assert anees(np.array([1.0, 3.0])) == pytest.approx(2.0)
    with pytest.raises(ValueError, match=r"\(T, n\) or \(M, T, n\)"):
        rmse(np.ones(3))


def test_is_diverged():
    assert not is_diverged(np.array([1.0, 2.0, 3.0]), threshold=100)
    assert is_diverged(np.array([1.0, 2.0, 300.0]), threshold=100)
    assert is_diverged(np.array([1.0, np.nan]), threshold=100)
    assert is_diverged(np.array([[3.0, 4.0]]), threshold=4.9)
    assert not is_diverged(np.array([[3.0, 4.0]]), threshold=5.1)
