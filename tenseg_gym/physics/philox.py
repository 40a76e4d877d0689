"""Counter-based normal draws (Philox4x64-10 + Box-Muller), compiled, per copy.

The envs draw their process and sensor noise here, inside compiled code, so that a batch
of copies draws in one call and copy b's numbers depend only on its own key and
counter, never on the batch it is stepped in: a native vector env copy seeded
``seed + i`` equals a single env seeded ``seed + i``.

Generator: Philox4x64-10 (Salmon, Moraes, Dror, Shaw, "Parallel random numbers: as easy
as 1, 2, 3", SC 2011), a bijection of a 256-bit counter under a 128-bit key; the same
function as NumPy's ``np.random.Philox``. NumPy increments its counter *before* each
block, so ``np.random.Philox(key=k, counter=c).random_raw(4)`` is
``philox4x64(c + 1, k)`` (tested bit for bit). (Philox4x32-10 would give only 32-bit
words and has no NumPy reference to test against; the 4x64 variant costs a 64x64->128-bit
multiply, done here as one 128-bit integer product, which LLVM lowers to the CPU's
widening multiply.)

Stream layout: a copy's episode has a key (two uint64 words, drawn from the copy's
``np.random.Generator`` at reset: :func:`draw_key`); the normals for control step
``step`` and purpose ``stream`` (:data:`FORCES`, :data:`READINGS`, :data:`OUTLIERS`,
:data:`OFFSETS`) come from the
counters ``(j, step, stream, 0)``, j = 0, 1, ..., each block giving four normals.

Normal transform: Box-Muller, exact for exact uniforms. A uint64 word w gives the
uniform ``(w >> 11) * 2**-53`` in [0, 1) (NumPy's ``random()`` map); from a pair
(u1, u2), with ``s = 1 - u1`` in (0, 1], ``sqrt(-2 ln s) (cos 2 pi u2, sin 2 pi u2)``
are two independent standard normals. The uniforms are 53-bit, so the tails are cut at
sqrt(-2 ln 2**-53) = 8.57 sigma (probability 1e-17 per draw).

The logarithm, cosine and sine are evaluated here, with IEEE-754 +, -, *, / and sqrt and
integer operations only, not by the C library: glibc's log, sin and cos have FMA and
non-FMA variants chosen by the CPU, and other systems ship other libms, so draws through
libm could differ in the last bit between machines. These do not (numba compiles without
fast-math, so nothing is fused or reordered), and a loop of them over the copies
vectorises: the batched draws take the transform in stages over a lane group (the
radii, then the angles), and every int64 -> float64 conversion is an exact integer
trick (``_exact_float``): before AVX-512 there is no vector instruction for it, and
with the conversions the lane loops stayed scalar (the transform alone: 14 ns a normal
before, 5 ns after, one thread, Zen 3, an ad hoc timing; the same bits). Accuracy
(tested against mpmath): ln within 1 ulp; each normal z within 3 ulp of max(1, |z|) of
the exact transform of the same uniforms (an ulp of 1 is 2.2e-16).

- ln s: s = 2**e m with m in [sqrt(2)/2, sqrt(2)) read from the bits of s, f = m - 1
  (exact), t = f / (2 + f) and ln m = 2 atanh t = f - (f^2/2 - t (f^2/2 + R(t^2))), with R
  the atanh series sum_k 2 t^(2k) / (2k + 1), k = 1..10 (|t| <= 0.172: the first term
  left out changes ln m by less than 2**-60 of it); e ln 2 in two parts (the high part has 32
  significant bits, so e times it is exact).
- cos and sin of 2 pi u2: u2 = k 2**-53 with k a 53-bit integer, split exactly by
  integer operations into a quadrant q and t in [-1/2, 1/2) with u2 = (q + t) / 4 (mod
  1); cos and sin of pi t / 2 are their Taylor series to t^18 and t^17 (|pi t / 2| <=
  pi / 4: the first term left out is below 2**-62 of the value), then rotated by q quarter turns
  (swaps and sign changes, exact). Unlike ``cos(2 pi u2)`` in floating point, this has no
  rounding of the angle, so it is accurate near the zeros of cos and sin too.
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, prange, types
from numba.extending import intrinsic

#: counter word 2 of the node-force noise of a control step
FORCES = 0
#: counter word 2 of the sensor noise of a reading
READINGS = 1
#: counter word 2 of the outlier draws of a reading (range sensors' NLOS outliers)
OUTLIERS = 2
#: counter word 2 of an episode's constant reading offsets (gyroscope biases), drawn at
#: step 0 only
OFFSETS = 3

_M0 = np.uint64(0xD2E7470EE14C6C93)
_M1 = np.uint64(0xCA5A826395121157)
_W0 = np.uint64(0x9E3779B97F4A7C15)
_W1 = np.uint64(0xBB67AE8584CAA73B)
_S11 = np.uint64(11)
_TWO_M53 = 1.0 / 9007199254740992.0
_TWO_M51 = 4.0 * _TWO_M53

# ln s (see the module docstring): the atanh series' coefficients 2 / (2k + 1), k = 1..10,
# and ln 2 = _LN2_HI + _LN2_LO (_LN2_HI = 0x1.62e42fee00000p-1, 32 significant bits)
_ATANH_SERIES = tuple(2.0 / (2 * k + 1) for k in range(1, 11))
_LN2_HI = 0.6931471803691238
_LN2_LO = 1.9082149292705877e-10
_SQRT2 = 1.4142135623730951
_MANTISSA = np.int64((1 << 52) - 1)
_EXPONENT_ONE = np.int64(1023 << 52)
# sin(pi t / 2) = t sum_k S_k t^(2k), k = 0..8, and cos(pi t / 2) = sum_k C_k t^(2k), k = 0..9:
# (-1)^k (pi/2)^(2k+1) / (2k+1)! and (-1)^k (pi/2)^(2k) / (2k)!, rounded from 40 digits
# (mpmath; tests/physics/test_philox.py recomputes them)
_SIN_SERIES = (
    1.5707963267948966,
    -0.6459640975062463,
    0.07969262624616705,
    -0.004681754135318688,
    0.00016044118478735983,
    -3.598843235212085e-06,
    5.692172921967927e-08,
    -6.688035109811468e-10,
    6.0669357311061955e-12,
)
_COS_SERIES = (
    1.0,
    -1.2337005501361697,
    0.25366950790104803,
    -0.02086348076335296,
    0.0009192602748394266,
    -2.5202042373060607e-05,
    4.710874778818172e-07,
    -6.386603083791852e-09,
    6.565963114979473e-11,
    -5.294400200734623e-13,
)
# _exact_float: the bits of 1.5 2**52 and that number; _radius splits a 53-bit integer
_MAGIC_BITS = np.int64(0x4338000000000000)
_MAGIC = 6755399441055744.0
_TWO_26 = 67108864.0
_LOW_26 = np.int64((1 << 26) - 1)
_HALF_QUADRANT = np.int64(1 << 50)
_QUADRANT_MASK = np.int64((1 << 51) - 1)


@intrinsic
def _multiply_high(typingctx, a, b):
    """The high 64-bit word of the 128-bit product of uint64 a and b: one widening
    multiply (x86-64 ``mul``/``mulx``, AArch64 ``umulh``), exact integer arithmetic."""
    if a != types.uint64 or b != types.uint64:
        return None

    def codegen(context, builder, signature, args):
        wide = ir.IntType(128)
        product = builder.mul(builder.zext(args[0], wide), builder.zext(args[1], wide))
        return builder.trunc(builder.lshr(product, ir.Constant(wide, 64)), ir.IntType(64))

    return types.uint64(types.uint64, types.uint64), codegen


@njit(cache=True, inline="always")
def _round(c0, c1, c2, c3, k0, k1):
    """One Philox4x64 round of the counter under the round key (k0, k1)."""
    return (
        _multiply_high(_M1, c2) ^ c1 ^ k0,
        _M1 * c2,
        _multiply_high(_M0, c0) ^ c3 ^ k1,
        _M0 * c0,
    )


@njit(cache=True, inline="always")
def _rounds(c0, c1, c2, c3, k0, k1):
    """The ten rounds of one block, written out (straight-line code)."""
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    c0, c1, c2, c3 = _round(c0, c1, c2, c3, k0, k1)
    k0, k1 = k0 + _W0, k1 + _W1
    return _round(c0, c1, c2, c3, k0, k1)


@njit(cache=True)
def philox4x64(c0, c1, c2, c3, k0, k1):
    """Philox4x64-10 of the counter (c0, c1, c2, c3) under the key (k0, k1), all uint64:
    a tuple of four uint64 words."""
    return _rounds(c0, c1, c2, c3, k0, k1)


@intrinsic
def _float_bits(typingctx, x):
    """The bits of a float64 as an int64 (a reinterpretation, no conversion)."""
    if x != types.float64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(64))

    return types.int64(types.float64), codegen


@intrinsic
def _bits_float(typingctx, x):
    """The float64 whose bits are the int64 x."""
    if x != types.int64:
        return None

    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.DoubleType())

    return types.float64(types.int64), codegen


@njit(cache=True, inline="always")
def _exact_float(x):
    """The float64 of an int64 |x| < 2**51, exactly: x added into the significand of
    1.5 2**52 (integer addition on the bits), then 1.5 2**52 subtracted. Integer
    operations and one subtraction, where an int64 -> float64 conversion has no vector
    instruction before AVX-512 (so the lane loops of the transform did not vectorise)."""
    return _bits_float(x + _MAGIC_BITS) - _MAGIC


@njit(cache=True, inline="always")
def _horner(x, coefficients):
    """sum_i coefficients[i] x^i by Horner's rule, from the last coefficient down (a
    tuple of float64)."""
    total = coefficients[-1]
    for i in range(len(coefficients) - 2, -1, -1):
        total = coefficients[i] + x * total
    return total


@njit(cache=True, inline="always", error_model="numpy")
def _log_unit(s):
    """ln s for a float64 s in [2**-53, 1] (a normal number), in plain IEEE arithmetic
    (module docstring)."""
    bits = _float_bits(s)
    e = (bits >> 52) - 1023
    m = _bits_float((bits & _MANTISSA) | _EXPONENT_ONE)  # in [1, 2)
    high = m > _SQRT2
    m = m * 0.5 if high else m
    e = e + 1 if high else e
    f = m - 1.0
    t = f / (2.0 + f)
    z = t * t
    r = z * _horner(z, _ATANH_SERIES)
    half_f2 = 0.5 * f * f
    ef = _exact_float(e)
    return ef * _LN2_HI + (f - (half_f2 - (t * (half_f2 + r) + ef * _LN2_LO)))


@njit(cache=True, inline="always", error_model="numpy")
def _cos_sin_turn(k):
    """(cos, sin) of the angle 2 pi k 2**-53 for an int64 k in [0, 2**53), in plain IEEE
    arithmetic (module docstring)."""
    shifted = k + _HALF_QUADRANT
    quadrant = (shifted >> 51) & 3
    t = _exact_float((shifted & _QUADRANT_MASK) - _HALF_QUADRANT) * _TWO_M51  # [-1/2, 1/2)
    t2 = t * t
    sin_t = t * _horner(t2, _SIN_SERIES)
    cos_t = _horner(t2, _COS_SERIES)
    odd = (quadrant & 1) == 1
    cos_a = sin_t if odd else cos_t
    sin_a = cos_t if odd else sin_t
    cos_a = -cos_a if (quadrant == 1 or quadrant == 2) else cos_a
    sin_a = -sin_a if quadrant >= 2 else sin_a
    return cos_a, sin_a


@njit(cache=True, inline="always", error_model="numpy")
def _radius(w1):
    """sqrt(-2 ln s) of s = 1 - (w1 >> 11) 2**-53 in (0, 1], for a uint64 word w1."""
    k = np.int64(w1 >> _S11)  # < 2**53: as two exact halves of 27 and 26 bits
    k_float = _exact_float(k >> 26) * _TWO_26 + _exact_float(k & _LOW_26)
    return np.sqrt(-2.0 * _log_unit(1.0 - k_float * _TWO_M53))


@njit(cache=True, inline="always", error_model="numpy")
def _normal_pair(w1, w2):
    radius = _radius(w1)
    cos_a, sin_a = _cos_sin_turn(np.int64(w2 >> _S11))
    return radius * cos_a, radius * sin_a


@njit(cache=True, error_model="numpy")
def fill_normals(k0, k1, step, stream, out):
    """Standard normals into the 1-D float64 ``out`` from counters (j, step, stream, 0)
    under the key (k0, k1) (uint64), four per block j (the last block's extra ones are
    dropped)."""
    size = out.shape[0]
    c1 = np.uint64(step)
    c2 = np.uint64(stream)
    zero = np.uint64(0)
    for j in range((size + 3) // 4):
        w0, w1, w2, w3 = philox4x64(np.uint64(j), c1, c2, zero, k0, k1)
        z0, z1 = _normal_pair(w0, w1)
        z2, z3 = _normal_pair(w2, w3)
        base = 4 * j
        out[base] = z0
        if base + 1 < size:
            out[base + 1] = z1
        if base + 2 < size:
            out[base + 2] = z2
        if base + 3 < size:
            out[base + 3] = z3


#: copies whose Philox blocks and normal transforms are computed side by side (the
#: rounds interleaved across the copies, the transforms in SIMD registers)
LANES = 16


@njit(cache=True, inline="always")
def _blocks_of_lanes(block, c1, c2, k0, k1, words, lanes):
    """words[:, b] = philox4x64((block, c1[b], c2, 0), (k0[b], k1[b])) for b < lanes.

    The same rounds as :func:`_rounds`, taken one round over all the lanes at a time:
    the lanes' rounds are independent, so their multiplies overlap instead of waiting on
    one another (a block's ten rounds are one chain).
    """
    zero = np.uint64(0)
    for b in range(lanes):
        words[0, b] = block
        words[1, b] = c1[b]
        words[2, b] = c2
        words[3, b] = zero
    for r in range(10):
        for b in range(lanes):
            w0, w1, w2, w3 = _round(
                words[0, b],
                words[1, b],
                words[2, b],
                words[3, b],
                k0[b] + np.uint64(r) * _W0,
                k1[b] + np.uint64(r) * _W1,
            )
            words[0, b] = w0
            words[1, b] = w1
            words[2, b] = w2
            words[3, b] = w3


@njit(cache=True, inline="always", error_model="numpy")
def _lanes_of_rows(keys, steps, stream, offset, scale, out, start, lanes, scratch):
    """Rows start..start+lanes-1 of :func:`scaled_normals_batch`: each row exactly
    :func:`fill_normals` of its own key and step, each number scaled as it is written:
    ``offset[c] + scale[c] * z`` (offset, scale (m,) or (1,): entry c or the one entry).
    ``scratch``: :func:`_lane_scratch`'s arrays (allocated once per call of
    :func:`scaled_normals_rows`, not once per lane group)."""
    size = out.shape[1]
    k0, k1, c1, words, block, radius = scratch
    for b in range(lanes):
        k0[b] = keys[start + b, 0]
        k1[b] = keys[start + b, 1]
        c1[b] = np.uint64(steps[start + b])
    c2 = np.uint64(stream)
    for j in range((size + 3) // 4):
        _blocks_of_lanes(np.uint64(j), c1, c2, k0, k1, words, lanes)
        for pair in range(2):  # the transforms, in stages vectorised across the copies
            for b in range(lanes):
                radius[b] = _radius(words[2 * pair, b])
            for b in range(lanes):
                cos_a, sin_a = _cos_sin_turn(np.int64(words[2 * pair + 1, b] >> _S11))
                block[2 * pair, b] = radius[b] * cos_a
                block[2 * pair + 1, b] = radius[b] * sin_a
        base = 4 * j
        for i in range(min(4, size - base)):  # as fill_normals writes block j, scaled
            c = base + i
            o = offset[c] if offset.shape[0] == size else offset[0]
            s = scale[c] if scale.shape[0] == size else scale[0]
            for b in range(lanes):
                out[start + b, c] = o + s * block[i, b]


@njit(cache=True, inline="always")
def _lane_scratch():
    """The working arrays of a lane group (:func:`_lanes_of_rows`): keys k0, k1 and step
    counters (LANES,) uint64, Philox words (4, LANES) uint64, a block of normals
    (4, LANES) and the radii (LANES,)."""
    return (
        np.empty(LANES, dtype=np.uint64),
        np.empty(LANES, dtype=np.uint64),
        np.empty(LANES, dtype=np.uint64),
        np.empty((4, LANES), dtype=np.uint64),
        np.empty((4, LANES)),
        np.empty(LANES),
    )


@njit(cache=True, inline="always", error_model="numpy")
def _scaled_group(keys, steps, stream, offset, scale, out, start, stop, scratch):
    """Rows start..stop-1 (at most LANES) of :func:`scaled_normals_batch`; a full group
    with the lane count a compile-time constant (fixed trip counts, unrolled)."""
    if stop - start == LANES:
        _lanes_of_rows(keys, steps, stream, offset, scale, out, start, LANES, scratch)
    else:
        _lanes_of_rows(keys, steps, stream, offset, scale, out, start, stop - start, scratch)


@njit(cache=True, inline="always", error_model="numpy")
def scaled_normals_rows(keys, steps, stream, offset, scale, out, start, stop):
    """Rows start..stop-1 of :func:`scaled_normals_batch` (in lane groups from start), for
    compiled code that draws inside its own loop over the copies (the physics kernel's
    threads, ``kernel.step_batch_parallel`` with keys): each row is its own key's numbers
    whatever the grouping."""
    scratch = _lane_scratch()
    for first in range(start, stop, LANES):
        _scaled_group(
            keys, steps, stream, offset, scale, out, first, min(stop, first + LANES), scratch
        )


@njit(cache=True, error_model="numpy")
def _scaled_normals_serial(keys, steps, stream, offset, scale, out):
    scaled_normals_rows(keys, steps, stream, offset, scale, out, 0, out.shape[0])


@njit(cache=True, parallel=True, error_model="numpy")
def _scaled_normals_parallel(keys, steps, stream, offset, scale, out):
    batch = out.shape[0]
    for g in prange((batch + LANES - 1) // LANES):
        scaled_normals_rows(
            keys, steps, stream, offset, scale, out, g * LANES, min(batch, (g + 1) * LANES)
        )


#: draws of at least this many numbers in all are spread over the threads (the numbers
#: do not change). On this project's 2-core machine two threads were not faster than one
#: below ~1e6 numbers (2026-12-21, 256 copies: 13.5 vs 51.5 ns a number at 6144, 9.8 vs
#: 12.8 at 92160 -- an icosahedron control step of node forces --, 11.0 vs 11.3 at
#: 921600, 10.1 vs 9.8 at 9216000; medians of 7 interleaved rounds), so the readings of
#: an env step are drawn on one thread (its node forces are drawn in the physics
#: kernel's threads, ``kernel.step_batch_parallel`` with keys). Hosts differ: on an AMD
#: EPYC (Zen 3, AVX2) host two threads were faster at an env step's node forces
#: (2026-12-22, after the widening multiply: 14.5 vs 21.7 ns a number at 20480, 13.7 vs
#: 19.8 at 92160; `python benchmarks/kernel_revisions.py --rev worktree --draws`, 7
#: rounds); the threshold is not tuned per machine
PARALLEL_DRAWS = 1 << 20


def scaled_normals_batch(
    keys: np.ndarray,
    steps: np.ndarray,
    stream: int,
    offset: np.ndarray,
    scale: np.ndarray,
    out: np.ndarray,
) -> None:
    """out[b] = offset + scale * (standard normals of copy b), in place, for every copy.

    keys (B, 2) uint64, steps (B,) int64 control-step counters, stream the purpose
    (:data:`FORCES`, :data:`READINGS`); out (B, m) float64 (C-contiguous); offset and
    scale broadcast against a row: float64 arrays (m,) or (1,). Copy b's numbers depend
    only on its key, step and stream (not on B, nor on the thread that drew them).
    """
    size = out.shape[-1]
    for name, part in (("offset", offset), ("scale", scale)):
        if part.ndim != 1 or part.shape[0] not in (1, size):
            raise ValueError(f"{name} must have shape ({size},) or (1,), got {part.shape}")
    draw = _scaled_normals_parallel if out.size >= PARALLEL_DRAWS else _scaled_normals_serial
    draw(keys, np.asarray(steps, dtype=np.int64), int(stream), offset, scale, out)


def draw_key(rng: np.random.Generator) -> np.ndarray:
    """(2,) uint64 Philox key of a new episode, drawn from ``rng`` (one ``integers`` call)."""
    return rng.integers(0, 2**64, size=2, dtype=np.uint64, endpoint=False)


def normals(key: np.ndarray, step: int, stream: int, size: int) -> np.ndarray:
    """(size,) standard normals of one key (2,) uint64, step and stream (a convenience
    for tests and single draws; the envs call :func:`scaled_normals_batch` and, inside the
    physics kernel, :func:`scaled_normals_rows`)."""
    out = np.empty(size)
    fill_normals(np.uint64(key[0]), np.uint64(key[1]), int(step), int(stream), out)
    return out
