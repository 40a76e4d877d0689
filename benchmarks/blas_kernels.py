"""Which results change, in their last bits, with the OpenBLAS kernel: the EKF's fused
step (``TensegritySystem.f_and_F`` and ``f_and_F_batch``) against the envs' truth path
(a native vector env's states and readings, no estimator).

    python benchmarks/blas_kernels.py

Each OpenBLAS kernel the CPU supports (``OPENBLAS_CORETYPE`` = Haswell, Zen, and
SkylakeX where /proc/cpuinfo has avx512f; plus the default) runs the same computation in
its own process (OpenBLAS reads the variable once, at load); the report gives, per
quantity, whether every kernel gave the same bits, and else the largest difference from
the default's over the largest magnitude of the quantity. x86-64 with OpenBLAS only.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
ENVS = ("X-v0", "Prism-v0", "Icosahedron-v0")


def _probe() -> dict:
    """In this process: the quantities, as lists of floats."""
    import gymnasium as gym

    import tenseg_gym  # noqa: F401  (registers the envs)

    out = {}
    for env_id in ENVS:
        env = gym.make(f"TensegGym/{env_id}")
        view = env.unwrapped.control_view()
        system = view.system
        rng = np.random.default_rng(0)
        x = view.x_eq + 1e-3 * rng.normal(size=view.x_eq.shape)
        x_next, F = system.f_and_F(x, np.zeros(system.dim_u))
        X = x + 1e-4 * rng.normal(size=(20, x.size))
        X_next, F_batch = system.f_and_F_batch(X, np.zeros((20, system.dim_u)))
        out[f"{env_id} EKF step f, F"] = np.concatenate([x_next, F.ravel()]).tolist()
        out[f"{env_id} EKF step, 20 estimates"] = np.concatenate(
            [X_next.ravel(), F_batch.ravel()]
        ).tolist()
        envs = gym.make_vec(
            f"TensegGym/{env_id}", num_envs=8, vectorization_mode="vector_entry_point"
        )
        envs.reset(seed=0)
        actions = np.random.default_rng(1).uniform(-1, 1, (20, *envs.action_space.shape))
        trail = []
        for action in actions:
            _, reward, _, _, info = envs.step(action.astype(np.float32))
            trail += [info["state"].ravel(), info["measurement"].ravel(), reward]
        out[f"{env_id} env truth, readings, rewards (20 steps)"] = np.concatenate(trail).tolist()
    return out


def _kernels() -> list[str]:
    try:
        flags = next(
            line
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("flags")
        ).split()
    except (OSError, StopIteration):
        return []
    kernels = ["Haswell", "Zen"] if "avx2" in flags else []
    return kernels + (["SkylakeX"] if "avx512f" in flags else [])


def main() -> int:
    if "--probe" in sys.argv:
        print(json.dumps(_probe()))
        return 0
    results = {}
    for kernel in [None, *_kernels()]:
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_CORETYPE"}
        if kernel:
            env["OPENBLAS_CORETYPE"] = kernel
        done = subprocess.run(
            [sys.executable, __file__, "--probe"], cwd=ROOT, env=env, capture_output=True,
            text=True,
        )  # fmt: skip
        if done.returncode != 0:
            print(done.stderr[-2000:], file=sys.stderr)
            return 1
        results[kernel or "default"] = json.loads(done.stdout.splitlines()[-1])
    reference = results["default"]
    print(f"kernels: {', '.join(results)}")
    for name, values in reference.items():
        base = np.array(values)
        worst = 0.0
        same = True
        for other in results.values():
            got = np.array(other[name])
            same &= got.tobytes() == base.tobytes()
            worst = max(worst, float(np.max(np.abs(got - base)) / np.max(np.abs(base))))
        verdict = "same bits" if same else f"differ: max |difference| / max |value| {worst:.1e}"
        print(f"  {name:<52} {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
