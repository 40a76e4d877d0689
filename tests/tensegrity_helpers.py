"""Helpers shared by the tensegrity tests."""

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

import tenseg_gym as tg

LIBRARY = ["x-paper", "x", "prism", "icosahedron", "tower-2"]


def perturbed_state(structure: tg.Structure, rng: np.random.Generator, scale: float = 0.02):
    """Node positions and velocities near the reference configuration."""
    r = structure.nodes + scale * rng.standard_normal(structure.nodes.shape)
    v = 5 * scale * rng.standard_normal(structure.nodes.shape)
    return r, v


def load_benchmark_script(name: str) -> ModuleType:
    """The script ``benchmarks/<name>.py`` (not a package) as a module."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None or not path.is_file():
        raise FileNotFoundError(f"no benchmark script {path}")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module
