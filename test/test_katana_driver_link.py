"""katana_driver link + executor against the firmware emulator over a real pty (and TCP).

The emulator runs in a thread of the test process on the wall clock (sim_bridge's standalone
runner with an IdealJointBackend); the driver opens the pty's device path with pyserial.
"""

import binascii
import os
import re
import select
import struct
import threading
import time
import tty

import numpy as np
import pytest

from katana_driver import protocol as proto
from katana_driver.executor import TrajectoryExecutor
from katana_driver.link import KatanaLink
from katana_driver.safety import TrajectoryRejectedError
from katana_driver.segments import to_counts
from sim_bridge.firmware_emulator import FaultConfig, start_standalone

HOME = np.array([0.0, -0.6, 1.2, 0.6, 0.0])
DELTA = np.array([0.3, 0.15, -0.2, 0.1, 0.4])


def smooth(start, delta, duration, dt=0.05, t0=0.0):
    t = np.arange(0.0, duration + 1e-9, dt)
    s = 0.5 - 0.5 * np.cos(np.pi * t / duration)
    ds = 0.5 * np.pi / duration * np.sin(np.pi * t / duration)
    return t + t0, start + s[:, None] * delta, ds[:, None] * delta


class Cell:
    def __init__(self, tcp=False):
        self.runner, self.path = start_standalone(
            tcp_port=0 if tcp else None, initial_positions=HOME, record_trace=True
        )
        self.emu = self.runner.emulator
        self.link = KatanaLink(self.path, reconnect_period_s=0.05).start()
        self.executor = TrajectoryExecutor(self.link)
        assert self.link.wait_connected(10), self.link.last_error
        assert self.link.wait_state(time.monotonic(), 5) is not None

    def close(self):
        self.link.close()
        self.runner.stop()
        self.emu.transport.close()

    def motion_trace(self, motion):
        """Setpoints (counts) of the ticks that executed `motion`, and their statuses."""
        trace = list(self.emu.trace)
        first = next(i for i, (_, status, _) in enumerate(trace) if status == proto.ST_MOVING)
        n = motion.segments.total_ticks
        chunk = trace[first : first + n]
        return np.array([sp for _, _, sp in chunk]), [st for _, st, _ in chunk]


@pytest.fixture
def cell():
    c = Cell()
    yield c
    c.close()


def planned_counts(motion):
    pos, _ = to_counts(motion.segments).sample()
    return pos[1:]  # setpoints of ticks 1..N


def test_trajectory_executes_within_tolerance(cell):
    t, p, v = smooth(HOME, DELTA, 2.0)
    motion = cell.executor.execute(t, p, v)
    assert motion.wait(10), "trajectory did not finish"
    assert motion.success, motion.message
    assert motion.max_tracking_error < 0.002
    assert cell.emu.executed_ids == motion.seg_ids
    time.sleep(0.1)
    assert np.max(np.abs(cell.link.state.positions - p[-1])) < 1e-3
    executed, statuses = cell.motion_trace(motion)
    assert np.max(np.abs(executed - planned_counts(motion))) < 0.01  # the firmware ran exactly the plan
    assert all(s == proto.ST_MOVING for s in statuses[:-1]) and statuses[-1] == proto.ST_IDLE


@pytest.mark.parametrize(
    "faults",
    [
        FaultConfig(corrupt_rate=2e-3, seed=1),
        FaultConfig(drop_rate=2e-3, seed=2),
        FaultConfig(delay_rate=0.05, delay_s=0.03, seed=3),
        FaultConfig(corrupt_rate=1e-3, drop_rate=1e-3, delay_rate=0.02, delay_s=0.02, seed=4),
    ],
    ids=["corrupt", "drop", "delay", "mixed"],
)
def test_corrupted_dropped_delayed_bytes_leave_the_motion_unchanged(cell, faults):
    cell.emu.transport.set_faults(faults)
    t, p, v = smooth(HOME, DELTA, 2.0)
    motion = cell.executor.execute(t, p, v)
    assert motion.wait(15), "trajectory did not finish"
    assert motion.success, motion.message
    stats = cell.link.stats
    assert stats.retransmissions > 0 or cell.emu.transport.delayed > 0  # the faults did hit
    assert cell.emu.executed_ids == motion.seg_ids  # no segment lost, duplicated or reordered
    executed, statuses = cell.motion_trace(motion)
    assert np.max(np.abs(executed - planned_counts(motion))) < 0.01  # tick for tick the same motion
    assert all(s == proto.ST_MOVING for s in statuses[:-1]), "buffer underrun during the motion"
    assert motion.max_tracking_error < 0.002


def test_unplug_mid_motion_holds_reports_fault_and_reconnects(cell):
    t, p, v = smooth(HOME, DELTA, 3.0)
    motion = cell.executor.execute(t, p, v)
    time.sleep(1.0)
    cell.emu.unplug()
    assert motion.wait(3), "driver did not notice the unplugged link"
    assert not motion.success and "link lost" in motion.message
    assert cell.emu.status == proto.ST_LINK_LOST
    held = cell.emu.encoder_counts()
    time.sleep(0.3)
    assert np.array_equal(cell.emu.encoder_counts(), held)  # the firmware holds
    assert not cell.link.connected
    with pytest.raises(TrajectoryRejectedError, match="link down"):
        cell.executor.execute(t, p, v)
    cell.emu.replug()
    assert cell.link.wait_connected(5), cell.link.last_error
    assert cell.link.stats.connects == 2
    here = cell.link.wait_state(time.monotonic(), 2).setpoints
    t2, p2, v2 = smooth(here, -DELTA / 3, 1.0)
    again = cell.executor.execute(t2, p2, v2)
    assert again.wait(10) and again.success, again.message


def test_out_of_limit_trajectory_rejected_and_no_byte_of_it_sent(cell):
    time.sleep(0.1)
    before = dict(cell.emu.frames_received)
    t, p, v = smooth(HOME, np.array([0.0, 1.2, 0.0, 0.0, 0.0]), 2.0)  # joint 2 past its upper limit
    with pytest.raises(TrajectoryRejectedError, match=r"katana_joint2 position .* above the upper limit"):
        cell.executor.execute(t, p, v)
    t, p, v = smooth(HOME, np.array([3.0, 0.0, 0.0, 0.0, 0.0]), 0.5)  # joint 1 far too fast
    with pytest.raises(TrajectoryRejectedError, match="katana_joint1 velocity"):
        cell.executor.execute(t, p, v)
    time.sleep(0.1)
    after = dict(cell.emu.frames_received)
    assert proto.SEGMENT not in after and proto.SEGMENT not in before
    assert cell.link.stats.segments_sent == 0
    assert set(after) <= {proto.HELLO, proto.CLEAR, proto.GET_STATE}
    assert np.allclose(cell.link.state.positions, HOME, atol=2e-4)


def test_new_trajectory_replaces_the_tail_without_stopping(cell):
    t, p, v = smooth(HOME, DELTA, 3.0)
    first = cell.executor.execute(t, p, v)
    time.sleep(1.0)
    here = cell.link.state.setpoints
    # the new plan heads back; its first waypoint is 0.5 s ahead, the executor starts it at a boundary
    t2, p2, v2 = smooth(here, -DELTA / 2, 1.5, t0=0.5)
    second = cell.executor.execute(t2, p2, v2)
    assert first.wait(1) and not first.success and "replaced" in first.message
    assert second.wait(10) and second.success, second.message
    assert cell.emu.underruns == 0
    ids = cell.emu.executed_ids
    boundary = ids.index(second.seg_ids[0])
    assert ids[:boundary] == first.seg_ids[:boundary] and ids[boundary:] == second.seg_ids
    trace = list(cell.emu.trace)
    moving = [i for i, (_, s, _) in enumerate(trace) if s == proto.ST_MOVING]
    statuses = {s for _, s, _ in trace[moving[0] : moving[-1] + 1]}
    assert statuses == {proto.ST_MOVING}, "the arm stopped between the two trajectories"
    sp = np.array([x for _, _, x in trace[moving[0] : moving[-1] + 1]])
    accel = np.abs(np.diff(sp, n=2, axis=0))  # counts per tick^2: a stop would be a velocity step
    assert accel.max() < 3.0, accel.max()


def test_tcp_socket_url_executes_and_reconnects():
    cell = Cell(tcp=True)
    try:
        assert cell.path.startswith("socket://127.0.0.1:")
        t, p, v = smooth(HOME, DELTA / 2, 1.0)
        motion = cell.executor.execute(t, p, v)
        assert motion.wait(10) and motion.success, motion.message
        cell.emu.unplug()
        deadline = time.monotonic() + 5
        while cell.link.stats.connects < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert cell.link.stats.connects == 2 and cell.link.stats.disconnects == 1
        here = cell.link.wait_state(time.monotonic(), 2).setpoints
        t2, p2, v2 = smooth(here, -DELTA / 2, 1.0)
        again = cell.executor.execute(t2, p2, v2)
        assert again.wait(10) and again.success, again.message
    finally:
        cell.close()


def test_stop_freezes_then_the_next_trajectory_starts_from_there(cell):
    t, p, v = smooth(HOME, DELTA, 2.0)
    motion = cell.executor.execute(t, p, v)
    time.sleep(0.6)
    ok, message = cell.executor.stop()
    assert ok, message
    assert motion.wait(1) and not motion.success and "stopped" in motion.message
    time.sleep(0.1)
    frozen = cell.emu.encoder_counts()
    time.sleep(0.3)
    assert np.array_equal(cell.emu.encoder_counts(), frozen) and cell.emu.status == proto.ST_STOPPED
    here = cell.link.state.setpoints
    assert 0.05 < (here - HOME)[0] < 0.28  # stopped part-way
    t2, p2, v2 = smooth(here, -DELTA / 4, 1.0)
    again = cell.executor.execute(t2, p2, v2)  # CLEAR, then a FIRST segment from the frozen pose
    assert again.wait(10) and again.success, again.message


def test_firmware_buffer_kept_between_the_low_and_high_marks(cell):
    t, p, v = smooth(HOME, DELTA, 3.0)  # 60 segments of 50 ms
    motion = cell.executor.execute(t, p, v)
    fills = []
    while not motion.wait(0.01):
        s = cell.link.state
        if 0.1 < motion.progress < 0.6:  # after the first fill, while segments remain to be sent
            fills.append(s.fill)
    assert motion.success, motion.message
    assert len(fills) > 50
    assert max(fills) <= cell.link.high_mark
    assert min(fills) >= cell.link.low_mark - 2  # refilled at the low mark, one segment runs meanwhile


class Peer:
    """The far end of a pty that is no firmware answering this link: silent ("silent"), writing
    frames in protocol version 1's framing, a 16-bit CRC, as a firmware of that version would
    ("version 1"), or writing version-2 frames that answer nothing ("unasked")."""

    def __init__(self, mode: str):
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        self.path = os.ttyname(self.slave)
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(mode,), daemon=True)
        self.thread.start()

    def _run(self, mode: str):
        seq = 0
        while not self.stop.is_set():
            readable, _, _ = select.select([self.master], [], [], 0.01)
            if readable:
                os.read(self.master, 4096)  # the host's requests, left unanswered
            if mode == "version 1":
                body = bytes((2, seq, proto.STATE)) + b"\x00\x00"
                os.write(self.master, proto.SOF + body + struct.pack("<H", binascii.crc_hqx(body, 0xFFFF)))
            elif mode == "unasked":
                os.write(self.master, proto.encode_frame(seq, proto.STATE, b"\x00\x00"))
            seq = (seq + 1) & 0xFF

    def close(self):
        self.stop.set()
        self.thread.join(2)
        os.close(self.master)
        os.close(self.slave)


@pytest.mark.parametrize(
    "mode, says",
    [
        ("silent", r"no reply to HELLO: no byte received"),
        (
            "version 1",
            r"no reply to HELLO: \d+ bytes received, no frame of protocol version 2 among them "
            r"\([1-9]\d* with a bad CRC",
        ),
        ("unasked", r"no reply to HELLO: [1-9]\d* other frames received"),
    ],
)
def test_an_unanswered_handshake_says_what_came_back(mode, says):
    peer = Peer(mode)
    link = KatanaLink(peer.path, reconnect_period_s=0.05).start()
    try:
        assert not link.wait_connected(1.5)
        assert re.search(says, link.last_error), link.last_error
    finally:
        link.close()
        peer.close()
