"""Differential evolution (thesis Appendix C.1, Storn and Price 1997), vectorised over the population.

Each generation builds, for every population member p, a trial vector
x_trial = x_r1 + c (x_r2 - x_r3) with p, r1, r2, r3 mutually different (Eq. C.5), an exponential
crossover with the member (Eq. C.6: a random start j and a run of k components with
Pr(k > s) = r^s), and keeps whichever of member and crossover vector has the smaller objective.
All P candidates of a generation are scored in one call of the objective, which must accept a
(P, n) array and return (P,) values. Trial vectors are clipped to the bounds (Eq. C.2). The
random numbers of a run are drawn up front; building a generation's trial vectors and the
selection are small compiled loops (numba), as the objective is usually cheap per call.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numba import njit

Array = np.ndarray


@dataclass
class DEResult:
    x: Array  # best vector (n,)
    fun: float  # its objective value
    population: Array  # final population (P, n)
    fitness: Array  # (P,)
    evaluations: int


def differential_evolution(
    objective: Callable[[Array], Array],
    lower: Array,
    upper: Array,
    rng: np.random.Generator,
    *,
    population_size: int = 32,
    generations: int = 20,
    factor: float = 0.5,
    crossover: float = 0.9,
    initial_population: Array | None = None,
    initial_fitness: Array | None = None,
    run_generations: Callable[[Array, Array, Array, Array, float, Array, Array], None] | None = None,
) -> DEResult:
    """Minimise objective over the box [lower, upper] (Appendix C.1).

    initial_population (P0, n) seeds the first generation (clipped; filled up with uniform
    samples to population_size, Appendix C.1 default); initial_fitness, if given, are its
    objective values. run_generations(pop, fit, partners, masks, factor, lower, upper), if given,
    runs all generations in place instead of the loop here (a compiled loop with the objective
    inlined, e.g. product_of_experts._maximise_generations); it must do what the loop does, with
    the same objective.
    """
    lower = np.asarray(lower, float)
    upper = np.asarray(upper, float)
    n = len(lower)
    size = max(int(population_size), 4)
    given = np.zeros((0, n)) if initial_population is None else np.asarray(initial_population, float)[:size]
    pop = start_population(given.reshape(-1, n), rng.random((size - len(given), n)), lower, upper)
    if initial_fitness is not None and len(initial_fitness) == len(pop):
        fit = np.array(initial_fitness, float)  # copies: updated in place below
        evaluations = 0  # the given fitness was not evaluated here
    else:
        fit = np.array(objective(pop), float)
        evaluations = len(pop)
    p = len(pop)
    g = int(generations)
    partners, masks = generation_draws(rng, g, p, n, crossover)
    if run_generations is not None:
        run_generations(pop, fit, partners, masks, float(factor), lower, upper)
    else:
        for gen in range(g):
            cross = crossover_vectors(pop, partners[gen], masks[gen], float(factor), lower, upper)
            f_cross = np.asarray(objective(cross), float)
            keep_better(pop, fit, cross, f_cross)
    evaluations += g * p
    best = int(np.argmin(fit))
    return DEResult(pop[best].copy(), float(fit[best]), pop, fit, evaluations)


@njit(cache=True)
def start_population(initial: Array, uniforms: Array, lower: Array, upper: Array) -> Array:
    """The first generation (Appendix C.1): the initial members clipped to the bounds, then one
    member lower + (upper - lower) * u per row of uniforms u in [0, 1) (numpy's uniform draw)."""
    count, n = len(initial), len(lower)
    pop = np.empty((count + len(uniforms), n))
    for i in range(count):
        for j in range(n):
            pop[i, j] = min(max(initial[i, j], lower[j]), upper[j])
    for i in range(len(uniforms)):
        for j in range(n):
            pop[count + i, j] = lower[j] + (upper[j] - lower[j]) * uniforms[i, j]
    return pop


def generation_draws(
    rng: np.random.Generator, generations: int, size: int, n: int, crossover: float
) -> tuple[Array, Array]:
    """All random numbers of a run, drawn at once (the same stream for a given seed): partners
    (G, P, 3), r1, r2, r3 mutually different and != p (Eq. C.5), and the exponential crossover
    masks (G, P, n) (Eq. C.6: components start, start+1, ... (mod n), a run of length k)."""
    keys = rng.random((generations, size, size - 1))
    starts = rng.integers(0, n, (generations, size))
    runs = rng.random((generations, size, n - 1)) if n > 1 else np.zeros((generations, size, 0))
    return _partners_and_masks(keys, starts, runs, float(crossover))


@njit(cache=True)
def _partners_and_masks(keys: Array, starts: Array, runs: Array, crossover: float) -> tuple[Array, Array]:
    """generation_draws' partners and masks from its draws, compiled.

    Partners: member p's r1, r2, r3 are p + 1 + the indices of the three smallest of its P - 1
    keys, in ascending order of the keys (mod P): a uniformly random ordered triple of the other
    members. numpy's argpartition(keys, 2)[..., :3] gives the same indices in the same order on
    x86 without AVX-512 (for kth < 3 it selects by repeated minimum); the two differ only for
    equal keys, which uniform doubles practically never have. Masks: a run of 1 + (the number of
    leading runs < crossover) components from the start, cyclically (Eq. C.6)."""
    generations, size, others = keys.shape
    n = runs.shape[2] + 1
    partners = np.empty((generations, size, 3), np.int64)
    masks = np.empty((generations, size, n), np.bool_)
    for g in range(generations):
        for p in range(size):
            row = keys[g, p]
            # The three smallest keys in one pass, kept in ascending order (a tie keeps the earlier);
            # their values are kept beside their indices (inf: none yet, which any key is below).
            first, second, third = 0, -1, -1
            low1, low2, low3 = row[0], np.inf, np.inf
            for i in range(1, others):
                key = row[i]
                if key < low1:
                    first, second, third = i, first, second
                    low1, low2, low3 = key, low1, low2
                elif key < low2:
                    second, third = i, second
                    low2, low3 = key, low2
                elif key < low3:
                    third = i
                    low3 = key
            partners[g, p, 0] = (p + first + 1) % size
            partners[g, p, 1] = (p + second + 1) % size
            partners[g, p, 2] = (p + third + 1) % size
            length = 1
            for j in range(n - 1):
                if runs[g, p, j] < crossover:
                    length += 1
                else:
                    break
            start = starts[g, p]
            for j in range(n):
                masks[g, p, j] = (j - start) % n < length
    return partners, masks


@njit(cache=True)
def crossover_vectors(pop: Array, partners: Array, mask: Array, factor: float, lower: Array, upper: Array) -> Array:
    """One generation's candidates (P, n): x_r1 + c (x_r2 - x_r3) (Eq. C.5) where the crossover mask
    is set, else the member (Eq. C.6), clipped to the bounds (Eq. C.2)."""
    size, n = pop.shape
    cross = np.empty((size, n))
    for i in range(size):
        r1, r2, r3 = partners[i, 0], partners[i, 1], partners[i, 2]
        for j in range(n):
            value = pop[r1, j] + factor * (pop[r2, j] - pop[r3, j]) if mask[i, j] else pop[i, j]
            if value < lower[j]:
                value = lower[j]
            if value > upper[j]:
                value = upper[j]
            cross[i, j] = value
    return cross


@njit(cache=True)
def keep_better(pop: Array, fit: Array, cross: Array, f_cross: Array) -> None:
    """Greedy selection in place: a member is replaced by its crossover vector if that is better."""
    for i in range(len(fit)):
        if f_cross[i] < fit[i]:
            pop[i] = cross[i]
            fit[i] = f_cross[i]
