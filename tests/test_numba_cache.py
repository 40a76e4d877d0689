"""numba's on-disk cache is a speed-up only: no writable location means compiling in every
process with one warning, a damaged entry is recompiled (``estimators._numba_cache``)."""

from __future__ import annotations

import io
import json
import os
import pickle
import shutil
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numba
import pytest
from numba.core import caching

from estimators import NumbaCacheWarning, _numba_cache

ROOT = Path(__file__).resolve().parents[1]

#: a short run through kernels of both packages: physics (simulate), sensing (the sampled
#: system's fused step) and estimators (the EKF's compiled update)
PROBE = textwrap.dedent(
    """
    import json, warnings
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        import numpy as np
        import tenseg_gym as tg
        from estimators import EKF
        from tenseg_gym.sensing import TensegritySystem
        model = tg.TensegrityModel(tg.load_structure("x"))
        traj = tg.simulate(model, model.structure.nodes, None, t_final=0.05, dt=0.01)
        system = TensegritySystem(model, 0.02, substeps=10)
        ekf = EKF(system, x0=system.reference_state)
        ekf.step(np.zeros(system.dim_u), system.h(system.reference_state))
    print(json.dumps({
        "package": tg.__file__,
        "ok": bool(traj.r.shape[0] == 6 and np.all(np.isfinite(ekf.x))),
        "warnings": [[w.category.__name__, str(w.message)] for w in caught],
    }))
    """
)


def _run(env: dict[str, str], pythonpath: Path, cwd: Path) -> dict:
    full = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    full.update(env, PYTHONPATH=str(pythonpath), PYTHONDONTWRITEBYTECODE="1")
    done = subprocess.run(
        [sys.executable, "-c", PROBE], env=full, cwd=cwd, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def _copy_packages(target: Path) -> None:
    for package in ("tenseg_gym", "estimators"):
        shutil.copytree(
            ROOT / package, target / package, ignore=shutil.ignore_patterns("__pycache__")
        )


@pytest.mark.slow
def test_no_writable_cache_location_runs_uncached_with_one_warning(tmp_path):
    """The package's __pycache__, NUMBA_CACHE_DIR, HOME and the user cache directory all
    unwritable -- for root too: each is a path through a regular file, where mkdir fails."""
    tree = tmp_path / "tree"
    _copy_packages(tree)
    for directory in [tree, *tree.rglob("*")]:
        if directory.is_dir() and directory.name != "structures":
            (directory / "__pycache__").write_text("a file, not a directory")
    blocker = tmp_path / "blocker"
    blocker.write_text("a regular file")
    env = {
        "HOME": str(blocker / "home"),
        "XDG_CACHE_HOME": str(blocker / "cache"),
        "NUMBA_CACHE_DIR": str(blocker / "numba"),
        "MPLCONFIGDIR": str(tmp_path / "mpl"),
    }
    before = sorted(p for p in tree.rglob("*"))
    result = _run(env, tree, tmp_path)
    assert result["package"] == str(tree / "tenseg_gym" / "__init__.py")
    assert result["ok"]
    assert len(result["warnings"]) == 1, result["warnings"]
    category, message = result["warnings"][0]
    assert category == "NumbaCacheWarning"
    assert "no writable cache location" in message and "NUMBA_CACHE_DIR" in message
    assert sorted(p for p in tree.rglob("*")) == before  # nothing was cached anywhere


def _truncate(path: Path, size: int) -> None:
    with open(path, "r+b") as f:
        f.truncate(size)


@pytest.mark.slow
def test_a_damaged_cache_entry_is_recompiled(tmp_path):
    """Truncated data (.nbc) and index (.nbi) files: emptied (EOFError) or cut in half
    (UnpicklingError). Each is a cache miss: recompiled, rewritten, reported once."""
    cache = tmp_path / "cache"
    env = {"NUMBA_CACHE_DIR": str(cache)}
    first = _run(env, ROOT, tmp_path)
    assert first["ok"] and first["warnings"] == []
    indexes = sorted(cache.rglob("*.nbi"))
    assert len({f.parent for f in indexes}) == 3  # physics, sensing and estimators kernels
    damaged = {}
    for k, index in enumerate(indexes):
        target = index if k % 2 else next(index.parent.glob(index.stem + ".*.nbc"))
        size = target.stat().st_size
        damaged[target] = 0 if k % 4 < 2 else size // 2
        _truncate(target, damaged[target])
    assert any(f.suffix == ".nbc" for f in damaged) and any(f.suffix == ".nbi" for f in damaged)
    second = _run(env, ROOT, tmp_path)
    assert second["ok"]
    assert second["warnings"], "the damage must be reported"
    for category, message in second["warnings"]:
        assert category == "NumbaCacheWarning" and "is damaged" in message, message
    for path, size in damaged.items():  # rewritten whole
        assert path.stat().st_size > max(size, 100), path
    # a third run loads every entry without a word
    assert _run(env, ROOT, tmp_path)["warnings"] == []


def test_a_function_without_a_cache_location_compiles_with_one_warning(monkeypatch):
    """In-process: a function whose source file does not exist has no cache locator."""
    monkeypatch.setattr(_numba_cache, "_warned_uncached", False)
    namespace: dict = {}
    exec(compile("def f(x):\n    return x + 1\n", "<no file>", "exec"), namespace)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        f = numba.njit(cache=True)(namespace["f"])
        g = numba.njit(cache=True)(namespace["f"])
    assert f(1) == 2 and g(2.0) == 3.0
    assert [w.category for w in caught] == [NumbaCacheWarning]


def test_a_damaged_index_is_an_empty_one(tmp_path):
    index = caching.IndexDataCacheFile(str(tmp_path), "kernel.f-1.py311", source_stamp=b"x")
    (tmp_path / "kernel.f-1.py311.nbi").write_bytes(pickle.dumps(numba.__version__)[:-2])
    with pytest.warns(NumbaCacheWarning, match="index .*kernel.f-1.py311.nbi is damaged"):
        assert index._load_index() == {}
    index.save("key", b"data")  # and is rewritten whole
    assert index.load("key") == b"data"


def test_install_is_idempotent():
    before = numba.core.dispatcher.Dispatcher.enable_caching
    _numba_cache.install()
    assert numba.core.dispatcher.Dispatcher.enable_caching is before
    assert getattr(before, "_tenseg_cache_guard", False)


COMPILE_PROBE = textwrap.dedent(
    """
    import numpy as np
    from tenseg_gym.envs.task import evaluate_batch
    r = np.zeros((1, 2, 2)); r[0, 1, 0] = 1.0
    pair = np.array([0]); one = np.array([1])
    evaluate_batch(r, np.zeros_like(r), pair, one, np.ones(1), pair, one, np.ones(1), 0.3,
                   50.0, 1e3)
    print("ok")
    """
)


def test_first_compilation_is_announced_once_and_a_warm_cache_is_silent(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(NUMBA_CACHE_DIR=str(tmp_path / "cache"), PYTHONPATH=str(ROOT))
    runs = [
        subprocess.run(
            [sys.executable, "-c", COMPILE_PROBE],
            env=env,
            cwd=tmp_path,
            capture_output=True,
            text=True,
        )  # fmt: skip
        for _ in range(2)
    ]
    for done in runs:
        assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr[-2000:]
    cold, warm = runs[0].stderr, runs[1].stderr
    assert cold.count("compiling kernels, first run only, about") == 1, cold
    assert "tenseg warmup" in cold
    assert "compiling" not in warm  # loaded from the cache: nothing to announce


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_a_terminal_sees_which_kernel_compiles_and_the_line_is_erased(monkeypatch):
    from numba import njit
    from numba.core import event as numba_event

    announcer = _numba_cache.CompileAnnouncer()
    announcer.packages = {"tests"}
    announcer.message = "compiling, first run only"
    stream = _Terminal()
    monkeypatch.setattr(sys, "stderr", stream)
    numba_event.register("numba:compile", announcer)
    try:
        njit(lambda x: x + 1)(1)
        njit(lambda x: x * 2.0)(1.0)
    finally:
        numba_event.unregister("numba:compile", announcer)
    text = stream.getvalue()
    assert text.count("compiling, first run only\n") == 1
    assert text.count("\r  compiling tests.test_numba_cache.") == 2 and announcer.compiled == 2
    assert text.endswith("\r\033[K")  # the status line is gone when compiling ends


def test_a_kernel_is_recompiled_when_a_file_it_declared_changes(tmp_path):
    """numba keys a cached kernel on its own file: one calling an njit function of another
    file loads stale code after that file alone changes (the control, which declared
    nothing), unless ``declare_source_dependencies`` named the file."""
    package = tmp_path / "deps_probe"
    package.mkdir()
    (package / "__init__.py").write_text("")
    dep = "from numba import njit\n\n@njit\ndef g(x):\n    return x + {}\n"
    (package / "dep.py").write_text(dep.format(1))
    header = "from numba import njit\nfrom estimators import _numba_cache\nfrom . import dep\n"
    body = "\n@njit(cache=True)\ndef f(x):\n    return dep.g(x)\n"
    declared = "_numba_cache.declare_source_dependencies(__file__, dep.__file__)\n"
    (package / "declared.py").write_text(header + declared + body)
    (package / "control.py").write_text(header + body)
    probe = "from deps_probe import declared, control; print(declared.f(1), control.f(1))"
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env.update(
        NUMBA_CACHE_DIR=str(tmp_path / "cache"),
        PYTHONPATH=os.pathsep.join([str(tmp_path), str(ROOT)]),
        PYTHONDONTWRITEBYTECODE="1",
    )

    def run() -> str:
        done = subprocess.run(
            [sys.executable, "-c", probe], env=env, cwd=tmp_path, capture_output=True, text=True
        )
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout.split()

    assert run() == ["2", "2"]
    assert run() == ["2", "2"]  # from the cache
    (package / "dep.py").write_text(dep.format(2))
    assert run() == ["3", "2"]  # the declared kernel recompiled; the control is stale


#: an env step of each kind, from the package's own cache (warm once the suite has run
#: them): the native vector env's fused step, a single env on the ground, the effort's
#: pairwise sum across its splits
STEP_PROBE = textwrap.dedent(
    """
    import numpy as np, gymnasium as gym, tenseg_gym
    from tenseg_gym.envs.task import action_effort
    envs = gym.make_vec("TensegGym/X-v0", 4, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    for _ in range(3):
        envs.step(np.full((4, 4), 0.5, dtype=np.float32))
    env = gym.make("TensegGym/PrismRoll-v0")
    env.reset(seed=0)
    for _ in range(3):
        env.step(env.action_space.sample())
    assert np.isfinite(action_effort(np.full((2, 300), 0.3))).all()
    from tenseg_gym.envs.task import _effort_rows, judge_and_read_batch
    hits = [sum(f.stats.cache_hits.values()) for f in (_effort_rows, judge_and_read_batch)]
    print("ok", min(hits))
    """
)


@pytest.mark.slow
def test_an_env_step_runs_again_from_the_disk_cache():
    """The second process loads the compiled functions of an env step from numba's disk
    cache (the suite's own: the environment as it is) and runs them (a recursive njit
    function, compiled fine in the first process, crashed the second when loaded from
    there)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    for _ in range(2):
        done = subprocess.run(
            [sys.executable, "-c", STEP_PROBE], env=env, cwd=ROOT, capture_output=True, text=True
        )
        assert done.returncode == 0 and done.stdout.startswith("ok"), done.stderr[-3000:]
    assert int(done.stdout.split()[1]) >= 1  # the second run loaded them from the cache
