"""Trajectory execution on top of the link: safety check, Hermite segments, online tail replacement.

Joint-space control mode of the Golem controller (thesis Sec. 4.3.3.1): a trajectory of pairs
(theta_d, dtheta_d) becomes cubic segments (Eq. 4.65) streamed to the firmware. A trajectory
given while another one runs replaces the running one's tail at a segment boundary at least
`replace_margin_s` ahead, starting from the old trajectory's exact state at that boundary, so the
arm never stops (the thesis's online plan change).
"""

from __future__ import annotations

import itertools
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from katana_driver import protocol as proto
from katana_driver.limits import TICK_S
from katana_driver.link import FirmwareState, KatanaLink
from katana_driver.safety import KATANA_LIMITS, JointLimits, TrajectoryRejectedError, check_trajectory
from katana_driver.segments import CubicSegments, to_counts


@dataclass
class Motion:
    """One accepted trajectory as it runs; `done` is set when it ends (success or not)."""

    motion_id: int
    segments: CubicSegments  # rad
    seg_ids: list[int]
    accepted_at: float
    done: threading.Event = field(default_factory=threading.Event)
    success: bool = False
    message: str = ""
    max_tracking_error: float = 0.0
    progress: float = 0.0
    underruns: int = 0

    def __post_init__(self) -> None:
        self._index = {sid: k for k, sid in enumerate(self.seg_ids)}
        self._starts = self.segments.start_ticks()

    def owns(self, seg_id: int) -> bool:
        return seg_id in self._index

    def finish(self, success: bool, message: str) -> None:
        if not self.done.is_set():
            self.success, self.message = success, message
            self.done.set()

    def wait(self, timeout: float | None = None) -> bool:
        return self.done.wait(timeout)


class TrajectoryExecutor:
    def __init__(
        self,
        link: KatanaLink,
        *,
        limits: JointLimits = KATANA_LIMITS,
        start_tolerance_rad: float = 0.05,
        replace_margin_s: float = 0.15,
    ) -> None:
        self.link = link
        self.limits = limits
        self.start_tolerance_rad = start_tolerance_rad
        self.replace_margin_s = replace_margin_s
        self._lock = threading.RLock()  # motion bookkeeping, shared with the link thread's callbacks
        self._execute_lock = threading.Lock()
        self._active: Motion | None = None
        self._ids = itertools.count(1)
        self._last_status = proto.ST_IDLE
        link.on_state = self._on_state
        link.on_fault = self._on_fault

    @property
    def active(self) -> Motion | None:
        return self._active

    def execute(self, times_s: np.ndarray, positions: np.ndarray, velocities: np.ndarray) -> Motion:
        """Check and start a trajectory (times relative to its start); TrajectoryRejectedError if unsafe.

        A first waypoint at t = 0 must be where the arm is (or, while moving, where the running
        trajectory is at the replacement boundary); a trajectory whose first time is > 0 starts from
        there. Nothing is sent unless the whole trajectory passes the checks.
        """
        t = np.asarray(times_s, dtype=float)
        p = np.asarray(positions, dtype=float)
        v = np.asarray(velocities, dtype=float)
        if t.ndim != 1 or t.size < 1 or p.shape != (t.size, len(self.limits.names)) or v.shape != p.shape:
            raise TrajectoryRejectedError(
                f"need times (K,), positions and velocities (K, {len(self.limits.names)}); got {t.shape}, "
                f"{p.shape}, {v.shape}"
            )
        if not self.link.connected:
            raise TrajectoryRejectedError(f"link down: {self.link.last_error or 'not connected'}")
        with self._execute_lock:  # one execute at a time; never held by the link thread
            state = self.link.state
            if state is None:
                raise TrajectoryRejectedError("no firmware state yet")
            moving = state.status in (proto.ST_MOVING, proto.ST_UNDERRUN)
            with self._lock:
                active = self._active
                running = active is not None and not active.done.is_set()
                boundary = self._boundary(active, state) if running and moving else None
            if boundary is None and running:
                # the running trajectory ends within the margin: let it finish, then start afresh
                active.wait(self.replace_margin_s + 1.0)
                state = self.link.wait_state(time.monotonic(), 0.5) or self.link.state
            if boundary is not None:
                after_id, q0, v0 = boundary
            else:
                after_id, q0, v0 = None, state.setpoints, np.zeros_like(state.setpoints)
            tt, pp, vv = _prefix_start(t, p, v, q0, v0, self.start_tolerance_rad, self.limits.names)
            segments = check_trajectory(tt, pp, vv, limits=self.limits, start_tolerance_rad=self.start_tolerance_rad)
            counts = to_counts(segments)  # everything checked: from here on bytes go out
            if after_id is None and state.status in (proto.ST_STOPPED, proto.ST_LINK_LOST, proto.ST_UNDERRUN):
                ok, msg = self.link.clear()  # blocking: waits for the link thread, so no lock held
                if not ok:
                    raise TrajectoryRejectedError(f"cannot clear the firmware: {msg}")
            with self._lock:
                now = time.monotonic()
                if after_id is None:
                    ids = self.link.append(counts.durations, counts.coeffs, first=True, last=True)
                else:
                    ids = self.link.replace_after(after_id, counts.durations, counts.coeffs, last=True)
                motion = Motion(next(self._ids), segments, ids, accepted_at=now)
                if active is not None and not active.done.is_set():
                    active.finish(False, f"replaced by trajectory {motion.motion_id} at a segment boundary")
                self._active = motion
                return motion

    def stop(self) -> tuple[bool, str]:
        ok, msg = self.link.stop()
        with self._lock:
            if self._active is not None:
                self._active.finish(False, "stopped by request" if ok else f"stop failed: {msg}")
        return ok, ("arm frozen" if ok else msg)

    # ---------------------------------------------------------------- internals
    def _boundary(self, active: Motion, state: FirmwareState) -> tuple[int, np.ndarray, np.ndarray] | None:
        """(segment id, position, velocity) at the first boundary >= margin ahead in `active`."""
        if not active.owns(state.exec_seg_id):
            return None
        # The reading is as old as the time since the firmware took it (its tick), not since it arrived.
        k = replacement_boundary(
            active.segments.durations,
            active._index[state.exec_seg_id],
            state.elapsed_ticks,
            time.monotonic() - state.sampled,
            self.replace_margin_s,
        )
        if k is None:
            return None
        q, v = active.segments.end_state(k)
        return active.seg_ids[k], q, v

    def _on_state(self, state: FirmwareState) -> None:
        with self._lock:
            m = self._active
            previous, self._last_status = self._last_status, state.status
            if m is None or m.done.is_set():
                return
            if m.owns(state.exec_seg_id):
                k = m._index[state.exec_seg_id]
                commanded, _ = m.segments.evaluate(np.array(k), np.array(float(state.elapsed_ticks)))
                err = float(np.max(np.abs(commanded - state.positions)))
                m.max_tracking_error = max(m.max_tracking_error, err)
                m.progress = float((m._starts[k] + state.elapsed_ticks) / m.segments.total_ticks)
                last = k == len(m.seg_ids) - 1 and state.elapsed_ticks >= m.segments.durations[k]
                if state.status == proto.ST_IDLE and last:
                    m.progress = 1.0
                    m.finish(True, f"trajectory executed ({len(m.seg_ids)} segments, {m.underruns} underruns)")
                    return
            if state.status == proto.ST_UNDERRUN and previous != proto.ST_UNDERRUN:
                m.underruns += 1
            if state.status in (proto.ST_STOPPED, proto.ST_LINK_LOST):
                m.finish(False, f"firmware {state.status_name}: arm holding")

    def _on_fault(self, reason: str) -> None:
        with self._lock:
            if self._active is not None:
                self._active.finish(False, reason)


def replacement_boundary(
    durations: np.ndarray, index: int, elapsed_ticks: float, age_s: float, margin_s: float
) -> int | None:
    """Index of the first segment whose end lies at least margin_s ahead of the firmware now.

    The firmware was `elapsed_ticks` into segment `index` when it took a reading `age_s` ago, so it
    is that much further on now. None when no boundary of the trajectory is that far ahead.
    """
    ahead = float(durations[index]) - elapsed_ticks - max(age_s, 0.0) / TICK_S
    margin = margin_s / TICK_S
    k = index
    while ahead < margin:
        k += 1
        if k >= len(durations):
            return None
        ahead += float(durations[k])
    return k


def _prefix_start(t, p, v, q0, v0, tolerance: float, names) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Make the trajectory start exactly at (q0, v0) at t = 0 (continuity with the arm)."""
    q0 = np.asarray(q0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    if t[0] < 0:
        raise TrajectoryRejectedError(f"first waypoint time {t[0]} s is negative")
    if t[0] < TICK_S / 2:
        gap = np.abs(p[0] - q0)
        if np.any(gap > tolerance):
            j = int(np.argmax(gap))
            raise TrajectoryRejectedError(
                f"discontinuous start: {names[j]} starts {gap[j]:.4f} rad from the arm's position "
                f"(tolerance {tolerance} rad)"
            )
        p = p.copy()
        v = v.copy()
        p[0], v[0] = q0, v0
        return t - t[0], p, v
    return np.concatenate([[0.0], t]), np.vstack([q0, p]), np.vstack([v0, v])
