"""Start-up cost: ``import tenseg_gym`` plus a first short ``simulate``, in a fresh
process, with an empty numba cache (cold: everything compiles) and then again with
the cache that run wrote (warm, best of 3: ``timing.best_of``). Target: warm under 2 s.

Also the time until ``tenseg bench --json DIR/`` (a folder given as the output file)
exits 2, whole process, best of 3: bad output paths are refused before any work.
Target: under 1 s.

    python benchmarks/startup.py
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time

from timing import best_of

CODE = """
import time
t0 = time.perf_counter()
import tenseg_gym as tg
s = tg.load_structure("x-paper")
m = tg.TensegrityModel(s)
tg.simulate(m, s.nodes, None, 0.1, 1e-3)
print(f"{time.perf_counter() - t0:.2f}")
"""


def timed(cache_dir: str) -> float:
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    out = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True, text=True)
    if out.returncode != 0:
        raise RuntimeError(out.stderr)
    return float(out.stdout.strip().splitlines()[-1])


def refusal(folder: str) -> float:
    """Seconds until ``tenseg bench --json FOLDER/`` exits (it must exit 2)."""
    start = time.perf_counter()
    out = subprocess.run(
        [sys.executable, "-m", "tenseg_gym.cli", "bench", "--json", folder + "/"],
        capture_output=True,
        text=True,
    )
    seconds = time.perf_counter() - start
    if out.returncode != 2 or "names a folder" not in out.stderr:
        raise RuntimeError(f"expected exit 2 naming the path, got {out.returncode}: {out.stderr}")
    return seconds


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        cold = timed(cache)
        warm = best_of(lambda: timed(cache), 3)
        refused = best_of(lambda: refusal(cache), 3)
    print(
        f"import tenseg_gym + first simulate: cold (empty numba cache) {cold:.2f} s, "
        f"warm {warm:.2f} s (target < 2 s: {'met' if warm < 2 else 'NOT met'})"
    )
    print(
        f"tenseg bench with a bad --json path exits 2 after {refused:.2f} s "
        f"(target < 1 s: {'met' if refused < 1 else 'NOT met'})"
    )


if __name__ == "__main__":
    main()
