"""Collision model of the arm as convex primitives (thesis Sec. 4.4.2.5), checked in batches.

The arm is a set of capsules (segment + radius; a sphere is a capsule of zero length) attached to
the chain's links; obstacles are oriented boxes and the table is the half-space below z = table
height. Clearances:
- capsule vs table plane: exact;
- capsule vs capsule (self collision of non-adjacent links): exact segment-segment distance;
- capsule vs box: the box's signed distance at points sampled along the segment every
  `sample_spacing` m, minus half the spacing (the distance is 1-Lipschitz along the segment, so the
  result never over-estimates the clearance; conservative by at most spacing/2).
A configuration is free when every clearance exceeds `skin` (Golem: 0.01 m) and the joints are
within their limits. Local paths (straight joint-space segments) are checked incrementally or by
bisection ("binary", breadth-first), with a step such that no point of the arm moves more than
2 * skin between checked configurations (a bound from the links' reach, so a path whose samples
all clear the skin is collision free in between).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from push_planner.kinematics import Array, RevoluteChain
from pushcell_common import katana

Bool = NDArray[np.bool_]


@dataclass(frozen=True)
class Box:
    """An oriented box obstacle: centre (3,), half extents (3,), rotation (3, 3) box -> world."""

    center: Array
    half_extents: Array
    rotation: Array = None  # type: ignore[assignment]
    name: str = "box"

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float)
        h = np.asarray(self.half_extents, dtype=float)
        r = np.eye(3) if self.rotation is None else np.asarray(self.rotation, dtype=float)
        if c.shape != (3,) or h.shape != (3,) or r.shape != (3, 3):
            raise ValueError(f"box {self.name!r}: centre and half extents must be 3-vectors, rotation 3x3")
        if not (np.all(np.isfinite(c)) and np.all(np.isfinite(h)) and np.all(np.isfinite(r))):
            raise ValueError(f"box {self.name!r}: values must be finite")
        if np.any(h <= 0):
            raise ValueError(f"box {self.name!r}: half extents must be > 0, got {h}")
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "half_extents", h)
        object.__setattr__(self, "rotation", r)

    @classmethod
    def from_flat(cls, values: ArrayLike) -> list[Box]:
        """Boxes from a flat list of 6 numbers each (cx, cy, cz, hx, hy, hz), e.g. a ROS parameter."""
        v = np.asarray(values, dtype=float).ravel()
        if v.size % 6:
            raise ValueError(f"obstacle list must hold 6 numbers per box (cx cy cz hx hy hz), got {v.size}")
        return [cls(v[i : i + 3], v[i + 3 : i + 6], name=f"box{i // 6}") for i in range(0, v.size, 6)]

    def signed_distance(self, points: Array) -> Array:
        """Signed distance of points (..., 3) to the box (negative inside)."""
        local = (points - self.center) @ self.rotation
        q = np.abs(local) - self.half_extents
        outside = np.sqrt(np.einsum("...i,...i->...", np.maximum(q, 0.0), np.maximum(q, 0.0)))
        return outside + np.minimum(q.max(axis=-1), 0.0)


@dataclass(frozen=True)
class Capsule:
    """A capsule fixed to the chain: endpoints on links (0 = base, i = moves with joint i)."""

    name: str
    link_a: int
    point_a: Array
    link_b: int
    point_b: Array
    radius: float
    check_table: bool = True


def segment_distance(p0: Array, p1: Array, q0: Array, q1: Array) -> Array:
    """Distance between segments p0-p1 and q0-q1 (..., 3), vectorised (closest points, Ericson 5.1.9)."""
    d1 = p1 - p0
    d2 = q1 - q0
    r = p0 - q0
    a = np.einsum("...i,...i->...", d1, d1)
    e = np.einsum("...i,...i->...", d2, d2)
    f = np.einsum("...i,...i->...", d2, r)
    c = np.einsum("...i,...i->...", d1, r)
    b = np.einsum("...i,...i->...", d1, d2)
    denom = a * e - b * b
    eps = 1e-12
    s = np.where(denom > eps, np.clip((b * f - c * e) / np.where(denom > eps, denom, 1.0), 0.0, 1.0), 0.0)
    s = np.where(a > eps, s, 0.0)
    t = np.where(e > eps, (b * s + f) / np.where(e > eps, e, 1.0), 0.0)
    # Clamp t and recompute s.
    t_low = t < 0.0
    t_high = t > 1.0
    t = np.clip(t, 0.0, 1.0)
    s_low = np.where(a > eps, np.clip(-c / np.where(a > eps, a, 1.0), 0.0, 1.0), 0.0)
    s_high = np.where(a > eps, np.clip((b - c) / np.where(a > eps, a, 1.0), 0.0, 1.0), 0.0)
    s = np.where(t_low, s_low, np.where(t_high, s_high, s))
    cp = p0 + d1 * s[..., None]
    cq = q0 + d2 * t[..., None]
    diff = cp - cq
    return np.sqrt(np.einsum("...i,...i->...", diff, diff))


class ArmCollisionModel:
    """Capsule arm + boxes + table; batch clearance and local-path checks (Sec. 4.4.2.5)."""

    def __init__(
        self,
        chain: RevoluteChain,
        capsules: list[Capsule],
        obstacles: list[Box] | None = None,
        table_height: float | None = 0.0,
        self_pairs: list[tuple[str, str]] | None = None,
        skin: float = 0.01,
        sample_spacing: float = 0.01,
    ) -> None:
        if skin < 0 or sample_spacing <= 0:
            raise ValueError("skin must be >= 0 and sample_spacing > 0")
        self.chain = chain
        self.capsules = list(capsules)
        self.obstacles = list(obstacles or [])
        self.table_height = table_height
        self.skin = skin
        self.sample_spacing = sample_spacing
        names = [c.name for c in self.capsules]
        self._pairs = [(names.index(a), names.index(b)) for a, b in (self_pairs or [])]
        self._table_mask = np.array([c.check_table for c in self.capsules])
        # Sample fractions along each capsule for the box checks.
        self._fractions = []
        for cap in self.capsules:
            length = self._home_length(cap)
            count = max(1, int(np.ceil(length / sample_spacing)) + 1) if length > 1e-9 else 1
            self._fractions.append(np.linspace(0.0, 1.0, count) if count > 1 else np.zeros(1))
        self._lipschitz_margin = np.array(
            [
                0.5 * length / max(len(f) - 1, 1)
                for length, f in zip(map(self._home_length, self.capsules), self._fractions)
            ]
        )
        self._pair_i = np.array([i for i, _ in self._pairs], dtype=int)
        self._pair_j = np.array([j for _, j in self._pairs], dtype=int)
        if self.obstacles:
            self._box_rot = np.stack([b.rotation for b in self.obstacles])
            self._box_half = np.stack([b.half_extents for b in self.obstacles])
        self._end_links = np.array([[c.link_a, c.link_b] for c in self.capsules]).ravel()
        self._end_points = np.array([[c.point_a, c.point_b] for c in self.capsules], dtype=float).reshape(-1, 3)
        self._end_frame = np.maximum(self._end_links - 1, 0)
        self._end_on_base = self._end_links == 0
        smax = max(len(f) for f in self._fractions)
        self._frac_pad = np.stack([np.concatenate([f, np.full(smax - len(f), f[-1])]) for f in self._fractions])
        self._cap_radius = np.array([c.radius for c in self.capsules])
        self._cap_offset = self._cap_radius + self._lipschitz_margin
        if self.obstacles:
            self._box_center = np.stack([b.center for b in self.obstacles])
            self._box_circumradius = np.array([np.linalg.norm(b.half_extents) for b in self.obstacles])
        self.broad_phase_cutoff = 0.05
        self.reach = self._joint_reach()

    def with_obstacles(self, obstacles: list[Box]) -> ArmCollisionModel:
        """A copy with another obstacle list."""
        return ArmCollisionModel(
            self.chain,
            self.capsules,
            obstacles,
            self.table_height,
            [(self.capsules[i].name, self.capsules[j].name) for i, j in self._pairs],
            self.skin,
            self.sample_spacing,
        )

    def _home_length(self, cap: Capsule) -> float:
        return float(np.linalg.norm(np.asarray(cap.point_b) - np.asarray(cap.point_a)))

    def _joint_reach(self) -> Array:
        """Upper bound of the distance of any arm surface point from each joint axis (for step sizes).

        A point on link j+1 (moving with joint j+1 only up to rigid motion) keeps its distance from
        axis j; a point further down is bounded by the distance of axis point j+1 from axis j plus the
        chain length from there (triangle inequality). The largest capsule radius is added.
        """
        reach = np.zeros(self.chain.dof)
        rmax = max(c.radius for c in self.capsules)
        pts = self.chain.points
        axes = self.chain.axes

        def line_distance(j: int, x: Array) -> float:
            d = np.asarray(x, dtype=float) - pts[j]
            return float(np.linalg.norm(d - axes[j] * (d @ axes[j])))

        for j in range(self.chain.dof):
            best = 0.0
            for cap in self.capsules:
                for link, p in ((cap.link_a, cap.point_a), (cap.link_b, cap.point_b)):
                    if link <= j:
                        continue
                    if link == j + 1:
                        best = max(best, line_distance(j, p))
                        continue
                    chain_pts = [*list(pts[j + 1 : link]), np.asarray(p)]
                    length = sum(np.linalg.norm(b - a) for a, b in itertools.pairwise(chain_pts))
                    best = max(best, line_distance(j, pts[j + 1]) + length)
            reach[j] = best + rmax
        return reach

    # -- geometry -----------------------------------------------------------------------------------
    def segments(self, q: ArrayLike) -> Array:
        """Capsule endpoints in the world for configurations q (..., n) -> (..., C, 2, 3)."""
        q = np.asarray(q, dtype=float)
        cum = self.chain.state(q).cumulative
        # Frames of all endpoints at once: identity for the base (link 0), else the link's motion.
        g = cum[..., self._end_frame, :3, :]
        pts = np.einsum("...eij,ej->...ei", g[..., :3], self._end_points) + g[..., 3]
        pts[..., self._end_on_base, :] = self._end_points[self._end_on_base]
        return pts.reshape(q.shape[:-1] + (len(self.capsules), 2, 3))

    def clearance(self, q: ArrayLike) -> Array:
        """Smallest clearance (m) between the arm and the table, boxes and itself, shape (...)."""
        q = np.asarray(q, dtype=float)
        seg = self.segments(q)
        radii = np.array([c.radius for c in self.capsules])
        best = np.full(q.shape[:-1], np.inf)
        if self.table_height is not None and self._table_mask.any():
            z = np.minimum(seg[..., 0, 2], seg[..., 1, 2])
            gap = (z - self.table_height - radii)[..., self._table_mask]
            best = np.minimum(best, gap.min(axis=-1))
        if self.obstacles:
            best = np.minimum(best, self._box_clearance(seg))
        if self._pairs:
            i, j = self._pair_i, self._pair_j
            d = segment_distance(seg[..., i, 0, :], seg[..., i, 1, :], seg[..., j, 0, :], seg[..., j, 1, :])
            best = np.minimum(best, (d - radii[i] - radii[j]).min(axis=-1))
        return best

    def _box_clearance(self, seg: Array) -> Array:
        """Capsule-box clearances: a bounding-sphere lower bound, exact (sampled) below `broad_phase_cutoff`."""
        lead = seg.shape[:-3]
        flat = seg.reshape((-1,) + seg.shape[-3:])
        a, b = flat[:, :, 0, :], flat[:, :, 1, :]
        mid = 0.5 * (a + b)
        half = 0.5 * np.sqrt(((b - a) ** 2).sum(-1))
        diff = mid[:, :, None, :] - self._box_center[None, None]
        centre_dist = np.sqrt((diff**2).sum(-1))
        bound = centre_dist - half[:, :, None] - self._box_circumradius - self._cap_radius[None, :, None]
        near = bound < self.broad_phase_cutoff
        out = np.where(near, np.inf, bound).reshape(len(flat), -1).min(axis=-1)
        if near.any():
            n, k, bx = np.nonzero(near)
            fr = self._frac_pad[k]  # (T, S)
            pts = a[n, k][:, None, :] + (b[n, k] - a[n, k])[:, None, :] * fr[..., None]
            local = (pts - self._box_center[bx][:, None, :]) @ self._box_rot[bx]
            qd = np.abs(local) - self._box_half[bx][:, None, :]
            qx, qy, qz = qd[..., 0], qd[..., 1], qd[..., 2]
            px, py, pz = np.maximum(qx, 0.0), np.maximum(qy, 0.0), np.maximum(qz, 0.0)
            inner = np.minimum(np.maximum(np.maximum(qx, qy), qz), 0.0)
            sd = (np.sqrt(px * px + py * py + pz * pz) + inner).min(axis=-1) - self._cap_offset[k]
            np.minimum.at(out, n, sd)
        return out.reshape(lead)

    def is_free(self, q: ArrayLike, skin: float | None = None) -> Bool:
        """Configurations within the joint limits whose clearance exceeds the skin, shape (...)."""
        q = np.asarray(q, dtype=float)
        margin = self.skin if skin is None else skin
        finite = np.all(np.isfinite(q), axis=-1)
        qs = np.where(finite[..., None], q, 0.0)
        return finite & self.chain.within_limits(qs) & (self.clearance(qs) > margin)

    # -- local paths --------------------------------------------------------------------------------
    def steps_for(self, q0: ArrayLike, q1: ArrayLike, max_displacement: float | None = None) -> NDArray[np.int64]:
        """Number of straight-line steps so no arm point moves more than max_displacement per step."""
        d = self.skin * 2.0 if max_displacement is None else max_displacement
        d = max(d, 1e-4)
        bound = np.abs(np.asarray(q1, dtype=float) - np.asarray(q0, dtype=float)) @ self.reach
        return np.maximum(1, np.ceil(bound / d)).astype(np.int64)

    def segment_free(
        self,
        q0: ArrayLike,
        q1: ArrayLike,
        method: str = "binary",
        max_displacement: float | None = None,
        skin: float | None = None,
        block: int = 16,
    ) -> bool:
        """Check one straight joint-space segment: 'incremental' (from q0 towards q1) or 'binary'."""
        a = np.asarray(q0, dtype=float)
        b = np.asarray(q1, dtype=float)
        steps = int(self.steps_for(a, b, max_displacement))
        ts = np.arange(steps + 1) / steps
        if method == "binary":
            order = _bisection_order(steps)
        elif method == "incremental":
            order = np.arange(steps + 1)
        else:
            raise ValueError(f"unknown local-path method {method!r} (incremental or binary)")
        for start in range(0, len(order), block):
            t = ts[order[start : start + block]]
            if not np.all(self.is_free(a + (b - a) * t[:, None], skin)):
                return False
        return True

    def edges_free(
        self, q0: ArrayLike, q1: ArrayLike, max_displacement: float | None = None, skin: float | None = None
    ) -> Bool:
        """Check many segments at once (vectorised incremental check of all their samples), shape (E,)."""
        a = np.atleast_2d(np.asarray(q0, dtype=float))
        b = np.atleast_2d(np.asarray(q1, dtype=float))
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        steps = self.steps_for(a, b, max_displacement)
        edge = np.repeat(np.arange(len(a)), steps + 1)
        offsets = np.concatenate([[0], np.cumsum(steps + 1)[:-1]])
        k = np.arange(edge.size) - np.repeat(offsets, steps + 1)
        t = k / np.repeat(steps, steps + 1)
        free = np.empty(edge.size, dtype=bool)
        chunk = 4096
        for s in range(0, edge.size, chunk):
            e = edge[s : s + chunk]
            free[s : s + chunk] = self.is_free(a[e] + (b[e] - a[e]) * t[s : s + chunk, None], skin)
        out = np.ones(len(a), dtype=bool)
        np.logical_and.at(out, edge, free)
        return out

    def path_free(self, path: ArrayLike, max_displacement: float | None = None, skin: float | None = None) -> bool:
        """Every segment of a waypoint path (K, n) free."""
        p = np.asarray(path, dtype=float)
        if len(p) == 1:
            return bool(self.is_free(p[0], skin))
        return bool(np.all(self.edges_free(p[:-1], p[1:], max_displacement, skin)))


def _bisection_order(steps: int) -> NDArray[np.int64]:
    """Sample indices 0..steps in breadth-first bisection order (ends first, then midpoints)."""
    order = [0, steps]
    seen = {0, steps}
    queue = [(0, steps)]
    while queue:
        nxt = []
        for lo, hi in queue:
            if hi - lo < 2:
                continue
            mid = (lo + hi) // 2
            if mid not in seen:
                seen.add(mid)
                order.append(mid)
            nxt += [(lo, mid), (mid, hi)]
        queue = nxt
    return np.array(order if steps > 0 else [0])


def katana_capsules() -> tuple[list[Capsule], list[tuple[str, str]]]:
    """Katana links and the finger as capsules, and the self-collision pairs (non-adjacent links)."""
    p = katana.JOINT_POINTS
    caps = [
        Capsule("base", 0, np.array([0.0, 0.0, 0.0]), 0, p[1], 0.065, check_table=False),
        Capsule("upper_arm", 2, p[1], 2, p[2], 0.04),
        Capsule("forearm", 3, p[2], 3, p[3], 0.035),
        Capsule("wrist", 5, p[3], 5, katana.FLANGE_POSITION, 0.035),
        Capsule("finger_rod", 5, katana.FLANGE_POSITION, 5, katana.FINGER_TIP_POSITION, katana.FINGER_ROD_RADIUS),
        Capsule(
            "finger_sphere", 5, katana.FINGER_TIP_POSITION, 5, katana.FINGER_TIP_POSITION, katana.FINGER_SPHERE_RADIUS
        ),
    ]
    pairs = [
        ("base", "forearm"),
        ("base", "wrist"),
        ("base", "finger_rod"),
        ("base", "finger_sphere"),
        ("upper_arm", "wrist"),
        ("upper_arm", "finger_rod"),
        ("upper_arm", "finger_sphere"),
    ]
    return caps, pairs


def katana_collision_model(
    chain: RevoluteChain,
    obstacles: list[Box] | None = None,
    table_height: float | None = 0.0,
    skin: float = 0.01,
    sample_spacing: float = 0.01,
) -> ArmCollisionModel:
    """Collision model of the Katana with the finger (chain from `katana_chain()`)."""
    caps, pairs = katana_capsules()
    return ArmCollisionModel(chain, caps, obstacles, table_height, pairs, skin, sample_spacing)
