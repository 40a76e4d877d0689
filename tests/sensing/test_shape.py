"""The rigid-motion-invariant shape of a state, the rotation directions, and the PCRB of
a tensegrity whose orientation its sensor cannot see."""

from __future__ import annotations

import numpy as np
import pytest

import tenseg_gym as tg
from estimators import pcrb
from tenseg_gym.sensing import (
    CableLengthSensor,
    NodeDistanceSensor,
    TensegritySystem,
    node_pairs,
    rollout,
    rotation_directions,
    sees_rotation,
    shape_map,
)


def _system(name: str, sensor=None, **options) -> TensegritySystem:
    model = tg.TensegrityModel(
        tg.load_structure(name), ordering=options.pop("ordering", "node-major")
    )
    return TensegritySystem(model, 0.02, sensor, substeps=4, process_force_std=0.05, **options)


def _state(system: TensegritySystem, rng: np.random.Generator) -> np.ndarray:
    nodes = system.model.structure.nodes
    r = nodes + 0.02 * rng.standard_normal(nodes.shape)
    v = 0.1 * rng.standard_normal(nodes.shape)
    return system.state(r, v)


def _rotate(system: TensegritySystem, x: np.ndarray, R: np.ndarray) -> np.ndarray:
    r, v = system.positions(x)
    return system.state(r @ R.T, v @ R.T)


@pytest.mark.parametrize(("name", "ordering"), [("x", "node-major"), ("prism", "axis-major")])
def test_shape_jacobian_is_the_derivative_and_annihilates_rotations(name, ordering, rng):
    system = _system(name, ordering=ordering)
    x = _state(system, rng)
    s, J = shape_map(system, x)
    n = system.model.n_nodes
    P = n * (n - 1) // 2
    assert s.shape == (2 * P,) and J.shape == (2 * P, system.dim_x)
    r, v = system.positions(x)
    i, j = node_pairs(n)
    np.testing.assert_allclose(s[:P], np.linalg.norm(r[j] - r[i], axis=1), rtol=1e-12)
    eps = 1e-6
    fd = np.array(
        [
            (shape_map(system, x + eps * e, False)[0] - shape_map(system, x - eps * e, False)[0])
            / (2 * eps)
            for e in np.eye(system.dim_x)
        ]
    ).T
    np.testing.assert_allclose(J, fd, rtol=0, atol=1e-7 * np.abs(J).max())
    U = rotation_directions(system, x)
    assert U.shape == (system.dim_x, 1 if system.model.dim == 2 else 3)
    assert np.linalg.matrix_rank(U) == U.shape[1]
    assert np.abs(J @ U).max() <= 1e-12 * np.abs(J).max() * np.abs(U).max()
    # a finite rotation leaves s unchanged; U is its derivative in the angle
    angle = 0.3
    c, si = np.cos(angle), np.sin(angle)
    R = (
        np.array([[c, -si], [si, c]])
        if system.model.dim == 2
        else np.array([[c, -si, 0.0], [si, c, 0.0], [0.0, 0.0, 1.0]])
    )
    np.testing.assert_allclose(shape_map(system, _rotate(system, x, R), False)[0], s, atol=1e-12)
    small = 1e-6
    R = (
        np.array([[1.0, -small], [small, 1.0]])
        if system.model.dim == 2
        else np.array([[1.0, -small, 0.0], [small, 1.0, 0.0], [0.0, 0.0, 1.0]])
    )
    column = U[:, 0] if system.model.dim == 2 else U[:, 2]  # about the last axis
    np.testing.assert_allclose((_rotate(system, x, R) - x) / small, column, atol=1e-5)
    # a batch gives the rows of single calls
    X = np.stack([x, _state(system, rng)])
    s_batch, J_batch = shape_map(system, X)
    np.testing.assert_array_equal(s_batch[0], s)
    np.testing.assert_allclose(J_batch[0], J, rtol=1e-14, atol=1e-14)


def test_shape_map_rejects_bad_states():
    system = _system("x")
    with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 12\)"):
        shape_map(system, np.zeros(11))
    with pytest.raises(ValueError, match="NaN or inf"):
        shape_map(system, np.full(12, np.nan))
    with pytest.raises(ValueError, match="coincide"):
        shape_map(system, np.zeros(12))
    with pytest.raises(ValueError, match=r"x must have shape \(12,\)"):
        rotation_directions(system, np.zeros((2, 12)))


def test_which_sensors_see_a_rotation(rng):
    x_lengths = _system("prism", CableLengthSensor())
    x_vectors = _system("prism", NodeDistanceSensor(pairs="all"))
    state = _state(x_lengths, rng)
    assert not sees_rotation(x_lengths, state)
    assert sees_rotation(x_vectors, state)


def _bound(system: TensegritySystem, rng: np.random.Generator, given: bool, widen: float = 0.0):
    """The PCRB of one noisy 40-step run, with the position and shape maps; ``widen``
    (rad^2) is added to the prior along the rotation at x[0]."""
    nodes = system.model.structure.nodes
    out = rollout(
        system, nodes + 0.01 * rng.standard_normal(nodes.shape), np.zeros_like(nodes), 40, rng
    )
    n_z = system.model.n_z
    positions = np.zeros((nodes.size, system.dim_x))
    positions[:, :n_z] = system.model.position_map
    U0 = rotation_directions(system, out.x[0])
    P0 = system.state_covariance(0.01, 0.01) + widen * U0 @ U0.T
    return pcrb(
        system,
        out.x,
        P0,
        maps={"position": positions, "shape": lambda x: shape_map(system, x)[1]},
        unobservable=(lambda x: rotation_directions(system, x)) if given else None,
    )


@pytest.mark.parametrize("name", ["x", "prism"])
def test_orientation_unobservable_world_bound_is_never_finite(name):
    blind = _system(name, CableLengthSensor(noise_std=0.005))
    result = _bound(blind, np.random.default_rng(12345), given=True)
    assert result.B is None and not result.observable
    assert np.isinf(result.mse).all() and np.isinf(result.maps["position"]).all()
    assert np.isfinite(result.maps["shape"]).all() and (result.maps["shape"] > 0).all()
    # the rotation is carried exactly, so its prior does not leak into the shape
    wide = _bound(blind, np.random.default_rng(12345), given=True, widen=1.0)
    np.testing.assert_allclose(wide.maps["shape"], result.maps["shape"], rtol=1e-6)
    # node-distance vectors see the orientation: every bound finite
    seeing = _system(name, NodeDistanceSensor(pairs="all", noise_std=0.005))
    result = _bound(seeing, np.random.default_rng(12345), given=False)
    assert result.observable and result.B is not None
    assert np.isfinite(result.mse).all() and np.isfinite(result.maps["position"]).all()


def test_orientation_unobservable_is_found_on_the_linearised_plant():
    system = _system("x", CableLengthSensor(noise_std=0.005))
    r_eq = tg.find_equilibrium(system.model)
    x_eq = system.state(r_eq, np.zeros_like(r_eq))
    plant = system.linearize(x_eq)
    x = np.tile(x_eq, (50, 1))
    result = pcrb(
        plant, x, system.state_covariance(0.01, 0.01), maps={"shape": shape_map(system, x_eq)[1]}
    )
    assert result.undetectable.tolist() == [2]  # the angle and the angular velocity
    assert result.B is None and np.isinf(result.mse).all()
    assert np.isfinite(result.maps["shape"]).all()
