"""Where jobs run (``tenseg_gym.studies.backends``): this process, a pool, Ray.

The Ray cases run in a child process (``tests/studies/ray_probe.py``) that starts a local
Ray with 2 CPUs; the ``tenseg bench --backend ray`` JSON is compared in test_bench.py.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tenseg_gym.cli import main
from tenseg_gym.studies import backends
from tenseg_gym.studies.backends import BackendError, open_backend

ROOT = Path(__file__).resolve().parents[2]
ITEMS = list(range(20))
EXPECTED = [[i, math.factorial(i)] for i in ITEMS]


def ray_probe(*argv: str) -> dict:
    """Run ``tests.studies.ray_probe`` with argv; its JSON."""
    pytest.importorskip("ray", reason="the ray extra (pip install -e '.[ray]') is not installed")
    done = subprocess.run(
        [sys.executable, "-m", "tests.studies.ray_probe", *argv],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("jobs", [1, 2])
def test_local_backends_yield_every_item_with_its_index(jobs):
    with open_backend("local", jobs=jobs) as backend:
        results = sorted(list(pair) for pair in backend.imap_unordered(math.factorial, ITEMS))
    assert results == EXPECTED


def test_ray_backend_maps_on_the_running_ray_and_leaves_it_running():
    out = ray_probe("map")
    assert out["cluster_cpus"] == 2
    assert out["results"] == EXPECTED
    assert out["ray_still_running"] is True  # the backend did not own it, so left it


def test_bad_backend_arguments_are_refused():
    with pytest.raises(ValueError, match="backend must be one of"):
        open_backend("dask")
    with pytest.raises(ValueError, match="address is for the ray backend"):
        open_backend("local", address="auto")
    with pytest.raises(ValueError, match="jobs must be"):
        open_backend("local", jobs=0)


def test_missing_ray_is_a_clear_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` sees without the extra
    with pytest.raises(BackendError, match=r'pip install -e "\.\[ray\]"') as info:
        open_backend("ray")
    assert backends.RAY_INSTALL_HINT in str(info.value)


def test_bench_address_without_ray_backend_exits_2(capsys):
    assert main(["bench", "--quick", "--address", "auto"]) == 2
    assert "--address needs --backend ray" in capsys.readouterr().err


def test_ray_address_where_nothing_listens_exits_2_at_once(capsys):
    pytest.importorskip("ray", reason="the ray extra (pip install -e '.[ray]') is not installed")
    with socket.socket() as probe:  # a loopback port that was free a moment ago
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    assert main(["bench", "--quick", "--backend", "ray", "--address", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert "nothing answers at the Ray address" in err and "ray start --head" in err
    with pytest.raises(BackendError, match="HOST:PORT"):
        open_backend("ray", address="no-port-here")
