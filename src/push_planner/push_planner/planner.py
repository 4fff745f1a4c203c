"""Golem trajectory planner (thesis Sec. 4.4.4): sampling, A*, local re-planning, annealing, profiling.

1. Path planning (4.4.4.1): graph vertices from uniform joint sampling plus Gaussians around the
   generators (start, goal); A* (Appendix D) with isExpandable = joint distance below d_max and the
   cost of Eqs. 4.71-4.73. Deviation for speed: collisions of edges are checked lazily, when a node
   is taken from the open list (lazy A*), in vectorised batches; a direct start-goal connection is
   tried first.
2. Local re-planning (4.4.4.2): new vertices from Gaussians around the waypoints of the current
   path, A* again, `local_replans` times with d_max shrinking by `d_max_shrink` each time.
3. Path optimisation (4.4.4.3): simulated annealing of the waypoints with the moves of Eqs.
   4.75-4.76, energy 4.77-4.78 and a logarithmic schedule (C.8); a move is rejected if its path
   segments collide or exceed `max_segment` in f_dist. Deviations: a greedy line-of-sight shortcut
   of the waypoints first (shorter paths, fewer waypoints to anneal), and the interior waypoints
   are annealed in two vectorised half-sweeps (odd, then even indices; waypoints of one parity do
   not share segments, so their moves are independent).
4. Path profiling (4.4.4.4): the path is densified and timed with a minimum-jerk velocity profile
   (Eq. 4.74) over the normalised f_dist path distance; velocities from cubic fits (trajectory.py).

Golem defaults (facts.md) are 5000 vertices, 100 around each generator (+-0.314 rad), a local graph
of 250 and 500 annealing iterations per waypoint; they are scaled down here (`PlannerConfig`) to
plan in about a tenth of a second in Python.
"""

from __future__ import annotations

import heapq
import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from push_planner.collision import ArmCollisionModel
from push_planner.kinematics import Array, RevoluteChain
from push_planner.trajectory import JointTrajectoryArrays, densify, profile_path, profile_times


class PlanningError(ValueError):
    """A planning request is malformed or cannot be served; the message says why."""


@dataclass
class PlannerConfig:
    uniform_samples: int = 250  # Golem: 5000
    generator_samples: int = 40  # per generator; Golem: 100
    generator_sigma: float = 0.314  # rad
    d_max: float = 1.2  # rad, isExpandable threshold
    local_replans: int = 2
    local_samples: int = 60  # per re-plan; Golem: 250
    local_sigma: float = 0.15
    d_max_shrink: float = 0.6
    w_dist: float = 1.0
    w_goal: float = 1.0
    w_home: float = 0.0
    w_joint: float = 1.0
    w_pos: float = 1.0
    w_rot: float = 0.05
    home: list[float] = field(default_factory=lambda: [0.0, -1.57, 1.57, 1.0, 0.0])
    shortcut: bool = True  # line-of-sight shortcut before annealing (not in the thesis)
    anneal_sweeps: int = 8  # Golem: 500 iterations per waypoint
    anneal_t0: float = 0.1
    anneal_t1: float = 0.01
    anneal_c0: float = 0.01
    anneal_c: float = 0.3
    w_vel: float = 0.01
    max_segment: float = 0.5  # f_dist limit of an annealed segment
    anneal_max_step: float = 0.3  # rad, waypoint spacing before annealing
    profile_max_step: float = 0.04  # rad, waypoint spacing of the profiled trajectory
    max_joint_speed: float = 0.6  # rad/s, for choosing a duration
    min_duration: float = 1.0
    time_limit_s: float = 5.0
    seed: int = 0


@dataclass
class PlanResult:
    success: bool
    message: str
    path: Array  # waypoints after optimisation (K, n)
    trajectory: JointTrajectoryArrays | None
    stats: dict[str, float]


class PathPlanner:
    """Single-query Golem-style planner for a chain and its collision model."""

    def __init__(self, chain: RevoluteChain, collision: ArmCollisionModel, config: PlannerConfig | None = None) -> None:
        self.chain = chain
        self.collision = collision
        self.config = config or PlannerConfig()
        self._skin = collision.skin
        self._step = 2.0 * collision.skin

    def _edges_free(self, a: Array, b: Array) -> Array:
        return self.collision.edges_free(a, b, self._step, self._skin)

    def _segment_free(self, a: Array, b: Array) -> bool:
        """One local path by the binary method (Sec. 4.4.2.5): stops at the first collision found."""
        return self.collision.segment_free(a, b, "binary", self._step, self._skin, block=32)

    # -- cost terms (Eqs. 4.71-4.73) -------------------------------------------------------------
    def _poses(self, q: Array) -> tuple[Array, Array]:
        tool = self.chain.forward_kinematics(q)
        return tool[..., :3, 3], tool[..., :3, :3]

    def f_dist(self, qa: Array, qb: Array, pa=None, ra=None, pb=None, rb=None) -> Array:
        """Eq. 4.73: w_joint |qb - qa|^2 + w_pos f_pos + w_rot f_rot of the tool poses."""
        c = self.config
        if pa is None:
            pa, ra = self._poses(qa)
        if pb is None:
            pb, rb = self._poses(qb)
        dq = qb - qa
        dp = pb - pa
        trace = np.einsum("...ij,...ij->...", ra, rb)
        half_cos = 0.5 * np.sqrt(np.clip(1.0 + trace, 0.0, None))
        return (
            c.w_joint * np.einsum("...i,...i->...", dq, dq)
            + c.w_pos * np.einsum("...i,...i->...", dp, dp)
            + c.w_rot * (1.0 - half_cos) ** 2
        )

    def _heuristic(self, q: Array, goal: Array) -> Array:
        """w_goal f_goal + w_home f_home (Eqs. 4.71-4.72)."""
        c = self.config
        dg = goal - q
        dh = np.asarray(c.home) - q
        return c.w_goal * np.einsum("...i,...i->...", dg, dg) + c.w_home * np.einsum("...i,...i->...", dh, dh)

    # -- validation --------------------------------------------------------------------------------
    def check_configuration(self, q: ArrayLike, what: str) -> Array:
        arr = np.asarray(q, dtype=float)
        if arr.shape != (self.chain.dof,):
            raise PlanningError(f"{what} must have {self.chain.dof} joint values, got {arr.size}")
        if not np.all(np.isfinite(arr)):
            raise PlanningError(f"{what} contains NaN or infinite values")
        if not self.chain.within_limits(arr, 1e-6):
            bad = [
                f"{self.chain.joint_names[i]}={arr[i]:.4f} not in "
                f"[{self.chain.lower[i]:.4f}, {self.chain.upper[i]:.4f}]"
                for i in range(self.chain.dof)
                if not self.chain.lower[i] - 1e-6 <= arr[i] <= self.chain.upper[i] + 1e-6
            ]
            raise PlanningError(f"{what} outside the joint limits: {', '.join(bad)}")
        arr = np.clip(arr, self.chain.lower, self.chain.upper)
        clearance = float(self.collision.clearance(arr))
        if clearance <= 0.0:
            raise PlanningError(f"{what} is in collision (clearance {clearance * 1000:.1f} mm)")
        return arr

    # -- A* (Appendix D) ---------------------------------------------------------------------------
    def _astar(self, vertices: Array, start: int, goal: int, d_max: float, deadline: float) -> list[int] | None:
        """Lazy A* over the vertices; edges exist between vertices closer than d_max (isExpandable)."""
        pos, rot = self._poses(vertices)
        h = self._heuristic(vertices, vertices[goal])
        n = len(vertices)
        g = np.full(n, np.inf)
        parent = np.full(n, -1)
        closed = np.zeros(n, dtype=bool)
        bad: set[tuple[int, int]] = set()
        g[start] = 0.0
        heap: list[tuple[float, float, int, int]] = [(h[start], 0.0, start, start)]
        w_dist = self.config.w_dist
        while heap:
            if time.perf_counter() > deadline:
                return None
            _, g_entry, node, via = heapq.heappop(heap)
            if closed[node]:
                continue
            if node != start:
                if (via, node) in bad:
                    continue
                # Lazy collision check of the edge via -> node ("collides(n, j)").
                if not self._segment_free(vertices[via], vertices[node]):
                    bad.add((via, node))
                    continue
            closed[node] = True
            g[node] = g_entry
            parent[node] = via
            if node == goal:
                path = [goal]
                while path[-1] != start:
                    path.append(int(parent[path[-1]]))
                return path[::-1]
            # Expand: every open vertex within d_max (isExpandable), cost getCost (Eq. 4.71).
            dist = np.linalg.norm(vertices - vertices[node], axis=1)
            cand = np.flatnonzero((dist < d_max) & ~closed)
            if cand.size == 0:
                continue
            step = w_dist * self.f_dist(vertices[node], vertices[cand], pos[node], rot[node], pos[cand], rot[cand])
            cost = g_entry + step
            for j, c_j in zip(cand.tolist(), cost.tolist()):
                if (node, j) in bad:
                    continue
                heapq.heappush(heap, (c_j + h[j], c_j, j, node))
        return None

    def _sample_free(self, count: int, centers: Array, sigma: float, rng: np.random.Generator, uniform: int) -> Array:
        lo, hi = self.chain.lower, self.chain.upper
        parts = [rng.uniform(lo, hi, (uniform, self.chain.dof))] if uniform else []
        if count and len(centers):
            idx = rng.integers(0, len(centers), count)
            parts.append(np.clip(centers[idx] + rng.normal(0.0, sigma, (count, self.chain.dof)), lo, hi))
        if not parts:
            return np.zeros((0, self.chain.dof))
        samples = np.vstack(parts)
        return samples[self.collision.is_free(samples, self._skin)]

    def _shortcut(self, path: Array) -> Array:
        """Greedy line-of-sight shortcut: from each kept waypoint jump to the farthest visible one."""
        keep = [0]
        i = 0
        while i < len(path) - 1:
            j = i + 1
            for cand in range(len(path) - 1, i + 1, -1):  # farthest first, binary checks stop early
                if self._segment_free(path[i], path[cand]):
                    j = cand
                    break
            keep.append(j)
            i = j
        return path[keep]

    # -- simulated annealing (Eqs. 4.75-4.78) ------------------------------------------------------
    def _anneal(self, path: Array, rng: np.random.Generator, deadline: float) -> tuple[Array, int]:
        c = self.config
        p = densify(path, c.anneal_max_step)
        k_points = len(p)
        if k_points < 3 or c.anneal_sweeps <= 0:
            return p, 0
        accepted = 0
        lo, hi = self.chain.lower, self.chain.upper
        k0 = 2.0
        for sweep in range(c.anneal_sweeps):
            if time.perf_counter() > deadline:
                break
            temperature = c.anneal_t0 * np.log(k0) / np.log(k0 + sweep)  # Eq. C.8
            temperature = max(temperature, c.anneal_t1)
            # Time deltas Delta t_i of Eq. 4.78 from the velocity profile at the current path positions.
            seg = np.sqrt(self.f_dist(p[:-1], p[1:]))
            s = np.concatenate([[0.0], np.cumsum(seg)]) / max(seg.sum(), 1e-12)
            t = profile_times(s, 1.0)
            for parity in (1, 2):
                idx = np.arange(parity, k_points - 1, 2)
                if idx.size == 0:
                    continue
                # Eq. 4.76: r_ij = c0 + sum_{k=i-l}^{i+l} c |theta_{k-1,j} - theta_{k+1,j}| (l = 1).
                r = np.full((idx.size, p.shape[1]), c.anneal_c0)
                for off in (-1, 0, 1):
                    kk = np.clip(idx + off, 1, k_points - 2)
                    r += c.anneal_c * np.abs(p[kk - 1] - p[kk + 1])
                proposal = p[idx] + r * rng.uniform(-temperature, temperature, r.shape)  # Eq. 4.75
                proposal = np.clip(proposal, lo, hi)
                dt = np.maximum(t[idx + 1] - t[idx - 1], 1e-3)

                def energy(q: Array, idx: Array = idx, dt: Array = dt) -> tuple[Array, Array, Array]:
                    a = self.f_dist(q, p[idx - 1])
                    b = self.f_dist(q, p[idx + 1])
                    e = a + b + c.w_vel * self.f_dist(p[idx + 1], p[idx - 1]) / dt  # Eq. 4.78
                    return e, a, b

                e_old, _, _ = energy(p[idx])
                e_new, a_new, b_new = energy(proposal)
                delta = e_new - e_old  # Eq. 4.77
                accept = (delta < 0) | (rng.random(idx.size) < np.exp(-np.maximum(delta, 0.0) / temperature))
                accept &= (a_new <= c.max_segment) & (b_new <= c.max_segment)
                if not accept.any():
                    continue
                cand = idx[accept]
                q_new = proposal[accept]
                free = self._edges_free(np.vstack([p[cand - 1], q_new]), np.vstack([q_new, p[cand + 1]])).reshape(2, -1)
                ok = free[0] & free[1]
                p[cand[ok]] = q_new[ok]
                accepted += int(ok.sum())
        return p, accepted

    # -- the whole query -----------------------------------------------------------------------------
    def plan(self, start: ArrayLike, goal: ArrayLike, duration: float = 0.0, seed: int | None = None) -> PlanResult:
        """Plan a collision-free profiled joint trajectory from start to goal (joint vectors)."""
        t0 = time.perf_counter()
        c = self.config
        empty = np.zeros((0, self.chain.dof))
        try:
            qs = self.check_configuration(start, "start configuration")
            qg = self.check_configuration(goal, "goal configuration")
            if not np.isfinite(duration):
                raise PlanningError(f"duration must be finite, got {duration}")
        except PlanningError as exc:
            return PlanResult(False, str(exc), empty, None, {})
        rng = np.random.default_rng(c.seed if seed is None else seed)
        deadline = t0 + c.time_limit_s  # wall-clock safety cap; the sample counts bound the work
        stats: dict[str, float] = {}
        # A start or goal inside the skin (e.g. the finger just above the table) lowers the skin of
        # this query to 90 % of their clearance; the check step shrinks with it.
        clearance = float(min(self.collision.clearance(qs), self.collision.clearance(qg)))
        self._skin = min(self.collision.skin, 0.9 * clearance)
        self._step = 2.0 * self._skin
        stats["skin_m"] = self._skin
        direct = bool(self._edges_free(qs[None], qg[None])[0])
        if direct:
            path = np.vstack([qs, qg])
            stats["direct"] = 1.0
        else:
            stats["direct"] = 0.0
            gens = np.vstack([qs, qg])
            samples = self._sample_free(2 * c.generator_samples, gens, c.generator_sigma, rng, c.uniform_samples)
            vertices = np.vstack([qs, qg, samples])
            idx = self._astar(vertices, 0, 1, c.d_max, deadline)
            stats["vertices"] = float(len(vertices))
            if idx is None:
                # Retry once with a larger graph and a longer reach.
                more = self._sample_free(4 * c.generator_samples, gens, c.generator_sigma, rng, 3 * c.uniform_samples)
                vertices = np.vstack([vertices, more])
                idx = self._astar(vertices, 0, 1, 1.5 * c.d_max, deadline)
                stats["vertices"] = float(len(vertices))
            if idx is None:
                msg = "time limit" if time.perf_counter() > deadline else "no collision-free path in the graph"
                return PlanResult(False, f"path planning failed: {msg}", empty, None, stats)
            path = vertices[idx]
            # Local re-planning with shrinking d_max (Sec. 4.4.4.2).
            d_max = c.d_max
            for _ in range(c.local_replans):
                if time.perf_counter() > deadline:
                    break
                d_max *= c.d_max_shrink
                dense = densify(path, max(d_max / 2.0, 0.05))
                local = self._sample_free(c.local_samples, dense, c.local_sigma, rng, 0)
                verts = np.vstack([qs, qg, dense[1:-1], local])
                loc = self._astar(verts, 0, 1, d_max, deadline)
                if loc is not None:
                    path = verts[loc]
            if c.shortcut:
                path = self._shortcut(path)
            path, accepted = self._anneal(path, rng, deadline)
            stats["annealed_moves"] = float(accepted)
        # Drop waypoints that the straight line skips anyway is not done: keep the checked segments.
        if not self.collision.path_free(path, self._step, self._skin):
            return PlanResult(False, "internal error: optimised path collides", empty, None, stats)
        dense = densify(path, c.profile_max_step)
        seg = np.sqrt(self.f_dist(dense[:-1], dense[1:]))
        if duration <= 0:
            span = np.abs(np.diff(dense, axis=0)).sum(axis=0).max()
            duration = max(c.min_duration, 1.875 * span / c.max_joint_speed)  # peak speed of min-jerk = 1.875 x mean
        trajectory = profile_path(dense, duration, seg)
        stats["plan_ms"] = (time.perf_counter() - t0) * 1000.0
        stats["waypoints"] = float(len(path))
        return PlanResult(True, "ok", path, trajectory, stats)


def path_length(path: Array) -> float:
    """Joint-space length of a waypoint path."""
    p = np.asarray(path, dtype=float)
    return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum()) if len(p) > 1 else 0.0
