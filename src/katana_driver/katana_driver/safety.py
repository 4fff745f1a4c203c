"""Trajectory safety check: run before any byte of a trajectory is sent; rejects it whole.

Checks: shapes and finite values, strictly increasing waypoint times on the 10 ms grid, joint
position and velocity limits at the waypoints AND along the cubic Hermite interpolant sampled
at every tick (a Hermite cubic can overshoot between waypoints), and continuity with the arm's
current state (the first waypoint must be where the arm is).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from katana_driver.limits import JOINT_NAMES, POSITION_LOWER, POSITION_UPPER, VELOCITY_LIMIT
from katana_driver.segments import CubicSegments, hermite_segments, times_to_ticks


class TrajectoryRejectedError(ValueError):
    """A trajectory that must not be executed; str() is the reason."""


@dataclass(frozen=True)
class JointLimits:
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    names: tuple[str, ...] = JOINT_NAMES


KATANA_LIMITS = JointLimits(POSITION_LOWER, POSITION_UPPER, VELOCITY_LIMIT)


def check_trajectory(
    times_s: np.ndarray,
    positions: np.ndarray,
    velocities: np.ndarray,
    start_position: np.ndarray | None = None,
    *,
    limits: JointLimits = KATANA_LIMITS,
    start_tolerance_rad: float = 0.05,
    margin_rad: float = 1e-6,
) -> CubicSegments:
    """Validate a joint trajectory and return its Hermite segments (rad); raise TrajectoryRejectedError."""
    names = limits.names
    try:
        t = np.asarray(times_s, dtype=float)
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TrajectoryRejectedError(f"trajectory values are not numeric: {exc}") from None
    n = len(names)
    if t.ndim != 1 or t.shape[0] < 2:
        raise TrajectoryRejectedError("trajectory needs at least two waypoints")
    if p.shape != (t.shape[0], n) or v.shape != p.shape:
        raise TrajectoryRejectedError(f"positions {p.shape} and velocities {v.shape} must both be ({t.shape[0]}, {n})")
    for label, arr in (("time", t), ("position", p), ("velocity", v)):
        if not np.all(np.isfinite(arr)):
            raise TrajectoryRejectedError(f"trajectory has a non-finite {label}")
    ticks = times_to_ticks(t)
    steps = np.diff(ticks)
    if np.any(np.diff(t) <= 0):
        k = int(np.argmax(np.diff(t) <= 0))
        raise TrajectoryRejectedError(f"waypoint times must increase strictly (point {k + 1} at {t[k + 1]:.4f} s)")
    if np.any(steps < 1):
        k = int(np.argmax(steps < 1))
        raise TrajectoryRejectedError(f"points {k} and {k + 1} fall into the same 10 ms tick")
    if ticks[-1] > 0xFFFF * 64:
        raise TrajectoryRejectedError("trajectory longer than the firmware's tick counter allows")
    if np.any(steps > 0xFFFF):
        raise TrajectoryRejectedError("a segment is longer than 65535 ticks")
    _check_limits(p, v, names, limits, margin_rad, where="waypoint")
    if start_position is not None:
        gap = np.abs(p[0] - np.asarray(start_position, dtype=float))
        if np.any(gap > start_tolerance_rad):
            j = int(np.argmax(gap))
            raise TrajectoryRejectedError(
                f"discontinuous start: {names[j]} starts {gap[j]:.4f} rad from the arm's position "
                f"(tolerance {start_tolerance_rad} rad)"
            )
    segments = hermite_segments(t, p, v)
    sp, sv = segments.sample()
    _check_limits(sp, sv, names, limits, margin_rad, where="interpolated tick")
    return segments


def _check_limits(p, v, names, limits: JointLimits, margin: float, where: str) -> None:
    low = p < limits.lower - margin
    high = p > limits.upper + margin
    fast = np.abs(v) > limits.velocity + margin
    for mask, what in ((low, "below the lower"), (high, "above the upper")):
        if np.any(mask):
            k, j = np.argwhere(mask)[0]
            bound = limits.lower[j] if what.startswith("below") else limits.upper[j]
            raise TrajectoryRejectedError(
                f"{names[j]} position {p[k, j]:.4f} rad at {where} {k} is {what} limit {bound:.4f} rad"
            )
    if np.any(fast):
        k, j = np.argwhere(fast)[0]
        raise TrajectoryRejectedError(
            f"{names[j]} velocity {v[k, j]:.4f} rad/s at {where} {k} exceeds the limit {limits.velocity[j]:.4f} rad/s"
        )
