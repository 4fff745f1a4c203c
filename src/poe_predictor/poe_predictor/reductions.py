"""Reductions for the numba kernels (physics energy, product density): eight independent partial
results instead of one dependency chain, which the compiler keeps in vector registers."""

from __future__ import annotations

import numpy as np
from numba import njit

Array = np.ndarray


@njit(cache=True, inline="always")
def max8(values: Array) -> float:
    """Maximum of a 1-D array (-inf if empty); exactly np.max for arrays without NaN."""
    m0 = m1 = m2 = m3 = m4 = m5 = m6 = m7 = -np.inf
    n = len(values)
    i = 0
    while i + 8 <= n:
        m0, m1, m2, m3 = max(m0, values[i]), max(m1, values[i + 1]), max(m2, values[i + 2]), max(m3, values[i + 3])
        m4, m5, m6, m7 = max(m4, values[i + 4]), max(m5, values[i + 5]), max(m6, values[i + 6]), max(m7, values[i + 7])
        i += 8
    for j in range(i, n):
        m0 = max(m0, values[j])
    return max(max(max(m0, m1), max(m2, m3)), max(max(m4, m5), max(m6, m7)))


@njit(cache=True, inline="always")
def sum8(values: Array) -> float:
    """Sum of a 1-D array in eight interleaved partial sums (rounding comparable to np.sum's
    pairwise sum, not bit-equal to it)."""
    s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = 0.0
    n = len(values)
    i = 0
    while i + 8 <= n:
        s0, s1, s2, s3 = s0 + values[i], s1 + values[i + 1], s2 + values[i + 2], s3 + values[i + 3]
        s4, s5, s6, s7 = s4 + values[i + 4], s5 + values[i + 5], s6 + values[i + 6], s7 + values[i + 7]
        i += 8
    for j in range(i, n):
        s0 += values[j]
    return ((s0 + s1) + (s2 + s3)) + ((s4 + s5) + (s6 + s7))


_LOG2_E = 1.4426950408889634
_LN2_HI = 6.93147180369123816490e-01  # ln 2 split in two for an exact range reduction (Cody-Waite)
_LN2_LO = 1.90821492927058770002e-10
_EXP_FLOOR = -708.0  # below this exp is set to 0 (numpy: a subnormal or 0 below -708.4)


@njit(cache=True)
def exp_shifted_in_place(values: Array, shift: float) -> None:
    """values[i] <- exp(values[i] - shift) for values <= shift, within 2 ulp of numpy's exp (0 below
    exp(-708)).

    exp(v) = 2^k exp(r) with k = round(v / ln 2) and |r| <= ln 2 / 2, exp(r) by its Taylor
    polynomial to r^13 (truncation below 1e-17) evaluated by Estrin's scheme, 2^k from its
    exponent bits. Unlike libm's exp the loop vectorises: 2.6 times faster on this machine's AVX2
    (22 against 58 us for 10,000 values). No fused multiply-adds (fastmath "contract"): whether
    the compiler fuses depends on the code a kernel is inlined into, and the same density must
    give the same value in every caller (the DE's compiled loop and the Python objective)."""
    n = len(values)
    scales = np.empty(n, np.int64)
    for i in range(n):
        v = values[i] - shift
        clamped = v if v > _EXP_FLOOR else _EXP_FLOOR
        k = np.floor(clamped * _LOG2_E + 0.5)
        r = (clamped - k * _LN2_HI) - k * _LN2_LO
        r2 = r * r
        r4 = r2 * r2
        low = (1.0 + r) + r2 * (0.5 + r * 1.6666666666666666e-01)
        low += r4 * (
            (4.1666666666666664e-02 + r * 8.3333333333333332e-03)
            + r2 * (1.3888888888888889e-03 + r * 1.9841269841269841e-04)
        )
        high = (2.4801587301587302e-05 + r * 2.7557319223985893e-06) + r2 * (
            2.7557319223985888e-07 + r * 2.5052108385441720e-08
        )
        high += r4 * (2.0876756987868100e-09 + r * 1.6059043836821613e-10)
        values[i] = low + (r4 * r4) * high
        scales[i] = (np.int64(k) + 1023) << 52 if v > _EXP_FLOOR else 0  # the bits of 2^k, or of 0.0
    factors = scales.view(np.float64)
    for i in range(n):
        values[i] *= factors[i]
