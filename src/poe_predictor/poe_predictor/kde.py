"""Kernel density estimation with diagonal bandwidths and conditional densities (thesis Sec. 5.3.4).

- p(X) = 1/N sum_i prod_j K_{h_j}(X^j - X_i^j), Gaussian kernels (Eqs. 5.18-5.20), bandwidths
  H from the multivariate rule of thumb (Scott and Sain 2004) times one scale hyper-parameter.
- Conditional p(Z|Y) for X = (Y, Z): the samples whose Y_i lie within the squared Mahalanobis
  distance d_max of Y (Eq. 5.21, covariance C_Y = diag(h_Y^2), Eq. 5.22) weighted by
  exp(-d_i/2) (Eq. 5.23), then a weighted Gaussian mixture over Z (Eq. 5.24).
- The neighbours are found with a k-d tree over the bandwidth-scaled Y (scipy cKDTree), so an
  evaluation never scans all samples.
- Sampling: a sample chosen by importance sampling with the weights w_i, plus Gaussian noise of
  covariance C_Z.

Deviations (for speed and robustness, documented here):
- the neighbour set is truncated to the max_neighbours nearest within d_max;
- when fewer than min_neighbours lie within d_max, the min_neighbours nearest are used anyway
  (weights exp(-(d_i - d_min)/2)), and the conditional is flagged `extrapolated`; its kernels
  over Z are then widened by d_nearest / sqrt(d_max) (extrapolation_widening), so that an
  expert asked far outside its data is less sure and the other experts of a product decide
  (a polyflap model predicting a box, Experiment 5);
- optionally (linear_correction_neighbours > 0) the samples Z_i of a conditional are moved to
  the query along a local-linear fit before they make the mixture, where the query is within
  linear_correction_reach of the data (_ridge_moved);
- Eq. 5.24 is given with its normalising constant (2 pi)^{-L/2} |C_Z|^{-1/2}, so that p(Z|Y) is a
  density in Z (it integrates to 1).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

Array = np.ndarray

LOG_2PI = float(np.log(2.0 * np.pi))


def rule_of_thumb_bandwidths(samples: Array, scale: float = 1.0, min_bandwidth: Array | float = 1e-6) -> Array:
    """Diagonal bandwidths h_j = scale * sigma_j * N^(-1/(D+4)), Scott's multivariate rule of thumb.

    sigma_j is the sample standard deviation of dimension j; a dimension without spread gets
    min_bandwidth (scalar or (D,)).
    """
    x = np.asarray(samples, dtype=float)
    if x.ndim != 2 or len(x) == 0:
        raise ValueError(f"samples: expected a non-empty (N, D) array, got shape {x.shape}")
    n, d = x.shape
    sigma = x.std(axis=0)
    h = float(scale) * sigma * n ** (-1.0 / (d + 4))
    return np.maximum(h, np.broadcast_to(np.asarray(min_bandwidth, float), (d,)))


def kde_log_density(samples: Array, bandwidths: Array, points: Array) -> Array:
    """log p(X) of Eq. 5.19 at points (Q, D) for samples (N, D) (brute force; for tests and small sets)."""
    x = np.asarray(samples, float)
    h = np.asarray(bandwidths, float)
    q = np.atleast_2d(np.asarray(points, float))
    d2 = (((q[:, None, :] - x[None, :, :]) / h) ** 2).sum(-1)
    log_norm = -0.5 * x.shape[1] * LOG_2PI - np.log(h).sum() - np.log(len(x))
    m = (-0.5 * d2).max(axis=1, keepdims=True)
    return (m[:, 0] + np.log(np.exp(-0.5 * d2 - m).sum(axis=1))) + log_norm


@dataclass
class WeightedSamples:
    """A conditional distribution {(Z_i, w_i)} with kernel bandwidths h_Z (Eq. 5.24)."""

    z: Array  # (M, L)
    weights: Array  # (M,) normalised
    bandwidths: Array  # (L,)
    extrapolated: bool = False

    @property
    def log_weights(self) -> Array:
        with np.errstate(divide="ignore"):
            return np.log(self.weights)

    @property
    def log_norm(self) -> float:
        """log of the Gaussian kernel normalisation (2 pi)^{-L/2} |C_Z|^{-1/2}."""
        return -0.5 * len(self.bandwidths) * LOG_2PI - float(np.log(self.bandwidths).sum())

    def log_density(self, z: Array) -> Array:
        """log p(Z|Y) (Eq. 5.24, normalised) at points z (N, L)."""
        q = np.atleast_2d(np.asarray(z, float)) / self.bandwidths
        s = self.z / self.bandwidths
        d2 = np.maximum((q**2).sum(-1)[:, None] - 2.0 * q @ s.T + (s**2).sum(-1)[None, :], 0.0)
        a = -0.5 * d2 + self.log_weights
        m = a.max(axis=1, keepdims=True)
        return m[:, 0] + np.log(np.exp(a - m).sum(axis=1)) + self.log_norm

    def sample(self, count: int, rng: np.random.Generator) -> Array:
        """Importance sampling of Z_i by w_i, then a Gaussian of covariance C_Z around it (Sec. 5.3.4).

        The indices are rng.choice(len(w), count, p=w)'s, drawn as numpy draws them (inverse cdf
        of one uniform per sample) without its checks, which cost four times the draw."""
        cdf = np.cumsum(self.weights)
        cdf /= cdf[-1]
        idx = cdf.searchsorted(rng.random(count), side="right")
        return self.z[idx] + rng.standard_normal((count, self.z.shape[1])) * self.bandwidths

    def mean(self) -> Array:
        return self.weights @ self.z


class ConditionalKDE:
    """Joint KDE over X = (Y, Z) with conditional densities p(Z|Y) (Eqs. 5.18-5.24).

    Hyper-parameters: bandwidth_scale (the one scale of Sec. 5.4.1.2), d_max (squared
    Mahalanobis radius), max_neighbours, min_neighbours; min_bandwidth_y/z floor the
    rule-of-thumb bandwidths of dimensions without spread; extrapolation_widening and
    widening_threshold: when fewer than min_neighbours samples lie within d_max, the kernels are
    widened by the ratio of the nearest sample's distance to sqrt(d_max), if that ratio exceeds
    widening_threshold (1.0: always; a deviation from the thesis, which does not say what its
    experts do far from their samples). linear_correction_neighbours (0: off, the thesis),
    linear_correction_ridge, linear_correction_reach and linear_correction_dims (the dimensions of
    Z it moves, None: all): the local-linear correction of the conditional's samples (see
    _ridge_moved). nearest_widening (None: off, the thesis): every conditional's kernels are
    widened by f = max(1, d_nearest / nearest_widening), d_nearest the Mahalanobis distance (in
    bandwidths, the square root of Eq. 5.21's) of the query's nearest sample, whether or not the
    conditional is extrapolated: over Y the weights of Eq. 5.23 become exp(-(d_i - d_min) /
    (2 f^2)), over Z the kernels' bandwidths f h_Z. A balloon estimator (a deviation; the
    neighbour set stays that of Eq. 5.21) that is as sure as its scale where the query sits among
    the samples and less sure the further it is from them.
    """

    def __init__(
        self,
        bandwidth_scale: float = 1.0,
        d_max: float = 9.0,
        max_neighbours: int = 128,
        min_neighbours: int = 4,
        min_bandwidth_y: Array | float = 1e-4,
        min_bandwidth_z: Array | float = 1e-4,
        extrapolation_widening: bool = True,
        widening_threshold: float = 1.0,
        linear_correction_neighbours: int = 0,
        linear_correction_ridge: float = 10.0,
        linear_correction_reach: float = 1.0,
        linear_correction_dims: tuple[int, ...] | None = None,
        nearest_widening: float | None = None,
    ) -> None:
        self.bandwidth_scale = bandwidth_scale
        self.d_max = d_max
        self.max_neighbours = max_neighbours
        self.min_neighbours = min_neighbours
        self.min_bandwidth_y = min_bandwidth_y
        self.min_bandwidth_z = min_bandwidth_z
        self.extrapolation_widening = extrapolation_widening
        self.widening_threshold = widening_threshold
        self.linear_correction_neighbours = linear_correction_neighbours
        self.linear_correction_ridge = linear_correction_ridge
        self.linear_correction_reach = linear_correction_reach
        self.linear_correction_dims = linear_correction_dims
        self.nearest_widening = nearest_widening

    def fit(self, y: Array, z: Array, bandwidths: Array | None = None) -> ConditionalKDE:
        """Store the samples (N, K) and (N, L); bandwidths (K+L,) given or from the rule of thumb."""
        y = np.asarray(y, float)
        z = np.asarray(z, float)
        if y.ndim != 2 or z.ndim != 2 or len(y) != len(z) or len(y) == 0:
            raise ValueError(f"y, z: expected non-empty (N,K) and (N,L) arrays, got {y.shape} and {z.shape}")
        if not (np.all(np.isfinite(y)) and np.all(np.isfinite(z))):
            raise ValueError("y, z: samples must be finite")
        k = y.shape[1]
        if bandwidths is None:
            floor = np.concatenate(
                [
                    np.broadcast_to(np.asarray(self.min_bandwidth_y, float), (k,)),
                    np.broadcast_to(np.asarray(self.min_bandwidth_z, float), (z.shape[1],)),
                ]
            )
            bandwidths = rule_of_thumb_bandwidths(np.hstack([y, z]), self.bandwidth_scale, floor)
        bandwidths = np.asarray(bandwidths, float)
        self.y_ = y
        self.z_ = z
        self.h_y_ = bandwidths[:k]
        self.h_z_ = bandwidths[k:]
        self._build_index()
        return self

    def _build_index(self) -> None:
        self.tree_ = cKDTree(self.y_ / self.h_y_, balanced_tree=False, compact_nodes=False)

    @property
    def n_samples(self) -> int:
        return len(self.y_)

    def condition(self, y: Array) -> WeightedSamples:
        """The weighted samples {(Z_i, w_i)} representing p(Z|Y=y) (Eqs. 5.21-5.23)."""
        return self.condition_many(np.asarray(y, float)[None])[0]

    def condition_many(self, ys: Array) -> list[WeightedSamples]:
        """condition() at each row of ys (F, K), with one k-d tree query for them all (a query's
        fixed cost is most of a single point's)."""
        q = np.atleast_2d(np.asarray(ys, float)) / self.h_y_
        if len(q) == 0:
            return []
        n = self.n_samples
        k_near = min(self.max_neighbours, n)
        k_min = min(self.min_neighbours, n)
        k_fit = min(self.linear_correction_neighbours, n)
        radius = float(np.sqrt(self.d_max))
        if k_fit > 0:
            # One unbounded query serves all three neighbour sets: those within d_max are a prefix
            # of the k_near nearest (the bounded query's, which keeps distances < radius), the
            # min_neighbours nearest another, the correction's k_fit nearest the whole.
            dist, idx = self.tree_.query(q, k=max(k_near, k_min, k_fit))
        else:
            dist, idx = self.tree_.query(q, k=k_near, distance_upper_bound=radius)
        dist, idx = dist.reshape(len(q), -1), idx.reshape(len(q), -1)
        dims = (
            np.arange(self.z_.shape[1])
            if self.linear_correction_dims is None
            else np.array(self.linear_correction_dims)
        )
        out = []
        for f in range(len(q)):
            rows = (dist[f], idx[f])
            result = self._weighted(q[f], *rows, k_near, k_fit, dims)
            if result is None:  # extrapolated, and a bounded query: the min_neighbours nearest anyway
                d_near, i_near = self.tree_.query(q[f], k=k_min)
                result = self._weighted(q[f], np.atleast_1d(d_near), np.atleast_1d(i_near), k_min, 0, dims)
            out.append(result)
        return out

    def _weighted(
        self, q: Array, dist: Array, idx: Array, k_near: int, k_fit: int, dims: Array
    ) -> WeightedSamples | None:
        """The conditional from a query's sorted neighbour distances and indices (Eqs. 5.21-5.23),
        None when it is extrapolated and the rows do not hold the min_neighbours nearest."""
        z, weights, h_z, extrapolated, ok = _conditional_samples(
            q,
            dist,
            idx,
            k_near,
            min(self.min_neighbours, self.n_samples),
            k_fit,
            self.d_max,
            self.y_,
            self.z_,
            self.h_y_,
            self.h_z_,
            self.extrapolation_widening,
            self.widening_threshold,
            self.linear_correction_neighbours > 0,
            self.linear_correction_reach,
            self.linear_correction_ridge,
            dims,
            0.0 if self.nearest_widening is None else float(self.nearest_widening),
        )
        return WeightedSamples(z, weights, h_z, extrapolated) if ok else None

    # State for model files.

    def get_state(self, prefix: str) -> dict[str, Array]:
        return {f"{prefix}y": self.y_, f"{prefix}z": self.z_, f"{prefix}h": np.concatenate([self.h_y_, self.h_z_])}

    def set_state(self, arrays: dict[str, Array], prefix: str) -> ConditionalKDE:
        self.y_ = np.asarray(arrays[f"{prefix}y"], float)
        self.z_ = np.asarray(arrays[f"{prefix}z"], float)
        h = np.asarray(arrays[f"{prefix}h"], float)
        self.h_y_, self.h_z_ = h[: self.y_.shape[1]], h[self.y_.shape[1] :]
        self._build_index()
        return self

    def get_params(self) -> dict:
        return {
            "bandwidth_scale": self.bandwidth_scale,
            "d_max": self.d_max,
            "max_neighbours": self.max_neighbours,
            "min_neighbours": self.min_neighbours,
            "extrapolation_widening": self.extrapolation_widening,
            "widening_threshold": self.widening_threshold,
            "linear_correction_neighbours": self.linear_correction_neighbours,
            "linear_correction_ridge": self.linear_correction_ridge,
            "linear_correction_reach": self.linear_correction_reach,
            "linear_correction_dims": self.linear_correction_dims,
            "nearest_widening": self.nearest_widening,
        }


@njit(cache=True)
def _ridge_moved(
    q: Array, y: Array, z_all: Array, h_y: Array, near: Array, idx: Array, z: Array, dims: Array, ridge: float
) -> Array:
    """The linear correction: the conditional's samples z (those of `idx`) moved to the query q
    along a local-linear fit, z_i + B^T (q - y_i / h_y), in the dimensions `dims` of Z.

    B is a ridge regression (ridge) of Z[:, dims] on the bandwidth-scaled Y (centred) over the
    linear_correction_neighbours nearest samples `near` (the regression adjustment of approximate
    Bayesian computation, Beaumont et al. 2002), so that a conditional between samples
    interpolates their motions instead of copying the nearest. The moved samples are clipped to
    the range of Z over those neighbours, so that a fit never predicts a motion beyond every
    motion seen near the query. ConditionalKDE applies it only where the query's
    min_neighbours-th nearest sample lies within linear_correction_reach * sqrt(d_max) (reach 1:
    conditionals that are not extrapolated): farther out the fit extrapolates along directions
    its neighbours do not vary in (other shapes, other push directions). Only the dimensions
    linear_correction_dims of Z are moved (None: all); the others keep the samples' values. A
    deviation from the thesis (Eq. 5.24 uses the Z_i as they are)."""
    m, k, d = len(near), y.shape[1], len(dims)
    ys = np.empty((m, k))
    zs = np.empty((m, d))
    for i in range(m):
        for j in range(k):
            ys[i, j] = y[near[i], j] / h_y[j]
        for j in range(d):
            zs[i, j] = z_all[near[i], dims[j]]
    yc = ys - ys.sum(axis=0) / m
    zc = zs - zs.sum(axis=0) / m
    gram = yc.T @ yc + ridge * np.eye(k)
    slope = np.linalg.solve(gram, yc.T @ zc)  # (K, len(dims))
    low = np.empty(d)
    high = np.empty(d)
    for j in range(d):
        low[j] = zs[:, j].min()
        high[j] = zs[:, j].max()
    moved = z.copy()
    offset = np.empty(k)
    for i in range(len(idx)):
        for j in range(k):
            offset[j] = q[j] - y[idx[i], j] / h_y[j]
        for j in range(d):
            value = z[i, dims[j]]
            for a in range(k):
                value += offset[a] * slope[a, j]
            moved[i, dims[j]] = min(max(value, low[j]), high[j])
    return moved


@njit(cache=True)
def _conditional_samples(
    q: Array,
    dist: Array,
    idx: Array,
    k_near: int,
    k_min: int,
    k_fit: int,
    d_max: float,
    y: Array,
    z_all: Array,
    h_y: Array,
    h_z: Array,
    widening: bool,
    widening_threshold: float,
    correct: bool,
    correction_reach: float,
    ridge: float,
    dims: Array,
    nearest_widening: float,
) -> tuple[Array, Array, Array, bool, bool]:
    """ConditionalKDE's conditional from a query's neighbours (distances dist, indices idx, sorted
    ascending; the first k_fit are the correction's), compiled: (Z_i, normalised w_i, h_Z,
    extrapolated, ok). The neighbours are those of the k_near nearest within sqrt(d_max) (Eq.
    5.21); fewer than k_min: the k_min nearest, extrapolated, kernels widened by the distance
    ratio above widening_threshold; ok is False when that case needs rows dist does not hold (a
    bounded query's). Weights exp(-(d_i - d_min) / 2) (Eq. 5.23, shifted for numerical range).
    nearest_widening > 0: the kernels over Y and Z are widened by max(1, dist[0] /
    nearest_widening) (over Z the larger of the two widenings; 0: off)."""
    radius = np.sqrt(d_max)
    inside = 0
    for i in range(min(k_near, len(dist))):
        if dist[i] < radius:
            inside += 1
    extrapolated = inside < k_min
    count = k_min if extrapolated else inside
    if extrapolated and (len(dist) < k_min or not np.isfinite(dist[k_min - 1])):
        return np.empty((0, z_all.shape[1])), np.empty(0), h_z, True, False
    # Balloon-like (a deviation, nearest_widening > 0): the further the nearest sample, the wider
    # the kernels, over Y (the weights) and Z alike.
    balloon = max(1.0, dist[0] / nearest_widening) if nearest_widening > 0.0 else 1.0
    d = dist[:count] ** 2  # Eq. 5.21 (squared Mahalanobis distance)
    weights = np.exp(-0.5 * (d - d.min()) / balloon**2)  # Eq. 5.23
    weights /= weights.sum()
    widen = balloon
    if extrapolated and widening:
        # Far from every sample the expert knows less: widen its kernels by the distance ratio.
        ratio = dist[0] / radius
        if ratio > widening_threshold:
            widen = max(widen, ratio)
    bandwidths = h_z * widen if widen > 1.0 else h_z
    chosen = idx[:count]
    z = z_all[chosen]
    # How far out the query is: the min_neighbours-th nearest sample's distance over sqrt(d_max)
    # (at most 1 when the conditional is not extrapolated).
    reach = dist[count - 1] / radius if extrapolated else 1.0
    if correct and reach <= correction_reach:
        z = _ridge_moved(q, y, z_all, h_y, idx[:k_fit], chosen, z, dims, ridge)
    return z, weights, bandwidths, extrapolated, True
