"""Free-space shape equilibria of large structures (find_equilibrium's sparse Newton path).

Checked against independent things: the stiffness against central differences of the
kernel's forces, the large path's equilibrium against the dense BFGS path's (the member
lengths, which rigid motions leave alone), and an unstressed structure (a mechanism)
against the obvious answer (its geometry is already an equilibrium).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.physics import equilibrium
from tenseg_gym.physics.equilibrium import force_residual, residual_tolerance, stiffness_matrix


def _perturbed(structure: tg.Structure, seed: int, size: float = 0.05) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return structure.nodes + size * rng.standard_normal(structure.nodes.shape)


def test_stiffness_is_the_derivative_of_the_node_forces():
    s = tg.load_structure("tower-2")
    model = tg.TensegrityModel(s, pairs="members")
    r = _perturbed(s, 0, 0.02)
    K = stiffness_matrix(model, r).toarray()
    eps, size = 1e-6, r.size
    numeric = np.empty((size, size))
    for c in range(size):
        d = np.zeros(size)
        d[c] = eps
        plus = model.accelerations((r.ravel() + d).reshape(r.shape)) * model.masses[:, None]
        minus = model.accelerations((r.ravel() - d).reshape(r.shape)) * model.masses[:, None]
        numeric[:, c] = -(plus - minus).ravel() / (2 * eps)  # K = -d(force)/dr
    np.testing.assert_allclose(K, numeric, atol=1e-6 * np.abs(K).max())
    np.testing.assert_allclose(K, K.T, rtol=0, atol=1e-12 * np.abs(K).max())


def test_large_path_finds_the_dense_paths_shape():
    s = tg.load_structure("tower-7")  # 72 coordinates: the sparse Newton path
    assert s.nodes.size > equilibrium.DENSE_BFGS_COORDINATES
    model = tg.TensegrityModel(s, pairs="members")
    r0 = _perturbed(s, 3)
    large = tg.find_equilibrium(model, r0)
    assert force_residual(model, large) <= 1e-8
    dense_model = tg.TensegrityModel(s, pairs="members")
    original = equilibrium.DENSE_BFGS_COORDINATES
    try:
        equilibrium.DENSE_BFGS_COORDINATES = 10**9
        dense = tg.find_equilibrium(dense_model, r0)
    finally:
        equilibrium.DENSE_BFGS_COORDINATES = original
    np.testing.assert_allclose(s.member_lengths(large), s.member_lengths(dense), atol=1e-9)
    # the tower is prestressed in its reference geometry: the same shape
    np.testing.assert_allclose(s.member_lengths(large), s.member_lengths(), atol=1e-9)


def test_a_mechanism_at_rest_is_returned_and_one_off_rest_settles():
    s = tg.load_structure("tower-7")
    lengths = s.member_lengths()
    # every member at its length: no prestress, so the cables leave mechanisms
    slack = dataclasses.replace(
        s,
        members=tuple(
            dataclasses.replace(m, rest_length=float(L))
            for m, L in zip(s.members, lengths, strict=True)
        ),
    )
    model = tg.TensegrityModel(slack, pairs="members")
    values = np.linalg.eigvalsh(stiffness_matrix(model, slack.nodes).toarray())
    assert np.sum(np.abs(values) < 1e-10 * values[-1]) > 6  # more zero modes than rigid
    np.testing.assert_array_equal(tg.find_equilibrium(model), slack.nodes)
    # off rest: bars and cables stretched; it settles where (almost) nothing is stretched
    # (a self-stress of round-off size may stay: that is an equilibrium too)
    r0 = _perturbed(slack, 5, 0.02)
    r = tg.find_equilibrium(model, r0)
    assert force_residual(model, r) <= residual_tolerance(model, slack.nodes)
    zero = np.zeros_like(r)
    assert model.energy(r, zero) <= 1e-12 * model.energy(r0, zero)
    stretch = slack.member_lengths(r) - slack.member_array("rest_length")
    assert np.abs(stretch).max() <= 1e-6


def test_the_accepted_residual_follows_the_stiffest_member():
    s = tg.load_structure("prism")
    model = tg.TensegrityModel(s, pairs="members")
    assert residual_tolerance(model, s.nodes) == 1e-8  # library stiffness: the floor
    stiff = tg.TensegrityModel(s.with_members(stiffness=1e9), pairs="members")
    expected = 1e-12 * 1e9 * s.member_lengths().max()
    assert residual_tolerance(stiff, s.nodes) == pytest.approx(expected, rel=1e-12)
