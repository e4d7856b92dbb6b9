"""tanh, the controller's activation, in this project's own arithmetic.

The controller computes 12 tanh a robot a tick (10 hidden units and 2 outputs). Through libm
(numba's ``np.tanh``), one call each, 20 ns a tanh on this project's machine, they were most of
the 15.3% of the in-process pipeline's time spent in libm (py-spy, curiosity, 64 robots,
2026-12-22; ``sincos`` the rest, 1.8% once tanh was this one). `_tanh_rows`
computes them as one loop over a whole array that LLVM vectorises (4 tanh an AVX2
instruction), about 5.6 ns a tanh (`taskset -c 1`, 10**6 values drawn from N(0, 2)).

It also takes the controller's numbers out of the C library's hands. glibc picks its tanh
(``__tanh``, which calls ``__expm1``) and its variants by the CPU it runs on, so the same seed
could give different bits on machines with and without FMA; the numbers here are made of
IEEE additions, multiplications and divisions (no fused multiply-add: numba's default) in a
fixed order, the same on every machine and in every lane of a vector or its scalar tail.

The formula, for ``a = |x|``:

- ``a < 0.625``: ``x + x z P(z) / Q(z)`` with ``z = x^2``, the rational approximation of
  Cephes' ``tanh.c`` (S. L. Moshier, Cephes Math Library 2.8, 2000; coefficients below, its
  stated relative error 2.5e-16 on [-2, 2]); ``x`` itself below 2**-28 (as Cephes' and
  fdlibm's tanh), so that tanh(-0.0) is -0.0.
- otherwise: ``sign(x) (1 - 2 / (e^(2a) + 1))`` with ``2a`` capped at 44 (tanh is 1.0 in
  float64 from a = 19.1 on). ``e^y`` is ``2^k e^r`` with ``k = round(y / ln 2)`` and ``r`` reduced
  by ln 2 split in two (fdlibm's ``ln2_hi``, ``ln2_lo``), ``e^r`` its Taylor polynomial to degree
  13 (|r| <= 0.35: the remainder is below 1e-17), and ``2^k`` the product of the powers of two
  of k's bits, all exact.

Accuracy: at most 1.31 ulp from tanh computed in x87 long double (``np.tanh`` on
``np.longdouble``) over 10**6 values drawn from N(0, 2); libm's, through numba, 2.10; numpy's
own, 1.17. NaN gives NaN, ±inf gives ±1.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_protocol.compiled import kernel

# Cephes tanh.c: tanh(x) = x + x^3 P(x^2) / Q(x^2) for |x| < 0.625 (Q monic)
_P0, _P1, _P2 = -9.64399179425052238628e-1, -9.92877231001918586564e1, -1.61468768441708447952e3
_Q0, _Q1, _Q2 = 1.12811678491632931402e2, 2.23548839060100448583e3, 4.84406305325125486048e3
# fdlibm e_exp.c: ln 2 = ln2_hi + ln2_lo, ln2_hi with its low bits zero (k * ln2_hi is exact)
_LN2_HI, _LN2_LO = 6.93147180369123816490e-01, 1.90821492927058770002e-10
_INV_LN2 = 1.44269504088896338700e00
_ROUND = 6755399441055744.0  # 1.5 * 2**52: (y + _ROUND) - _ROUND rounds y to an integer
_TINY = 2.0**-28  # tanh(x) rounds to x below this
# e^r's Taylor coefficients, 1/13! down to 1/0!; the powers of two of k's bits, 0 <= k < 64
_EXP_TAYLOR = tuple(1.0 / math.factorial(n) for n in range(13, -1, -1))
_POW2_BITS = tuple((float(2**b), float(2**2**b)) for b in (5, 4, 3, 2, 1, 0))


@kernel("void(f8[:, ::1])")
def _tanh_rows(values):
    """tanh of every element of `values`, in place (module docstring): one loop over the
    array as a flat run of numbers, which LLVM vectorises; an element's result does not depend
    on where it sits."""
    flat = values.reshape(values.size)
    for i in range(flat.shape[0]):
        x = flat[i]
        a = abs(x)
        z = x * x
        small = x + x * z * (((_P0 * z + _P1) * z + _P2) / (((z + _Q0) * z + _Q1) * z + _Q2))
        small = x if a < _TINY else small
        y = 2.0 * (a if a < 22.0 else 22.0)
        k = (y * _INV_LN2 + _ROUND) - _ROUND
        r = (y - k * _LN2_HI) - k * _LN2_LO
        e = _EXP_TAYLOR[0]  # e^r by Horner's rule (LLVM unrolls loops over a constant tuple)
        for c in _EXP_TAYLOR[1:]:
            e = e * r + c
        for bit_value, power in _POW2_BITS:  # times 2^k, bit by bit (exact)
            bit = k >= bit_value
            e = e * (power if bit else 1.0)
            k = k - (bit_value if bit else 0.0)
        big = 1.0 - 2.0 / (e + 1.0)
        big = big if x >= 0.0 else -big
        flat[i] = big if a >= 0.625 else small  # NaN: small, which is NaN


def tanh(x: np.ndarray | float) -> np.ndarray:
    """The controller's tanh (module docstring) of `x`, as a new float64 array."""
    out = np.array(x, dtype=np.float64, order="C", ndmin=1)
    _tanh_rows()(out.reshape(1, out.size))
    return out.reshape(np.shape(x))
