"""``benchmarks/rl_results.py``: the agents' results over seeds x configurations, on the
local backend and as Ray tasks (a local Ray of 2 CPUs), with the same results layout."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.studies.test_backends import ray_probe

ROOT = Path(__file__).resolve().parents[2]
TINY = ["--envs", "TensegGym/X-v0", "--seeds", "2", "--steps", "64", "--episodes", "2"]


def _layout(out: Path) -> tuple[list[str], dict]:
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    data = json.loads((out / "results.json").read_text())
    for key in ("backend", "address", "jobs", "out"):
        data["config"].pop(key)
    return files, data


@pytest.mark.slow
def test_ray_backend_gives_the_local_results_and_layout(tmp_path):
    local, remote = tmp_path / "local", tmp_path / "ray"
    subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "rl_results.py"), *TINY, "--jobs", "2",
         "--out", str(local)],
        cwd=ROOT, check=True, capture_output=True, timeout=1200,
    )  # fmt: skip
    ray_probe("rl_results", *TINY, "--out", str(remote))
    local_files, local_data = _layout(local)
    ray_files, ray_data = _layout(remote)
    assert ray_files == local_files
    assert "results.md" in ray_files and any(f.endswith("model.zip") for f in ray_files)
    assert [r["seed"] for r in ray_data["runs"]] == [0, 1] * 3  # seeds x configurations
    assert ray_data["rows"] == local_data["rows"]
    assert ray_data == local_data
