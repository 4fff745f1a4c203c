"""Rigid-body math compiled by numba, for loops that run per candidate or per point (the same
formulas as rigid_body.py, Appendix A; rigid_body stays free of the numba import)."""

from __future__ import annotations

import numpy as np
from numba import njit

Array = np.ndarray


@njit(cache=True)
def se3_exp_into(twist: Array, rot: Array, trans: Array) -> None:
    """rot (3,3), trans (3,) <- e^(xi^) of the twist (v, w) (Appendix A.3.2: Rodrigues and the SO(3)
    left Jacobian; series below |w| = 1e-4)."""
    v0, v1, v2, w0, w1, w2 = twist[0], twist[1], twist[2], twist[3], twist[4], twist[5]
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    if th2 < 1e-8:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
        c = 1.0 / 6.0 - th2 / 120.0
    else:
        th = np.sqrt(th2)
        sin = np.sin(th)
        a = sin / th
        b = (1.0 - np.cos(th)) / (th * th)
        c = (th - sin) / (th * th * th)
    # R = I + a K + b K^2 with K^2 = w w^T - |w|^2 I.
    diag = 1.0 - b * th2
    rot[0, 0] = diag + b * w0 * w0
    rot[1, 1] = diag + b * w1 * w1
    rot[2, 2] = diag + b * w2 * w2
    rot[0, 1] = -a * w2 + b * w0 * w1
    rot[1, 0] = a * w2 + b * w1 * w0
    rot[0, 2] = a * w1 + b * w0 * w2
    rot[2, 0] = -a * w1 + b * w2 * w0
    rot[1, 2] = -a * w0 + b * w1 * w2
    rot[2, 1] = a * w0 + b * w2 * w1
    # t = J v = v + b (w x v) + c (w (w . v) - |w|^2 v).
    wv = w0 * v0 + w1 * v1 + w2 * v2
    trans[0] = v0 + b * (w1 * v2 - w2 * v1) + c * (w0 * wv - th2 * v0)
    trans[1] = v1 + b * (w2 * v0 - w0 * v2) + c * (w1 * wv - th2 * v1)
    trans[2] = v2 + b * (w0 * v1 - w1 * v0) + c * (w2 * wv - th2 * v2)
