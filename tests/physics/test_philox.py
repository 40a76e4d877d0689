"""The compiled Philox4x64-10 generator against NumPy's ``np.random.Philox`` bit stream,
its normal transform against the same formula on NumPy's uniforms, and its statistics."""

import numpy as np
import pytest
from scipy import stats

from tenseg_gym.physics import philox

KEYS = [(0, 0), (1, 2), (2**64 - 1, 12345678901234567), (0xDEADBEEF, 2**63)]


def _numpy_blocks(key, counter, n_blocks):
    """NumPy's raw words for blocks counter + 1, ..., counter + n_blocks (it increments
    before each block)."""
    bits = np.random.Philox(
        key=np.array(key, dtype=np.uint64), counter=np.array(counter, dtype=np.uint64)
    )
    return bits.random_raw(4 * n_blocks).reshape(n_blocks, 4)


@pytest.mark.parametrize("key", KEYS)
@pytest.mark.parametrize(
    "counter", [(0, 0, 0, 0), (5, 7, 1, 0), (2**64 - 3, 2**64 - 1, 9, 3), (2**64 - 1, 4, 0, 0)]
)
def test_blocks_equal_numpy_philox_bit_for_bit(key, counter):
    expected = _numpy_blocks(key, counter, 4)
    k0, k1 = (np.uint64(w) for w in key)
    c = [int(w) for w in counter]
    for row in expected:
        # NumPy's increment with carry, word by word
        c[0] = (c[0] + 1) % 2**64
        carry = c[0] == 0
        for w in (1, 2, 3):
            if not carry:
                break
            c[w] = (c[w] + 1) % 2**64
            carry = c[w] == 0
        got = philox.philox4x64(*(np.uint64(w) for w in c), k0, k1)
        assert [int(w) for w in got] == [int(w) for w in row]


def test_normals_are_box_muller_of_the_numpy_stream():
    key, step, stream, size = (2**40 + 3, 77), 13, philox.READINGS, 4 * 50 + 3
    # counters (j, step, stream, 0): NumPy's stream from (-1, step, stream, 0), carrying
    raw = _numpy_blocks(key, (2**64 - 1, step - 1, stream, 0), 51).ravel()
    u = (raw >> np.uint64(11)).astype(np.float64) * 2.0**-53  # NumPy's random() map
    s, angle = 1.0 - u[0::2], 2 * np.pi * u[1::2]
    radius = np.sqrt(-2 * np.log(s))
    expected = np.empty(raw.size)
    expected[0::2], expected[1::2] = radius * np.cos(angle), radius * np.sin(angle)
    got = philox.normals(np.array(key, dtype=np.uint64), step, stream, size)
    # the uniforms are bit-exact; log/cos/sin of two libms may differ in the last ulp
    np.testing.assert_allclose(got, expected[:size], rtol=1e-14, atol=1e-15)


def test_batch_rows_depend_only_on_their_own_key_and_step():
    rng = np.random.default_rng(3)
    keys = np.stack([philox.draw_key(rng) for _ in range(5)])
    steps = np.array([0, 4, 4, 9, 2**40])
    out = np.empty((5, 37))
    philox.scaled_normals_batch(keys, steps, philox.FORCES, np.zeros(1), np.ones(1), out)
    for b in range(5):
        alone = philox.normals(keys[b], steps[b], philox.FORCES, 37)
        np.testing.assert_array_equal(out[b], alone)
    offset, scale = np.arange(37.0), np.full(37, 0.5)
    again = np.empty((5, 37))
    philox.scaled_normals_batch(keys, steps, philox.FORCES, offset, scale, again)
    np.testing.assert_array_equal(again, offset + 0.5 * out)
    other = np.empty((5, 37))
    philox.scaled_normals_batch(keys, steps, philox.READINGS, np.zeros(1), np.ones(1), other)
    assert not np.any(other == out)  # another stream: other numbers


def test_normals_are_standard_normal_and_independent():
    z = philox.normals(np.array([11, 22], dtype=np.uint64), 0, 0, 200_000)
    assert stats.kstest(z, "norm").pvalue > 1e-3
    assert abs(z.mean()) < 5 / np.sqrt(z.size)
    assert abs(z.var() - 1) < 5 * np.sqrt(2 / z.size)
    lag = np.corrcoef(z[:-1], z[1:])[0, 1]
    assert abs(lag) < 5 / np.sqrt(z.size)
    pairs = np.corrcoef(z[0::2] ** 2, z[1::2] ** 2)[0, 1]  # Box-Muller partners
    assert abs(pairs) < 5 / np.sqrt(z.size / 2)


def test_draw_key_is_reproducible():
    a = philox.draw_key(np.random.default_rng(8))
    b = philox.draw_key(np.random.default_rng(8))
    assert a.dtype == np.uint64 and a.shape == (2,)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, philox.draw_key(np.random.default_rng(9)))
