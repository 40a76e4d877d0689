"""The same numbers under every OpenBLAS kernel the CPU supports (issue: canonical basis N).

Each kernel runs ``python -m tests.physics.determinism_probe`` in its own process (OpenBLAS reads
``OPENBLAS_CORETYPE`` once, at load). Skipped off x86-64 or without OpenBLAS.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
RTOL = 1e-9
pytestmark = pytest.mark.slow  # one subprocess per OpenBLAS kernel


def _cpu_flags() -> set[str]:
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return set()
    for line in text.splitlines():
        if line.startswith("flags"):
            return set(line.split(":", 1)[1].split())
    return set()


def _kernels() -> list[str]:
    flags = _cpu_flags()
    kernels = ["Haswell", "Zen"] if "avx2" in flags else []
    if "avx512f" in flags:
        kernels.append("SkylakeX")
    return kernels


def _probe(kernel: str | None) -> dict:
    env = dict(os.environ)
    env.pop("OPENBLAS_CORETYPE", None)
    if kernel is not None:
        env["OPENBLAS_CORETYPE"] = kernel
    done = subprocess.run(
        [sys.executable, "-m", "tests.physics.determinism_probe"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return json.loads(done.stdout.splitlines()[-1])


@pytest.fixture(scope="module")
def probes() -> dict:
    if platform.machine().lower() not in ("x86_64", "amd64"):
        pytest.skip("OpenBLAS kernel selection is tested on x86-64 only")
    kernels = _kernels()
    if not kernels:
        pytest.skip("the CPU has no AVX2: no second OpenBLAS kernel to compare")
    results = {"default": _probe(None)}
    if results["default"]["core"] is None:
        pytest.skip("NumPy is not linked to OpenBLAS")
    for kernel in kernels:
        results[kernel] = _probe(kernel)
    return results


def test_the_kernel_override_takes_effect(probes):
    # OpenBLAS runs Zen on its Haswell kernels; the others report their own name
    for kernel in ("Haswell", "SkylakeX"):
        if kernel in probes:
            assert probes[kernel]["core"] == kernel


def test_paper_study_is_the_same_under_every_kernel(probes):
    reference = probes["default"]["paper"]
    for kernel, probe in probes.items():
        for key in ("open_loop", "closed_loop", "error_norm"):
            np.testing.assert_allclose(
                probe["paper"][key], reference[key], rtol=RTOL, atol=1e-12, err_msg=kernel
            )


def test_linear_bench_cell_is_the_same_under_every_kernel(probes):
    reference = probes["default"]["bench"]
    assert set(reference) == {"luenberger", "kalman", "ekf", "ukf"}
    for kernel, probe in probes.items():
        for name, values in reference.items():
            np.testing.assert_allclose(
                probe["bench"][name], values, rtol=RTOL, err_msg=f"{kernel} {name}"
            )


def test_round_trip_and_jacobians_hold_under_every_kernel(probes):
    """Every library structure, both pairs, both orderings: z -> r -> z to 1e-12 and the
    finite-difference check of A to 1e-6, and the same basis N everywhere."""
    reference = probes["default"]["models"]
    assert len(reference) == 5 * 2 * 2
    for kernel, probe in probes.items():
        for case, values in probe["models"].items():
            assert values["round_trip"] <= 1e-12, (kernel, case, values)
            assert values["jacobian"] <= 1e-6, (kernel, case, values)
            for key in ("N_sum", "N_weighted"):
                np.testing.assert_allclose(
                    values[key], reference[case][key], rtol=RTOL, err_msg=f"{kernel} {case}"
                )


def test_resting_equilibrium_on_the_ground_is_the_same_under_every_kernel(probes):
    """find_equilibrium with ground pins the free slide and yaw: the same pose (to 1e-9 m)
    whatever BLAS kernel the minimiser ran on."""
    reference = probes["default"]["resting"]
    for kernel, probe in probes.items():
        for name, r in probe["resting"].items():
            np.testing.assert_allclose(r, reference[name], atol=1e-9, err_msg=f"{kernel} {name}")


def test_large_free_equilibrium_is_the_same_under_every_kernel(probes):
    """find_equilibrium's large-structure path moves to the equilibrium whose offset from
    r0 has no zero-mode part (here the rigid rotations): the same nodes (to 1e-9 m)
    whatever BLAS kernel it ran on."""
    reference = probes["default"]["free"]
    assert set(reference) == {"tower-7"}
    for kernel, probe in probes.items():
        for name, r in probe["free"].items():
            np.testing.assert_allclose(r, reference[name], atol=1e-9, err_msg=f"{kernel} {name}")
