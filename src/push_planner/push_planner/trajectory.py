"""Velocity profiles (Eq. 4.74), path profiling (Sec. 4.4.4.4) and cubic Hermite evaluation.

A joint trajectory here is three arrays: times (K,), positions (K, n), velocities (K, n). Between
two points the motion is the cubic Hermite segment fixed by the (position, velocity) pairs at both
ends, which is what the Katana firmware (Eq. 4.65) and ROS 2's joint_trajectory_controller execute.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from push_planner.kinematics import Array


@dataclass(frozen=True)
class JointTrajectoryArrays:
    times: Array
    positions: Array
    velocities: Array

    def __post_init__(self) -> None:
        if len(self.times) != len(self.positions) or self.positions.shape != self.velocities.shape:
            raise ValueError("times, positions and velocities must have matching lengths")
        if len(self.times) > 1 and np.any(np.diff(self.times) <= 0):
            raise ValueError("trajectory times must increase strictly")

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) if len(self.times) else 0.0

    def shifted(self, offset: float) -> JointTrajectoryArrays:
        return JointTrajectoryArrays(self.times + offset, self.positions, self.velocities)

    def sample(self, t: ArrayLike) -> tuple[Array, Array]:
        return hermite_sample(self.times, self.positions, self.velocities, t)


def concatenate(parts: list[JointTrajectoryArrays]) -> JointTrajectoryArrays:
    """Join trajectories end to start (a part's first point equal to the previous part's last is dropped)."""
    times, pos, vel = [parts[0].times], [parts[0].positions], [parts[0].velocities]
    end = parts[0].times[-1]
    for part in parts[1:]:
        t = part.times - part.times[0] + end
        times.append(t[1:])
        pos.append(part.positions[1:])
        vel.append(part.velocities[1:])
        end = t[-1]
    return JointTrajectoryArrays(np.concatenate(times), np.concatenate(pos), np.concatenate(vel))


def min_jerk_position(tau: ArrayLike) -> Array:
    """Normalised path position s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau in [0, 1]."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return t**3 * (10.0 - 15.0 * t + 6.0 * t**2)


def min_jerk_velocity(tau: ArrayLike) -> Array:
    """ds/dtau of the minimum-jerk profile; v(s) of Eq. 4.74 is this as a function of s."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return 30.0 * t**2 * (1.0 - t) ** 2


def profile_times(s: ArrayLike, duration: float) -> Array:
    """Times at which the minimum-jerk profile (Eq. 4.74) reaches normalised path positions s."""
    grid = np.linspace(0.0, 1.0, 2001)
    return duration * np.interp(np.asarray(s, dtype=float), min_jerk_position(grid), grid)


def cubic_velocities(times: Array, positions: Array) -> Array:
    """Velocities from the derivative of the cubic through each point's path neighbours (Sec. 4.4.4.4).

    For point i the cubic interpolates points i-1, i, i+1 and the next one outwards (i+2, or i-2 at
    the end); its derivative at t_i is the velocity. End points get zero velocity (rest to rest).
    """
    k = len(times)
    vel = np.zeros_like(positions)
    for i in range(1, k - 1):
        idx = [i - 1, i, i + 1]
        if i + 2 < k:
            idx.append(i + 2)
        elif i - 2 >= 0:
            idx.insert(0, i - 2)
        t = times[idx] - times[i]
        # Derivative at 0 of the Lagrange polynomial: sum_j y_j l_j'(0).
        for a, ta in enumerate(t):
            others = [tb for b, tb in enumerate(t) if b != a]
            denom = np.prod([ta - tb for tb in others])
            if abs(ta) < 1e-15:
                coeff = sum(1.0 / (ta - tb) for tb in others)
            else:
                coeff = np.prod([-tb for tb in others if abs(tb) > 1e-15]) / denom
                # l_a'(0) = prod_{b != a, b != i} (0 - t_b) / denom (t_i = 0 among the others)
            vel[i] += coeff * positions[idx[a]]
    return vel


def limit_overshoot(times: Array, positions: Array, velocities: Array) -> Array:
    """Fritsch-Carlson limiting: velocities whose cubic Hermite segments stay between their end points.

    Per joint: zero velocity where the waypoints turn (local extremum), otherwise the velocity keeps
    the sign of the neighbouring chords and at most 3 times the smaller chord slope. So the executed
    motion never leaves the joint range spanned by consecutive waypoints (and thus the limits).
    """
    v = velocities.copy()
    slope = np.diff(positions, axis=0) / np.diff(times)[:, None]
    left, right = slope[:-1], slope[1:]
    inner = v[1:-1]
    turn = left * right <= 0.0
    bound = 3.0 * np.minimum(np.abs(left), np.abs(right))
    sign = np.sign(left + right)
    limited = sign * np.minimum(np.abs(inner) * (np.sign(inner) == sign), bound)
    v[1:-1] = np.where(turn, 0.0, limited)
    return v


def hermite_sample(times: Array, positions: Array, velocities: Array, t: ArrayLike) -> tuple[Array, Array]:
    """Positions and velocities of the cubic Hermite trajectory at times t (clamped to the ends)."""
    tq = np.clip(np.asarray(t, dtype=float), times[0], times[-1])
    k = np.clip(np.searchsorted(times, tq, side="right") - 1, 0, len(times) - 2)
    h = times[k + 1] - times[k]
    u = ((tq - times[k]) / h)[..., None]
    h = h[..., None]
    p0, p1 = positions[k], positions[k + 1]
    v0, v1 = velocities[k], velocities[k + 1]
    h00 = 2 * u**3 - 3 * u**2 + 1
    h10 = u**3 - 2 * u**2 + u
    h01 = -2 * u**3 + 3 * u**2
    h11 = u**3 - u**2
    pos = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
    d00 = 6 * u**2 - 6 * u
    d10 = 3 * u**2 - 4 * u + 1
    d01 = -6 * u**2 + 6 * u
    d11 = 3 * u**2 - 2 * u
    vel = (d00 * p0 + d01 * p1) / h + d10 * v0 + d11 * v1
    return pos, vel


def densify(path: Array, max_step: float) -> Array:
    """Insert points on the straight segments so consecutive points differ by <= max_step (inf-norm)."""
    out = [path[0]]
    for a, b in itertools.pairwise(path):
        count = max(1, int(np.ceil(np.abs(b - a).max() / max_step)))
        t = np.arange(1, count + 1) / count
        out.extend(a + (b - a) * t[:, None])
    return np.array(out)


def profile_path(path: Array, duration: float, distances: Array | None = None) -> JointTrajectoryArrays:
    """Time a waypoint path with the minimum-jerk profile and cubic-fit velocities (Sec. 4.4.4.4).

    Deviation: the cubic-fit velocities are limited (Fritsch-Carlson, `limit_overshoot`) so the
    executed Hermite motion cannot overshoot a waypoint (and a joint limit) between checked points.

    distances: lengths of the path segments used for the normalised path distance s (default:
    joint-space Euclidean lengths).
    """
    if duration <= 0 or not np.isfinite(duration):
        raise ValueError(f"duration must be a positive number, got {duration}")
    p = np.asarray(path, dtype=float)
    if len(p) == 1:
        p = np.vstack([p, p])
    d = np.linalg.norm(np.diff(p, axis=0), axis=1) if distances is None else np.asarray(distances, dtype=float)
    total = d.sum()
    if total <= 1e-12:
        times = np.array([0.0, duration])
        return JointTrajectoryArrays(times, p[[0, -1]], np.zeros((2, p.shape[1])))
    s = np.concatenate([[0.0], np.cumsum(d)]) / total
    keep = np.concatenate([[True], np.diff(s) > 1e-9])
    keep[-1] = True
    p, s = p[keep], s[keep]
    times = profile_times(s, duration)
    # Guard strictly increasing times (points very close together at the slow ends).
    for i in range(1, len(times)):
        if times[i] <= times[i - 1]:
            times[i] = times[i - 1] + 1e-6
    vel = limit_overshoot(times, p, cubic_velocities(times, p))
    return JointTrajectoryArrays(times, p, vel)
