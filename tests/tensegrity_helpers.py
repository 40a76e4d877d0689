"""Helpers shared by the tensegrity tests."""

import numpy as np

import tenseg_gym as tg

LIBRARY = ["x-paper", "x", "prism", "icosahedron", "tower-2"]


def perturbed_state(structure: tg.Structure, rng: np.random.Generator, scale: float = 0.02):
    """Node positions and velocities near the reference configuration."""
    r = structure.nodes + scale * rng.standard_normal(structure.nodes.shape)
    v = 5 * scale * rng.standard_normal(structure.nodes.shape)
    return r, v
