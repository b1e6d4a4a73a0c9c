"""The initial weights' random draw as a kernel: numpy's ``default_rng(seed).uniform``.

``V(0) ~ U[-1, 1]`` from ``weight_seed`` (``docs/theory.md``, "Initial weights").
The controller has drawn ``V(0)`` with ``numpy.random.default_rng(seed).uniform(-1.0,
1.0, shape)`` since its first release, and saved runs, studies and the benchmark's
figures depend on those numbers. An FMU that runs no Python must draw the same
numbers, so the generator is written here as a numba kernel, from numpy's
algorithms (numpy is BSD-licensed):

* ``numpy.random.SeedSequence(seed)``: the entropy (one 32-bit word for a seed
  below 2**32) hashed into a pool of four 32-bit words, then
  ``generate_state(4, uint64)`` (numpy/random/bit_generator.pyx);
* ``numpy.random.PCG64``: a 128-bit linear congruential generator seeded with
  those words (``pcg64_set_seed``: state ``s``, increment ``2 i + 1``), whose
  output is the XSL-RR permutation of the state after each step
  (numpy/random/src/pcg64/pcg64.h);
* ``Generator.uniform(low, high)``: ``low + (high - low) * u``, with
  ``u = (next64 >> 11) * 2**-53`` (numpy/random/src/distributions).

The 128-bit arithmetic is done in 64-bit halves, so the kernel compiles for any
target. :func:`uniform_draw` equals numpy's draw bit for bit (tested for many
seeds); the Python path calls it too, so the FMU, the reference and the tests
share one implementation.
"""

from __future__ import annotations

import numpy as np

from plant_models.accel import compile_kernels

__all__ = ["seed_state", "uniform_draw"]

_M32 = np.uint64(0xFFFFFFFF)
_INIT_A, _MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
_INIT_B, _MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
_MIX_L, _MIX_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
_SHIFT16 = np.uint64(16)
#: PCG's default 128-bit multiplier, high and low halves
_MUL_HI, _MUL_LO = np.uint64(2549297995355413924), np.uint64(4865540595714422341)


def _hashmix(value, hash_const):
    """numpy's ``hashmix``: ``(mixed value, next hash constant)``, in 32-bit words."""
    value = (value ^ hash_const) & _M32
    hash_const = (hash_const * _MULT_A) & _M32
    value = (value * hash_const) & _M32
    value ^= value >> _SHIFT16
    return value, hash_const


def _mix(x, y):
    """numpy's ``mix`` of two 32-bit words."""
    r = ((_MIX_L * x) & _M32) + _M32 + np.uint64(1) - ((_MIX_R * y) & _M32)
    r &= _M32
    return r ^ (r >> _SHIFT16)


def seed_state(seed, out):
    """``SeedSequence(seed).generate_state(4, uint64)`` into ``out`` (4 uint64) for
    ``0 <= seed < 2**32``: the words PCG64 is seeded with."""
    pool = np.zeros(4, dtype=np.uint64)
    hash_const = _INIT_A
    for i in range(4):
        word = np.uint64(seed) if i == 0 else np.uint64(0)
        pool[i], hash_const = _hashmix(word, hash_const)
    for i_src in range(4):
        for i_dst in range(4):
            if i_src != i_dst:
                value, hash_const = _hashmix(pool[i_src], hash_const)
                pool[i_dst] = _mix(pool[i_dst], value)
    hash_const = _INIT_B
    words = np.zeros(8, dtype=np.uint64)
    for i in range(8):
        value = (pool[i % 4] ^ hash_const) & _M32
        hash_const = (hash_const * _MULT_B) & _M32
        value = (value * hash_const) & _M32
        value ^= value >> _SHIFT16
        words[i] = value
    for k in range(4):
        out[k] = words[2 * k] | (words[2 * k + 1] << np.uint64(32))


def _mul64(a, b):
    """The 128-bit product of two 64-bit words: ``(high, low)``."""
    a_lo, a_hi = a & _M32, a >> np.uint64(32)
    b_lo, b_hi = b & _M32, b >> np.uint64(32)
    ll = a_lo * b_lo
    lh = a_lo * b_hi
    hl = a_hi * b_lo
    hh = a_hi * b_hi
    mid = (ll >> np.uint64(32)) + (lh & _M32) + (hl & _M32)
    low = (ll & _M32) | (mid << np.uint64(32))
    high = hh + (lh >> np.uint64(32)) + (hl >> np.uint64(32)) + (mid >> np.uint64(32))
    return high, low


def _step(s_hi, s_lo, i_hi, i_lo):
    """``state * MULT + inc`` modulo 2**128."""
    hi, lo = _mul64(s_lo, _MUL_LO)
    hi += s_hi * _MUL_LO + s_lo * _MUL_HI
    lo2 = lo + i_lo
    carry = np.uint64(1) if lo2 < lo else np.uint64(0)
    return hi + i_hi + carry, lo2


def _xsl_rr(hi, lo):
    """PCG's XSL-RR output of a 128-bit state: ``rotr64(hi ^ lo, hi >> 58)``."""
    v = hi ^ lo
    rot = hi >> np.uint64(58)
    return (v >> rot) | (v << ((np.uint64(64) - rot) & np.uint64(63)))


def uniform_draw(seed, low, high, out):
    """``numpy.random.default_rng(seed).uniform(low, high, out.size)`` into ``out``
    (a flat float array), for ``0 <= seed < 2**32``."""
    words = np.zeros(4, dtype=np.uint64)
    seed_state(seed, words)
    i_hi = (words[2] << np.uint64(1)) | (words[3] >> np.uint64(63))
    i_lo = (words[3] << np.uint64(1)) | np.uint64(1)
    s_hi, s_lo = _step(np.uint64(0), np.uint64(0), i_hi, i_lo)
    lo = s_lo + words[1]
    carry = np.uint64(1) if lo < s_lo else np.uint64(0)
    s_hi, s_lo = _step(s_hi + words[0] + carry, lo, i_hi, i_lo)
    span = high - low
    for k in range(out.size):
        s_hi, s_lo = _step(s_hi, s_lo, i_hi, i_lo)
        u = (_xsl_rr(s_hi, s_lo) >> np.uint64(11)) * (1.0 / 9007199254740992.0)
        out[k] = low + span * u


compile_kernels(globals(), ["_hashmix", "_mix", "seed_state", "_mul64", "_step", "_xsl_rr", "uniform_draw"])
