"""The compiled Philox4x64-10 generator against NumPy's ``np.random.Philox`` bit stream,
its normal transform against the same formula on NumPy's uniforms (libm) and against
mpmath, the transform's freedom from libm, and its statistics."""

import hashlib
import re

import mpmath
import numpy as np
import pytest
from numba import njit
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


def _exact_normals(words: np.ndarray) -> np.ndarray:
    """Box-Muller of the uint64 words (pairs), evaluated in mpmath at 40 digits."""
    u = [mpmath.mpf(int(w) >> 11) / 2**53 for w in words]
    out = []
    with mpmath.workdps(40):
        for u1, u2 in zip(u[0::2], u[1::2], strict=True):
            radius = mpmath.sqrt(-2 * mpmath.log(1 - u1))
            out += [
                radius * mpmath.cos(2 * mpmath.pi * u2),
                radius * mpmath.sin(2 * mpmath.pi * u2),
            ]
    return np.array([float(x) for x in out])


def _words_of_uniforms(k: list[int]) -> np.ndarray:
    """uint64 words whose uniforms are k * 2**-53 (k 53-bit integers)."""
    return np.array([(int(v) << 11) | 0x5A5 for v in k], dtype=np.uint64)


def test_normals_are_the_exact_transform_of_their_uniforms():
    """Against mpmath: random words, and the edges (s = 1 and s = 2**-53; angles at and
    next to every quarter turn, where cos(2 pi u) in floating point loses its digits)."""
    rng = np.random.default_rng(5)
    edges = [0, 1, 2, 2**52, 2**53 - 2, 2**53 - 1]
    quarter = [q * 2**51 + d for q in range(4) for d in (-1, 0, 1)]
    k1 = edges + [int(v) for v in rng.integers(0, 2**53, size=len(quarter) - len(edges))]
    k2 = [k % 2**53 for k in quarter]
    pairs = np.empty(2 * len(k1), dtype=np.uint64)
    pairs[0::2], pairs[1::2] = _words_of_uniforms(k1), _words_of_uniforms(k2)
    random = rng.integers(0, 2**64, size=4000, dtype=np.uint64, endpoint=False)
    for words in (pairs, random):
        got = np.array(
            [
                x
                for a, b in zip(words[0::2], words[1::2], strict=True)
                for x in philox._normal_pair(a, b)
            ]
        )
        exact = _exact_normals(words)
        # within 3 ulp of max(1, |z|) (an ulp of 1 is 2.2e-16; of a normal of size 5, 8.9e-16)
        tolerance = 3 * np.spacing(np.maximum(1.0, np.abs(exact)))
        assert np.all(np.abs(got - exact) <= tolerance)


def test_log_is_within_one_ulp():
    rng = np.random.default_rng(6)
    s = np.concatenate(
        [np.arange(1, 300) * 2.0**-53, 1.0 - np.arange(0, 300) * 2.0**-53, rng.random(1500)]
    )
    s = s[s > 0]
    with mpmath.workdps(40):
        for x in s:
            got = philox._log_unit(x)
            exact = mpmath.log(mpmath.mpf(float(x)))
            assert abs(mpmath.mpf(got) - exact) <= np.spacing(abs(float(exact))), x


def test_transform_coefficients_are_the_series_of_sin_cos_and_atanh():
    with mpmath.workdps(40):
        a = mpmath.pi / 2
        sin_series = [(-1) ** k * a ** (2 * k + 1) / mpmath.factorial(2 * k + 1) for k in range(9)]
        cos_series = [(-1) ** k * a ** (2 * k) / mpmath.factorial(2 * k) for k in range(10)]
        atanh_series = [mpmath.mpf(2) / (2 * k + 1) for k in range(1, 11)]
        assert philox._SIN_SERIES == tuple(float(c) for c in sin_series)
        assert philox._COS_SERIES == tuple(float(c) for c in cos_series)
        assert philox._ATANH_SERIES == tuple(float(c) for c in atanh_series)
        # the first terms left out, at the ends of the reduced ranges (|pi t / 2| <= pi / 4;
        # |t| <= (sqrt 2 - 1) / (sqrt 2 + 1) for ln), against the value they would change
        x = mpmath.pi / 4
        assert x**19 / mpmath.factorial(19) / mpmath.sin(x) < 2.0**-62
        assert x**20 / mpmath.factorial(20) / mpmath.cos(x) < 2.0**-62
        t = (mpmath.sqrt(2) - 1) / (mpmath.sqrt(2) + 1)
        assert philox._SQRT2 == float(mpmath.sqrt(2))
        assert mpmath.mpf(2) / 23 * t**23 / (2 * mpmath.atanh(t)) < 2.0**-60
        assert philox._LN2_HI + philox._LN2_LO == float(mpmath.log(2))
        assert abs(mpmath.mpf(philox._LN2_HI) + philox._LN2_LO - mpmath.log(2)) < 2.0**-80
        # 32 significant bits, so e * _LN2_HI is exact for every exponent |e| <= 53 of s
        assert int(philox._LN2_HI * 2**32) == philox._LN2_HI * 2**32


def test_normals_are_the_same_bits_on_every_machine():
    """Bits computed on the development machine (x86-64, AVX-512, glibc): the transform
    uses IEEE-754 +, -, *, /, sqrt and integer operations only, so any machine gives
    these. A machine that does not has a compiler fusing or reordering the arithmetic."""
    key = np.array([0x0123456789ABCDEF, 0xFEDCBA9876543210], dtype=np.uint64)
    z = philox.normals(key, 3, philox.READINGS, 4096)
    first = ["-0x1.3f89afac45c12p-1", "0x1.4bacbff2d4d23p-1", "0x1.9f17ebc5211bdp-4",
             "-0x1.0e4a90a10c062p+0", "-0x1.a496c3a4f2620p-2", "0x1.803480220f915p-3"]  # fmt: skip
    assert [float(v).hex() for v in z[:6]] == first
    digest = hashlib.sha256(z.astype("<f8").tobytes()).hexdigest()
    assert digest == "ae3a052862c0bad2696cd657bf3c6b2cca0325a01eefa4b0deb3c1b42e34b2b3"


#: fast-math flags on an LLVM instruction; any would let LLVM change the bits
_FAST_MATH = re.compile(r"\b(fast|nnan|ninf|nsz|arcp|contract|afn|reassoc)\b")
#: calls of the C library's (or a vector library's) transcendental functions
_LIBM = re.compile(r"@(llvm\.)?(log|log1p|log2|log10|exp|exp2|expm1|sin|cos|sincos|tan|pow)\b|svml")
#: fused multiply-adds in machine code (x86 and AArch64)
_FUSED = re.compile(r"\bv?fn?m(add|sub)|\bfml[as]\b")


@pytest.mark.parametrize(
    "function", ["fill_normals", "_scaled_normals_serial", "_scaled_normals_parallel"]
)
def test_normals_call_no_libm_and_fuse_nothing(function):
    """The same bits on every machine: the compiled draws call no log, sin or cos (libm's
    differ between CPUs and systems), their arithmetic carries no fast-math flag that
    would let LLVM fuse or reorder it, and the machine code has no fused multiply-add."""
    cached = getattr(philox, function)
    # compiled afresh with the same options (numba cannot show a cached function's IR)
    options = {k: v for k, v in cached.targetoptions.items() if k not in ("cache", "nopython")}
    dispatcher = njit(**options)(cached.py_func)
    key = np.array([[1, 2]], dtype=np.uint64)
    if function == "fill_normals":
        dispatcher(np.uint64(1), np.uint64(2), 0, 0, np.empty(5))
    else:
        dispatcher(key, np.zeros(1, np.int64), 0, np.zeros(1), np.ones(1), np.empty((1, 5)))
    for ir in dispatcher.inspect_llvm().values():
        assert not _LIBM.search(ir), _LIBM.search(ir).group(0)
        arithmetic = [line for line in ir.splitlines() if re.search(r"= f(add|sub|mul|div) ", line)]
        assert arithmetic  # the transform's arithmetic is in this IR
        assert not [line for line in arithmetic if _FAST_MATH.search(line)]
    for asm in dispatcher.inspect_asm().values():
        assert not _FUSED.search(asm), _FUSED.search(asm).group(0)


@pytest.mark.parametrize("size", [37, 103])
def test_every_lane_group_and_both_paths_equal_single_draws(size):
    """Full groups of LANES copies, a partial group, a partial last block of four, the
    serial and the parallel path: every row is its own key's fill_normals."""
    rng = np.random.default_rng(4)
    batch = 2 * philox.LANES + 3
    keys = np.stack([philox.draw_key(rng) for _ in range(batch)])
    steps = rng.integers(0, 1000, size=batch)
    for draw in (philox._scaled_normals_serial, philox._scaled_normals_parallel):
        out = np.empty((batch, size))
        draw(keys, steps, philox.READINGS, np.zeros(1), np.ones(1), out)
        for b in range(batch):
            np.testing.assert_array_equal(out[b], philox.normals(keys[b], steps[b], 1, size))


def test_offset_and_scale_of_a_wrong_length_are_refused():
    keys, steps, out = np.zeros((2, 2), np.uint64), np.zeros(2, np.int64), np.empty((2, 6))
    for offset, scale in ((np.zeros(0), np.ones(1)), (np.zeros(1), np.ones(4))):
        with pytest.raises(ValueError, match=r"must have shape \(6,\) or \(1,\)"):
            philox.scaled_normals_batch(keys, steps, philox.FORCES, offset, scale, out)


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
