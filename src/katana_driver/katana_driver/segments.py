"""Cubic trajectory segments, Eq. 4.65: theta(t) = a3 t^3 + a2 t^2 + a1 t + a0, t in [0, T).

Joint-space control mode of the Golem controller (thesis Sec. 4.3.3.1): two consecutive pairs
(theta_d, dtheta_d) fully specify one cubic, the cubic Hermite segment. Time inside a segment is
counted in controller ticks (10 ms quanta), so waypoint times are rounded to the tick grid; the
velocities keep their physical meaning (converted from rad/s to rad/tick).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from katana_driver.encoders import COUNTS_PER_RAD, angles_to_counts, counts_to_angles
from katana_driver.limits import TICK_S


@dataclass(frozen=True)
class CubicSegments:
    """S consecutive segments of all joints: durations (S,) ticks, coeffs (S, J, 4) = a0..a3 per tick^k."""

    durations: np.ndarray
    coeffs: np.ndarray

    def __post_init__(self) -> None:
        d = np.asarray(self.durations)
        c = np.asarray(self.coeffs, dtype=float)
        if d.ndim != 1 or c.ndim != 3 or c.shape[0] != d.shape[0] or c.shape[2] != 4:
            raise ValueError(f"segments: durations {d.shape} and coeffs {c.shape} do not match (S,), (S, J, 4)")
        if np.any(d < 1):
            raise ValueError("segments: every duration must be at least one 10 ms tick")
        object.__setattr__(self, "durations", d.astype(np.int64))
        object.__setattr__(self, "coeffs", c)

    def __len__(self) -> int:
        return int(self.durations.shape[0])

    @property
    def total_ticks(self) -> int:
        return int(self.durations.sum())

    def start_ticks(self) -> np.ndarray:
        """Tick at which each segment starts, relative to the first."""
        return np.concatenate([[0], np.cumsum(self.durations)[:-1]]).astype(np.int64)

    def __getitem__(self, index: slice) -> CubicSegments:
        return CubicSegments(self.durations[index], self.coeffs[index])

    def evaluate(self, index: np.ndarray, t_ticks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity (per tick) of segment `index` at local time t (ticks), Eq. 4.65."""
        a = self.coeffs[np.asarray(index)]
        t = np.asarray(t_ticks, dtype=float)[..., None]
        pos = a[..., 0] + t * (a[..., 1] + t * (a[..., 2] + t * a[..., 3]))
        vel = a[..., 1] + t * (2.0 * a[..., 2] + 3.0 * t * a[..., 3])
        return pos, vel

    def end_state(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(position, velocity in units per second) at the end of segment `index`."""
        pos, vel = self.evaluate(np.array(index), np.array(float(self.durations[index])))
        return pos, vel / TICK_S

    def sample(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (per second) at every tick 0..total_ticks: (total+1, J) each."""
        total = self.total_ticks
        ticks = np.arange(total + 1)
        starts = self.start_ticks()
        index = np.clip(np.searchsorted(starts, ticks, side="right") - 1, 0, len(self) - 1)
        local = ticks - starts[index]
        pos, vel = self.evaluate(index, local)
        return pos, vel / TICK_S


def times_to_ticks(times_s: np.ndarray) -> np.ndarray:
    """Waypoint times (s) relative to the first -> integer tick indices (nearest 10 ms quantum)."""
    times_s = np.asarray(times_s, dtype=float)
    return np.rint((times_s - times_s[0]) / TICK_S).astype(np.int64)


def hermite_segments(times_s: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> CubicSegments:
    """Cubic Hermite segments through K waypoints (K-1 segments), Eq. 4.65 with both end pairs fixed.

    times_s (K,), positions (K, J) rad, velocities (K, J) rad/s. Times are rounded to 10 ms ticks;
    two waypoints in the same tick raise ValueError.
    """
    p = np.asarray(positions, dtype=float)
    v = np.asarray(velocities, dtype=float) * TICK_S  # rad per tick
    ticks = times_to_ticks(times_s)
    if p.ndim != 2 or p.shape != v.shape or p.shape[0] != ticks.shape[0] or p.shape[0] < 2:
        raise ValueError("hermite_segments: need K >= 2 waypoints with times (K,), positions and velocities (K, J)")
    T = np.diff(ticks).astype(float)
    if np.any(T < 1):
        raise ValueError("hermite_segments: waypoint times must increase by at least one 10 ms tick")
    Tc = T[:, None]
    p0, p1, v0, v1 = p[:-1], p[1:], v[:-1], v[1:]
    a0 = p0
    a1 = v0
    a2 = (3.0 * (p1 - p0) - (2.0 * v0 + v1) * Tc) / Tc**2
    a3 = (2.0 * (p0 - p1) + (v0 + v1) * Tc) / Tc**3
    return CubicSegments(T.astype(np.int64), np.stack([a0, a1, a2, a3], axis=-1))


def to_counts(segments: CubicSegments) -> CubicSegments:
    """Segments in joint angles (rad) -> the same segments in encoder counts (affine map per joint)."""
    c = segments.coeffs * COUNTS_PER_RAD[None, :, None]
    c[..., 0] = angles_to_counts(segments.coeffs[..., 0])
    return CubicSegments(segments.durations, c)


def to_angles(segments: CubicSegments) -> CubicSegments:
    """Segments in encoder counts -> joint angles (rad)."""
    c = segments.coeffs / COUNTS_PER_RAD[None, :, None]
    c[..., 0] = counts_to_angles(segments.coeffs[..., 0])
    return CubicSegments(segments.durations, c)
