import numpy as np
import pytest

from estimators import LinearSystem, observability


def _two_oscillators(w1=1.0, w2=3.0, measure_first=True):
    A = np.zeros((4, 4))
    A[0, 1], A[1, 0] = 1.0, -(w1**2)
    A[2, 3], A[3, 2] = 1.0, -(w2**2)
    C = np.array([[1.0, 0, 0, 0]]) if measure_first else np.array([[1.0, 0, 1.0, 0]])
    return A, C


def test_unobservable_oscillator_is_found():
    A, C = _two_oscillators()
    res = observability(A, C)
    assert res.n == 4 and res.rank == 2 and not res.observable and not res.pbh_observable
    assert res.matrix.shape == (4, 4)
    bad = sorted(res.unobservable_eigenvalues, key=lambda z: z.imag)
    np.testing.assert_allclose(bad, [-3j, 3j], atol=1e-12)
    for mode in res.modes:
        if not mode.observable:
            v = mode.vector
            np.testing.assert_allclose(C @ v, 0, atol=1e-12)  # invisible to C
            np.testing.assert_allclose(A @ v, mode.eigenvalue * v, atol=1e-10)
            assert np.allclose(v[:2], 0, atol=1e-12)


def test_observable_when_both_measured_and_system_input():
    A, C = _two_oscillators(measure_first=False)
    res = observability(LinearSystem(A=A, B=None, C=C))
    assert res.observable and res.rank == 4 and res.pbh_observable
    assert res.unobservable_eigenvalues == []


def test_errors():
    with pytest.raises(ValueError, match="C"):
        observability(np.eye(2))
    with pytest.raises(ValueError, match=r"C must have shape \(1, 2\)"):
        observability(np.eye(2), np.ones((1, 3)))
