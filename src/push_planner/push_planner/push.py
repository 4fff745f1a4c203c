"""Push trajectories (thesis Sec. 4.5): a planned approach, then a straight-line forward push.

1. Finger orientation: the 5-DOF Katana can only point its last link within the vertical plane
   through the base axis and the finger, so the finger (frame A) is given an orientation of that
   family: z of A (along the rod, towards the wrist) tilted up from the horizontal by a tilt angle,
   pointing back towards the base, and x of A horizontal, perpendicular to that plane (q5 = 0 roll).
   The tilts are chosen per push as the best reachable ones: a start tilt that reaches the pre-push
   and start poses, an end tilt that reaches the end pose, both collision free, with the smallest
   change between them (a constant tilt whenever one works; otherwise the tilt varies along the
   push with the same profile as the position), ties broken by the joint-limit margin or by the
   tilt of a requested orientation (which is also tried as a candidate). The chosen tilts are
   reported.
2. Approach movement: the path planner (collision checked, skin) to a pre-push pose
   `approach_height` above the push start, then a straight descent to the start pose.
3. Forward push: a straight workspace line from a minimum-jerk velocity profile (Eq. 4.74), turned
   into joint (position, velocity) pairs by the workspace control mode (Sec. 4.3.3.1): DE IK seeded
   from the configuration extrapolated from the previous step (population drawn from a Gaussian
   around it), DLS (Eq. 4.53) for the joint velocities of the desired finger twist.
The cubic Hermite joint trajectory is then sampled densely and the finger's distance from the line
is checked against `max_line_error` (1 mm).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from push_planner.collision import ArmCollisionModel
from push_planner.ik import DifferentialEvolutionIK, damped_least_squares
from push_planner.kinematics import Array, RevoluteChain
from push_planner.planner import PathPlanner, PlanningError, PlanResult
from push_planner.trajectory import JointTrajectoryArrays, concatenate, min_jerk_position, min_jerk_velocity
from pushcell_common.rigid_body import so3_log


def finger_orientation(position: ArrayLike, tilt: float) -> Array:
    """Frame A rotation (3x3) for a finger at `position` with the rod tilted `tilt` rad above horizontal."""
    p = np.asarray(position, dtype=float)
    radial = np.array([p[0], p[1], 0.0])
    norm = np.linalg.norm(radial)
    if norm < 1e-9:
        raise PlanningError("finger position on the base axis: the finger orientation is undefined")
    radial /= norm
    x = np.array([radial[1], -radial[0], 0.0])
    z = -np.cos(tilt) * radial + np.array([0.0, 0.0, np.sin(tilt)])
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def tilt_of_orientation(rotation: ArrayLike) -> float:
    """Elevation (rad) above the horizontal of frame A's z axis (the rod, towards the wrist)."""
    z = np.asarray(rotation, dtype=float)[:, 2]
    return float(np.arcsin(np.clip(z[2], -1.0, 1.0)))


@dataclass
class PushPlan:
    success: bool
    message: str
    trajectory: JointTrajectoryArrays | None = None
    push_start_index: int = 0
    push_times: Array = field(default_factory=lambda: np.zeros(0))
    push_poses: Array = field(default_factory=lambda: np.zeros((0, 4, 4)))
    tilt: float = float("nan")  # finger tilt at the push start (rad above horizontal)
    max_line_error: float = float("nan")
    approach: PlanResult | None = None
    tilt_end: float = float("nan")  # finger tilt at the push end


@dataclass
class PushConfig:
    approach_height: float = 0.05
    descent_duration: float = 1.0
    control_period: float = 0.04
    tilts_deg: tuple[float, ...] = (90.0, 80.0, 70.0, 60.0, 50.0, 40.0, 30.0, 20.0, 10.0)
    max_line_error: float = 1e-3
    min_radius: float = 0.08
    velocity_damping: float = 1e-4
    local_sigma: float = 0.02
    table_contact_tolerance: float = 0.002


class PushPlanner:
    """Plans approach + push trajectories for the Katana finger."""

    def __init__(
        self,
        chain: RevoluteChain,
        planner: PathPlanner,
        ik: DifferentialEvolutionIK | None = None,
        config: PushConfig | None = None,
    ) -> None:
        self.chain = chain
        self.planner = planner
        self.config = config or PushConfig()
        self.ik = ik or DifferentialEvolutionIK(chain, max_rounds=8)
        self.tracking_ik = DifferentialEvolutionIK(
            chain, population_size=12, refine_members=2, restart_members=4, max_rounds=6
        )
        # The finger may touch the table during a push (sphere resting on it): lower the table a little.
        col = planner.collision
        table = None if col.table_height is None else col.table_height - self.config.table_contact_tolerance
        self.push_collision = ArmCollisionModel(
            chain,
            col.capsules,
            col.obstacles,
            table,
            [(col.capsules[i].name, col.capsules[j].name) for i, j in col._pairs],
            skin=0.0,
            sample_spacing=col.sample_spacing,
        )

    # -- pieces -------------------------------------------------------------------------------------
    def _goal(self, position: Array, tilt: float) -> Array:
        g = np.eye(4)
        g[:3, :3] = finger_orientation(position, tilt)
        g[:3, 3] = position
        return g

    def _ik_free(self, goal: Array, seed_q: Array, collision: ArmCollisionModel) -> tuple[Array | None, str]:
        r = self.ik.solve(goal, seed_q=seed_q, collision_free=collision.is_free)
        return (r.q, "") if r.success else (None, r.message)

    def choose_tilts(
        self, start: Array, end: Array, seed_q: Array, preferred_tilt: float | None = None
    ) -> tuple[float, float, Array, str]:
        """Best reachable tilts at the push start and end; returns (tilt_start, tilt_end, q_pre, report).

        Feasible start tilts reach the pre-push pose (planner skin) and the start pose (push model)
        collision free; feasible end tilts reach the end pose. Among the pairs whose middle tilt also
        reaches the middle point, the one with the smallest tilt change is chosen (ties: the largest
        joint-limit margin, or the closest to a requested tilt).
        """
        c = self.config
        pre = start + np.array([0.0, 0.0, c.approach_height])
        lo, hi = self.chain.lower, self.chain.upper

        def margin(q: Array) -> float:
            return float(np.min(np.minimum(q - lo, hi - q) / (hi - lo)))

        starts: list[tuple[float, Array, Array]] = []
        ends: list[tuple[float, Array]] = []
        candidates = list(c.tilts_deg)
        if preferred_tilt is not None and -90.0 <= np.degrees(preferred_tilt) <= 90.0:
            candidates = sorted({*candidates, round(float(np.degrees(preferred_tilt)), 3)}, reverse=True)
        for tilt_deg in candidates:
            tilt = np.radians(tilt_deg)
            q_pre, _ = self._ik_free(self._goal(pre, tilt), seed_q, self.planner.collision)
            if q_pre is not None:
                q_start, _ = self._ik_free(self._goal(start, tilt), q_pre, self.push_collision)
                if q_start is not None:
                    starts.append((tilt, q_pre, q_start))
            q_end, _ = self._ik_free(self._goal(end, tilt), seed_q if q_pre is None else q_pre, self.push_collision)
            if q_end is not None:
                ends.append((tilt, q_end))
        if not starts or not ends:
            where = "start (with the pre-push pose above it)" if not starts else "end"
            raise PlanningError(
                f"push not reachable: no finger tilt in {candidates} deg reaches the push {where} without collision"
            )
        pairs = []
        for t0, q_pre, q_start in starts:
            for t1, q_end in ends:
                score = min(margin(q_pre), margin(q_start), margin(q_end))
                prefer = 0.0 if preferred_tilt is None else abs(0.5 * (t0 + t1) - preferred_tilt)
                pairs.append((abs(t1 - t0), prefer, -score, t0, t1, q_pre, q_start))
        pairs.sort(key=lambda x: x[:3])
        mid = 0.5 * (start + end)
        for change, _, neg_score, t0, t1, q_pre, q_start in pairs[:12]:
            q_mid, _ = self._ik_free(self._goal(mid, 0.5 * (t0 + t1)), q_start, self.push_collision)
            if q_mid is None:
                continue
            if change < 1e-9:
                report = f"finger tilt {np.degrees(t0):.0f} deg above horizontal"
            else:
                report = f"finger tilt {np.degrees(t0):.0f} -> {np.degrees(t1):.0f} deg above horizontal"
            why = "smallest tilt change"
            why += (
                f", closest to the requested {np.degrees(preferred_tilt):.0f} deg" if preferred_tilt is not None else ""
            )
            report += f" ({why}; joint-limit margin {-neg_score:.3f}; {len(starts)}x{len(ends)} tilts feasible)"
            return t0, t1, q_pre, report
        raise PlanningError("push not reachable: no tilt pair reaches the middle of the push without collision")

    def line_trajectory(
        self, p0: Array, p1: Array, tilt0: float, tilt1: float, duration: float, q0: Array
    ) -> tuple[JointTrajectoryArrays, Array, Array]:
        """Workspace control mode along the straight line p0 -> p1 (Sec. 4.3.3.1, Eq. 4.74 profile).

        The finger tilt goes from tilt0 to tilt1 with the same profile as the position. Returns the
        joint trajectory, the stamps and the desired finger poses (4x4).
        """
        c = self.config
        steps = max(2, int(np.ceil(duration / c.control_period)))
        times = np.linspace(0.0, duration, steps + 1)
        delta = p1 - p0

        def pose_at(t: Array) -> tuple[Array, Array]:
            s = min_jerk_position(np.asarray(t) / duration)
            pos = p0 + s[:, None] * delta
            rot = np.array([finger_orientation(p, tilt0 + (tilt1 - tilt0) * si) for p, si in zip(pos, s)])
            return pos, rot

        positions, rotations = pose_at(times)
        poses = np.tile(np.eye(4), (len(times), 1, 1))
        poses[:, :3, :3] = rotations
        poses[:, :3, 3] = positions
        lin_vel = (min_jerk_velocity(times / duration) / duration)[:, None] * delta
        # Angular velocity of the orientation path by a central difference of the rotations.
        h = 1e-4 * duration
        _, r_plus = pose_at(np.clip(times + h, 0.0, duration))
        _, r_minus = pose_at(np.clip(times - h, 0.0, duration))
        span = np.clip(times + h, 0.0, duration) - np.clip(times - h, 0.0, duration)
        omega = so3_log(r_plus @ np.swapaxes(r_minus, -1, -2)) / span[:, None]
        twist = np.concatenate([lin_vel, omega], axis=1)
        q = np.zeros((len(times), self.chain.dof))
        qd = np.zeros_like(q)
        q_prev = np.asarray(q0, dtype=float)
        qd_prev = np.zeros(self.chain.dof)
        dt = times[1] - times[0]
        for k in range(len(times)):
            seed = np.clip(q_prev + qd_prev * dt, self.chain.lower, self.chain.upper)  # extrapolation
            r = self.tracking_ik.solve(poses[k], seed_q=seed, current_q=q_prev, local_sigma=c.local_sigma, rng_seed=k)
            if not r.success:
                raise PlanningError(
                    f"push line not trackable at t = {times[k]:.2f} s (finger {positions[k].round(4).tolist()}): "
                    + r.message
                )
            if k > 0 and np.abs(r.q - q_prev).max() > 0.5:
                raise PlanningError(f"push line jumps between IK branches at t = {times[k]:.2f} s")
            jac = self.chain.manipulator_jacobian(r.q)
            qd[k] = damped_least_squares(jac, twist[k], c.velocity_damping)  # Eq. 4.53
            q[k] = r.q
            q_prev, qd_prev = r.q, qd[k]
        qd[0] = 0.0
        qd[-1] = 0.0
        return JointTrajectoryArrays(times, q, qd), times, poses

    def line_error(
        self, trajectory: JointTrajectoryArrays, p0: Array, p1: Array, samples_per_segment: int = 10
    ) -> float:
        """Largest distance (m) of the finger from the segment p0-p1 along the Hermite trajectory."""
        t = np.linspace(trajectory.times[0], trajectory.times[-1], samples_per_segment * len(trajectory.times))
        q, _ = trajectory.sample(t)
        p = self.chain.forward_kinematics(q)[:, :3, 3]
        d = p1 - p0
        u = np.clip(((p - p0) @ d) / max(d @ d, 1e-18), 0.0, 1.0)
        return float(np.linalg.norm(p - (p0 + u[:, None] * d), axis=1).max())

    # -- the whole push ------------------------------------------------------------------------------
    def plan(
        self,
        start_q: ArrayLike,
        start_position: ArrayLike,
        direction: ArrayLike,
        length: float,
        duration: float,
        preferred_rotation: ArrayLike | None = None,
        approach_duration: float = 0.0,
        seed: int | None = None,
    ) -> PushPlan:
        c = self.config
        try:
            p0 = np.asarray(start_position, dtype=float)
            d = np.asarray(direction, dtype=float)
            if p0.shape != (3,) or not np.all(np.isfinite(p0)):
                raise PlanningError("push start position must be 3 finite numbers")
            if d.shape != (3,) or not np.all(np.isfinite(d)):
                raise PlanningError("push direction must be 3 finite numbers")
            if not np.isfinite(length) or length <= 0.0:
                raise PlanningError(f"push length must be a positive finite number (m), got {length}")
            if not np.isfinite(duration) or duration <= 0.0:
                raise PlanningError(f"push duration must be a positive finite number (s), got {duration}")
            norm = np.linalg.norm(d)
            if norm < 1e-9:
                raise PlanningError("push direction has zero length")
            d = d / norm
            p1 = p0 + length * d
            for name, p in (("start", p0), ("end", p1)):
                if np.hypot(p[0], p[1]) < c.min_radius:
                    raise PlanningError(f"push {name} {p.round(3).tolist()} is too close to the base axis")
            q_start_now = self.planner.check_configuration(start_q, "start configuration")
            preferred_tilt = None
            if preferred_rotation is not None:
                preferred_tilt = tilt_of_orientation(preferred_rotation)
            tilt0, tilt1, q_pre, report = self.choose_tilts(p0, p1, q_start_now, preferred_tilt)
            approach = self.planner.plan(q_start_now, q_pre, approach_duration, seed=seed)
            if not approach.success:
                raise PlanningError(f"approach to the pre-push pose failed: {approach.message}")
            pre = p0 + np.array([0.0, 0.0, c.approach_height])
            descent, _, _ = self.line_trajectory(pre, p0, tilt0, tilt0, c.descent_duration, q_pre)
            push, push_times, push_poses = self.line_trajectory(p0, p1, tilt0, tilt1, duration, descent.positions[-1])
            for name, part in (("descent", descent), ("push", push)):
                if not self.push_collision.path_free(part.positions, 0.002):
                    raise PlanningError(f"the {name} collides with the table or an obstacle")
            error = self.line_error(push, p0, p1)
            if error > c.max_line_error:
                raise PlanningError(
                    f"finger leaves the push line by {error * 1000:.2f} mm (> {c.max_line_error * 1000} mm)"
                )
        except PlanningError as exc:
            return PushPlan(False, str(exc))
        whole = concatenate([approach.trajectory, descent, push])
        push_start_index = len(approach.trajectory.times) + len(descent.times) - 2
        message = f"ok: {report}; line error {error * 1000:.3f} mm"
        return PushPlan(
            True, message, whole, push_start_index, push_times, push_poses, tilt0, error, approach, tilt_end=tilt1
        )
