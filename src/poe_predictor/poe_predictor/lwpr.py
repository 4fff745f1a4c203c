"""Locally Weighted Projection Regression (LWPR), written from Vijayakumar, D'Souza & Schaal,
"Incremental online learning in high dimensions", Neural Computation 17 (2005).

The thesis's regression baseline (Sec. 5.4.1.5) used the LWPR library of Klanke et al. (2008),
which is not on PyPI; this is an independent implementation of the paper's algorithm (the
per-sample loop compiled by numba over plain arrays):

- Receptive fields (RFs) k with centre c_k and distance metric D_k = M_k^T M_k (M upper
  triangular, or diagonal with diag_only=True); Gaussian activation
  w_k(x) = exp(-1/2 (x - c_k)^T D_k (x - c_k)).
- A new RF is created at x (centre c = x, metric init_D) when no RF of an output dimension is
  activated above w_gen; an RF is pruned when a sample activates two RFs above w_prune (the
  one with the larger |D|_F goes). Every output dimension has its own RFs (as in the paper
  and the library); all RFs of all outputs live in one set of arrays. A field whose
  activation is surely below every threshold (w_gen, w_prune, w_cutoff) is given up part-way
  through the sum (x - c)^T D (x - c) (the same model: such a w takes part in no decision; where
  an exact value is needed, the closest field's metric or the fallback below, it is recomputed),
  and a field with the centre and metric of the one before it (with a fixed metric, the fields
  of all outputs that one sample creates) takes that one's activation.
- Each RF holds a locally linear model y = beta_0 + sum_r beta_r s_r spanned by R univariate
  regressions along projection directions u_r found by incremental weighted partial least
  squares with forgetting factor lambda (the paper's Table 1): weighted means x0, beta0;
  z = x - x0, res = y - beta0; for r = 1..R: u_r <- lambda u_r + w z res;
  s_r = z^T u_r / |u_r|; SS_r <- lambda SS_r + w s_r^2; SR_r <- lambda SR_r + w s_r res;
  SZ_r <- lambda SZ_r + w z s_r; beta_r = SR_r / SS_r; p_r = SZ_r / SS_r; z <- z - s_r p_r;
  res <- res - s_r beta_r. A projection is added when the weighted MSE of the last one is below
  add_threshold times that of the one before it.
- Distance metric adaptation: stochastic gradient descent on the penalised weighted
  leave-one-out error J = 1/W sum_i w_i e_cv,i^2 + gamma/N sum_ij D_ij^2, with
  e_cv = e / (1 - h), h = w sum_r s_r^2 / SS_r (the paper's Eq. for J and its incremental
  approximation). The derivative dJ/dw is derived here for the chain of univariate PLS
  regressions: the direct terms -E/W^2 + e_cv^2/W, the change of each slope beta_r with w
  (-2/W P_r s_r res_r H_r) and of the leverages (-2/W P_r^2 s_r^2 R_r), with the memory terms
  E = sum w e_cv^2, H_r = sum w s_r e_cv / (1 - h), R_r = sum w^2 s_r^2 e_cv^2 / (1 - h) kept
  with forgetting, as in the paper; dw/dM = -w (M dx) dx^T and dJ2/dM = 4 gamma/N M D.
  Deviations (stability, simplicity): the dependence of the projection directions u_r on w
  is ignored; the learning rate alpha is fixed (no incremental delta-bar-delta meta learning);
  the leverage in e_cv is capped at max_leverage (young fields with a few samples otherwise
  blow the memory terms up); each step changes M by at most 10 %; the diagonal of M is kept
  above a tenth of init_M's (the fields never grow wider than 100 x init_D^-1); and D is
  adapted only after an RF has seen 2 N samples. With these the adaptation is modest: on the
  classic 2-D "cross" function it lowered the test nMSE from 0.15 (fixed D) to 0.13 at
  init_alpha = 10, and larger rates were unstable, so the regression baseline keeps D fixed, as
  the thesis did (Sec. 5.4.1.5).
- Prediction: the activation-weighted mean of the local models whose activation exceeds
  w_cutoff. Where no RF of an output is active the prediction falls back to the offsets beta_0
  of the nearest RFs (softmax of the activations) rather than extrapolating a linear model.

Inputs and outputs are divided by norm_in / norm_out before anything else (init_D is in those
normalised units, as in the library). Everything is plain numpy arrays (get_state/from_state
for npz files); the per-sample update and the prediction are numba kernels over them (compiled
once, cached beside this file). Randomness: only the presentation order in fit (seeded).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import literal_unroll, njit
from sklearn.base import BaseEstimator, RegressorMixin

Array = np.ndarray

_STATE_FIELDS = (
    "out",
    "c",
    "M",
    "W",
    "x0",
    "beta0",
    "lam",
    "U",
    "P",
    "SS",
    "SR",
    "SZ",
    "beta",
    "sse",
    "ndata",
    "nproj",
    "nseen",
    "E",
    "H",
    "R",
)


# The per-field arrays the learning kernels take as one tuple `fields`, in this order (the stored
# state, plus M_diag, the diagonals of M, and twin, whether field k has field k-1's centre and metric).
FIELD_ARRAYS = ("out", "c", "M", "M_diag", "twin", *_STATE_FIELDS[3:])
# The hyper-parameters of a field's update, one tuple `settings` (init_alpha is the metric's alpha).
UPDATE_SETTINGS = (
    "tau_lambda",
    "final_lambda",
    "init_S2",
    "add_threshold",
    "min_data_add",
    "update_D",
    "diag_only",
    "init_alpha",
    "penalty",
    "max_leverage",
)

# ---------------------------------------------------------------------- compiled kernels
# The per-sample loop over plain arrays, compiled by numba (cache=True: once per source change).
# error_model="numpy": a division by zero gives inf/nan as in numpy instead of raising.
_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}


@njit(**_JIT)
def _quadratic_forms(x, K, c, M, M_diag, diag_only, twin, q_stop, q, dx):
    """q[k] = |M_k (x - c_k)|^2 = (x - c_k)^T D_k (x - c_k) for the fields k < K, the exponent of
    the activation w_k(x) = exp(-q_k / 2). A sum stops once it exceeds q_stop (the terms are
    non-negative, so the full sum would too): q[k] > q_stop then holds a partial sum. twin[k]:
    field k has field k - 1's centre and metric, hence its q. dx: scratch (n,)."""
    n = x.shape[0]
    for k in range(K):
        if twin[k]:
            q[k] = q[k - 1]
            continue
        total = 0.0
        if diag_only:  # M diagonal: M dx is an elementwise product
            for i in range(n):
                m_dx = M_diag[k, i] * (x[i] - c[k, i])
                total += m_dx * m_dx
                if total > q_stop:
                    break
        else:
            for j in range(n):
                dx[j] = x[j] - c[k, j]
            for i in range(n):
                m_dx = 0.0
                for j in range(n):
                    m_dx += M[k, i, j] * dx[j]
                total += m_dx * m_dx
                if total > q_stop:
                    break
        q[k] = total


@njit(**_JIT)
def _metric_norm(k, M, M_diag, diag_only):
    """|D_k|_F with D = M^T M (the pruning criterion)."""
    n = M.shape[1]
    total = 0.0
    if diag_only:
        for i in range(n):
            d = M_diag[k, i] * M_diag[k, i]
            total += d * d
        return np.sqrt(total)
    for i in range(n):
        for j in range(n):
            d = 0.0
            for r in range(n):
                d += M[k, r, i] * M[k, r, j]
            total += d * d
    return np.sqrt(total)


@njit(**_JIT)
def _same_field(a, b, c, M, M_diag, diag_only):
    """Fields a and b have the same centre and metric."""
    n = c.shape[1]
    for i in range(n):
        if c[a, i] != c[b, i]:
            return False
        if diag_only:
            if M_diag[a, i] != M_diag[b, i]:
                return False
        else:
            for j in range(n):
                if M[a, i, j] != M[b, i, j]:
                    return False
    return True


@njit(**_JIT)
def _copy_field(src, dst, fields):
    """Field dst becomes a copy of field src, in every per-field array (FIELD_ARRAYS)."""
    for array in literal_unroll(fields):
        array[dst] = array[src]


@njit(**_JIT)
def _update_metric(
    k,
    w,
    x,
    e_final,
    leverage,
    s_all,
    res_all,
    fields,
    init_M,
    lam_k,
    diag_only,
    alpha,
    penalty,
    max_leverage,
):
    """Stochastic gradient step on the penalised leave-one-out cost J of field k (module doc)."""
    _, c, M, M_diag, _, W, _, _, _, _, _, SS, _, _, _, _, _, _, _, E, H, R = fields
    n = x.shape[0]
    n_proj_max = s_all.shape[0]
    h = min(leverage, max_leverage)
    e_cv = e_final / (1.0 - h)
    # Memory terms (sums over past samples, with forgetting): E = sum w e_cv^2,
    # H_r = sum w s_r e_cv / (1 - h), R_r = sum w^2 s_r^2 e_cv^2 / (1 - h).
    E[k] = lam_k * E[k] + w * e_cv * e_cv
    coef_h = w * e_cv / (1.0 - h)
    coef_r = w * w * e_cv * e_cv / (1.0 - h)
    for r in range(n_proj_max):
        s = s_all[r]
        lr = lam_k if s != 0.0 else 1.0
        H[k, r] = lr * H[k, r] + coef_h * s
        R[k, r] = lr * R[k, r] + coef_r * s * s
    big_w = W[k]
    # dJ1/dw: the direct terms (-E/W^2 + e_cv^2/W), the change of the slopes beta_r with w (H)
    # and of the leverages (R); P_r = 1 / SS_r of the univariate regressions.
    slope_terms = 0.0
    leverage_terms = 0.0
    for r in range(n_proj_max):
        p_inv = 1.0 / SS[k, r]
        slope_terms += p_inv * s_all[r] * res_all[r] * H[k, r]
        leverage_terms += p_inv * p_inv * s_all[r] * s_all[r] * R[k, r]
    djdw = (e_cv * e_cv - E[k] / big_w) / big_w
    djdw -= 2.0 / big_w * slope_terms
    djdw -= 2.0 / big_w * leverage_terms
    penalty_scale = 4.0 * penalty / n  # dJ2/dM = 4 gamma/N M D
    w_over_big_w = w / big_w
    step = np.zeros((n, n))
    scale = 0.0
    biggest = 0.0
    if diag_only:
        for i in range(n):
            m_ii = M_diag[k, i]
            dx = x[i] - c[k, i]
            dwdm = -w * (m_ii * dx) * dx  # d exp(-|M dx|^2/2) / dM_ii
            grad = djdw * dwdm + w_over_big_w * (penalty_scale * (m_ii * (m_ii * m_ii)))
            step[i, i] = -alpha * grad
            scale = max(scale, abs(m_ii))
            biggest = max(biggest, abs(step[i, i]))
    else:
        m_dx = np.zeros(n)
        dx = np.empty(n)
        for j in range(n):
            dx[j] = x[j] - c[k, j]
        for i in range(n):
            for j in range(n):
                m_dx[i] += M[k, i, j] * dx[j]
        D = np.zeros((n, n))
        for i in range(n):
            for j in range(n):
                for r in range(n):
                    D[i, j] += M[k, r, i] * M[k, r, j]
        for i in range(n):
            for j in range(n):
                scale = max(scale, abs(M[k, i, j]))
            for j in range(i, n):  # M stays upper triangular
                m_d = 0.0
                for r in range(n):
                    m_d += M[k, i, r] * D[r, j]
                grad = djdw * (-w * m_dx[i] * dx[j]) + w_over_big_w * (penalty_scale * m_d)
                step[i, j] = -alpha * grad
                biggest = max(biggest, abs(step[i, j]))
    # Each step changes M by at most 10 %; D never widens beyond 100 x init_D.
    limit = 0.1 * scale / max(biggest, 1e-300) if biggest > 0.1 * scale else 1.0
    for i in range(n):
        if diag_only:
            new = M_diag[k, i] + step[i, i] * limit
        else:
            for j in range(i + 1, n):
                M[k, i, j] = M[k, i, j] + step[i, j] * limit
            new = M[k, i, i] + step[i, i] * limit
        floor = 0.1 * abs(init_M[i, i])
        if new < floor:
            new = floor
        M[k, i, i] = new
        M_diag[k, i] = new


@njit(**_JIT)
def _update_fields(
    x,
    y,
    K,
    w_all,
    w_cutoff,
    fields,
    init_M,
    z,
    s_all,
    res_all,
    settings,
):
    """Incremental weighted PLS update (the paper's Table 1) of the fields k < K activated above
    w_cutoff by x (activations w_all), towards their output's target y[out[k]].
    z, s_all, res_all: scratch (n,), (R,), (R,); settings: UPDATE_SETTINGS."""
    out, _, _, _, twin, W, x0, beta0, lam, U, P, SS, SR, SZ, beta, sse, ndata, nproj, nseen, _, _, _ = fields
    (
        tau_lambda,
        final_lambda,
        init_S2,
        add_threshold,
        min_data_add,
        update_D,
        diag_only,
        alpha,
        penalty,
        max_leverage,
    ) = settings
    n = x.shape[0]
    n_proj_max = U.shape[1]
    for k in range(K):
        w = w_all[k]
        if not w > w_cutoff:
            continue
        y_k = y[out[k]]
        lam_k = lam[k]
        lam_w = lam_k * W[k]
        w_new = lam_w + w
        for i in range(n):
            x0_i = (lam_w * x0[k, i] + w * x[i]) / w_new
            x0[k, i] = x0_i
            z[i] = x[i] - x0_i
        beta0[k] = (lam_w * beta0[k] + w * y_k) / w_new
        W[k] = w_new
        res = y_k - beta0[k]
        n_proj = nproj[k]
        leverage = 0.0
        for r in range(n_proj_max):
            s_all[r] = 0.0
            res_all[r] = 0.0
        for r in range(n_proj):
            # u_r <- lambda u_r + w z res; s_r = z^T u_r / |u_r|
            u_r = U[k, r]
            sz_r = SZ[k, r]
            p_r = P[k, r]
            norm2 = 0.0
            zu = 0.0
            for i in range(n):
                u = lam_k * u_r[i] + w * z[i] * res
                u_r[i] = u
                norm2 += u * u
                zu += z[i] * u
            s = zu / max(np.sqrt(norm2), 1e-300)
            ss = lam_k * SS[k, r] + w * s * s
            sr = lam_k * SR[k, r] + w * s * res
            SS[k, r] = ss
            SR[k, r] = sr
            beta_r = sr / ss
            beta[k, r] = beta_r
            # SZ_r <- lambda SZ_r + w z s_r; p_r = SZ_r / SS_r; z <- z - s_r p_r
            for i in range(n):
                sz = lam_k * sz_r[i] + w * z[i] * s
                sz_r[i] = sz
                p = sz / ss
                p_r[i] = p
                z[i] = z[i] - s * p
            res = res - s * beta_r
            sse[k, r] = lam_k * sse[k, r] + w * res * res
            ndata[k, r] = lam_k * ndata[k, r] + w
            if update_D:  # leverage and per-projection residuals feed only the metric update
                leverage += w * s * s / ss
                s_all[r] = s
                res_all[r] = res
        nseen[k] += 1.0
        # Add a projection where the last one's weighted MSE fell below add_threshold times the one before.
        if n_proj >= 2 and n_proj < n_proj_max:
            n_last = ndata[k, n_proj - 1]
            mse_last = sse[k, n_proj - 1] / max(n_last, 1e-300)
            mse_prev = sse[k, n_proj - 2] / max(ndata[k, n_proj - 2], 1e-300)
            if n_last > min_data_add and mse_last < add_threshold * mse_prev:
                SS[k, n_proj] = init_S2
                nproj[k] = n_proj + 1
        if update_D and nseen[k] > 2.0 * n:  # D adapted only after 2 N samples
            _update_metric(
                k,
                w,
                x,
                res,
                leverage,
                s_all,
                res_all,
                fields,
                init_M,
                lam_k,
                diag_only,
                alpha,
                penalty,
                max_leverage,
            )
            twin[k] = False  # the metric moved: no longer field k - 1's nor k + 1's
            if k + 1 < K:
                twin[k + 1] = False
        lam[k] = tau_lambda * lam_k + (1.0 - tau_lambda) * final_lambda


@njit(**_JIT)
def _learn_samples(
    Xn,
    Yn,
    start,
    K,
    fields,
    init_M,
    init_M_diag,
    max_fields,
    init_projections,
    w_gen,
    w_prune,
    w_cutoff,
    q_stop,
    init_lambda,
    settings,
):
    """LWPR's update for the samples start.. of (Xn, Yn) (normalised) in order. Returns (number of
    fields, index of the next sample): it stops early when a sample might need more fields than
    the arrays hold (the caller grows them and calls again)."""
    out, c, M, M_diag, twin, W, x0, beta0, lam, U, P, SS, SR, SZ, beta, sse, ndata, nproj, nseen, E, H, R = fields
    init_S2, update_D, diag_only = settings[2], settings[5], settings[6]
    n_samples, n = Xn.shape
    n_out = Yn.shape[1]
    capacity = out.shape[0]
    n_proj_max = U.shape[1]
    w_all = np.zeros(capacity)
    q_all = np.zeros(capacity)
    q_exact = np.zeros(capacity)
    responding = np.zeros(n_out, dtype=np.bool_)
    dx = np.empty(n)
    z = np.empty(n)
    s_all = np.zeros(n_proj_max)
    res_all = np.zeros(n_proj_max)
    for i in range(start, n_samples):
        if K + n_out > capacity and K < max_fields:
            return K, i
        x = Xn[i]
        y = Yn[i]
        # Activations; fields below every threshold (q > q_stop) get 0.
        _quadratic_forms(x, K, c, M, M_diag, diag_only, twin, q_stop, q_all, dx)
        for k in range(K):
            w_all[k] = np.exp(-0.5 * q_all[k]) if q_all[k] <= q_stop else 0.0
        # RF creation (per output): no RF of that output responds above w_gen.
        responding[:] = False
        for k in range(K):
            if w_all[k] >= w_gen:
                responding[out[k]] = True
        old_K = K
        for o in range(n_out):
            if responding[o] or K >= max_fields:
                continue
            source = -1  # the library starts from the closest RF's metric
            if update_D:
                _quadratic_forms(x, old_K, c, M, M_diag, diag_only, twin, np.inf, q_exact, dx)
                best = -1.0
                for k in range(old_K):
                    if out[k] == o:
                        w_exact = np.exp(-0.5 * q_exact[k])
                        if w_exact > best:
                            best, source = w_exact, k
            out[K] = o
            c[K] = x
            if source >= 0:
                M[K] = M[source]
                M_diag[K] = M_diag[source]
            else:
                M[K] = init_M
                M_diag[K] = init_M_diag
            W[K] = 0.0
            x0[K] = x
            beta0[K] = y[o]
            lam[K] = init_lambda
            U[K] = 0.0
            P[K] = 0.0
            SS[K] = init_S2
            SR[K] = 0.0
            SZ[K] = 0.0
            beta[K] = 0.0
            sse[K] = 0.0
            ndata[K] = 0.0
            nproj[K] = init_projections
            nseen[K] = 0.0
            E[K] = 0.0
            H[K] = 0.0
            R[K] = 0.0
            w_all[K] = 1.0  # centred on x
            twin[K] = K > 0 and _same_field(K - 1, K, c, M, M_diag, diag_only)
            K += 1
        # Pruning: two RFs of one output both above w_prune -> drop the one with the larger |D|_F.
        if w_prune < 1.0:
            for o in range(n_out):
                strong = 0
                drop = -1
                largest = -1.0
                for k in range(K):
                    if out[k] == o and w_all[k] > w_prune:
                        strong += 1
                        norm = _metric_norm(k, M, M_diag, diag_only)
                        if norm > largest:
                            largest, drop = norm, k
                if strong >= 2:
                    last = K - 1
                    if drop != last:
                        _copy_field(last, drop, fields)
                        w_all[drop] = w_all[last]
                        twin[drop] = False
                        if drop + 1 < last:
                            twin[drop + 1] = False
                    K -= 1
        _update_fields(
            x,
            y,
            K,
            w_all,
            w_cutoff,
            fields,
            init_M,
            z,
            s_all,
            res_all,
            settings,
        )
    return K, n_samples


@njit(**_JIT)
def _predict_rows(Xn, K, out, c, M, M_diag, twin, diag_only, x0, beta0, unit, P, beta, nproj, w_cutoff, q_stop, result):
    """result[i] = the activation-weighted mean of the local models of the fields active at
    Xn[i] (normalised), or where none of an output is, the softmax-weighted offsets beta_0."""
    n_rows, n = Xn.shape
    n_out = result.shape[1]
    num = np.zeros(n_out)
    den = np.zeros(n_out)
    z = np.empty(n)
    dx = np.empty(n)
    q = np.empty(K)
    for row in range(n_rows):
        x = Xn[row]
        num[:] = 0.0
        den[:] = 0.0
        _quadratic_forms(x, K, c, M, M_diag, diag_only, twin, q_stop, q, dx)
        for k in range(K):
            if q[k] > q_stop:
                continue
            w = np.exp(-0.5 * q[k])
            if not w > w_cutoff:
                continue
            y = beta0[k]
            for i in range(n):
                z[i] = x[i] - x0[k, i]
            for r in range(nproj[k]):
                s = 0.0
                for i in range(n):
                    s += z[i] * unit[k, r, i]
                y += s * beta[k, r]
                for i in range(n):
                    z[i] = z[i] - s * P[k, r, i]
            num[out[k]] += w * y
            den[out[k]] += w
        exact = False
        for o in range(n_out):
            if den[o] > 0.0:
                result[row, o] = num[o] / den[o]
                continue
            # Fallback where no RF of the output is active: offsets of the nearest RFs.
            if not exact:
                _quadratic_forms(x, K, c, M, M_diag, diag_only, twin, np.inf, q, dx)
                exact = True
            top = -np.inf
            for k in range(K):
                if out[k] == o:
                    top = max(top, -0.5 * q[k])
            soft_sum = 0.0
            weighted = 0.0
            if top > -np.inf:
                for k in range(K):
                    if out[k] == o:
                        soft = np.exp(-0.5 * q[k] - top)
                        soft_sum += soft
                        weighted += soft * beta0[k]
            result[row, o] = weighted / max(soft_sum, 1e-300)


def _twin_flags(c: Array, M: Array, M_diag: Array, diag_only: bool, K: int) -> Array:
    """twin[k]: field k has the same centre and metric as field k - 1 (with a fixed metric the
    fields of all outputs that one sample creates), so its activation is field k - 1's."""
    twin = np.zeros(len(c), dtype=np.bool_)
    if K > 1:
        metric = M_diag if diag_only else M.reshape(len(M), -1)
        twin[1:K] = np.all(c[1:K] == c[: K - 1], axis=1) & np.all(metric[1:K] == metric[: K - 1], axis=1)
    return twin


def _stop_exponent(threshold: float) -> float:
    """q above which exp(-q/2) is surely below threshold (with a margin for rounding)."""
    if threshold <= 0.0:
        return np.inf
    return max(-2.0 * math.log(threshold), 0.0) * (1.0 + 1e-6) + 1e-12


class LWPR(BaseEstimator, RegressorMixin):
    """LWPR regressor (scikit-learn conventions: fit / partial_fit / predict / score).

    Parameters are the paper's / library's (defaults as in the library unless noted):
    init_D: initial distance metric (scalar r -> r I, vector -> diag, or matrix), normalised units.
    update_D: adapt distance metrics; diag_only: keep D diagonal; init_alpha: learning rate of M;
    penalty: gamma; w_gen, w_prune (1.0 disables pruning), add_threshold, init_lambda,
    final_lambda, tau_lambda, init_S2; init_projections (2) and max_projections (None -> input
    dimension); norm_in, norm_out (None -> the first training batch's standard deviation, a
    convenience default); w_cutoff: activations below it neither learn nor predict;
    min_data_add: weighted data an RF's last projection must have seen before another is added;
    n_passes: passes over the data in fit, in a random order drawn from seed (shuffle=True);
    max_leverage: cap of h in e_cv = e / (1 - h) for the distance metric update.
    """

    def __init__(
        self,
        init_D: float | Array = 1.0,
        update_D: bool = True,
        diag_only: bool = True,
        init_alpha: float = 10.0,
        penalty: float = 1e-6,
        w_gen: float = 0.1,
        w_prune: float = 1.0,
        add_threshold: float = 0.5,
        init_lambda: float = 0.999,
        final_lambda: float = 0.99999,
        tau_lambda: float = 0.9999,
        init_S2: float = 1e-10,
        init_projections: int = 2,
        max_projections: int | None = None,
        norm_in: Array | None = None,
        norm_out: Array | None = None,
        w_cutoff: float = 1e-3,
        min_data_add: float = 10.0,
        n_passes: int = 1,
        shuffle: bool = True,
        max_receptive_fields: int = 5000,
        seed: int = 0,
        max_leverage: float = 0.5,
    ) -> None:
        self.max_leverage = max_leverage
        self.init_D = init_D
        self.update_D = update_D
        self.diag_only = diag_only
        self.init_alpha = init_alpha
        self.penalty = penalty
        self.w_gen = w_gen
        self.w_prune = w_prune
        self.add_threshold = add_threshold
        self.init_lambda = init_lambda
        self.final_lambda = final_lambda
        self.tau_lambda = tau_lambda
        self.init_S2 = init_S2
        self.init_projections = init_projections
        self.max_projections = max_projections
        self.norm_in = norm_in
        self.norm_out = norm_out
        self.w_cutoff = w_cutoff
        self.min_data_add = min_data_add
        self.n_passes = n_passes
        self.shuffle = shuffle
        self.max_receptive_fields = max_receptive_fields
        self.seed = seed

    # ------------------------------------------------------------------ set-up

    def _init_metric(self, n_in: int) -> Array:
        d = np.asarray(self.init_D, dtype=float)
        if d.ndim == 0:
            d = np.eye(n_in) * float(d)
        elif d.ndim == 1:
            if d.shape != (n_in,):
                raise ValueError(f"init_D: expected {n_in} diagonal values, got {d.shape}")
            d = np.diag(d)
        elif d.shape != (n_in, n_in):
            raise ValueError(f"init_D: expected a ({n_in}, {n_in}) matrix, got {d.shape}")
        if not np.all(np.isfinite(d)) or not np.allclose(d, d.T):
            raise ValueError("init_D: must be a finite symmetric matrix")
        try:
            m = np.linalg.cholesky(d).T  # upper triangular, D = M^T M
        except np.linalg.LinAlgError as exc:
            raise ValueError("init_D: must be positive definite") from exc
        if self.diag_only:
            m = np.diag(np.sqrt(np.diag(d)))
        return m

    def _allocate(self, n_in: int, n_out: int, capacity: int = 16) -> None:
        self.n_features_in_ = n_in
        self.n_outputs_ = n_out
        r = self.max_projections_
        self._K = 0
        self.out_ = np.zeros(capacity, dtype=np.int64)
        self.c_ = np.zeros((capacity, n_in))
        self.M_ = np.zeros((capacity, n_in, n_in))
        self.W_ = np.zeros(capacity)
        self.x0_ = np.zeros((capacity, n_in))
        self.beta0_ = np.zeros(capacity)
        self.lam_ = np.zeros(capacity)
        self.U_ = np.zeros((capacity, r, n_in))
        self.P_ = np.zeros((capacity, r, n_in))
        self.SS_ = np.zeros((capacity, r))
        self.SR_ = np.zeros((capacity, r))
        self.SZ_ = np.zeros((capacity, r, n_in))
        self.beta_ = np.zeros((capacity, r))
        self.sse_ = np.zeros((capacity, r))
        self.ndata_ = np.zeros((capacity, r))
        self.nproj_ = np.zeros(capacity, dtype=np.int64)
        self.nseen_ = np.zeros(capacity)
        self.E_ = np.zeros(capacity)
        self.H_ = np.zeros((capacity, r))
        self.R_ = np.zeros((capacity, r))

    def _grow(self) -> None:
        for name in _STATE_FIELDS:
            arr = getattr(self, name + "_")
            new = np.zeros((2 * len(arr),) + arr.shape[1:], dtype=arr.dtype)
            new[: len(arr)] = arr
            setattr(self, name + "_", new)

    def _start(self, X: Array, Y: Array) -> None:
        n_in, n_out = X.shape[1], Y.shape[1]
        self.max_projections_ = int(n_in if self.max_projections is None else min(self.max_projections, n_in))
        if self.max_projections_ < 1:
            raise ValueError(f"max_projections: must be at least 1, got {self.max_projections}")
        self.init_projections_ = int(max(1, min(self.init_projections, self.max_projections_)))
        self.init_M_ = self._init_metric(n_in)
        self.norm_in_ = self._norm(self.norm_in, X, "norm_in", n_in)
        self.norm_out_ = self._norm(self.norm_out, Y, "norm_out", n_out)
        self.n_data_ = 0
        self._allocate(n_in, n_out)

    @staticmethod
    def _norm(value: Array | None, data: Array, name: str, n: int) -> Array:
        if value is None:
            std = data.std(axis=0) if len(data) > 1 else np.ones(n)
            return np.where(std > 1e-12, std, 1.0)
        v = np.broadcast_to(np.asarray(value, dtype=float), (n,)).copy()
        if not np.all(np.isfinite(v)) or np.any(v <= 0.0):
            raise ValueError(f"{name}: must be positive and finite")
        return v

    def _check_xy(self, X: Any, Y: Any) -> tuple[Array, Array, bool]:
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        if X.ndim != 2:
            raise ValueError(f"X: expected a 2-D array (n_samples, n_features), got shape {X.shape}")
        one_d = Y.ndim == 1
        if one_d:
            Y = Y[:, None]
        if Y.ndim != 2 or len(Y) != len(X):
            raise ValueError(f"Y: expected {len(X)} rows, got shape {Y.shape}")
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
            raise ValueError("X, Y: contain NaN or infinite values")
        return X, Y, one_d

    # ------------------------------------------------------------------ learning

    def fit(self, X: Any, Y: Any) -> LWPR:
        """Reset and learn from (X, Y), n_passes passes in a seeded random order."""
        X, Y, one_d = self._check_xy(X, Y)
        if len(X) == 0:
            raise ValueError("X: no samples")
        self._start(X, Y)
        self._one_d = one_d
        rng = np.random.default_rng(self.seed)
        for _ in range(int(self.n_passes)):
            order = rng.permutation(len(X)) if self.shuffle else np.arange(len(X))
            self._learn(X[order], Y[order])
        return self

    def partial_fit(self, X: Any, Y: Any) -> LWPR:
        """Learn incrementally from more samples, in the given order (online LWPR)."""
        X, Y, one_d = self._check_xy(X, Y)
        if not hasattr(self, "n_features_in_"):
            self._start(X, Y)
            self._one_d = one_d
        elif X.shape[1] != self.n_features_in_ or Y.shape[1] != self.n_outputs_:
            raise ValueError(
                f"X, Y: expected {self.n_features_in_} features and {self.n_outputs_} outputs, "
                f"got {X.shape[1]} and {Y.shape[1]}"
            )
        self._learn(X, Y)
        return self

    def _learn(self, X: Array, Y: Array) -> None:
        """LWPR's per-sample update (paper Table 1) for the samples in order (_learn_samples)."""
        self._tables = None
        Xn = np.ascontiguousarray(X / self.norm_in_)
        Yn = np.ascontiguousarray(Y / self.norm_out_)
        thresholds = [self.w_gen, self.w_cutoff] + ([self.w_prune] if self.w_prune < 1.0 else [])
        q_stop = _stop_exponent(float(min(thresholds)))
        init_M = np.ascontiguousarray(self.init_M_, dtype=float)
        settings = tuple(
            (bool if name in ("update_D", "diag_only") else float)(getattr(self, name)) for name in UPDATE_SETTINGS
        )
        start = 0
        while start < len(Xn):
            M_diag = np.ascontiguousarray(np.einsum("kii->ki", self.M_))  # contiguous: the activations read it
            twin = _twin_flags(self.c_, self.M_, M_diag, bool(self.diag_only), self._K)
            local = {"M_diag": M_diag, "twin": twin}
            fields = tuple(local[name] if name in local else getattr(self, name + "_") for name in FIELD_ARRAYS)
            self._K, start = _learn_samples(
                Xn,
                Yn,
                start,
                int(self._K),
                fields,
                init_M,
                np.ascontiguousarray(np.diag(init_M)),
                int(self.max_receptive_fields),
                int(self.init_projections_),
                float(self.w_gen),
                float(self.w_prune),
                float(self.w_cutoff),
                q_stop,
                float(self.init_lambda),
                settings,
            )
            if start < len(Xn):  # the next sample may need more fields than the arrays hold
                self._grow()
        self.n_data_ += len(X)

    # ------------------------------------------------------------------ prediction

    def predict(self, X: Any) -> Array:
        """Predictions (n, n_outputs), or (n,) when fitted on a 1-D target."""
        if not hasattr(self, "n_features_in_"):
            raise RuntimeError("LWPR: predict called before fit")
        X = np.asarray(X, dtype=float)
        single = X.ndim == 1
        if single:
            X = X[None]
        if X.ndim != 2 or X.shape[1] != self.n_features_in_:
            raise ValueError(f"X: expected shape (n, {self.n_features_in_}), got {X.shape}")
        if not np.all(np.isfinite(X)):
            raise ValueError("X: contains NaN or infinite values")
        tables = self._prediction_tables()
        out = np.empty((len(X), self.n_outputs_))
        _predict_rows(
            np.ascontiguousarray(X / self.norm_in_),
            int(self._K),
            self.out_,
            self.c_,
            self.M_,
            tables["diag"],
            tables["twin"],
            bool(self.diag_only),
            self.x0_,
            self.beta0_,
            tables["unit"],
            self.P_,
            self.beta_,
            self.nproj_,
            float(self.w_cutoff),
            tables["q_stop"],
            out,
        )
        out *= self.norm_out_
        if getattr(self, "_one_d", False):
            out = out[:, 0]
        return out[0] if single else out

    def _prediction_tables(self) -> dict[str, Any]:
        """Quantities fixed between updates (recomputed after learning): the unit projection
        directions u_r / |u_r| and the metric diagonals, contiguous."""
        cache = getattr(self, "_tables", None)
        if cache is not None and cache["K"] == self._K:
            return cache
        k = self._K
        norms = np.linalg.norm(self.U_[:k], axis=2)
        cache = {
            "K": k,
            "unit": np.ascontiguousarray(self.U_[:k] / np.maximum(norms, 1e-300)[:, :, None]),
            "diag": np.ascontiguousarray(np.einsum("kii->ki", self.M_[:k])),
            "twin": _twin_flags(self.c_[:k], self.M_[:k], np.einsum("kii->ki", self.M_[:k]), bool(self.diag_only), k),
            "q_stop": _stop_exponent(float(self.w_cutoff)),
        }
        self._tables = cache
        return cache

    # ------------------------------------------------------------------ inspection / state

    @property
    def n_receptive_fields_(self) -> Array:
        """Number of receptive fields per output dimension."""
        return np.bincount(self.out_[: self._K], minlength=self.n_outputs_)

    def get_state(self) -> tuple[dict[str, Array], dict[str, Any]]:
        """Learned state as plain arrays + JSON-able metadata (hyper-parameters), no pickle."""
        if not hasattr(self, "n_features_in_"):
            raise RuntimeError("LWPR: get_state called before fit")
        arrays = {name: getattr(self, name + "_")[: self._K].copy() for name in _STATE_FIELDS}
        arrays["norm_in"] = self.norm_in_.copy()
        arrays["norm_out"] = self.norm_out_.copy()
        arrays["init_M"] = self.init_M_.copy()
        params = self.get_params()
        for key in ("init_D", "norm_in", "norm_out"):
            if params[key] is not None:
                params[key] = np.asarray(params[key], dtype=float).tolist()
        meta = {
            "params": params,
            "n_features_in": int(self.n_features_in_),
            "n_outputs": int(self.n_outputs_),
            "max_projections": int(self.max_projections_),
            "init_projections": int(self.init_projections_),
            "n_data": int(self.n_data_),
            "one_d": bool(getattr(self, "_one_d", False)),
        }
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict[str, Array], meta: dict[str, Any]) -> LWPR:
        missing = [n for n in (*_STATE_FIELDS, "norm_in", "norm_out", "init_M") if n not in arrays]
        if missing:
            raise ValueError(f"LWPR state: missing arrays {', '.join(missing)}")
        model = cls(**meta["params"])
        model.max_projections_ = int(meta["max_projections"])
        model.init_projections_ = int(meta["init_projections"])
        n_in, n_out = int(meta["n_features_in"]), int(meta["n_outputs"])
        k = len(arrays["out"])
        model._allocate(n_in, n_out, capacity=max(16, k))
        for name in _STATE_FIELDS:
            arr = np.asarray(arrays[name])
            target = getattr(model, name + "_")
            if arr.shape[1:] != target.shape[1:] or len(arr) != k:
                raise ValueError(
                    f"LWPR state: array {name!r} has shape {arr.shape}, expected {(k,) + target.shape[1:]}"
                )
            target[:k] = arr
        model._K = k
        model.norm_in_ = np.asarray(arrays["norm_in"], dtype=float)
        model.norm_out_ = np.asarray(arrays["norm_out"], dtype=float)
        model.init_M_ = np.asarray(arrays["init_M"], dtype=float)
        model.n_data_ = int(meta["n_data"])
        model._one_d = bool(meta["one_d"])
        return model
