"""Locally Weighted Projection Regression (LWPR), written from Vijayakumar, D'Souza & Schaal,
"Incremental online learning in high dimensions", Neural Computation 17 (2005).

The thesis's regression baseline (Sec. 5.4.1.5) used the LWPR library of Klanke et al. (2008),
which is not on PyPI; this is an independent numpy implementation of the paper's algorithm:

- Receptive fields (RFs) k with centre c_k and distance metric D_k = M_k^T M_k (M upper
  triangular, or diagonal with diag_only=True); Gaussian activation
  w_k(x) = exp(-1/2 (x - c_k)^T D_k (x - c_k)).
- A new RF is created at x (centre c = x, metric init_D) when no RF of an output dimension is
  activated above w_gen; an RF is pruned when a sample activates two RFs above w_prune (the
  one with the larger |D|_F goes). Every output dimension has its own RFs (as in the paper
  and the library); all RFs of all outputs live in one set of arrays so that a sample updates
  all of them in one vectorised pass.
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
for npz files). Randomness: only the presentation order in fit (seeded).
"""

from __future__ import annotations

from typing import Any

import numpy as np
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
        self._diagonals = None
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
        self._tables = None
        self._diagonals = None
        Xn = X / self.norm_in_
        Yn = Y / self.norm_out_
        for x, y in zip(Xn, Yn):
            self._update(x, y)
        self.n_data_ += len(X)

    def _activations(self, x: Array) -> tuple[Array, Array]:
        k = self._K
        dx = x - self.c_[:k]
        if self.diag_only:  # M diagonal: M dx is an elementwise product (the same numbers)
            mdx = self._metric_diagonals()[:k] * dx
        else:
            mdx = np.einsum("kij,kj->ki", self.M_[:k], dx)
        return np.exp(-0.5 * np.einsum("ki,ki->k", mdx, mdx)), dx

    def _metric_diagonals(self) -> Array:
        """The diagonals of the M_k (K, n) in one contiguous array, cached until an M changes
        (read from the (K, n, n) array they are strided, which made the activations slow)."""
        cache = getattr(self, "_diagonals", None)
        if cache is None or len(cache) != self._K:
            cache = np.ascontiguousarray(np.einsum("kii->ki", self.M_[: self._K]))
            self._diagonals = cache
        return cache

    def _add_rf(self, x: Array, y: float, output: int, w: Array) -> None:
        if self._K >= self.max_receptive_fields:
            return
        if self._K == len(self.out_):
            self._grow()
        k = self._K
        same = np.flatnonzero(self.out_[:k] == output)
        if self.update_D and len(same):  # the library starts from the closest RF's metric
            m = self.M_[same[np.argmax(w[same])]]
        else:
            m = self.init_M_
        self.out_[k] = output
        self.c_[k] = x
        self.M_[k] = m
        self._diagonals = None
        self.W_[k] = 0.0
        self.x0_[k] = x
        self.beta0_[k] = y
        self.lam_[k] = self.init_lambda
        self.U_[k] = 0.0
        self.P_[k] = 0.0
        self.SS_[k] = self.init_S2
        self.SR_[k] = 0.0
        self.SZ_[k] = 0.0
        self.beta_[k] = 0.0
        self.sse_[k] = 0.0
        self.ndata_[k] = 0.0
        self.nproj_[k] = self.init_projections_
        self.nseen_[k] = 0.0
        self.E_[k] = 0.0
        self.H_[k] = 0.0
        self.R_[k] = 0.0
        self._K += 1

    def _remove_rf(self, k: int) -> None:
        last = self._K - 1
        if k != last:
            for name in _STATE_FIELDS:
                arr = getattr(self, name + "_")
                arr[k] = arr[last]
        self._K -= 1
        self._diagonals = None

    def _update(self, x: Array, y: Array) -> None:
        w, _ = self._activations(x)
        # RF creation (per output): no RF of that output responds above w_gen.
        responding = np.zeros(self.n_outputs_, dtype=bool)
        responding[self.out_[: self._K][w >= self.w_gen]] = True
        needed = np.flatnonzero(~responding).tolist()
        for o in needed:
            self._add_rf(x, y[o], o, np.concatenate([w, np.zeros(self._K - len(w))]))
        if needed:
            w, _ = self._activations(x)
        # Pruning: two RFs of one output both above w_prune -> drop the smaller field.
        if self.w_prune < 1.0:
            for o in range(self.n_outputs_):
                strong = np.flatnonzero((self.out_[: self._K] == o) & (w > self.w_prune))
                if len(strong) >= 2:
                    norms = np.linalg.norm(np.einsum("kji,kjl->kil", self.M_[strong], self.M_[strong]), axis=(1, 2))
                    self._remove_rf(int(strong[np.argmax(norms)]))
                    w, _ = self._activations(x)
        active = np.flatnonzero(w > self.w_cutoff)
        if not len(active):
            return
        self._update_rfs(active, w[active], x, y[self.out_[active]])

    def _update_rfs(self, a: Array, w: Array, x: Array, y: Array) -> None:
        """Incremental weighted PLS update of receptive fields a (paper Table 1), vectorised."""
        lam = self.lam_[a]
        big_w = self.W_[a]
        w_new = lam * big_w + w
        x0 = (lam[:, None] * big_w[:, None] * self.x0_[a] + w[:, None] * x) / w_new[:, None]
        beta0 = (lam * big_w * self.beta0_[a] + w * y) / w_new
        self.W_[a], self.x0_[a], self.beta0_[a] = w_new, x0, beta0
        z = x - x0
        res = y - beta0
        nproj = self.nproj_[a]
        rmax = int(nproj.max())
        # Gather once, update the local copies, scatter back once (fancy indexing is slow); only
        # the projections in use (rmax of max_projections_). P and beta are recomputed for every
        # r < rmax (unused projections keep SZ = SR = 0, so 0), hence not gathered.
        U, SZ = self.U_[a, :rmax], self.SZ_[a, :rmax]
        SS, SR = self.SS_[a, :rmax], self.SR_[a, :rmax]
        sse, ndata = self.sse_[a, :rmax], self.ndata_[a, :rmax]
        P = np.empty_like(U)
        beta_all = np.empty_like(SS)
        track = self.update_D  # leverage and per-projection residuals feed only the metric update
        leverage = np.zeros(len(a))
        s_all = np.zeros((len(a), self.max_projections_))
        res_all = np.zeros((len(a), self.max_projections_))
        all_on_below = int(nproj.min())
        for r in range(rmax):
            if r < all_on_below:  # every field uses projection r: no masking needed
                on, wr, lr = None, w, lam
            else:
                on = r < nproj
                wr = np.where(on, w, 0.0)
                lr = np.where(on, lam, 1.0)
            wz = wr[:, None] * z
            u = lr[:, None] * U[:, r] + wz * res[:, None]
            U[:, r] = u
            norm = np.sqrt(np.einsum("kd,kd->k", u, u))
            s = np.einsum("kd,kd->k", z, u) / np.maximum(norm, 1e-300)
            ss = lr * SS[:, r] + wr * s * s
            sr = lr * SR[:, r] + wr * s * res
            sz = lr[:, None] * SZ[:, r] + wz * s[:, None]
            SS[:, r], SR[:, r], SZ[:, r] = ss, sr, sz
            beta = sr / ss
            p = sz / ss[:, None]
            beta_all[:, r], P[:, r] = beta, p
            if on is not None:
                s = np.where(on, s, 0.0)
            z = z - s[:, None] * p
            res = res - s * beta
            sse[:, r] = lr * sse[:, r] + wr * res * res
            ndata[:, r] = lr * ndata[:, r] + wr
            if track:
                leverage += wr * s * s / ss
                s_all[:, r] = s
                res_all[:, r] = res if on is None else np.where(on, res, 0.0)
        self.U_[a, :rmax], self.P_[a, :rmax], self.SZ_[a, :rmax] = U, P, SZ
        self.SS_[a, :rmax], self.SR_[a, :rmax] = SS, SR
        self.beta_[a, :rmax], self.sse_[a, :rmax], self.ndata_[a, :rmax] = beta_all, sse, ndata
        self.nseen_[a] += 1.0
        self._maybe_add_projection(a, nproj, sse, ndata)
        if self.update_D:
            self._update_metric(a, w, x, res, leverage, s_all, res_all)
        self.lam_[a] = self.tau_lambda * lam + (1.0 - self.tau_lambda) * self.final_lambda

    def _maybe_add_projection(self, a: Array, nproj: Array, sse: Array, ndata: Array) -> None:
        """Add a projection where the last one's weighted MSE fell below add_threshold times the
        one before it; nproj, sse, ndata (A, >= max nproj) are the fields' current values."""
        can = (nproj >= 2) & (nproj < self.max_projections_)
        if not np.any(can):
            return
        idx = np.arange(len(a))
        last = np.clip(nproj - 1, 0, self.max_projections_ - 1)
        prev = np.clip(nproj - 2, 0, self.max_projections_ - 1)
        n_last = ndata[idx, last]
        mse_last = sse[idx, last] / np.maximum(n_last, 1e-300)
        mse_prev = sse[idx, prev] / np.maximum(ndata[idx, prev], 1e-300)
        add = can & (n_last > self.min_data_add) & (mse_last < self.add_threshold * mse_prev)
        if np.any(add):
            rows = a[add]
            new = self.nproj_[rows]
            self.SS_[rows, new] = self.init_S2
            self.nproj_[rows] = new + 1

    def _update_metric(
        self, a: Array, w: Array, x: Array, e: Array, leverage: Array, s_all: Array, res_all: Array
    ) -> None:
        """Stochastic gradient step on the penalised leave-one-out cost J (see module doc)."""
        ready = self.nseen_[a] > 2.0 * self.n_features_in_
        if not np.any(ready):
            return
        a, w, e, leverage, s_all, res_all = a[ready], w[ready], e[ready], leverage[ready], s_all[ready], res_all[ready]
        lam = self.lam_[a]
        h = np.minimum(leverage, self.max_leverage)
        e_cv = e / (1.0 - h)
        # Memory terms (sums over past samples, with forgetting): E = sum w e_cv^2,
        # H_r = sum w s_r e_cv / (1 - h), R_r = sum w^2 s_r^2 e_cv^2 / (1 - h).
        self.E_[a] = lam * self.E_[a] + w * e_cv * e_cv
        on = s_all != 0.0
        lr = np.where(on, lam[:, None], 1.0)
        self.H_[a] = lr * self.H_[a] + (w * e_cv / (1.0 - h))[:, None] * s_all
        self.R_[a] = lr * self.R_[a] + (w * w * e_cv * e_cv / (1.0 - h))[:, None] * s_all * s_all
        big_w = self.W_[a]
        p_inv = 1.0 / self.SS_[a]  # P_r of the univariate regressions
        # dJ1/dw: the direct terms (-E/W^2 + e_cv^2/W), the change of the slopes beta_r with w (H)
        # and of the leverages (R).
        djdw = (e_cv * e_cv - self.E_[a] / big_w) / big_w
        djdw -= 2.0 / big_w * np.sum(p_inv * s_all * res_all * self.H_[a], axis=1)
        djdw -= 2.0 / big_w * np.sum(p_inv * p_inv * s_all * s_all * self.R_[a], axis=1)
        m = self.M_[a]
        dx = x - self.c_[a]
        mdx = np.einsum("kij,kj->ki", m, dx)
        dwdm = -w[:, None, None] * mdx[:, :, None] * dx[:, None, :]  # d exp(-|M dx|^2/2) / dM
        d = np.einsum("kji,kjl->kil", m, m)
        dj2dm = 4.0 * self.penalty / self.n_features_in_ * np.einsum("kij,kjl->kil", m, d)
        grad = djdw[:, None, None] * dwdm + (w / big_w)[:, None, None] * dj2dm
        if self.diag_only:
            grad = grad * np.eye(self.n_features_in_)
        else:
            grad = np.triu(grad)
        step = -self.init_alpha * grad
        scale = np.abs(m).max(axis=(1, 2))
        biggest = np.abs(step).max(axis=(1, 2))
        limit = np.where(biggest > 0.1 * scale, 0.1 * scale / np.maximum(biggest, 1e-300), 1.0)
        new_m = m + step * limit[:, None, None]
        diag = np.einsum("kii->ki", new_m)
        floor = 0.1 * np.abs(np.diag(self.init_M_))  # D never widens beyond 100 x init_D
        new_m[:, np.arange(self.n_features_in_), np.arange(self.n_features_in_)] = np.maximum(diag, floor)
        self.M_[a] = new_m
        self._diagonals = None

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
        out = np.empty((len(X), self.n_outputs_))
        chunk = max(1, 2_000_000 // max(1, self._K * self.n_features_in_))
        for start in range(0, len(X), chunk):
            out[start : start + chunk] = self._predict_normalised(X[start : start + chunk] / self.norm_in_)
        out *= self.norm_out_
        if getattr(self, "_one_d", False):
            out = out[:, 0]
        return out[0] if single else out

    def _prediction_tables(self) -> dict[str, Array]:
        """Quantities fixed between updates (recomputed after learning)."""
        cache = getattr(self, "_tables", None)
        if cache is not None and cache["K"] == self._K:
            return cache
        k = self._K
        nproj = self.nproj_[:k]
        norms = np.linalg.norm(self.U_[:k], axis=2)
        onehot = np.zeros((k, self.n_outputs_))
        onehot[np.arange(k), self.out_[:k]] = 1.0
        cache = {
            "K": k,
            "unit": self.U_[:k] / np.maximum(norms, 1e-300)[:, :, None],
            "on": (np.arange(self.max_projections_)[None, :] < nproj[:, None]).astype(float),
            "rmax": int(nproj.max()) if k else 0,
            "onehot": onehot,
            "diag": np.einsum("kii->ki", self.M_[:k]).copy() if self.diag_only else None,
        }
        self._tables = cache
        return cache

    def _predict_normalised(self, X: Array) -> Array:
        k = self._K
        tables = self._prediction_tables()
        dx = X[:, None, :] - self.c_[None, :k]
        if tables["diag"] is not None:
            mdx = dx * tables["diag"][None]
        else:
            mdx = np.einsum("kij,nkj->nki", self.M_[:k], dx)
        logw = -0.5 * np.sum(mdx * mdx, axis=2)  # (n, K)
        w = np.exp(logw)
        # Only the RFs active for some query contribute; the local models of the others are skipped.
        cols = np.flatnonzero((w > self.w_cutoff).any(axis=0))
        z = X[:, None, :] - self.x0_[cols][None]
        yk = np.broadcast_to(self.beta0_[cols], (len(X), len(cols))).copy()
        rmax = tables["rmax"]
        unit, on = tables["unit"][cols, :rmax], tables["on"][cols, :rmax]
        beta, proj = self.beta_[cols, :rmax], self.P_[cols, :rmax]
        for r in range(rmax):
            s = np.einsum("nkd,kd->nk", z, unit[:, r]) * on[:, r]
            yk += s * beta[:, r]
            z = z - s[:, :, None] * proj[None, :, r]
        onehot = tables["onehot"]
        w_cols = w[:, cols]
        used = np.where(w_cols > self.w_cutoff, w_cols, 0.0)
        num = (used * yk) @ onehot[cols]
        den = used @ onehot[cols]
        if np.all(den > 0.0):
            return num / den
        # Fallback where no RF of an output is active: offsets of the nearest RFs.
        masked = np.where(onehot.T[None, :, :] > 0, logw[:, None, :], -np.inf)  # (n, out, K)
        top = masked.max(axis=2, keepdims=True)
        soft = np.exp(masked - np.where(np.isfinite(top), top, 0.0))
        fallback = (soft @ self.beta0_[:k]) / np.maximum(soft.sum(axis=2), 1e-300)
        return np.where(den > 0.0, num / np.where(den > 0.0, den, 1.0), fallback)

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
        model._diagonals = None
        model.norm_in_ = np.asarray(arrays["norm_in"], dtype=float)
        model.norm_out_ = np.asarray(arrays["norm_out"], dtype=float)
        model.init_M_ = np.asarray(arrays["init_M"], dtype=float)
        model.n_data_ = int(meta["n_data"])
        model._one_d = bool(meta["one_d"])
        return model
