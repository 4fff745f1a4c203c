"""Inverse kinematics: damped least squares (Eqs. 4.43-4.53) and the Golem DE solver (Sec. 4.2.3.4).

- `damped_least_squares`: joint velocities for an end-effector velocity via the SVD (Eq. 4.53),
  bounded near singularities (|theta_dot| <= |V| / (2 lambda)).
- `DLSNewtonIK`: the plain damped-least-squares Newton baseline (Sec. 4.2.3.1 with Wampler's DLS).
- `DifferentialEvolutionIK`: the Golem IK solver: differential evolution (Appendix C.1, exponential
  crossover) on f = w_pos f_pos + w_rot f_rot + w_home f_home + w_cur f_cur (Eqs. 4.32-4.36), joint
  limits as the search domain and collisions as hard constraints, with a memetic local refinement.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from push_planner.kinematics import Array, KinematicsError, RevoluteChain, pose_error

CollisionFree = Callable[[Array], NDArray[np.bool_]]


def damped_least_squares(jacobian: ArrayLike, velocity: ArrayLike, damping: float = 0.01) -> Array:
    """theta_dot = sum_i sigma_i / (sigma_i^2 + lambda^2) v_i u_i^T V (Eqs. 4.47-4.53), vectorised.

    jacobian (..., m, n), velocity (..., m) -> (..., n). With damping > 0 every gain
    sigma/(sigma^2 + lambda^2) is at most 1/(2 lambda), so the result stays bounded at singularities.
    """
    if damping < 0 or not np.isfinite(damping):
        raise ValueError(f"damping must be a finite number >= 0, got {damping}")
    j = np.asarray(jacobian, dtype=float)
    v = np.asarray(velocity, dtype=float)
    u, s, vt = np.linalg.svd(j, full_matrices=False)  # J = U D V^T (Eq. 4.49)
    denom = s**2 + damping**2
    gain = np.divide(s, denom, out=np.zeros_like(s), where=denom > 0)  # Eq. 4.52
    ut_v = (np.swapaxes(u, -1, -2) @ v[..., None])[..., 0]
    return (np.swapaxes(vt, -1, -2) @ (gain * ut_v)[..., None])[..., 0]


def _rotation_error(current: Array, goal: Array) -> Array:
    """Rotation vector of goal R* R^T (world frame), vectorised; log map written out for speed."""
    rel = goal @ np.swapaxes(current, -1, -2)
    s = 0.5 * np.stack(
        [rel[..., 2, 1] - rel[..., 1, 2], rel[..., 0, 2] - rel[..., 2, 0], rel[..., 1, 0] - rel[..., 0, 1]], -1
    )
    sin = np.sqrt(np.einsum("...i,...i->...", s, s))
    cos = 0.5 * (rel[..., 0, 0] + rel[..., 1, 1] + rel[..., 2, 2] - 1.0)
    angle = np.arctan2(sin, cos)
    scale = np.where(sin > 1e-12, angle / np.maximum(sin, 1e-12), 1.0)
    out = s * scale[..., None]
    # Near pi the skew part vanishes: take the axis from the symmetric part.
    near_pi = (sin < 1e-6) & (cos < 0)
    if np.any(near_pi):
        # At angle pi, R + I = 2 a a^T: its largest column is along the axis a.
        plus = rel[near_pi] + np.eye(3)
        col = np.argmax(np.linalg.norm(plus, axis=-2), axis=-1)
        axis = np.take_along_axis(plus, col[:, None, None], axis=-1)[..., 0]
        axis /= np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
        out[near_pi] = axis * np.pi
    return out


@dataclass
class IKResult:
    """Outcome of one IK query: the best configuration found and how far its pose is from the goal."""

    q: Array
    pose: Array
    position_error: float
    orientation_error: float
    success: bool
    cost: float
    evaluations: int
    elapsed_s: float
    message: str


def _check_goal(goal: ArrayLike) -> Array:
    g = np.asarray(goal, dtype=float)
    if g.shape != (4, 4):
        raise ValueError(f"goal must be a 4x4 pose, got shape {g.shape}")
    if not np.all(np.isfinite(g)):
        raise ValueError("goal pose contains NaN or infinite values")
    r = g[:3, :3]
    if np.abs(r.T @ r - np.eye(3)).max() > 1e-6 or np.linalg.det(r) < 0:
        raise ValueError("goal rotation is not a proper rotation matrix")
    return g


class DLSNewtonIK:
    """Plain damped-least-squares Newton IK from one seed (baseline; Sec. 4.2.3.1, Eq. 4.29 with Eq. 4.53).

    theta <- clip(theta + DLS(J, e)) where e = (p* - p, s * log(R* R^T)); stops at tolerance or after
    max_iterations.
    """

    def __init__(
        self,
        chain: RevoluteChain,
        damping: float = 0.01,
        max_iterations: int = 100,
        position_tolerance: float = 1e-5,
        orientation_tolerance: float = 1e-4,
        orientation_scale: float = 0.1,
    ) -> None:
        self.chain = chain
        self.damping = damping
        self.max_iterations = max_iterations
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self.orientation_scale = orientation_scale

    def solve(self, goal: ArrayLike, seed: ArrayLike) -> IKResult:
        t0 = time.perf_counter()
        g = _check_goal(goal)
        q = np.clip(np.asarray(seed, dtype=float), self.chain.lower, self.chain.upper)
        w = np.array([1.0, 1.0, 1.0, self.orientation_scale, self.orientation_scale, self.orientation_scale])
        evaluations = 0
        for _ in range(self.max_iterations):
            st = self.chain.state(q)
            evaluations += 1
            ep = g[:3, 3] - st.tool[:3, 3]
            er = _rotation_error(st.tool[:3, :3], g[:3, :3])
            if np.linalg.norm(ep) <= self.position_tolerance and np.linalg.norm(er) <= self.orientation_tolerance:
                break
            jac = self.chain.manipulator_jacobian(q, st) * w[:, None]
            q = np.clip(
                q + damped_least_squares(jac, np.concatenate([ep, er]) * w, self.damping),
                self.chain.lower,
                self.chain.upper,
            )
        pose = self.chain.forward_kinematics(q)
        dp, dr = pose_error(pose, g)
        ok = bool(dp <= self.position_tolerance and dr <= self.orientation_tolerance)
        return IKResult(q, pose, float(dp), float(dr), ok, float(dp**2), evaluations, time.perf_counter() - t0, "")


class DifferentialEvolutionIK:
    """Golem inverse kinematics solver (thesis Sec. 4.2.3.4, Appendix C.1), memetic variant.

    Objective (Eq. 4.36) f = w_pos f_pos + w_rot f_rot + w_home f_home + w_cur f_cur with
    f_pos = |p* - p|^2 (4.32), f_rot = (1 - |q* . q|)^2 (4.33; |q* . q| = cos(angle/2) computed from
    the rotation matrices), f_home = |theta_home - theta|^2 (4.34), f_cur = |p_cur - p|^2 (4.35).
    The search domain is the joint-limit box (C.2); a candidate that collides (hard constraint,
    `collision_free`) is never accepted.

    Differential evolution: trial x_r1 + F (x_r2 - x_r3) (C.5), exponential crossover (C.6) with
    probability `crossover` (Golem IK: 0.05), steady-state replacement: each child is compared with a
    randomly chosen default vector and replaces it at once if better and collision free. Deviation
    for speed: children are generated and evaluated in vectorised batches of `batch_size` from the
    current population (batch-asynchronous rather than one child at a time). Stop when the pose is
    within tolerance, after `max_rounds` (the
    deterministic work budget), or at the wall-clock safety cap `time_limit_s`. Golem also stops when
    the variance of distances between 100 random member pairs falls below 1e-5; here that only marks
    the population as converged (`variance_threshold`) and the rounds go on with fresh restarts.

    Memetic local refinement (not in the thesis; as memetic/TRAC-IK-style solvers do): each round,
    members are refined (round 0: the seeds and the best, `refine_members` in all; later rounds:
    a quarter of `restart_members` best members and the rest fresh uniform random restarts written
    over the worst members) with a vectorised Levenberg-Marquardt (damped
    least squares, Eq. 4.47) on the residual (p* - p, s log(R* R^T)), s = `orientation_scale` (m/rad),
    and written back into the population (Lamarckian). Final selection: among candidates within the
    tolerances the lowest f; otherwise the lowest f. For a 5-DOF arm an unreachable goal returns the
    best reachable pose, with its position and orientation errors reported.

    Workspace control mode (Sec. 4.3.3.1): pass `local_sigma` to `solve` to sample the initial
    population from a Gaussian around the seed instead of uniformly over the limits.
    """

    def __init__(
        self,
        chain: RevoluteChain,
        population_size: int = 32,
        differential_weight: float = 0.5,
        crossover: float = 0.05,
        batch_size: int | None = None,
        generations_per_round: int = 4,
        max_rounds: int = 40,
        refine_members: int = 6,
        restart_members: int = 8,
        refine_iterations: int = 20,
        w_pos: float = 0.95,
        w_rot: float = 0.05,
        w_home: float = 1e-6,
        w_cur: float = 1e-6,
        home: ArrayLike | None = None,
        orientation_scale: float = 0.1,
        position_tolerance: float = 1e-5,
        orientation_tolerance: float = 1e-4,
        variance_threshold: float = 1e-5,
        time_limit_s: float = 0.5,
        collision_free: CollisionFree | None = None,
        seed: int = 0,
    ) -> None:
        if population_size < 4:
            raise ValueError("population_size must be >= 4 (DE needs r1, r2, r3 and a default vector)")
        if not 0.0 <= crossover < 1.0:
            raise ValueError(f"crossover probability must be in [0, 1), got {crossover}")
        self.chain = chain
        self.population_size = population_size
        self.differential_weight = differential_weight
        self.crossover = crossover
        self.batch_size = population_size if batch_size is None else batch_size
        self.generations_per_round = generations_per_round
        self.max_rounds = max_rounds
        self.refine_members = refine_members
        self.restart_members = restart_members
        self.refine_iterations = refine_iterations
        self.w_pos, self.w_rot, self.w_home, self.w_cur = w_pos, w_rot, w_home, w_cur
        self.home = np.zeros(chain.dof) if home is None else np.asarray(home, dtype=float)
        self.orientation_scale = orientation_scale
        self.position_tolerance = position_tolerance
        self.orientation_tolerance = orientation_tolerance
        self.variance_threshold = variance_threshold
        self.time_limit_s = time_limit_s
        self.collision_free = collision_free
        self.seed = seed
        self._w = np.array([1.0, 1.0, 1.0, orientation_scale, orientation_scale, orientation_scale])
        # Refinement stops below this fraction of the tolerances (the final check is exact).
        self.refine_tolerance_factor = 0.6

    # -- objectives -------------------------------------------------------------------------------
    def _objective(self, q: Array, tool: Array, goal: Array, p_cur: Array | None) -> tuple[Array, Array, Array]:
        """Eq. 4.36 for a batch; also returns the position and orientation errors."""
        dp = tool[..., :3, 3] - goal[:3, 3]
        f_pos = np.einsum("...i,...i->...", dp, dp)  # Eq. 4.32
        trace = np.einsum("ij,...ij->...", goal[:3, :3], tool[..., :3, :3])  # tr(R*^T R)
        half_cos = 0.5 * np.sqrt(np.clip(1.0 + trace, 0.0, None))  # |q* . q| = cos(angle / 2)
        f_rot = (1.0 - half_cos) ** 2  # Eq. 4.33
        dh = q - self.home
        f = self.w_pos * f_pos + self.w_rot * f_rot + self.w_home * np.einsum("...i,...i->...", dh, dh)  # 4.34
        if p_cur is not None and self.w_cur:
            dc = tool[..., :3, 3] - p_cur
            f = f + self.w_cur * np.einsum("...i,...i->...", dc, dc)  # Eq. 4.35
        angle = 2.0 * np.arccos(np.clip(half_cos, 0.0, 1.0))
        return f, np.sqrt(f_pos), angle

    def _evaluate(
        self, q: Array, goal: Array, p_cur: Array | None, collision_free: CollisionFree | None = None
    ) -> tuple[Array, Array, Array, Array]:
        tool = self.chain.forward_kinematics(q)
        f, ep, er = self._objective(q, tool, goal, p_cur)
        check = self.collision_free if collision_free is None else collision_free
        if check is not None:
            free = np.asarray(check(q), dtype=bool)
            f = np.where(free, f, np.inf)
        return f, ep, er, tool

    # -- local refinement -------------------------------------------------------------------------
    def _refine(self, q: Array, goal: Array) -> tuple[Array, Array, Array, Array]:
        """Vectorised Levenberg-Marquardt on the weighted pose residual; returns (q, ep, er, tool poses).

        Each step solves the damped normal equations (J^T J + lambda^2 I) dq = J^T e (Eq. 4.47, the
        same step as Eq. 4.53, cheaper than an SVD for 5 joints); lambda adapts per member.
        """
        lower, upper, w = self.chain.lower, self.chain.upper, self._w
        lam = np.full(len(q), 1e-4)
        eye = np.eye(q.shape[1])
        gp, gr = goal[:3, 3], goal[:3, :3]
        st = self.chain.state(q)
        res = np.concatenate([gp - st.tool[:, :3, 3], _rotation_error(st.tool[:, :3, :3], gr)], -1)
        rw = res * w
        err = (rw * rw).sum(-1)
        jac = self.chain.manipulator_jacobian(q, st) * w[:, None]
        tool = st.tool
        tol_p2 = (self.refine_tolerance_factor * self.position_tolerance) ** 2
        tol_r2 = (self.refine_tolerance_factor * self.orientation_tolerance) ** 2
        for _ in range(self.refine_iterations):
            sq = res * res
            if ((sq[:, :3].sum(-1) <= tol_p2) & (sq[:, 3:].sum(-1) <= tol_r2)).any():
                break
            jt = np.swapaxes(jac, -1, -2)
            normal = jt @ jac + (lam**2)[:, None, None] * eye
            step = np.linalg.solve(normal, jt @ rw[:, :, None])[..., 0]
            q_new = np.clip(q + step, lower, upper)
            st_new = self.chain.state(q_new)
            res_new = np.concatenate([gp - st_new.tool[:, :3, 3], _rotation_error(st_new.tool[:, :3, :3], gr)], -1)
            rw_new = res_new * w
            err_new = (rw_new * rw_new).sum(-1)
            better = err_new < err
            lam = np.where(better, np.maximum(lam * 0.3, 1e-7), np.minimum(lam * 5.0, 1.0))
            if better.all():
                q, res, rw, err, tool = q_new, res_new, rw_new, err_new, st_new.tool
                jac = self.chain.manipulator_jacobian(q_new, st_new) * w[:, None]
            elif better.any():
                b1 = better[:, None]
                tool = np.where(better[:, None, None], st_new.tool, tool)
                q = np.where(b1, q_new, q)
                res = np.where(b1, res_new, res)
                rw = np.where(b1, rw_new, rw)
                err = np.where(better, err_new, err)
                jac_new = self.chain.manipulator_jacobian(q_new, st_new) * w[:, None]
                jac = np.where(better[:, None, None], jac_new, jac)
        return q, np.sqrt((res[:, :3] ** 2).sum(-1)), np.sqrt((res[:, 3:] ** 2).sum(-1)), tool

    # -- differential evolution -------------------------------------------------------------------
    def _de_batch(self, pop: Array, rng: np.random.Generator) -> tuple[Array, Array]:
        """Children (C.5, C.6) and the indices of the default vectors they compete with."""
        p, n = pop.shape
        b = self.batch_size
        target = rng.integers(0, p, b)
        r = rng.integers(0, p - 1, (b, 3))
        r = r + (r >= target[:, None])  # all differ from the default vector
        # Make r2, r3 differ from r1 (rare clashes are re-drawn once; leftovers only weaken a step).
        clash = (r[:, 1] == r[:, 0]) | (r[:, 2] == r[:, 0]) | (r[:, 2] == r[:, 1])
        if np.any(clash):
            r[clash] = rng.integers(0, p, (int(clash.sum()), 3))
        trial = pop[r[:, 0]] + self.differential_weight * (pop[r[:, 1]] - pop[r[:, 2]])  # Eq. C.5
        start = rng.integers(0, n, b)
        if self.crossover > 0:
            u = rng.random(b)
            extra = np.floor(np.log(np.maximum(u, 1e-300)) / np.log(self.crossover)).astype(int)
        else:
            extra = np.zeros(b, dtype=int)
        length = 1 + np.minimum(extra, n - 1)  # Pr(k > s) = r^s (Appendix C.1 pseudo code)
        mask = ((np.arange(n)[None, :] - start[:, None]) % n) < length[:, None]
        child = np.where(mask, trial, pop[target])  # Eq. C.6
        # Keep children inside the domain (C.2): reflect, then clip.
        lo, hi = self.chain.lower, self.chain.upper
        child = np.where(child < lo, 2 * lo - child, child)
        child = np.where(child > hi, 2 * hi - child, child)
        return np.clip(child, lo, hi), target

    def solve(
        self,
        goal: ArrayLike,
        seed_q: ArrayLike | None = None,
        current_q: ArrayLike | None = None,
        local_sigma: float | None = None,
        rng_seed: int | None = None,
        collision_free: CollisionFree | None = None,
    ) -> IKResult:
        """Find joint angles whose tool pose is closest to `goal` (4x4, world frame).

        seed_q: a configuration put into the initial population (e.g. a nominal seed or the
        extrapolated previous configuration); current_q: the current configuration (f_cur);
        local_sigma: sample the initial population from N(seed_q, local_sigma^2) (workspace mode);
        collision_free: hard constraint for this query (default: the solver's `collision_free`).
        """
        t0 = time.perf_counter()
        g = _check_goal(goal)
        chain = self.chain
        n = chain.dof
        rng = np.random.default_rng(self.seed if rng_seed is None else rng_seed)
        seeds = []
        for name, s in (("seed_q", seed_q), ("current_q", current_q)):
            if s is not None:
                arr = np.asarray(s, dtype=float)
                if arr.shape != (n,) or not np.all(np.isfinite(arr)):
                    raise ValueError(f"{name} must be {n} finite joint values")
                seeds.append(np.clip(arr, chain.lower, chain.upper))
        p_cur = chain.forward_kinematics(seeds[-1])[:3, 3] if current_q is not None else None
        count = self.population_size - len(seeds)
        if local_sigma is not None and seeds:
            rand = seeds[0] + rng.normal(0.0, local_sigma, (count, n))
            rand = np.clip(rand, chain.lower, chain.upper)
        else:
            rand = rng.uniform(chain.lower, chain.upper, (count, n))
        pop = np.vstack([*(s[None] for s in seeds), rand])
        cost, _, _, _ = self._evaluate(pop, g, p_cur, collision_free)
        evaluations = len(pop)
        best_ok: tuple[float, Array, Array] | None = None
        message = "time limit"
        n_seeds = len(seeds)
        for round_index in range(self.max_rounds):
            # Memetic step: refine the best members (the seeds first in round 0).
            order = np.argsort(cost)
            if round_index == 0:
                order = order[order >= n_seeds]  # the seeds come first
                idx = np.concatenate([np.arange(n_seeds), order])[: self.refine_members]
                start = pop[idx]
            else:
                # Half the best members, half fresh uniform restarts written over the worst members
                # (keeps the population from collapsing into a basin whose solution lies outside the limits).
                n_best = max(1, self.restart_members // 4)
                n_fresh = self.restart_members - n_best
                idx = np.concatenate([order[:n_best], order[::-1][:n_fresh]])
                start = pop[idx].copy()
                start[n_best:] = rng.uniform(chain.lower, chain.upper, (n_fresh, n))
                cost[idx[n_best:]] = np.inf
            q_ref, ep_ref, er_ref, tool_ref = self._refine(start, g)
            evaluations += len(idx) * self.refine_iterations
            f_ref = self._objective(q_ref, tool_ref, g, p_cur)[0]
            check = self.collision_free if collision_free is None else collision_free
            if check is not None:
                f_ref = np.where(np.asarray(check(q_ref), dtype=bool), f_ref, np.inf)
            improved = f_ref < cost[idx]
            pop[idx[improved]] = q_ref[improved]
            cost[idx[improved]] = f_ref[improved]
            ok = (ep_ref <= self.position_tolerance) & (er_ref <= self.orientation_tolerance) & np.isfinite(f_ref)
            if np.any(ok):
                k = int(np.argmin(np.where(ok, f_ref, np.inf)))
                best_ok = (float(f_ref[k]), q_ref[k].copy(), tool_ref[k])
                message = f"converged in round {round_index}"
                break
            if time.perf_counter() - t0 > self.time_limit_s:
                break
            for _ in range(self.generations_per_round):
                child, target = self._de_batch(pop, rng)
                f_child, _, _, _ = self._evaluate(child, g, p_cur, collision_free)
                evaluations += len(child)
                better = f_child < cost[target]
                if np.any(better):
                    sel = np.flatnonzero(better)
                    sel = sel[np.argsort(-f_child[sel])]  # duplicates: the best child is written last
                    pop[target[sel]] = child[sel]
                    cost[target[sel]] = f_child[sel]
            pairs = rng.integers(0, len(pop), (100, 2))
            if np.var(np.linalg.norm(pop[pairs[:, 0]] - pop[pairs[:, 1]], axis=-1)) < self.variance_threshold:
                message = "population converged"
                # one more refinement of the best member happens only if rounds remain
                if round_index + 1 >= self.max_rounds:
                    break
            if time.perf_counter() - t0 > self.time_limit_s:
                break
        else:
            message = "round limit"
        if best_ok is not None:
            f_best, q_best, pose = best_ok
        else:
            k = int(np.argmin(cost))
            q_best, f_best = pop[k].copy(), float(cost[k])
            pose = chain.forward_kinematics(q_best)
        dp, dr = pose_error(pose, g)
        success = bool(dp <= self.position_tolerance and dr <= self.orientation_tolerance and np.isfinite(f_best))
        if not np.isfinite(f_best):
            message = "no collision-free configuration found"
        elif not success:
            message = f"goal not reached ({message}): best reachable pose {dp:.4g} m, {dr:.4g} rad away"
        return IKResult(
            q_best, pose, float(dp), float(dr), success, f_best, evaluations, time.perf_counter() - t0, message
        )


__all__ = [
    "DLSNewtonIK",
    "DifferentialEvolutionIK",
    "IKResult",
    "KinematicsError",
    "damped_least_squares",
]
