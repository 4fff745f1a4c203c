"""Firmware emulator: segment buffer, execution at the 10 ms quantum, NAK rules, holds, transports."""

import os
import socket
import time

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from katana_driver import protocol as proto
from katana_driver.segments import hermite_segments, to_counts
from sim_bridge.firmware_emulator import (
    FaultConfig,
    FaultyTransport,
    FirmwareEmulator,
    IdealJointBackend,
    open_pty_transport,
    open_tcp_transport,
)

HOME = np.array([0.0, -0.6, 1.2, 0.6, 0.0])


class MemoryTransport:
    """In-memory byte pipe (unit tests of the message logic; the link tests use real ptys)."""

    def __init__(self):
        self.rx = bytearray()
        self.tx = bytearray()

    def read(self, n):
        data = bytes(self.rx[:n])
        del self.rx[:n]
        return data

    def write(self, data):
        self.tx += data

    def unplug(self):
        pass

    def replug(self):
        pass


class Host:
    def __init__(self, capacity=16, watchdog_s=0.5):
        self.t = MemoryTransport()
        self.backend = IdealJointBackend(HOME)
        self.emu = FirmwareEmulator(self.t, self.backend, buffer_capacity=capacity, watchdog_s=watchdog_s)
        self.dec = proto.StreamDecoder()
        self.seq = 0
        self.now = 0.0
        self.emu.tick(self.now)

    def replies(self):
        data = bytes(self.t.tx)
        self.t.tx.clear()
        return [proto.decode_reply(f) for f in self.dec.feed(data)]

    def request(self, msg_type, payload=b""):
        self.seq = (self.seq + 1) & 0xFF
        self.t.rx += proto.encode_frame(self.seq, msg_type, payload)
        self.emu.poll()
        return self.replies()

    def run(self, ticks):
        for _ in range(ticks):
            self.backend.step(0.01)
            self.now += 0.01
            self.emu.tick(self.now)


DELTA = np.array([0.2, 0.1, -0.1, 0.1, 0.2])


def segments_msgs(start_id, delta=DELTA, n=5, dt=0.05, start=HOME, flags_first=True):
    t = np.arange(n + 1) * dt
    s = 0.5 - 0.5 * np.cos(np.pi * t / t[-1])
    ds = 0.5 * np.pi / t[-1] * np.sin(np.pi * t / t[-1])
    seg = to_counts(hermite_segments(t, start + s[:, None] * delta, ds[:, None] * delta))
    msgs = []
    for k in range(len(seg)):
        flags = (proto.FLAG_FIRST if k == 0 and flags_first else 0) | (proto.FLAG_LAST if k == len(seg) - 1 else 0)
        msgs.append(proto.SegmentMsg(start_id + k, int(seg.durations[k]), seg.coeffs[k], flags))
    return msgs, start + delta


def test_executes_segments_and_holds_at_the_end():
    h = Host()
    (hello,) = h.request(proto.HELLO, proto.encode_hello())
    assert (hello.version, hello.joints, hello.capacity, hello.tick_ms) == (proto.PROTOCOL_VERSION, 5, 16, 10)
    msgs, goal = segments_msgs(0)
    for m in msgs:
        (ack,) = h.request(proto.SEGMENT, m.encode_payload())
        assert isinstance(ack, proto.AckMsg) and ack.seg_id == m.seg_id
    assert ack.fill == len(msgs)
    h.run(10)
    (state,) = h.request(proto.GET_STATE)
    # 10 ticks = two 5-tick segments done: the third starts (a boundary reads as the next segment at 0)
    assert state.status == proto.ST_MOVING and state.exec_seg_id == 2 and state.elapsed_ticks == 0
    h.run(3)
    (state,) = h.request(proto.GET_STATE)
    assert state.exec_seg_id == 2 and state.elapsed_ticks == 3
    h.run(30)
    (state,) = h.request(proto.GET_STATE)
    assert state.status == proto.ST_IDLE and state.exec_seg_id == 4
    assert np.allclose(proto.counts_to_angles(state.encoders), goal, atol=2e-4)
    assert h.emu.executed_ids == [0, 1, 2, 3, 4]


def test_underrun_holds_position_then_continues():
    h = Host()
    msgs, _ = segments_msgs(0)
    for m in msgs[:2]:
        h.request(proto.SEGMENT, m.encode_payload())
    h.run(15)
    (state,) = h.request(proto.GET_STATE)
    assert state.status == proto.ST_UNDERRUN
    held = state.encoders
    h.run(10)
    (state,) = h.request(proto.GET_STATE)
    assert np.array_equal(state.encoders, held)  # holds exactly
    (ack,) = h.request(proto.SEGMENT, msgs[2].encode_payload())
    assert isinstance(ack, proto.AckMsg)
    h.run(2)
    (state,) = h.request(proto.GET_STATE)
    assert state.status == proto.ST_MOVING and state.exec_seg_id == 2


def test_nak_rules_duplicates_sequence_limits_continuity_full():
    h = Host(capacity=3)
    msgs, _ = segments_msgs(0)
    h.request(proto.SEGMENT, msgs[0].encode_payload())
    (dup,) = h.request(proto.SEGMENT, msgs[0].encode_payload())
    assert isinstance(dup, proto.AckMsg) and h.emu.duplicates == 1 and len(h.emu.accepted_ids) == 1
    (gap,) = h.request(proto.SEGMENT, msgs[2].encode_payload())
    assert isinstance(gap, proto.NakMsg) and gap.error == proto.E_SEQUENCE and gap.seg_id == 1
    bad = proto.SegmentMsg(1, 5, msgs[1].coeffs + np.array([[500.0, 0, 0, 0]] + [[0, 0, 0, 0]] * 4), 0)
    (disc,) = h.request(proto.SEGMENT, bad.encode_payload())
    assert disc.error == proto.E_DISCONTINUITY
    fast = msgs[1].coeffs.copy()
    fast[0, 1] += 5000.0  # 5000 counts per tick
    (lim,) = h.request(proto.SEGMENT, proto.SegmentMsg(1, 5, fast, 0).encode_payload())
    assert lim.error == proto.E_LIMIT
    for m in msgs[1:3]:
        h.request(proto.SEGMENT, m.encode_payload())
    (full,) = h.request(proto.SEGMENT, msgs[3].encode_payload())
    assert full.error == proto.E_BUFFER_FULL
    h.t.rx += b"\xa5\x5a\x03\x01\x03abc" + bytes(proto.CRC_LEN)  # corrupted frame
    h.emu.poll()
    (crc,) = h.replies()
    assert crc.error == proto.E_CRC
    (unknown,) = h.request(0x55)
    assert unknown.error == proto.E_UNKNOWN_TYPE
    (length,) = h.request(proto.SEGMENT, b"\x00" * 7)
    assert length.error == proto.E_LENGTH
    assert h.emu.executed_ids == []  # nothing refused ever ran


def test_stop_freezes_and_clear_resumes():
    h = Host()
    msgs, _ = segments_msgs(0)
    for m in msgs:
        h.request(proto.SEGMENT, m.encode_payload())
    h.run(7)
    (ack,) = h.request(proto.STOP)
    assert isinstance(ack, proto.AckMsg) and ack.acked_type == proto.STOP and ack.fill == 0
    h.run(20)  # the follower settles on the frozen setpoint
    (s1,) = h.request(proto.GET_STATE)
    h.run(20)
    (s2,) = h.request(proto.GET_STATE)
    assert s2.status == proto.ST_STOPPED and np.array_equal(s1.encoders, s2.encoders)
    more, _ = segments_msgs(5, start=proto.counts_to_angles(s2.setpoints))
    (nak,) = h.request(proto.SEGMENT, more[0].encode_payload())
    assert nak.error == proto.E_STOPPED
    h.request(proto.CLEAR, proto.encode_clear(5))
    (ack,) = h.request(proto.SEGMENT, more[0].encode_payload())
    assert isinstance(ack, proto.AckMsg)


def test_replace_drops_the_queued_tail_at_the_boundary():
    h = Host()
    msgs, _ = segments_msgs(0, n=8)
    for m in msgs:
        h.request(proto.SEGMENT, m.encode_payload())
    h.run(3)  # executing segment 0
    end1 = proto.counts_to_angles(msgs[1].coeffs[:, 0] + msgs[1].coeffs[:, 1:] @ (5.0 ** np.arange(1, 4)))
    new, _ = segments_msgs(20, start=end1, delta=np.array([-0.1, 0, 0, 0, 0]), n=3, flags_first=False)
    first = proto.SegmentMsg(20, new[0].duration_ticks, new[0].coeffs, proto.FLAG_REPLACE, after_id=1)
    (ack,) = h.request(proto.SEGMENT, first.encode_payload())
    assert isinstance(ack, proto.AckMsg), ack
    for m in new[1:]:
        assert isinstance(h.request(proto.SEGMENT, m.encode_payload())[0], proto.AckMsg)
    h.run(40)
    assert h.emu.executed_ids == [0, 1, 20, 21, 22]
    assert h.emu.underruns == 0 and h.emu.status == proto.ST_IDLE
    late = proto.SegmentMsg(30, 5, new[0].coeffs, proto.FLAG_REPLACE, after_id=1)
    (nak,) = h.request(proto.SEGMENT, late.encode_payload())
    assert nak.error == proto.E_TOO_LATE


def test_watchdog_freezes_when_the_host_goes_silent():
    h = Host(watchdog_s=0.2)
    msgs, _ = segments_msgs(0, n=20)
    for m in msgs[:10]:
        h.request(proto.SEGMENT, m.encode_payload())
    h.run(30)
    assert h.emu.status == proto.ST_LINK_LOST
    held = h.emu.encoder_counts()
    h.run(30)
    assert np.array_equal(h.emu.encoder_counts(), held)


def test_joint_limits_enforced_on_setpoints():
    backend = IdealJointBackend(np.array([0, 0, 0, 0, 0.0]))
    backend.set_joint_targets(np.array([9.0, 9.0, -9.0, 9.0, 9.0]), np.zeros(5))
    for _ in range(2000):
        backend.step(0.01)
    q = backend.joint_positions()
    assert np.all(q <= proto.POSITION_UPPER + 1e-12) and np.all(q >= proto.POSITION_LOWER - 1e-12)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=800))
def test_fuzz_firmware_side_never_crashes(data):
    """Random bytes into the firmware: it never raises, and every reply is a well-formed frame."""
    h = Host()
    h.t.rx += data
    h.emu.poll()
    h.run(2)
    for reply in h.replies():
        assert isinstance(reply, proto.AckMsg | proto.NakMsg | proto.StateMsg | proto.HelloReplyMsg)
    (state,) = h.request(proto.GET_STATE)  # and it still answers
    assert isinstance(state, proto.StateMsg)


def test_pty_transport_round_trip_unplug_replug():
    transport, path = open_pty_transport()
    try:
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        os.write(fd, b"hello")
        time.sleep(0.05)
        assert transport.read(100) == b"hello"
        transport.write(b"\x00\xff\x0a\x0d")
        time.sleep(0.05)
        assert os.read(fd, 100) == b"\x00\xff\x0a\x0d"  # raw: no echo, no newline mangling
        transport.unplug()
        assert not os.path.exists(path)
        try:  # the slave side sees the hang-up: end of file or EIO
            assert os.read(fd, 1) == b""
        except OSError:
            pass
        os.close(fd)
        transport.replug()
        fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        os.write(fd, b"again")
        time.sleep(0.05)
        assert transport.read(100) == b"again"
        os.close(fd)
    finally:
        transport.close()


def test_tcp_transport_reaccepts_after_disconnect():
    transport, port = open_tcp_transport()
    try:
        for word in (b"first", b"second"):
            client = socket.create_connection(("127.0.0.1", port))
            client.sendall(word)
            deadline = time.monotonic() + 2
            got = b""
            while time.monotonic() < deadline and got != word:
                got += transport.read(100)
                time.sleep(0.005)
            assert got == word
            transport.write(b"reply")
            assert client.recv(100) == b"reply"
            client.close()
    finally:
        transport.close()


def test_fault_injection_is_seeded():
    def run(seed):
        t = MemoryTransport()
        f = FaultyTransport(t, FaultConfig(corrupt_rate=0.05, drop_rate=0.05, seed=seed))
        f.write(bytes(range(256)) * 4)
        return bytes(t.tx), f.corrupted, f.dropped

    assert run(3) == run(3)
    assert run(3) != run(4)
    data, corrupted, dropped = run(3)
    assert corrupted > 0 and dropped > 0 and len(data) == 1024 - dropped
