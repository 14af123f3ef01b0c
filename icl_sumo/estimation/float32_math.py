"""``exp`` and ``log`` in float32 as plain arithmetic (numba), so that loops calling them
vectorise (8 lanes of AVX2).

Why hand-written: a compiled loop that calls ``math.exp`` / ``math.log`` calls the C
library once per element, and LLVM does not vectorise the call (numba's vector math
library, SVML, is not in the PyPI wheels, and glibc's libmvec is not reachable from it).
These are the cephes single-precision forms (``expf``, ``logf``; S. L. Moshier, Cephes
Math Library, 1984-2000, its polynomial coefficients): range reduction by bit
manipulation of the IEEE float, then a polynomial. Bounds, tested in
``tests/test_float32_math.py`` against float64 numpy: ``exp32`` relative error below
2e-7 on ``[-87.3, 88]`` (clamped outside: ``exp32(-1000)`` is ``exp(-87.3)`` =
1.2e-38, not 0, and callers use it only where that is harmless); ``log32`` absolute
error below 1e-7 times ``max(1, |log x|)`` for normal positive ``x`` (zero, negative,
subnormal, inf and NaN arguments give meaningless values: callers keep them out).
"""

from __future__ import annotations

import numpy as np
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

F = np.float32
_I = np.int32


@intrinsic
def _bits_to_f32(typingctx, bits):
    """The float32 whose IEEE bits are the int32 ``bits`` (a free register move)."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.FloatType())
    return types.float32(types.int32), codegen


@intrinsic
def _f32_to_bits(typingctx, x):
    """The IEEE bits of the float32 ``x`` as an int32."""
    def codegen(context, builder, signature, args):
        return builder.bitcast(args[0], ir.IntType(32))
    return types.int32(types.float32), codegen


@njit(cache=True, nogil=True, inline="always")
def exp32(x):
    """``e**x`` for a float32 ``x`` (cephes ``expf``): ``x = n ln 2 + r``, ``|r| <= ln 2 / 2``
    (``ln 2`` in two parts, Cody-Waite), a degree-7 polynomial for ``e**r``, times ``2**n``
    made from its exponent bits."""
    x = min(max(x, F(-87.33654)), F(88.0))
    n = np.floor(x * F(1.4426950408889634) + F(0.5))
    r = x - n * F(0.693359375)
    r = r - n * F(-2.12194440e-4)
    p = F(1.9875691500e-4)
    p = p * r + F(1.3981999507e-3)
    p = p * r + F(8.3334519073e-3)
    p = p * r + F(4.1665795894e-2)
    p = p * r + F(1.6666665459e-1)
    p = p * r + F(5.0000001201e-1)
    p = p * r * r + r + F(1.0)
    # 2**n, n in [-126, 128): the biased exponent in its bits (n = -126 .. 127 are normal)
    two_n = _bits_to_f32((_I(n) + _I(127)) << _I(23))
    return p * two_n


@njit(cache=True, nogil=True, inline="always")
def log32(x):
    """``ln x`` for a normal positive float32 ``x`` (cephes ``logf``): ``x = m 2**e`` with
    ``m`` in ``[sqrt(1/2), sqrt(2))`` from the bits, a degree-9 polynomial in ``m - 1``."""
    i = _f32_to_bits(x)
    e = ((i >> _I(23)) & _I(255)) - _I(126)
    m = _bits_to_f32((i & _I(0x007FFFFF)) | _I(0x3F000000))  # in [0.5, 1)
    low = m < F(0.70710678118654752440)
    ef = F(e) - (F(1.0) if low else F(0.0))
    m = (m + m if low else m) - F(1.0)
    z = m * m
    y = F(7.0376836292e-2)
    y = y * m + F(-1.1514610310e-1)
    y = y * m + F(1.1676998740e-1)
    y = y * m + F(-1.2420140846e-1)
    y = y * m + F(1.4249322787e-1)
    y = y * m + F(-1.6668057665e-1)
    y = y * m + F(2.0000714765e-1)
    y = y * m + F(-2.4999993993e-1)
    y = y * m + F(3.3333331174e-1)
    y = y * m * z
    y = y + ef * F(-2.12194440e-4)
    y = y - F(0.5) * z
    return m + y + ef * F(0.693359375)


@njit(cache=True, nogil=True)
def exp32_array(x, out):
    """``out[i] = exp32(x[i])`` (float32 arrays ``[n]``; for the tests and the benchmark)."""
    for i in range(x.size):
        out[i] = exp32(x[i])


@njit(cache=True, nogil=True)
def log32_array(x, out):
    """``out[i] = log32(x[i])`` (float32 arrays ``[n]``)."""
    for i in range(x.size):
        out[i] = log32(x[i])
