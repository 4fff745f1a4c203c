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
