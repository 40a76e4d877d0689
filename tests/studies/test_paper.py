"""The paper's Section VI study and the `tenseg paper` command."""

import json

import numpy as np
import pytest
import scipy.linalg

from tenseg_gym.cli import main
from tenseg_gym.studies.paper import run_paper_study


@pytest.fixture(scope="module")
def study():
    return run_paper_study(t_final=20.0, dt=0.01)


def test_gain_matches_scipy_care(study):
    # dual CARE: A P + P A^T - P C^T R^-1 C P + Q = 0, L = P C^T R^-1
    n, p = study.A.shape[0], study.C.shape[0]
    P = scipy.linalg.solve_continuous_are(study.A.T, study.C.T, 100 * np.eye(n), 2 * np.eye(p))
    np.testing.assert_allclose(study.P, P, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(study.L, P @ study.C.T / 2.0, rtol=1e-8, atol=1e-10)


def test_shapes_and_measurement(study):
    assert study.A.shape == (12, 12) and study.C.shape == (6, 12) and study.L.shape == (12, 6)
    assert np.count_nonzero(np.abs(study.C).sum(axis=1) > 0) == 2  # 4 of 6 rows are zero
    np.testing.assert_allclose(study.L[:, 2:], 0, atol=1e-12)  # zero rows get no gain


def test_observer_converges_and_is_basis_invariant(study):
    assert study.open_loop_eigenvalues.real.max() > 0  # the X is not at equilibrium here
    assert study.closed_loop_eigenvalues.real.max() < 0
    np.testing.assert_allclose(study.error_norm[0], 0.03 * np.sqrt(12))
    assert study.error_norm[-1] < 1e-3 * study.error_norm[0]
    # eigenvalues of A - L C do not depend on N, the curve does
    np.testing.assert_allclose(
        study.closed_loop_eigenvalues, study.closed_loop_eigenvalues_rotated, atol=1e-8
    )
    assert np.abs(study.error_norm - study.error_norm_rotated).max() > 1e-3
    # the discrete zero-order-hold observer follows the continuous error closely
    assert np.abs(study.error_norm - study.error_norm_discrete).max() < 1e-2 * study.error_norm[0]


def test_cli_writes_figure_csv_and_json(tmp_path):
    json_path = tmp_path / "study.json"
    assert main(["paper", "--out", str(tmp_path / "out"), "--json", str(json_path)]) == 0
    assert (tmp_path / "out" / "fig2.png").stat().st_size > 10_000
    rows = (tmp_path / "out" / "fig2.csv").read_text().splitlines()
    assert rows[0].startswith("t,error_norm") and len(rows) == 2002
    data = json.loads(json_path.read_text())
    for key in [
        "open_loop_eigenvalues",
        "closed_loop_eigenvalues",
        "observer_gain",
        "error_norm",
        "assumptions",
    ]:
        assert key in data
    eig = np.array(data["closed_loop_eigenvalues"])
    assert eig.shape == (12, 2) and np.all(np.diff(eig[:, 0]) >= 0)  # sorted by real part
    assert set(data["error_norm"]) == {"t", "norm"}
    assert "1 kg" in data["assumptions"]["masses"]
