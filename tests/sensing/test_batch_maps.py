"""The compiled per-step maps of the envs' batched path: cable lengths, the state map x
from (r, v) and the shape errors with the status. Each is checked against NumPy's own
formula and for rows that do not depend on the batch (copy b of B equals a batch of one,
bit for bit: what makes the native vector env equal single envs)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import tenseg_gym as tg
from tenseg_gym.envs.task import COLLAPSED, DIVERGED, OK
from tenseg_gym.sensing import CableLengthSensor, TensegritySystem


def _model(name: str) -> tg.TensegrityModel:
    return tg.TensegrityModel(tg.load_structure(name))


@pytest.mark.parametrize("name", ["x", "icosahedron"])
@pytest.mark.parametrize("lead", [(), (5,), (2, 3)])
def test_cable_lengths_are_numpys_norm_bit_for_bit(name, lead):
    model = _model(name)
    sensor = CableLengthSensor()
    rng = np.random.default_rng(4)
    r = rng.normal(size=(*lead, model.n_nodes, model.dim)) * rng.uniform(0.01, 10)
    chosen = np.flatnonzero(model.one_sided)
    expected = np.linalg.norm(r[..., model.pj[chosen], :] - r[..., model.pi[chosen], :], axis=-1)
    values = sensor.value(model, r, np.zeros_like(r))
    assert values.shape == (*lead, chosen.size)
    np.testing.assert_array_equal(values, expected)
    r_strided = np.repeat(r, 2, axis=-2)[..., ::2, :]  # a non-contiguous view, same values
    assert not r_strided.flags.c_contiguous
    np.testing.assert_array_equal(sensor.value(model, r_strided, r_strided), expected)
    r_odd = np.asfortranarray(r)
    np.testing.assert_array_equal(sensor.value(model, r_odd, r_odd), expected)


@pytest.mark.parametrize("shape", [(4, 3), (5, 2), (2,), (3, 4, 3)])
def test_cable_lengths_refuse_positions_of_the_wrong_shape(shape):
    model = _model("x")  # 4 nodes in the plane
    with pytest.raises(ValueError, match=r"cable-length: r must have shape \(\.\.\., 4, 2\)"):
        CableLengthSensor().value(model, np.zeros(shape), np.zeros(shape))


@pytest.mark.parametrize("name, ground", [("prism", False), ("icosahedron", True)])
def test_state_map_rows_do_not_depend_on_the_batch_and_are_the_matrix_product(name, ground):
    model = _model(name)
    if ground:  # the state then carries the centre of mass (rows reading r or v alone)
        model = tg.TensegrityModel(tg.load_structure(name), ground=tg.Ground())
    system = TensegritySystem(model, 0.02, CableLengthSensor(), substeps=10)
    rng = np.random.default_rng(5)
    r = model.structure.nodes + 0.01 * rng.normal(size=(7, model.n_nodes, model.dim))
    v = 0.1 * rng.normal(size=r.shape)
    X = system.states(r, v)
    for b in range(len(r)):
        np.testing.assert_array_equal(X[b], system.states(r[b : b + 1], v[b : b + 1])[0])
        x_ref = system._x_from_r @ r[b].ravel() + system._x_from_v @ v[b].ravel()
        np.testing.assert_allclose(X[b], x_ref, rtol=0, atol=1e-12)
        r_back, v_back = system.positions(X[b])
        if ground:  # x holds everything: the map inverts
            np.testing.assert_allclose(r_back, r[b], atol=1e-12)


def test_shape_errors_and_status_per_copy_do_not_depend_on_the_batch():
    env = gym.make("TensegGym/Icosahedron-v0")
    task = env.unwrapped.task
    rng = np.random.default_rng(6)
    states = [task.initial_state(rng) for _ in range(8)]
    r = np.array([s[0] for s in states])
    v = np.array([s[1] for s in states])
    r[1, 3, 0] = np.nan  # non-finite: diverged, errors inf
    r[2, 5, 2] = 2e3  # beyond the position limit: diverged, errors finite
    v[3, 0, 1] = 1e4  # faster than max_speed: diverged
    i, j = task.model.pi[0], task.model.pj[0]
    r[4, j] = r[4, i] + 1e-4 * (r[4, j] - r[4, i])  # member 0 nearly zero: collapsed
    r[6, 2, 1], r[6, 4, 0] = np.inf, 2e3  # non-finite and too far: errors inf
    r[7, 0, 0], r[7, j] = np.nan, r[7, i]  # non-finite and collapsed: errors inf
    e, e_rate, codes = task.evaluate(r, v)
    assert codes.tolist() == [OK, DIVERGED, DIVERGED, DIVERGED, COLLAPSED, OK, DIVERGED, DIVERGED]
    bad = [1, 6, 7]
    assert np.isinf(e[bad]).all() and np.isinf(e_rate[bad]).all()
    assert np.isfinite(np.delete(e, bad)).all()
    for b in range(len(r)):
        one = task.evaluate(r[b : b + 1], v[b : b + 1])
        assert (one[0][0], one[1][0], one[2][0]) == (e[b], e_rate[b], codes[b])
    ok = [0, 2, 3, 4, 5]  # the finite copies
    pair_i, pair_j = task.pair_i, task.pair_j
    delta = r[ok][:, pair_j] - r[ok][:, pair_i]
    length = np.linalg.norm(delta, axis=-1)
    rate = np.einsum("bpa,bpa->bp", delta, v[ok][:, pair_j] - v[ok][:, pair_i]) / length
    np.testing.assert_allclose(
        e[ok], np.sqrt(np.mean((length - task.distance_eq) ** 2, axis=1)), rtol=1e-13
    )
    np.testing.assert_allclose(e_rate[ok], np.sqrt(np.mean(rate**2, axis=1)), rtol=1e-13)
