"""Prediction by maximising a product of experts (thesis Eqs. 5.10, 5.12), step after step, open loop.

At each step t of the contact phase the experts are conditioned once (their neighbour sets are
cached in a ProductDensity), then the object's motion xi (the body twist of T^{B_t,B_t+1},
equivalent to T_in^{B_t,B_t+1} by Eq. 5.2) maximising the product is searched by differential
evolution (Appendix C.1) over one vectorised batch of candidates per generation, seeded with
samples drawn from the experts (Sec. 5.3.4), and the best members are refined by mean-shift
steps (the thesis' footnote to Sec. 5.3.4 names mean shift as the optimal choice). Before the
finger touches the object (Sec. 5.2.1, from the geometry of the finger and the ObjectShape) the
object stays where it is.

Predictor classes (CLI names): PoEPredictor "poe" (global + local + shape experts),
PoELocalPredictor "poe_local", GlobalPredictor "global", GlobalContactPredictor
"global_contact", GlobalParamPredictor "global_param", PoEParamPredictor "poe_param".
"""

from __future__ import annotations

from functools import cached_property, partial
from typing import Any, ClassVar

import numpy as np
from numba import njit

from poe_predictor import representation as rep
from poe_predictor.differential_evolution import (
    crossover_vectors,
    differential_evolution,
    generation_draws,
    keep_better,
    start_population,
)
from poe_predictor.experts import (
    GLOBAL_CORRECTION_MOTIONS,
    Expert,
    ExpertTerm,
    GlobalExpert,
    LocalExpert,
    ShapeExpert,
    StepContext,
    body_twists_of,
    make_experts,
    terms_of,
)
from poe_predictor.kde import LOG_2PI, ConditionalKDE
from poe_predictor.lockstep import Rollout, run_alone, run_in_lockstep
from poe_predictor.prediction import Prediction, PushInput, check_shape_kind, validate_push_request
from poe_predictor.reductions import exp_shifted_in_place, max8, sum8
from pushcell_common import rigid_body as rb
from pushcell_common.rigid_body_compiled import se3_exp_into
from pushcell_common.shapes import ObjectShape
from pushcell_common.trial_bag import Trial

Array = np.ndarray


class ProductDensity:
    """log of the product of expert terms (Eq. 5.12) over candidate body twists xi (P, 6).

    Term k is a Gaussian mixture sum_i w_ki N(M_k xi; Z_ki, diag(h_k^2)). With A_k = diag(1/h_k) M_k
    every term's exponent is linear in xi apart from ||A_k xi||^2, so a batch of candidates costs
    one product with the kernel table and one segmented log-sum-exp over it (terms side by side,
    each with its own number of neighbours), in two compiled kernels around numpy's exponential.
    """

    def __init__(self, terms: list[ExpertTerm]) -> None:
        self.terms = terms
        self.k = len(terms)
        self.sizes = np.array([len(t.conditional.weights) for t in terms], dtype=np.int64)
        self.samples = np.concatenate([t.conditional.z for t in terms])  # (N, 6), the Z_ki
        self.weights = np.concatenate([t.conditional.weights for t in terms])  # (N,)
        self.bandwidths = np.array([t.conditional.bandwidths for t in terms], dtype=float)  # (K, 6)
        self.maps = np.array([t.motion_map for t in terms], dtype=float)  # (K, 6, 6)
        self.starts, self.invertible, self.a_flat, self.u_flat, self.c, self.q_sum = _kernel_tables_of(
            self.samples, self.weights, self.bandwidths, self.maps, self.sizes
        )
        self.u_flat_t = np.ascontiguousarray(self.u_flat.T)  # (6, N)
        self.floors = np.full(self.k, -np.inf)  # under the terms' log densities (set_term_floor; -inf: none)
        # One term with an invertible map makes q_sum positive definite; marginal terms (rows of
        # zeros) alone leave directions unconstrained: least-norm there.
        if self.invertible.any():
            self.q_sum_inv = np.linalg.inv(self.q_sum)
        else:
            self.q_sum_inv = np.linalg.pinv(self.q_sum)

    def _segments(self, xi: Array) -> tuple[Array, Array, Array]:
        """(exp(linear - per-term max) (P,N), per-term max - ||A_k xi||^2 / 2 (P,K), per-term sum
        of the exponentials (P,K)).

        The table is linear - ||A_k xi||^2 / 2 with linear = xi . u_ki + c_ki; the last part is the
        same for all kernels of term k, so it is left out of the exponentials and added to the
        per-term maxima only. One compiled kernel (numba), with a vectorised exponential within 2 ulp
        of numpy's (reductions.exp_shifted_in_place; predicted poses moved by at most 1.2e-8 on 48
        held-out rollouts against numpy's exponential)."""
        xi = np.ascontiguousarray(np.atleast_2d(xi), dtype=float)
        return _mixture_exponentials(xi, self.kernel_tables())

    @cached_property
    def peaks(self) -> Array:
        """(K,) each term's highest kernel peak: log w + log of the Gaussian's normaliser (only
        set_term_floor needs them, so not built with every step's product)."""
        return np.array(
            [
                np.log(t.conditional.weights.max()) - 0.5 * 6 * LOG_2PI - np.log(t.conditional.bandwidths).sum()
                for t in self.terms
            ]
        )

    def set_term_floor(self, depth: float | None) -> ProductDensity:
        """Floor every term's log density at depth nats below its highest kernel peak (None:
        no floor): log p_k -> log(p_k + e^(peak_k - depth)). Not in the thesis (PoEPredictor's
        term_floor): a term far below its peak at every candidate no longer decides the step."""
        self.floors = np.full(self.k, -np.inf) if depth is None else self.peaks - float(depth)
        return self

    def term_log_densities(self, xi: Array) -> Array:
        """(P, K) log density of each term (floored, set_term_floor)."""
        _, mx, total = self._segments(xi)
        return np.logaddexp(mx + np.log(total), self.floors)

    def log_density(self, xi: Array) -> Array:
        """(P,) log product density."""
        return self.term_log_densities(xi).sum(-1)

    @property
    def compiled_generations(self) -> bool:
        """Whether run_generations (and the compiled density) gives log_density's values: the
        per-term logs are summed in order, as numpy sums fewer than 8 (it sums 8 or more pairwise)."""
        return self.k < 8

    def run_generations(
        self,
        pop: Array,
        fit: Array,
        partners: Array,
        masks: Array,
        factor: float,
        lower: Array,
        upper: Array,
        table: TableTerm | None = None,
    ) -> None:
        """differential_evolution's generations minimising -log_density (minus the table term's
        log, if given), in one compiled loop (same values, for a product with compiled_generations)."""
        if not self.compiled_generations:
            raise ValueError("run_generations: at most 7 terms (numpy sums 8 or more pairwise)")
        tables = NO_TABLE if table is None else table.tables
        _maximise_generations(
            pop, fit, partners, masks, factor, lower, upper, self.kernel_tables(), self.floors, tables
        )

    def kernel_tables(self) -> tuple[Array, Array, Array, Array, Array]:
        """(u^T, c, A, starts, sizes): the compiled density's tables, one argument of its kernels
        (numba takes the tuple as it is)."""
        return self.u_flat_t, self.c, self.a_flat, self.starts, self.sizes

    def mean_shift(self, xi: Array, steps: int) -> Array:
        """Fixed-point (EM) steps xi <- (sum_k A_k^T A_k)^-1 sum_k A_k^T sum_i r_ki zs_ki, r = responsibilities;
        each step does not decrease the product density."""
        x = np.ascontiguousarray(np.atleast_2d(xi), dtype=float)
        return _mean_shift_steps(x, int(steps), self.kernel_tables(), self.u_flat, self.q_sum_inv, self.floors)

    def sample(self, count: int, rng: np.random.Generator) -> Array:
        """Candidates drawn from the experts (importance sampling + Gaussian, Sec. 5.3.4), each term
        in turn, mapped back to object body twists (least-norm for a marginal term's zero rows).

        The draws are WeightedSamples.sample's, term after term (one uniform per sample, then its
        Gaussian); the rest is one compiled kernel."""
        if count <= 0:
            return np.zeros((0, 6))
        per = np.full(self.k, count // self.k, dtype=np.int64)
        per[: count % self.k] += 1
        uniforms, normals = [], []
        for n in per:
            if n:
                uniforms.append(rng.random(int(n)))
                normals.append(rng.standard_normal((int(n), 6)))
        return _sample_terms(
            self.samples,
            self.weights,
            self.starts,
            self.sizes,
            self.bandwidths,
            self.maps,
            self.invertible,
            per,
            np.concatenate(uniforms),
            np.concatenate(normals),
        )


def conditioned_product(experts: list[Expert], context: StepContext) -> Rollout:
    """The product of the experts' terms for one step (None when no expert has samples), as a
    generator: it yields the experts' conditioning requests and is sent their conditionals
    (lockstep module)."""
    inputs = [expert.step_inputs(context) for expert in experts]
    conditionals = yield [(expert.kde, y) for expert, (y, _) in zip(experts, inputs)]
    terms = [term for (_, maps), found in zip(inputs, conditionals) for term in terms_of(maps, found)]
    return ProductDensity(terms) if terms else None


@njit(cache=True)
def _kernel_tables_of(
    z: Array, weights: Array, bandwidths: Array, maps: Array, sizes: Array
) -> tuple[Array, Array, Array, Array, Array, Array]:
    """ProductDensity's tables from its terms' samples, compiled: each term's first row in z (K,),
    whether its motion map is invertible (K,; an adjoint is, unless a marginal expert zeroed some
    rows), A_k = diag(1/h_k) M_k stacked (6K, 6), the rows A_k^T zs_ki (N, 6) and constants c_ki =
    -||zs_ki||^2 / 2 + log w_ki + log norm_k (N,) of the exponents of Eq. 5.24 (zs_ki = Z_ki /
    h_k), and sum_k A_k^T A_k (6, 6)."""
    k_count, n = len(sizes), len(z)
    starts = np.zeros(k_count, np.int64)
    for k in range(1, k_count):
        starts[k] = starts[k - 1] + sizes[k - 1]
    invertible = np.ones(k_count, np.bool_)
    for k in range(k_count):
        for i in range(6):
            if not np.any(maps[k, i] != 0.0):
                invertible[k] = False
    a = np.empty((k_count, 6, 6))
    for k in range(k_count):
        for i in range(6):
            for j in range(6):
                a[k, i, j] = maps[k, i, j] / bandwidths[k, i]
    u = np.empty((n, 6))
    c = np.empty(n)
    zs = np.empty(6)
    for k in range(k_count):
        log_norm = -0.5 * 6 * LOG_2PI
        for i in range(6):
            log_norm -= np.log(bandwidths[k, i])
        for r in range(starts[k], starts[k] + sizes[k]):
            square = 0.0
            for i in range(6):
                zs[i] = z[r, i] / bandwidths[k, i]
                square += zs[i] * zs[i]
            for j in range(6):
                value = 0.0
                for i in range(6):
                    value += zs[i] * a[k, i, j]
                u[r, j] = value
            c[r] = -0.5 * square + np.log(weights[r]) + log_norm
    q_sum = np.zeros((6, 6))
    for k in range(k_count):
        for i in range(6):
            for m in range(6):
                value = 0.0
                for j in range(6):
                    value += a[k, j, i] * a[k, j, m]
                q_sum[i, m] += value
    return starts, invertible, a.reshape(k_count * 6, 6), u, c, q_sum


@njit(cache=True)
def _mean_shift_steps(x: Array, steps: int, kernels: tuple, u: Array, q_sum_inv: Array, floors: Array) -> Array:
    """ProductDensity.mean_shift's fixed-point steps, compiled: x <- Q^-1 sum_ki r_ki u_ki with the
    responsibilities r_ki = e_ki / sum_i e_ki of each term's kernels at x. With floors (any term's
    above -inf, set_term_floor) the floor is one more component of its term, of zero slope: term
    k counts with the weight w_k = p_k / (p_k + e^floor_k) in the sums and in Q = sum_k w_k A_k^T
    A_k (solved per candidate), so that a step still does not decrease the floored product.
    kernels: ProductDensity.kernel_tables()."""
    _, _, a_flat, starts, sizes = kernels
    x = x.copy()
    p_count = len(x)
    k_count = len(starts)
    floored = False
    for k in range(k_count):
        if floors[k] > -np.inf:
            floored = True
    weighted = np.empty(6)
    term_weights = np.ones(k_count)
    grams = np.zeros((k_count, 6, 6))  # A_k^T A_k, for Q when floored
    if floored:
        for k in range(k_count):
            for i in range(6):
                for m in range(6):
                    for j in range(6 * k, 6 * k + 6):
                        grams[k, i, m] += a_flat[j, i] * a_flat[j, m]
    for _ in range(steps):
        e, offsets, total = _mixture_exponentials(x, kernels)
        for p in range(p_count):
            if floored:
                for k in range(k_count):
                    if floors[k] > -np.inf:
                        term_weights[k] = 1.0 / (1.0 + np.exp(floors[k] - offsets[p, k] - np.log(total[p, k])))
            weighted[:] = 0.0
            for k in range(k_count):
                for i in range(starts[k], starts[k] + sizes[k]):
                    r = term_weights[k] * e[p, i] / total[p, k]
                    for j in range(6):
                        weighted[j] += r * u[i, j]
            if floored:
                q = np.zeros((6, 6))
                for k in range(k_count):
                    q += term_weights[k] * grams[k]
                x[p] = np.linalg.lstsq(q, weighted)[0]
            else:
                for j in range(6):
                    value = 0.0
                    for m in range(6):
                        value += weighted[m] * q_sum_inv[j, m]
                    x[p, j] = value
    return x


@njit(cache=True)
def _sample_terms(
    z: Array,
    weights: Array,
    starts: Array,
    sizes: Array,
    bandwidths: Array,
    maps: Array,
    invertible: Array,
    counts: Array,
    uniforms: Array,
    normals: Array,
) -> Array:
    """ProductDensity.sample's candidates from its draws, compiled: per term, kernel i by the
    inverse cdf of the weights at a uniform, plus h_k times a standard normal (Sec. 5.3.4), mapped
    back through M_k (solved, or least-norm for a marginal term)."""
    out = np.empty((len(uniforms), 6))
    row = 0
    for k in range(len(sizes)):
        n = counts[k]
        if n == 0:
            continue
        cdf = np.cumsum(weights[starts[k] : starts[k] + sizes[k]])
        cdf /= cdf[-1]
        picks = np.searchsorted(cdf, uniforms[row : row + n], side="right")
        drawn = np.empty((6, n))
        for s in range(n):
            for j in range(6):
                drawn[j, s] = z[starts[k] + picks[s], j] + normals[row + s, j] * bandwidths[k, j]
        if invertible[k]:
            motions = np.linalg.solve(maps[k], drawn)
        else:
            motions = np.linalg.lstsq(maps[k], drawn)[0]
        out[row : row + n] = motions.T
        row += n
    return out


@njit(cache=True)
def _mixture_exponentials(xi: Array, kernels: tuple) -> tuple[Array, Array, Array]:
    """The Gaussian exponents of Eq. 5.24 for the log-sum-exp of each term of Eq. 5.12: per
    candidate p and term k, linear = xi . u_ki + c_ki, its maximum m_pk over the term's kernels,
    e = exp(linear - m_pk) (P,N), m_pk - ||A_k xi||^2 / 2 (P,K) and the per-term sums of e (P,K).
    kernels: (u^T, c, A, starts, sizes), ProductDensity.kernel_tables()."""
    u_t, c, a_flat, starts, sizes = kernels
    p_count, n, k_count = len(xi), len(c), len(starts)
    e = np.empty((p_count, n))
    offsets = np.empty((p_count, k_count))
    total = np.empty((p_count, k_count))
    u0, u1, u2, u3, u4, u5 = u_t[0], u_t[1], u_t[2], u_t[3], u_t[4], u_t[5]
    for p in range(p_count):
        row = e[p]
        x0, x1, x2, x3, x4, x5 = xi[p, 0], xi[p, 1], xi[p, 2], xi[p, 3], xi[p, 4], xi[p, 5]
        for i in range(n):
            row[i] = c[i] + x0 * u0[i] + x1 * u1[i] + x2 * u2[i] + x3 * u3[i] + x4 * u4[i] + x5 * u5[i]
        for k in range(k_count):
            segment = row[starts[k] : starts[k] + sizes[k]]
            mx = max8(segment)
            exp_shifted_in_place(segment, mx)
            total[p, k] = sum8(segment)
            q = 0.0
            for r in range(6 * k, 6 * k + 6):
                projected = 0.0
                for j in range(6):
                    projected += a_flat[r, j] * xi[p, j]
                q += projected * projected
            offsets[p, k] = mx - 0.5 * q
    return e, offsets, total


@njit(cache=True)
def negative_log_product_density(xi: Array, kernels: tuple) -> Array:
    """-log of the product density (Eq. 5.12) at candidates xi (P,6): -sum_k (m_pk + log sum_i e_pki);
    kernels: ProductDensity.kernel_tables()."""
    return negative_log_floored_density(xi, kernels, np.full(len(kernels[3]), -np.inf))


@njit(cache=True)
def negative_log_floored_density(xi: Array, kernels: tuple, floors: Array) -> Array:
    """negative_log_product_density with each term's log density floored: log(p_k + e^floor_k)
    (ProductDensity.set_term_floor; a floor of -inf leaves the term as it is)."""
    _, offsets, total = _mixture_exponentials(xi, kernels)
    out = np.empty(len(xi))
    for p in range(len(xi)):
        s = 0.0
        for k in range(len(floors)):
            value = offsets[p, k] + np.log(total[p, k])
            floor = floors[k]
            if floor > -np.inf:
                high = max(value, floor)
                value = high + np.log(np.exp(value - high) + np.exp(floor - high))
            s += value
        out[p] = -s
    return out


# The table term's arguments when there is none (TableTerm.tables of no term).
NO_TABLE = (np.zeros((0, 3)), np.zeros(3), 0.0, 0.0)


class TableTerm:
    """A soft floor under the object (not in the thesis): the log factor -depth^2 / (2 scale^2),
    depth the deepest vertex of the object moved by xi below the table (z = 0), multiplied into
    the product that PoEPredictor maximises (its table_depth_scale).

    The shape experts know the ground only through the samples near a part's pose; the product
    of a novel shape's terms often peaks at a motion that sinks it into the table (results/
    README.md, "Where we are worse", item 11). Lifting the object out after the maximisation
    made the rollouts worse; this term lets the maximisation pick a motion the table allows. Off
    by default: it did not lower E_av either (PoEPredictor's docstring)."""

    def __init__(self, body_vertices: Array, pose: Array, scale: float) -> None:
        self.body_vertices = np.ascontiguousarray(body_vertices, dtype=float)  # (V, 3)
        self.height_row = np.ascontiguousarray(pose[2, :3], dtype=float)  # world z of a body direction
        self.height_offset = float(pose[2, 3])
        self.inverse_scale = 1.0 / float(scale)

    @property
    def tables(self) -> tuple[Array, Array, float, float]:
        """The arguments of table_log_density after the candidates (the compiled maximisation's table)."""
        return self.body_vertices, self.height_row, self.height_offset, self.inverse_scale

    def log_density(self, xi: Array) -> Array:
        """(P,) the term's log factor at candidates xi (P, 6)."""
        return table_log_density(np.ascontiguousarray(np.atleast_2d(xi), dtype=float), *self.tables)


@njit(cache=True)
def table_log_density(
    xi: Array, body_vertices: Array, height_row: Array, height_offset: float, inverse_scale: float
) -> Array:
    """TableTerm's log factor at candidates xi (P, 6): the world height of vertex v of the object
    at pose B e^(xi^) is B[2,:3] . (R v + p) + B[2,3] (Appendix A.3.2)."""
    out = np.zeros(len(xi))
    rot = np.empty((3, 3))
    trans = np.empty(3)
    for p in range(len(xi)):
        se3_exp_into(xi[p], rot, trans)
        # The height of R v + p is g . v + h . p with g = R^T h.
        g0 = rot[0, 0] * height_row[0] + rot[1, 0] * height_row[1] + rot[2, 0] * height_row[2]
        g1 = rot[0, 1] * height_row[0] + rot[1, 1] * height_row[1] + rot[2, 1] * height_row[2]
        g2 = rot[0, 2] * height_row[0] + rot[1, 2] * height_row[1] + rot[2, 2] * height_row[2]
        base = height_offset + trans[0] * height_row[0] + trans[1] * height_row[1] + trans[2] * height_row[2]
        lowest = np.inf
        for v in range(len(body_vertices)):
            z = base + g0 * body_vertices[v, 0] + g1 * body_vertices[v, 1] + g2 * body_vertices[v, 2]
            lowest = min(lowest, z)
        if lowest < 0.0:
            depth = lowest * inverse_scale
            out[p] = -0.5 * depth * depth
    return out


@njit(cache=True)
def negative_log_objective(xi: Array, kernels: tuple, floors: Array, table: tuple) -> Array:
    """-log of the product density (Eq. 5.12; its terms floored at floors) times the table term
    at candidates xi; table is TableTerm.tables (NO_TABLE: none)."""
    out = negative_log_floored_density(xi, kernels, floors)
    if table[3] != 0.0:
        out -= table_log_density(xi, table[0], table[1], table[2], table[3])
    return out


@njit(cache=True)
def _maximise_generations(
    pop: Array,
    fit: Array,
    partners: Array,
    masks: Array,
    factor: float,
    lower: Array,
    upper: Array,
    kernels: tuple,
    floors: Array,
    table: tuple,
) -> None:
    """The generations of differential evolution (Appendix C.1) on negative_log_objective, in place."""
    for gen in range(len(partners)):
        cross = crossover_vectors(pop, partners[gen], masks[gen], factor, lower, upper)
        keep_better(pop, fit, cross, negative_log_objective(cross, kernels, floors, table))


@njit(cache=True)
def _maximise_refined(
    pop: Array,
    partners: Array,
    masks: Array,
    factor: float,
    lower: Array,
    upper: Array,
    refine_members: int,
    mean_shift_steps: int,
    kernels: tuple,
    u: Array,
    q_sum_inv: Array,
    floors: Array,
    table: tuple,
) -> tuple[Array, float]:
    """PoEPredictor.maximise without modes, compiled: differential evolution from pop (Appendix
    C.1), mean-shift refinement of its refine_members best members (of the product alone: the
    table term is left out of the fixed point), and the best of the DE's best and the refined
    members: (xi (6,), log of the product times the table term)."""
    fit = negative_log_objective(pop, kernels, floors, table)
    _maximise_generations(pop, fit, partners, masks, factor, lower, upper, kernels, floors, table)
    best = np.argmin(fit)
    best_xi, best_value = pop[best].copy(), -fit[best]
    members = pop[np.argsort(fit)[:refine_members]]
    if mean_shift_steps > 0:
        members = _mean_shift_steps(members, mean_shift_steps, kernels, u, q_sum_inv, floors)
    for p in range(len(members)):
        for j in range(6):
            members[p, j] = min(max(members[p, j], lower[j]), upper[j])
    values = -negative_log_objective(members, kernels, floors, table)
    for p in range(len(members)):
        if values[p] > best_value:
            best_xi, best_value = members[p].copy(), values[p]
    return best_xi, best_value


class PoEPredictor:
    """Product-of-experts push predictor (thesis Sec. 5.3), scikit-learn style.

    Hyper-parameters: bandwidth_scale (the one KDE scale of Sec. 5.4.1.2, of the global
    expert), local_bandwidth_scale and shape_bandwidth_scale (the same for the local and the
    shape experts: each KDE learner has its own scale; see below), d_max, max_neighbours,
    min_neighbours (Eqs. 5.21-5.23); widening_threshold (kde.ConditionalKDE: extrapolated
    conditionals are widened only beyond this distance ratio; 30 was chosen on independent
    tuning pools, seed 11, and measured at full size in all nine experiments, results/README.md:
    Exp. 4 poe 0.457 -> 0.357, Exp. 1 0.176 -> 0.168, the rest within +-0.011; 1.0 widens
    always, the earlier default); linear_correction_neighbours, linear_correction_ridge,
    linear_correction_reach (kde._ridge_moved, the global expert's linear correction: its
    conditional's samples are moved to the query along a ridge fit over its 128 nearest samples,
    where the query's min_neighbours-th nearest sample is within reach * sqrt(d_max); 0
    neighbours = the thesis' Eq. 5.24. Chosen on independent tuning pools, seed 11, 1000
    training trials of the experiments' training pools; session 8, results/README.md: poe E_av
    off -> on, Exp. 1 (80 trials) 0.165 -> 0.102, Exp. 2 (60) 0.419 -> 0.419, Exp. 3 (60)
    0.346 -> 0.207, Exp. 4 (60) 0.392 -> 0.389; reach 1 / 2 / unlimited gave Exp. 3 0.300 / 0.241 /
    0.226 and Exp. 4 0.387 / 0.384 / 0.465); linear_correction_motion ("planar", the default, or
    "full", session 8's: which dimensions of the object's motion the correction moves, see
    experts.GLOBAL_CORRECTION_MOTIONS; the planar motion varies smoothly with the push, the tilt
    jumps where a flap topples or falls back, and a fit across that jump toppled flaps that the
    samples kept upright); global_origin ("com", the default since session 33, or "body", the
    thesis: where the global expert, and the parameter expert of Eq. 5.14, measure the finger
    and the height from, see experts.GlobalExpert; the contact variant of Eq. 5.13 keeps B's
    origin. On the tuning pools, session 33, poe paired per push against "body": Exps. 1-7
    -0.0100 +- 0.0099 / +0.0140 +- 0.0166 / -0.0038 +- 0.0050 / -0.0361 +- 0.0292 / 0 (the box
    keeps B's origin) / +0.0015 +- 0.0157 / -0.0519 +- 0.0175; the global expert alone -0.0000 /
    -0.0204 / -0.0006 / -0.0292 / 0 / -0.0120 / -0.0706 +- 0.0194; poe_param and global_param
    in Exps. 6, 7 within +-0.007, as they know the flange's place already; the full run,
    results/run33, paired against run32: poe Exp. 7 -0.0736 +- 0.0066, Exp. 6 +0.0088 +- 0.0074,
    Exp. 3 +0.0067 +- 0.0088, Exp. 9 +0.0031 +- 0.0010, the rest within +-0.0035); local_nearest_widening
    (None, the default: kde.ConditionalKDE's nearest_widening for the local expert; measured in
    session 33 and left off, results/README.md); local_reach (m, None: off, the default; the local
    expert abstains where the finger's sphere is further than this from a tipped object of the
    learned kind, see experts.LocalExpert; measured in session 34 on the tuning pools, poe paired
    per push against off, at 1 cm: Exps. 1-7 +0.0000 / -0.0019 +- 0.0013 / -0.0086 +- 0.0026 /
    -0.0008 +- 0.0031 / 0 / +0.0018 +- 0.0017 / +0.0020 +- 0.0018; abstaining wherever the finger
    is that far, tipped or not, lost in Exps. 4 and 5, results/README.md); population, generations,
    de_factor, de_crossover (Appendix C.1); mean_shift_steps, refine_members (refinement of the
    best DE members); rest_fraction
    (largest share of at-rest samples kept in the shape experts: when most training steps are
    at rest those would dominate the shape experts and the product would predict no motion);
    the local and shape experts know only part of the motion (impenetrability at the patch,
    feasibility of a part's motion near the ground) and with the global expert's narrow scale
    their few neighbours made spiky densities in the dimensions they cannot know, which vetoed
    true motions. The defaults were tuned as the thesis did (Sec. 5.4.1.4: "tuned by hand on a
    test set from Experiment 1"), here on held-out trials 200-259 of the Experiment-1 pool
    (mixed-nominal-1) with 200 training trials: global E_av 0.257 / 0.229 / 0.193 / 0.170 / 0.176
    at bandwidth_scale 1.0 / 0.4 / 0.2 / 0.1 / 0.07 (the simulated pushes are deterministic, so a
    narrow, almost nearest-neighbour kernel wins); with it, local_bandwidth_scale 1.0 (E_av 0.176)
    beat 0.3 and 3.0, and shape_bandwidth_scale 12 beat 4 (session 31, version 7, the tuning
    pools below: local_bandwidth_scale 0.5 / 2.0 against 1.0, poe, Exp. 4 +0.060 / -0.033,
    Exp. 5 -0.007 / +0.089, Exp. 7 -0.024 / +0.013: no scale better in every experiment).
    bandwidth_scale was re-tuned in session 27 on simulation version 7 with 1000 training trials
    (the experiments' size), on tuning pools independent of every experiment pool (training seed
    11, held-out seed 12): poe E_av at 0.1 / 0.07 / 0.05 / 0.04 on Exp.-1-like pushes (300 held
    out) 0.082 / 0.079 / 0.064 / 0.074, Exp. 6 (300) 0.233 / 0.185 / 0.192 / 0.178, Exp. 3 (200)
    0.266 / 0.232 / 0.207 / 0.208; at 0.1 / 0.05 Exp. 2 0.288 / 0.289, Exp. 4 0.409 / 0.413, Exp. 5
    0.162 / 0.160, Exp. 7 0.199 / 0.201; the global expert alone 0.085 / 0.065 (Exp. 1), 0.260 /
    0.209 (Exp. 6); so 0.05 (results/README.md, session 27). Separate scales per expert are a
    deviation from the thesis' one hand-tuned scale; local_motion ("full", the thesis and
    default, "translation" or "normal": which part of the contact patch's motion the local
    expert models; see experts.LocalExpert); local_inputs ("lever", the default, or "patch", the
    thesis: whether the local expert also sees the centre of mass and the tilt of the patch; see
    experts.LocalExpert); local_frame ("upright", the default since session 32, or "patch", the
    thesis: the orientation of the local patch frames, see experts.LocalExpert and
    representation.local_frames; upright turns the frame of a face within 60 degrees of vertical
    so that its z is horizontal and its x the world up, and the motions learned on the training
    flap's upright faces keep gravity's directions on a novel flap's tilted ones. On the tuning
    pools, session 32, poe paired per push against "patch": Exps. 1-7 +0.0094 +- 0.0100 /
    -0.0128 +- 0.0158 / -0.0087 +- 0.0062 / -0.0381 +- 0.0084 / -0.0026 +- 0.0007 / -0.0042 +-
    0.0045 / +0.0004 +- 0.0005); local_max_neighbours and
    shape_max_neighbours override max_neighbours for those experts;
    max_samples (cap per expert, None = all); shape_max_samples (cap of each shape expert: its
    4-D inputs are well covered by fewer samples, and many tied at-rest inputs slow the k-d tree);
    touch_tolerance (m, Sec. 5.2.1; representation.TOUCH_TOLERANCE, 0.5 mm since session 28);
    release_gap (m, 1 cm; None: off): a rollout step that leaves the object more than this from
    the finger (sphere and rod), off every resting pose, lets it fall back onto the resting pose it
    started on, if gravity turns it that way (representation.settled_when_released; not in the
    thesis: the learned densities left flaps hanging tipped after the finger had slipped past
    them, and those pushes, which end within the metric's 1 cm floor of their start, were most
    of Exp. 2's E_av). On the tuning pools (session 29, poe, paired per push against off) Exps.
    1-7 -0.0000 / -0.0830 +- 0.0346 / +0.0036 +- 0.0014 / -0.0282 +- 0.0177 / -0.0021 +- 0.0007
    / -0.0001 / +0.0000 (an earlier rule lost 0.078 in Exp. 6; results/README.md);
    table_depth_scale (m, None: off, the default): the scale of TableTerm, a soft floor
    multiplied into every step's product (not in the thesis; the product of a novel shape's
    experts often peaks at motions that sink it into the table). Measured in session 31 (poe,
    paired per push against off): at 1 mm on the tuning pools Exps. 1-7 +0.0000 / -0.0002 /
    -0.0000 / -0.0016 +- 0.0009 / -0.0004 / -0.0071 +- 0.0065 / -0.0000, and the box of Exp. 5
    no longer sank (held-out predictions more than 5 mm deep at some step 53 -> 0 of 200; Exp.
    4's polyflaps 51 -> 51, the deepest 91 -> 20 mm: there the local expert pulls the object
    down about 0.13 mm a step, which a 1 mm floor balances only some 15 mm deep); but on the
    experiment pools (`all`, results/run31) Exp. 4 +0.0105 +- 0.0106, Exp. 5 +0.0022 +- 0.0009,
    Exps. 1-3, 6-9 within +-0.0011. A stiffer floor was worse (0.3 mm: Exp. 6 +0.0365 +-
    0.0143 on the tuning pools), as lifting the object out after the maximisation had been.
    Kept off: the sunk poses cost the metric less than the motions the floor puts in their
    place; term_floor (nats, None: off, the default): every expert term's log density is floored
    at this far below its highest kernel peak (ProductDensity.set_term_floor; not in the thesis:
    near a flap's balance in Exp. 3 the local term fell to -260..-430 nats at every candidate and
    its compromise stalled the topple). Measured in session 32 on the tuning pools at 100 nats
    (poe paired per push against off, Exps. 1-7): -0.0021 +- 0.0024 / -0.0025 +- 0.0023 /
    -0.0132 +- 0.0058 / +0.0068 +- 0.0079 / -0.0000 / -0.0045 +- 0.0080 / -0.0033 +- 0.0035;
    on the experiment pools (a full run, results/run32/all-termfloor100, paired against off) Exps.
    1-9 -0.0017 / -0.0002 / +0.0022 +- 0.0050 / -0.0006 / +0.0000 / -0.0093 +- 0.0040 / +0.0073 +-
    0.0016 / -0.0077 +- 0.0034 / +0.0004, and slower: kept off; seed.
    """

    method: ClassVar[str] = "poe"

    def __init__(
        self,
        bandwidth_scale: float = 0.05,
        d_max: float = 16.0,
        max_neighbours: int = 48,
        min_neighbours: int = 4,
        widening_threshold: float = 30.0,
        linear_correction_neighbours: int = 128,
        linear_correction_ridge: float = 10.0,
        linear_correction_reach: float = 3.0,
        linear_correction_motion: str = "planar",
        global_origin: str = "com",
        population: int = 24,
        generations: int = 12,
        de_factor: float = 0.5,
        de_crossover: float = 0.9,
        mean_shift_steps: int = 4,
        refine_members: int = 4,
        rest_fraction: float = 0.2,
        local_bandwidth_scale: float = 1.0,
        local_motion: str = "full",
        local_inputs: str = "lever",
        local_frame: str = "upright",
        shape_bandwidth_scale: float = 12.0,
        local_max_neighbours: int | None = 256,
        local_nearest_widening: float | None = None,
        local_reach: float | None = None,
        shape_max_neighbours: int | None = None,
        max_samples: int | None = None,
        shape_max_samples: int | None = 20000,
        touch_tolerance: float = rep.TOUCH_TOLERANCE,
        release_gap: float | None = 0.01,
        table_depth_scale: float | None = None,
        term_floor: float | None = None,
        seed: int = 0,
    ) -> None:
        self.bandwidth_scale = bandwidth_scale
        self.d_max = d_max
        self.max_neighbours = max_neighbours
        self.min_neighbours = min_neighbours
        self.widening_threshold = widening_threshold
        self.linear_correction_neighbours = linear_correction_neighbours
        self.linear_correction_ridge = linear_correction_ridge
        self.linear_correction_reach = linear_correction_reach
        self.linear_correction_motion = linear_correction_motion
        self.global_origin = global_origin
        self.population = population
        self.generations = generations
        self.de_factor = de_factor
        self.de_crossover = de_crossover
        self.mean_shift_steps = mean_shift_steps
        self.refine_members = refine_members
        self.rest_fraction = rest_fraction
        self.local_bandwidth_scale = local_bandwidth_scale
        self.local_motion = local_motion
        self.local_inputs = local_inputs
        self.local_frame = local_frame
        self.shape_bandwidth_scale = shape_bandwidth_scale
        self.local_max_neighbours = local_max_neighbours
        self.local_nearest_widening = local_nearest_widening
        self.local_reach = local_reach
        self.shape_max_neighbours = shape_max_neighbours
        self.max_samples = max_samples
        self.shape_max_samples = shape_max_samples
        self.touch_tolerance = touch_tolerance
        self.release_gap = release_gap
        self.table_depth_scale = table_depth_scale
        self.term_floor = term_floor
        self.seed = seed

    # scikit-learn conventions.

    _PARAM_NAMES: ClassVar[tuple[str, ...]] = (
        "bandwidth_scale",
        "d_max",
        "max_neighbours",
        "min_neighbours",
        "widening_threshold",
        "linear_correction_neighbours",
        "linear_correction_ridge",
        "linear_correction_reach",
        "linear_correction_motion",
        "global_origin",
        "population",
        "generations",
        "de_factor",
        "de_crossover",
        "mean_shift_steps",
        "refine_members",
        "rest_fraction",
        "local_bandwidth_scale",
        "local_motion",
        "local_inputs",
        "local_frame",
        "shape_bandwidth_scale",
        "local_max_neighbours",
        "local_nearest_widening",
        "local_reach",
        "shape_max_neighbours",
        "max_samples",
        "shape_max_samples",
        "touch_tolerance",
        "release_gap",
        "table_depth_scale",
        "term_floor",
        "seed",
    )

    def get_params(self, deep: bool = True) -> dict[str, Any]:
        return {name: getattr(self, name) for name in self._PARAM_NAMES}

    def set_params(self, **params: Any) -> PoEPredictor:
        for name, value in params.items():
            if name not in self._PARAM_NAMES:
                raise ValueError(f"{type(self).__name__}: unknown hyper-parameter {name!r}")
            setattr(self, name, value)
        return self

    def _kde_params(self) -> dict[str, Any]:
        return {
            "bandwidth_scale": self.bandwidth_scale,
            "d_max": self.d_max,
            "max_neighbours": self.max_neighbours,
            "min_neighbours": self.min_neighbours,
            "widening_threshold": self.widening_threshold,
        }

    def _make_experts(self) -> list[Expert]:
        experts = make_experts(self.method, self.shape_kind_, self._kde_params())
        experts[0].kde.linear_correction_neighbours = self.linear_correction_neighbours  # the global expert
        experts[0].kde.linear_correction_ridge = self.linear_correction_ridge
        experts[0].kde.linear_correction_reach = self.linear_correction_reach
        if self.linear_correction_motion not in GLOBAL_CORRECTION_MOTIONS:
            raise ValueError(
                f"linear_correction_motion: expected one of {sorted(GLOBAL_CORRECTION_MOTIONS)}, "
                f"got {self.linear_correction_motion!r}"
            )
        experts[0].kde.linear_correction_dims = GLOBAL_CORRECTION_MOTIONS[self.linear_correction_motion]
        if isinstance(experts[0], GlobalExpert):
            experts[0].origin, experts[0].shape_kind = self.global_origin, self.shape_kind_
        for expert in experts:
            if isinstance(expert, ShapeExpert):
                expert.kde.bandwidth_scale = self.shape_bandwidth_scale
                if self.shape_max_neighbours is not None:
                    expert.kde.max_neighbours = self.shape_max_neighbours
            elif isinstance(expert, LocalExpert):
                expert.kde.bandwidth_scale = self.local_bandwidth_scale
                expert.motion = self.local_motion
                expert.inputs = self.local_inputs
                expert.frame = self.local_frame
                if self.local_max_neighbours is not None:
                    expert.kde.max_neighbours = self.local_max_neighbours
                expert.kde.nearest_widening = self.local_nearest_widening
                expert.reach, expert.reach_kind = self.local_reach, self.shape_kind_
        return experts

    # Learning.

    def fit(self, trials: list[Trial]) -> PoEPredictor:
        """Store the contact-phase steps of the trials as samples of each expert's joint distribution."""
        trials = list(trials)
        if not trials:
            raise ValueError("fit: no trials")
        kinds = {t.shape.kind for t in trials}
        if len(kinds) != 1:
            raise ValueError(f"fit: trials of several shape kinds {sorted(kinds)}; learn one model per kind")
        self.shape_kind_ = kinds.pop()
        self.experts_ = self._make_experts()
        samples = self._collect(trials)
        if not samples:
            raise ValueError("fit: no trial has a contact phase (the finger never touches the object)")
        self._store(samples, np.random.default_rng(self.seed))
        return self

    def partial_fit(self, trials: list[Trial]) -> PoEPredictor:
        """Online learning: add the contact-phase samples of more trials (bandwidths re-estimated)."""
        if not hasattr(self, "experts_"):
            return self.fit(trials)
        trials = list(trials)
        for t in trials:
            if t.shape.kind != self.shape_kind_:
                raise ValueError(
                    f"partial_fit: trial {t.name!r} is a {t.shape.kind!r}, the model a {self.shape_kind_!r}"
                )
        new = self._collect(trials)
        if not new:
            return self
        merged = [
            (np.concatenate([e.kde.y_, y]), np.concatenate([e.kde.z_, z])) for e, (y, z) in zip(self.experts_, new)
        ]
        self._store(merged, np.random.default_rng([self.seed, sum(len(y) for y, _ in merged)]))
        return self

    def _collect(self, trials: list[Trial]) -> list[tuple[Array, Array]]:
        ys: list[list[Array]] = [[] for _ in self.experts_]
        zs: list[list[Array]] = [[] for _ in self.experts_]
        for trial in trials:
            if not trial.has_object_trajectory:
                raise ValueError(f"fit: trial {trial.name!r} has no full object trajectory")
            a = rep.as_matrices(trial.finger_poses)
            b = rep.as_matrices(trial.object_poses)
            if len(a) < 2:
                continue
            start = rep.split_contact_phase(trial.shape, a, b, tolerance=self.touch_tolerance)
            if start >= len(a) - 1:
                continue
            sl = slice(start, len(a) - 1)
            twists = body_twists_of(b)[sl]
            for i, expert in enumerate(self.experts_):
                y, z = expert.training_samples(trial.shape, b[sl], a[sl], a[start + 1 :], twists)
                ys[i].append(y)
                zs[i].append(z)
        if not ys[0]:
            return []
        return [(np.concatenate(y), np.concatenate(z)) for y, z in zip(ys, zs)]

    def _store(self, samples: list[tuple[Array, Array]], rng: np.random.Generator) -> None:
        for expert, (y, z) in zip(self.experts_, samples):
            cap = self.max_samples
            if isinstance(expert, ShapeExpert):
                y, z = _limit_rest(y, z, self.rest_fraction, rng)
                if self.shape_max_samples is not None:
                    cap = self.shape_max_samples if cap is None else min(cap, self.shape_max_samples)
            if cap is not None and len(y) > cap:
                keep = np.sort(rng.choice(len(y), cap, replace=False))
                y, z = y[keep], z[keep]
            expert.fit_samples(y, z)
        z_all = self.experts_[0].kde.z_
        span = z_all.max(0) - z_all.min(0)
        margin = 0.25 * span + 3.0 * self.experts_[0].kde.h_z_
        self.lower_ = np.minimum(z_all.min(0), 0.0) - margin
        self.upper_ = np.maximum(z_all.max(0), 0.0) + margin

    def _check_fitted(self) -> None:
        if not hasattr(self, "experts_"):
            raise RuntimeError(f"{type(self).__name__}: not fitted (call fit or load a model)")

    # Prediction.

    def step_product(self, context: StepContext) -> ProductDensity | None:
        """The product of the experts' terms for one step, or None when no expert has samples."""
        return run_alone(conditioned_product(self.experts_, context))

    def maximise(
        self,
        product: ProductDensity,
        rng: np.random.Generator,
        want_modes: bool = False,
        compiled: bool = True,
        table: TableTerm | None = None,
    ):
        """(best xi (6,), its log density, [(xi, log density) of other distinct modes]) by DE + mean shift.

        The density is the product's, times the table term's factor if one is given (the mean
        shift refines on the product alone). Without modes (and for a product of at most 7 terms)
        all after the seeds runs as one compiled kernel (_maximise_compiled), unless compiled is
        False."""
        pop_size = max(int(self.population), 6)
        seeds = [np.zeros((1, 6)), product.mean_shift(np.zeros((1, 6)), 1)]
        seeds.append(product.sample(pop_size - 2 - pop_size // 4, rng))
        init = np.vstack(seeds)
        if compiled and not want_modes and product.compiled_generations:
            return self._maximise_compiled(product, init, pop_size, rng, table)

        def log_density(x: Array) -> Array:
            values = product.log_density(x)
            return values if table is None else values + table.log_density(x)

        result = differential_evolution(
            lambda x: -log_density(x),
            self.lower_,
            self.upper_,
            rng,
            population_size=pop_size,
            generations=self.generations,
            factor=self.de_factor,
            crossover=self.de_crossover,
            initial_population=init,
            run_generations=partial(product.run_generations, table=table) if product.compiled_generations else None,
        )
        order = np.argsort(result.fitness)
        members = result.population if want_modes else result.population[order[: max(self.refine_members, 1)]]
        refined = product.mean_shift(members, self.mean_shift_steps) if self.mean_shift_steps else members
        refined = np.clip(refined, self.lower_, self.upper_)
        values = log_density(refined)
        candidates = np.vstack([result.x[None], refined])
        scores = np.concatenate([[-result.fun], values])
        best = int(np.argmax(scores))
        modes: list[tuple[Array, float]] = []
        if want_modes:
            metric = product.q_sum / product.k
            ranked = np.argsort(-scores)
            kept: list[int] = []
            for i in ranked:
                d = candidates[kept] - candidates[i] if kept else np.zeros((0, 6))
                if kept and np.min(np.einsum("ni,ij,nj->n", d, metric, d)) < 4.0:
                    continue
                kept.append(int(i))
            modes = [(candidates[i], float(scores[i])) for i in kept if i != best]
        return candidates[best], float(scores[best]), modes

    def _maximise_compiled(
        self, product: ProductDensity, init: Array, pop_size: int, rng: np.random.Generator, table: TableTerm | None
    ):
        """maximise without modes as one compiled kernel: the same draws, in the same order, as
        differential_evolution's (the uniform fill of the population, then generation_draws), and
        the same selection, refinement and choice of the best (the values to rounding: the
        compiled mean shift sums in another order than numpy's matrix products)."""
        lower, upper = self.lower_, self.upper_
        given = np.ascontiguousarray(init[:pop_size])
        pop = start_population(given, rng.random((pop_size - len(given), len(lower))), lower, upper)
        partners, masks = generation_draws(rng, int(self.generations), len(pop), len(lower), self.de_crossover)
        xi, value = _maximise_refined(
            pop,
            partners,
            masks,
            float(self.de_factor),
            lower,
            upper,
            max(int(self.refine_members), 1),
            int(self.mean_shift_steps),
            product.kernel_tables(),
            product.u_flat,
            product.q_sum_inv,
            product.floors,
            NO_TABLE if table is None else table.tables,
        )
        return xi, float(value), []

    def predict(
        self,
        shape: ObjectShape,
        initial_object_pose: Array,
        finger_stamps_ns: Array,
        finger_poses: Array,
        *,
        num_modes: int = 0,
        allow_other_kind: bool = False,
    ) -> Prediction:
        """Open-loop prediction of the object poses (T,7) at the finger stamps from the initial pose.

        log_densities: 0.0 for the initial pose and for approach-phase steps (the object rests,
        Sec. 5.2.1), the maximised log product density for contact steps, NaN where no expert
        had samples (the object is then kept at rest). num_modes > 0 adds up to that many
        alternative trajectories branching at the steps with the strongest second mode of the
        product (e.g. tip versus topple), weighted by that mode's share of the two densities.
        """
        a, rollout = self._push_rollout(
            shape, initial_object_pose, finger_stamps_ns, finger_poses, allow_other_kind, num_modes > 0
        )
        poses, logs, branches = run_alone(rollout)
        modes: list[tuple[float, Array]] = []
        if num_modes > 0 and branches:
            branches.sort(key=lambda b: -b[0])
            chosen: list[tuple[float, int, Array]] = []
            for weight, t, xi in branches:
                if all(abs(t - c[1]) >= 5 for c in chosen):
                    chosen.append((weight, t, xi))
                if len(chosen) >= num_modes:
                    break
            for weight, t, xi in chosen:
                start = poses[t] @ rb.se3_exp(xi)
                sub_rng = np.random.default_rng([self.seed, t])
                tail, _, _ = run_alone(self._rollout(shape, a, start, t + 1, sub_rng, False))
                mode_poses = np.concatenate([poses[: t + 1], tail])
                modes.append((weight, rb.matrix_to_pose_vector(mode_poses)))
        return Prediction(rb.matrix_to_pose_vector(poses), np.asarray(logs, float), modes)

    def predict_many(self, pushes: list[PushInput], *, allow_other_kind: bool = False) -> list[Prediction]:
        """predict() of each push (shape, initial object pose, finger stamps, finger poses), without
        modes, the rollouts run side by side (lockstep module: their neighbour searches batched);
        each prediction is the one predict() gives."""
        rollouts = [self._push_rollout(*push, allow_other_kind, False)[1] for push in pushes]
        return [
            Prediction(rb.matrix_to_pose_vector(poses), np.asarray(logs, float), [])
            for poses, logs, _ in run_in_lockstep(rollouts)
        ]

    def _push_rollout(
        self,
        shape: ObjectShape,
        initial_object_pose: Array,
        finger_stamps_ns: Array,
        finger_poses: Array,
        allow_other_kind: bool,
        track: bool,
    ) -> tuple[Array, Rollout]:
        """The finger matrices (T, 4, 4) and the rollout of a checked push from step 0, seeded as
        predict's; a bad push is refused here, before any rollout runs."""
        self._check_fitted()
        pose0, _stamps, fingers = validate_push_request(shape, initial_object_pose, finger_stamps_ns, finger_poses)
        check_shape_kind(self.shape_kind_, shape, allow_other_kind)
        a = rep.as_matrices(fingers)
        rng = np.random.default_rng(self.seed)
        return a, self._rollout(shape, a, rb.pose_vector_to_matrix(pose0), 0, rng, track)

    def _rollout(self, shape: ObjectShape, a: Array, b0: Array, t0: int, rng: np.random.Generator, track: bool):
        """Poses (T - t0, 4, 4) from step t0 (pose b0) to the end, log densities, and (if track) the
        alternative modes as (weight, step, xi); a generator of the steps' conditioning requests
        (lockstep module)."""
        poses = [b0]
        logs = [0.0]
        branches: list[tuple[float, int, Array]] = []
        in_contact = t0 > 0  # a branch starts inside the contact phase
        b = b0
        rests = start_rest = None  # the shape's resting poses and the one it starts on (release_gap)
        shape_vertices = shape.vertices()
        for t in range(t0, len(a) - 1):
            if not in_contact:
                in_contact = bool(rep.touching_next(shape, a[t + 1], b, self.touch_tolerance))
            if not in_contact:
                poses.append(b)
                logs.append(0.0)
                continue
            product = yield from conditioned_product(self.experts_, StepContext(shape, b, a[t], a[t + 1]))
            if product is None:
                poses.append(b)
                logs.append(float("nan"))
                continue
            if self.term_floor is not None:
                product.set_term_floor(self.term_floor)
            table = None if self.table_depth_scale is None else TableTerm(shape_vertices, b, self.table_depth_scale)
            xi, logp, alternatives = self.maximise(product, rng, track, table=table)
            if track and alternatives:
                alt_xi, alt_logp = max(alternatives, key=lambda m: m[1])
                weight = float(1.0 / (1.0 + np.exp(min(logp - alt_logp, 700.0))))
                branches.append((weight, t, alt_xi))
            moved = _moved_by_twist(b, np.ascontiguousarray(xi, dtype=float))
            if self.release_gap is not None:
                if rests is None:
                    rests = rep.stable_rests(shape)
                    start_rest = rep.starting_rest(rests, b0)
                moved = rep.settled_when_released(shape, moved, a[t + 1], rests, start_rest, self.release_gap)
            b = moved
            poses.append(b)
            logs.append(logp)
        return np.stack(poses), logs, branches

    # State (model files).

    def get_state(self) -> tuple[dict[str, Array], dict]:
        self._check_fitted()
        arrays: dict[str, Array] = {"lower": self.lower_, "upper": self.upper_}
        experts = []
        for i, expert in enumerate(self.experts_):
            arrays.update(expert.get_state(f"e{i}_"))
            experts.append({"name": expert.name, "samples": int(expert.kde.n_samples)})
        meta = {
            "method": self.method,
            "shape_kind": self.shape_kind_,
            "hyper_parameters": self.get_params(),
            "experts": experts,
        }
        return arrays, meta

    @classmethod
    def from_state(cls, arrays: dict[str, Array], meta: dict) -> PoEPredictor:
        if meta.get("method") != cls.method:
            raise ValueError(f"model state: method {meta.get('method')!r} is not {cls.method!r}")
        # Files written before local_inputs, local_frame, linear_correction_neighbours,
        # linear_correction_motion, release_gap, table_depth_scale, term_floor and global_origin
        # existed hold the thesis' local expert, an uncorrected global expert measuring from B's
        # origin, a correction of the full motion, no settling, no table term and no floor.
        before = {
            "local_inputs": "patch",
            "local_frame": "patch",
            "linear_correction_neighbours": 0,
            "linear_correction_motion": "full",
            "release_gap": None,
            "table_depth_scale": None,
            "term_floor": None,
            "global_origin": "body",
        }
        predictor = cls(**{**before, **meta.get("hyper_parameters", {})})
        predictor.shape_kind_ = str(meta["shape_kind"])
        predictor.experts_ = predictor._make_experts()
        names = [e["name"] for e in meta.get("experts", [])]
        if names != [e.name for e in predictor.experts_]:
            raise ValueError(f"model state: experts {names} do not match method {cls.method!r}")
        for i, expert in enumerate(predictor.experts_):
            try:
                expert.set_state(arrays, f"e{i}_")
            except KeyError as exc:
                raise ValueError(f"model state: missing array {exc.args[0]!r}") from exc
        predictor.lower_ = np.asarray(arrays["lower"], float)
        predictor.upper_ = np.asarray(arrays["upper"], float)
        return predictor


@njit(cache=True)
def moved_pose(pose: Array, motion: Array) -> Array:
    """pose @ motion (4x4 each) with its rotation replaced by the nearest rotation matrix (by SVD),
    so that the rounding of a long open-loop rollout does not accumulate into a skewed pose."""
    out = pose @ motion
    u, _, vt = np.linalg.svd(out[:3, :3])
    out[:3, :3] = u @ vt
    return out


@njit(cache=True)
def _moved_by_twist(pose: Array, twist: Array) -> Array:
    """moved_pose by the body motion e^(twist^) (Appendix A.3.2)."""
    motion = np.eye(4)
    rot = np.empty((3, 3))
    trans = np.empty(3)
    se3_exp_into(twist, rot, trans)
    motion[:3, :3] = rot
    motion[:3, 3] = trans
    return moved_pose(pose, motion)


def _limit_rest(y: Array, z: Array, fraction: float, rng: np.random.Generator) -> tuple[Array, Array]:
    """Keep every moving sample and at most `fraction` of the result at rest (identity motion)."""
    rest = (np.linalg.norm(z[:, :3], axis=1) <= rep.REST_TRANSLATION) & (
        np.linalg.norm(z[:, 3:], axis=1) <= rep.REST_ROTATION
    )
    moving = np.flatnonzero(~rest)
    still = np.flatnonzero(rest)
    if not len(moving) or fraction >= 1.0:
        return y, z
    allowed = int(fraction / max(1.0 - fraction, 1e-9) * len(moving))
    if len(still) > allowed:
        still = rng.choice(still, allowed, replace=False)
    keep = np.sort(np.concatenate([moving, still]))
    return y[keep], z[keep]


class PoELocalPredictor(PoEPredictor):
    """Global and local experts (Eq. 5.10)."""

    method: ClassVar[str] = "poe_local"


class GlobalPredictor(PoEPredictor):
    """The single global expert (Eq. 5.6), maximised like the products."""

    method: ClassVar[str] = "global"


class GlobalContactPredictor(PoEPredictor):
    """The global expert with the finger-object contact frame (Eq. 5.13)."""

    method: ClassVar[str] = "global_contact"


class GlobalParamPredictor(PoEPredictor):
    """The global expert with the object parameter vector (Eq. 5.14)."""

    method: ClassVar[str] = "global_param"


class PoEParamPredictor(PoEPredictor):
    """Global expert with the parameter vector (Eq. 5.14), local and shape experts."""

    method: ClassVar[str] = "poe_param"


__all__ = [
    "ConditionalKDE",
    "Expert",
    "GlobalContactPredictor",
    "GlobalParamPredictor",
    "GlobalPredictor",
    "PoELocalPredictor",
    "PoEParamPredictor",
    "PoEPredictor",
    "ProductDensity",
]
