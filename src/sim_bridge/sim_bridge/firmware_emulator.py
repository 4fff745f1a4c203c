"""Katana firmware emulator: the far end of the segment-streaming serial link (katana_driver/PROTOCOL.md).

It buffers cubic segments (Eq. 4.65), executes them at the 10 ms quantum on a joint backend
(per-joint position controller setpoints), reports encoder counts, enforces joint limits and
holds position on buffer underrun, on STOP and when the link is lost (unplugged or silent
longer than the watchdog). Transports: a pseudo-terminal (the driver opens its device path,
a symlink that survives unplug/replug) or a TCP socket (the driver opens socket://host:port).

Standalone: `python -m sim_bridge.firmware_emulator --pty` (or `--tcp PORT`) prints
`DEVICE <path or socket url>` and steps an IdealJointBackend on the wall clock.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import select
import signal
import socket
import sys
import tempfile
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from katana_driver import protocol as proto

TICK_S = proto.TICK_S
N_JOINTS = proto.N_JOINTS


# ------------------------------------------------------------------ joint backends
class JointBackend(Protocol):
    def joint_positions(self) -> np.ndarray: ...  # rad, shape (5,)

    def set_joint_targets(self, positions: np.ndarray, velocities: np.ndarray) -> None: ...


class IdealJointBackend:
    """First-order follower with velocity feed-forward: dq/dt = v_ff + (q_target(t) - q) / tau.

    The target ramps with the commanded velocity during a step, and the step uses the exact
    solution of the error equation (error decays by exp(-dt/tau)). Positions stay inside the joint
    limits and speeds inside the velocity limits.
    """

    def __init__(self, initial_positions: np.ndarray | None = None, time_constant_s: float = 0.01) -> None:
        q = np.zeros(N_JOINTS) if initial_positions is None else np.asarray(initial_positions, dtype=float)
        if q.shape != (N_JOINTS,):
            raise ValueError(f"initial_positions must have shape ({N_JOINTS},), got {q.shape}")
        if time_constant_s <= 0:
            raise ValueError("time_constant_s must be positive")
        self._q = np.clip(q, proto.POSITION_LOWER, proto.POSITION_UPPER)
        self._target = self._q.copy()
        self._velocity = np.zeros(N_JOINTS)
        self.time_constant_s = float(time_constant_s)
        self._lock = threading.Lock()

    def joint_positions(self) -> np.ndarray:
        with self._lock:
            return self._q.copy()

    def set_joint_targets(self, positions: np.ndarray, velocities: np.ndarray) -> None:
        with self._lock:
            self._target = np.asarray(positions, dtype=float).copy()
            self._velocity = np.asarray(velocities, dtype=float).copy()

    def step(self, dt: float) -> None:
        with self._lock:
            error = self._target - self._q
            q_new = self._target + self._velocity * dt - error * np.exp(-dt / self.time_constant_s)
            max_step = proto.VELOCITY_LIMIT * 1.2 * dt
            q_new = self._q + np.clip(q_new - self._q, -max_step, max_step)
            self._q = np.clip(q_new, proto.POSITION_LOWER, proto.POSITION_UPPER)
            self._target = self._target + self._velocity * dt


# ------------------------------------------------------------------ transports
class PtyTransport:
    """Emulator end of a pseudo-terminal; the driver opens `path` (a symlink to the slave device).

    unplug() closes both ends (the driver's reads fail like a pulled USB adapter) and removes
    the symlink; replug() opens a new pty and points the same symlink at it.
    """

    def __init__(self, link_path: str | None = None) -> None:
        self._own_dir = None
        if link_path is None:
            self._own_dir = tempfile.mkdtemp(prefix="katana-emu-")
            link_path = os.path.join(self._own_dir, "ttyKATANA0")
        self.path = link_path
        self._master = self._slave = None
        self.dropped_bytes = 0
        self.replug()

    @property
    def connected(self) -> bool:
        return self._master is not None

    def fileno(self) -> int | None:
        return self._master

    def replug(self) -> None:
        if self._master is not None:
            return
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.path + ".tmp"
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        os.symlink(os.ttyname(slave), tmp)
        os.replace(tmp, self.path)

    def unplug(self) -> None:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(self.path)
        for fd in (self._master, self._slave):
            if fd is not None:
                with contextlib.suppress(OSError):
                    os.close(fd)
        self._master = self._slave = None

    def read(self, n: int) -> bytes:
        if self._master is None:
            return b""
        try:
            return os.read(self._master, n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            return b""

    def write(self, data: bytes) -> None:
        if self._master is None:
            return
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except (BlockingIOError, InterruptedError, OSError):
                self.dropped_bytes += len(view)  # nobody reading: a UART drops too
                return
            view = view[n:]

    def close(self) -> None:
        self.unplug()
        if self._own_dir is not None:
            with contextlib.suppress(OSError):
                os.rmdir(self._own_dir)


class TcpTransport:
    """Listening TCP socket; serves one client at a time and accepts the next after a disconnect."""

    def __init__(self, host: str = "127.0.0.1", port: int = 0) -> None:
        self._listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(1)
        self._listener.setblocking(False)
        self.host = host
        self.port = self._listener.getsockname()[1]
        self.path = f"socket://{host}:{self.port}"
        self._client: socket.socket | None = None
        self.dropped_bytes = 0

    @property
    def connected(self) -> bool:
        return self._client is not None

    def fileno(self) -> int | None:
        return self._client.fileno() if self._client is not None else self._listener.fileno()

    def _accept(self) -> None:
        try:
            conn, _ = self._listener.accept()
        except (BlockingIOError, OSError):
            return
        conn.setblocking(False)
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._drop_client()
        self._client = conn

    def _drop_client(self) -> None:
        if self._client is not None:
            with contextlib.suppress(OSError):
                self._client.close()
        self._client = None

    def read(self, n: int) -> bytes:
        self._accept()  # a new client replaces a stale one
        if self._client is None:
            return b""
        try:
            data = self._client.recv(n)
        except (BlockingIOError, InterruptedError):
            return b""
        except OSError:
            self._drop_client()
            return b""
        if not data:
            self._drop_client()
        return data

    def write(self, data: bytes) -> None:
        if self._client is None:
            self.dropped_bytes += len(data)
            return
        try:
            self._client.sendall(data)
        except (BlockingIOError, InterruptedError):
            self.dropped_bytes += len(data)
        except OSError:
            self._drop_client()

    def unplug(self) -> None:
        self._drop_client()

    def replug(self) -> None:
        pass

    def close(self) -> None:
        self._drop_client()
        with contextlib.suppress(OSError):
            self._listener.close()


def open_pty_transport(link_path: str | None = None) -> tuple[PtyTransport, str]:
    """Emulator end of a new pty and the device path the driver opens."""
    transport = PtyTransport(link_path)
    return transport, transport.path


def open_tcp_transport(host: str = "127.0.0.1", port: int = 0) -> tuple[TcpTransport, int]:
    """A listening TCP transport and its port (the driver opens socket://host:port)."""
    transport = TcpTransport(host, port)
    return transport, transport.port


@dataclass
class FaultConfig:
    """Fault injection on both directions: per-byte corruption/drop rates, chunk delays; seeded."""

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    delay_rate: float = 0.0
    delay_s: float = 0.0
    seed: int = 0


class FaultyTransport:
    """Wraps a transport and corrupts (random bit flips), drops or delays bytes in both directions.

    Delayed chunks keep their order (like a slow line). Rates are probabilities per byte
    (corrupt/drop) or per chunk (delay). Deterministic for a seed and the same byte sequence.
    """

    def __init__(self, inner, faults: FaultConfig | None = None) -> None:
        self.inner = inner
        self.set_faults(faults or FaultConfig())
        self._rx_delayed: deque[tuple[float, bytes]] = deque()
        self._tx_delayed: deque[tuple[float, bytes]] = deque()
        self.corrupted = 0
        self.dropped = 0
        self.delayed = 0

    def set_faults(self, faults: FaultConfig) -> None:
        self.faults = faults
        self._rng = np.random.default_rng(faults.seed)

    def __getattr__(self, name):
        return getattr(self.inner, name)

    def _mangle(self, data: bytes) -> bytes:
        f = self.faults
        if not data or (f.corrupt_rate <= 0 and f.drop_rate <= 0):
            return data
        arr = np.frombuffer(data, dtype=np.uint8).copy()
        if f.corrupt_rate > 0:
            hit = self._rng.random(arr.size) < f.corrupt_rate
            if hit.any():
                masks = (1 << self._rng.integers(0, 8, size=int(hit.sum()))).astype(np.uint8)
                arr[hit] ^= masks
                self.corrupted += int(hit.sum())
        if f.drop_rate > 0:
            keep = self._rng.random(arr.size) >= f.drop_rate
            self.dropped += int(arr.size - keep.sum())
            arr = arr[keep]
        return arr.tobytes()

    def _delay(self, queue: deque, data: bytes) -> None:
        f = self.faults
        now = time.monotonic()
        release = now
        if f.delay_rate > 0 and f.delay_s > 0 and self._rng.random() < f.delay_rate:
            release = now + f.delay_s
            self.delayed += 1
        if queue:
            release = max(release, queue[-1][0])
        queue.append((release, data))

    @staticmethod
    def _release(queue: deque) -> bytes:
        now = time.monotonic()
        out = bytearray()
        while queue and queue[0][0] <= now:
            out += queue.popleft()[1]
        return bytes(out)

    def read(self, n: int) -> bytes:
        data = self._mangle(self.inner.read(n))
        if data or self._rx_delayed:
            if data:
                self._delay(self._rx_delayed, data)
            data = self._release(self._rx_delayed)
        self.flush()
        return data

    def write(self, data: bytes) -> None:
        data = self._mangle(data)
        if data:
            self._delay(self._tx_delayed, data)
        self.flush()

    def flush(self) -> None:
        out = self._release(self._tx_delayed)
        if out:
            self.inner.write(out)


# ------------------------------------------------------------------ the firmware
@dataclass
class _Segment:
    seg_id: int
    duration: int
    coeffs: np.ndarray  # (J, 4) counts per tick^k
    flags: int

    def at(self, k: float) -> tuple[np.ndarray, np.ndarray]:
        a = self.coeffs
        pos = a[:, 0] + k * (a[:, 1] + k * (a[:, 2] + k * a[:, 3]))
        vel = a[:, 1] + k * (2 * a[:, 2] + 3 * k * a[:, 3])
        return pos, vel

    def end(self) -> np.ndarray:
        return self.at(float(self.duration))[0]


class FirmwareEmulator:
    """Segment buffer + 10 ms trajectory executor speaking the katana_driver protocol.

    poll() reads and answers frames; tick(now_s) runs the trajectory to time now (every 10 ms
    quantum since the previous tick), holding position on underrun. All segment checks (sequence,
    limits, continuity) happen on arrival; a refused segment is answered with a NAK and never runs.
    """

    continuity_tolerance_counts = 2.0
    start_tolerance_rad = 0.06
    position_margin_rad = 1e-3
    velocity_margin = 1.1

    def __init__(
        self,
        transport,
        backend: JointBackend,
        *,
        buffer_capacity: int = 16,
        initial_positions: np.ndarray | None = None,
        watchdog_s: float | None = 0.5,
        record_trace: bool = False,
    ) -> None:
        if not 1 <= buffer_capacity <= 255:
            raise ValueError("buffer_capacity must be 1..255")
        self.transport = transport
        self.backend = backend
        self.capacity = buffer_capacity
        self.watchdog_s = watchdog_s
        self.decoder = proto.StreamDecoder()
        q0 = backend.joint_positions() if initial_positions is None else np.asarray(initial_positions, float)
        q0 = np.clip(q0, proto.POSITION_LOWER, proto.POSITION_UPPER)
        self._hold = proto.angles_to_counts(q0)
        self._setpoint = self._hold.copy()
        self._setpoint_vel = np.zeros(N_JOINTS)  # counts per tick
        self._at_limit = np.zeros(N_JOINTS, dtype=bool)
        self._queue: deque[_Segment] = deque()
        self._current: _Segment | None = None
        self._elapsed = 0
        self._last_done: _Segment | None = None
        self._last_done_elapsed = 0
        self._status = proto.ST_IDLE
        self._expected = 0
        self._tick_count = 0
        self._t_last: float | None = None
        self._rx_seen = False
        self._last_rx_s: float | None = None
        self._lock = threading.RLock()
        # bookkeeping for tests and benchmarks
        self.executed_ids: list[int] = []
        self.accepted_ids: list[int] = []
        self.duplicates = 0
        self.naks_sent: dict[int, int] = {}
        self.underruns = 0
        self.first_motion_s: float | None = None  # wall-clock time of the first encoder change
        self.frames_received: dict[int, int] = {}  # per message type
        # (tick, status, setpoint counts) of every quantum while record_trace
        self.trace: list[tuple[int, int, np.ndarray]] | None = [] if record_trace else None
        self._initial_encoders = self.encoder_counts()
        backend.set_joint_targets(q0, np.zeros(N_JOINTS))

    # ---------------------------------------------------------- public
    @property
    def status(self) -> int:
        return self._status

    def encoder_counts(self) -> np.ndarray:
        return np.rint(proto.angles_to_counts(self.backend.joint_positions())).astype(np.int64)

    def setpoint_positions(self) -> np.ndarray:
        return proto.counts_to_angles(self._setpoint)

    def poll(self) -> None:
        """Read pending bytes, answer every complete frame."""
        with self._lock:
            for _ in range(64):
                data = self.transport.read(4096)
                if not data:
                    break
                frames = self.decoder.feed(data)
                if self.decoder.crc_error_pending:
                    self.decoder.crc_error_pending = False
                    self._nak(0, 0, proto.E_CRC, 0)
                for frame in frames:
                    self._rx_seen = True
                    self.frames_received[frame.type] = self.frames_received.get(frame.type, 0) + 1
                    self._handle(frame)

    def tick(self, now_s: float) -> None:
        """Advance the executed trajectory to `now_s` in 10 ms quanta and set the backend's targets."""
        with self._lock:
            if self._t_last is None:
                self._t_last = now_s
                self._last_rx_s = now_s
            n = int(np.floor((now_s - self._t_last) / TICK_S + 1e-6))
            for _ in range(max(0, min(n, 1000))):
                self._advance_one()
            if n > 0:
                self._t_last += n * TICK_S
            if self._rx_seen:
                self._rx_seen = False
                self._last_rx_s = now_s
            if (
                self.watchdog_s is not None
                and self._status in (proto.ST_MOVING, proto.ST_UNDERRUN)
                and now_s - self._last_rx_s > self.watchdog_s
            ):
                self._freeze(proto.ST_LINK_LOST)
            q = proto.counts_to_angles(self._setpoint)
            v = self._setpoint_vel / proto.COUNTS_PER_RAD / TICK_S
            self.backend.set_joint_targets(q, v)
            if self.first_motion_s is None and np.any(self.encoder_counts() != self._initial_encoders):
                self.first_motion_s = time.monotonic()

    def unplug(self) -> None:
        """Pull the cable: the transport closes and the arm freezes where it is (status link lost)."""
        with self._lock:
            self.transport.unplug()
            self._freeze(proto.ST_LINK_LOST)

    def replug(self) -> None:
        with self._lock:
            self.decoder.reset()
            self.transport.replug()

    def reset_motion_probe(self) -> None:
        """Restart the first-encoder-change probe from the current encoders (benchmarks)."""
        with self._lock:
            self._initial_encoders = self.encoder_counts()
            self.first_motion_s = None

    # ---------------------------------------------------------- execution
    def _advance_one(self) -> None:
        self._tick_count += 1
        runnable = self._status in (proto.ST_IDLE, proto.ST_UNDERRUN, proto.ST_MOVING)
        if self._current is None and self._queue and runnable:
            self._start_next()
        if self._current is None:
            self._setpoint_vel = np.zeros(N_JOINTS)
            self._set_setpoint(self._hold)
            if self.trace is not None:
                self.trace.append((self._tick_count, self._status, self._setpoint.copy()))
            return
        self._elapsed += 1
        pos, vel = self._current.at(float(self._elapsed))
        self._setpoint_vel = vel
        self._set_setpoint(pos)
        if self._elapsed >= self._current.duration:
            self._last_done = self._current
            self._last_done_elapsed = self._current.duration
            self._hold = self._current.end()
            if self._queue:
                self._start_next()
            else:
                last = bool(self._current.flags & proto.FLAG_LAST)
                self._current = None
                self._setpoint_vel = np.zeros(N_JOINTS)
                self._status = proto.ST_IDLE if last else proto.ST_UNDERRUN
                if not last:
                    self.underruns += 1
        if self.trace is not None:
            self.trace.append((self._tick_count, self._status, self._setpoint.copy()))

    def _start_next(self) -> None:
        self._current = self._queue.popleft()
        self._elapsed = 0
        self._status = proto.ST_MOVING
        self.executed_ids.append(self._current.seg_id)

    def _set_setpoint(self, counts: np.ndarray) -> None:
        q = proto.counts_to_angles(counts)
        clipped = np.clip(q, proto.POSITION_LOWER, proto.POSITION_UPPER)
        self._at_limit = clipped != q
        self._setpoint = proto.angles_to_counts(clipped) if self._at_limit.any() else np.asarray(counts, float)

    def _freeze(self, status: int) -> None:
        """Hold where the arm is now (measured), drop the buffer."""
        self._hold = proto.angles_to_counts(self.backend.joint_positions())
        self._set_setpoint(self._hold)
        q = proto.counts_to_angles(self._setpoint)
        self.backend.set_joint_targets(q, np.zeros(N_JOINTS))
        self._setpoint_vel = np.zeros(N_JOINTS)
        if self._current is not None:
            self._last_done = self._current
            self._last_done_elapsed = self._elapsed
        self._current = None
        self._queue.clear()
        self._status = status

    # ---------------------------------------------------------- messages
    def _send(self, seq: int, msg_type: int, payload: bytes) -> None:
        self.transport.write(proto.encode_frame(seq, msg_type, payload))

    def _ack(self, seq: int, acked_type: int, seg_id: int = 0) -> None:
        self._send(seq, proto.ACK, proto.AckMsg(acked_type, seg_id, len(self._queue), self.capacity).encode_payload())

    def _nak(self, seq: int, nak_type: int, error: int, seg_id: int) -> None:
        self.naks_sent[error] = self.naks_sent.get(error, 0) + 1
        self._send(seq, proto.NAK, proto.NakMsg(nak_type, error, seg_id, len(self._queue)).encode_payload())

    def _state_msg(self) -> proto.StateMsg:
        seg = self._current or self._last_done
        if self._current is not None:
            exec_id, elapsed = self._current.seg_id, self._elapsed
        elif seg is not None:
            exec_id, elapsed = seg.seg_id, self._last_done_elapsed
        else:
            exec_id, elapsed = proto.NO_SEGMENT, 0
        encoders = self.encoder_counts()
        flags = np.zeros(N_JOINTS, dtype=np.int64)
        flags |= np.where(np.abs(self._setpoint_vel) > 1e-9, proto.MOTOR_MOVING, 0)
        flags |= np.where(self._at_limit, proto.MOTOR_AT_LIMIT, 0)
        flags |= np.where(np.abs(encoders - self._setpoint) > 200, proto.MOTOR_TRACKING, 0)
        return proto.StateMsg(
            tick=self._tick_count,
            status=self._status,
            exec_seg_id=exec_id,
            elapsed_ticks=elapsed,
            fill=len(self._queue),
            next_seg_id=self._expected,
            encoders=encoders,
            setpoints=np.rint(self._setpoint).astype(np.int64),
            motor_flags=flags,
        )

    def _handle(self, frame: proto.Frame) -> None:
        t = frame.type
        try:
            if t == proto.HELLO:
                if len(frame.payload) != 1:
                    raise proto.ProtocolError("HELLO payload must be 1 byte")
                if frame.payload[0] != proto.PROTOCOL_VERSION:
                    self._nak(frame.seq, t, proto.E_VERSION, 0)
                    return
                reply = proto.HelloReplyMsg(proto.PROTOCOL_VERSION, N_JOINTS, self.capacity, 10, self._expected)
                self._send(frame.seq, proto.HELLO_REPLY, reply.encode_payload())
            elif t == proto.GET_STATE:
                if frame.payload:
                    raise proto.ProtocolError("GET_STATE has no payload")
                self._send(frame.seq, proto.STATE, self._state_msg().encode_payload())
            elif t == proto.STOP:
                if frame.payload:
                    raise proto.ProtocolError("STOP has no payload")
                if self._status != proto.ST_STOPPED:
                    self._freeze(proto.ST_STOPPED)
                self._ack(frame.seq, t)
            elif t == proto.CLEAR:
                next_id = proto.decode_clear(frame.payload)
                self._freeze(proto.ST_IDLE)
                self._expected = next_id
                self._ack(frame.seq, t, next_id)
            elif t == proto.SEGMENT:
                self._handle_segment(frame.seq, proto.SegmentMsg.decode_payload(frame.payload))
            else:
                self._nak(frame.seq, t, proto.E_UNKNOWN_TYPE, 0)
        except proto.ProtocolError:
            self._nak(frame.seq, t, proto.E_LENGTH, 0)

    def _handle_segment(self, seq: int, msg: proto.SegmentMsg) -> None:
        sid = msg.seg_id
        if sid < self._expected:  # a retransmission of a segment we have: acknowledge, do not queue again
            self.duplicates += 1
            self._ack(seq, proto.SEGMENT, sid)
            return
        if self._status in (proto.ST_STOPPED, proto.ST_LINK_LOST):
            self._nak(seq, proto.SEGMENT, proto.E_STOPPED, sid)
            return
        replace = bool(msg.flags & proto.FLAG_REPLACE)
        if sid > self._expected and not replace:
            self._nak(seq, proto.SEGMENT, proto.E_SEQUENCE, self._expected)
            return
        if msg.duration_ticks < 1:
            self._nak(seq, proto.SEGMENT, proto.E_DURATION, sid)
            return
        seg = _Segment(sid, msg.duration_ticks, np.asarray(msg.coeffs, float), msg.flags)
        if not self._within_limits(seg):
            self._nak(seq, proto.SEGMENT, proto.E_LIMIT, sid)
            return
        start = seg.coeffs[:, 0]
        if replace:
            chain = ([self._current] if self._current is not None else []) + list(self._queue)
            ids = [s.seg_id for s in chain]
            if msg.after_id not in ids:
                self._nak(seq, proto.SEGMENT, proto.E_TOO_LATE, sid)
                return
            anchor = chain[ids.index(msg.after_id)]
            if np.any(np.abs(start - anchor.end()) > self.continuity_tolerance_counts):
                self._nak(seq, proto.SEGMENT, proto.E_DISCONTINUITY, sid)
                return
            while self._queue and self._queue[-1].seg_id != msg.after_id:
                self._queue.pop()
        elif msg.flags & proto.FLAG_FIRST:
            if self._current is not None or self._queue:
                self._nak(seq, proto.SEGMENT, proto.E_DISCONTINUITY, sid)
                return
            gap = np.abs(proto.counts_to_angles(start) - proto.counts_to_angles(self._hold))
            if np.any(gap > self.start_tolerance_rad):
                self._nak(seq, proto.SEGMENT, proto.E_DISCONTINUITY, sid)
                return
        else:
            previous = self._queue[-1] if self._queue else self._current
            end = previous.end() if previous is not None else self._hold
            if np.any(np.abs(start - end) > self.continuity_tolerance_counts):
                self._nak(seq, proto.SEGMENT, proto.E_DISCONTINUITY, sid)
                return
        if len(self._queue) >= self.capacity:
            self._nak(seq, proto.SEGMENT, proto.E_BUFFER_FULL, sid)
            return
        self._queue.append(seg)
        self._expected = sid + 1
        self.accepted_ids.append(sid)
        self._ack(seq, proto.SEGMENT, sid)

    def _within_limits(self, seg: _Segment) -> bool:
        k = np.arange(seg.duration + 1, dtype=float)[:, None]
        a = seg.coeffs[None]
        pos = a[..., 0] + k * (a[..., 1] + k * (a[..., 2] + k * a[..., 3]))
        vel = (a[..., 1] + k * (2 * a[..., 2] + 3 * k * a[..., 3])) / proto.COUNTS_PER_RAD / TICK_S
        q = proto.counts_to_angles(pos)
        m = self.position_margin_rad
        ok_pos = np.all(q >= proto.POSITION_LOWER - m) and np.all(q <= proto.POSITION_UPPER + m)
        ok_vel = np.all(np.abs(vel) <= proto.VELOCITY_LIMIT * self.velocity_margin)
        return bool(ok_pos and ok_vel and np.all(np.isfinite(pos)))


# ------------------------------------------------------------------ standalone runner
class EmulatorRunner:
    """Runs a FirmwareEmulator with an IdealJointBackend on the wall clock in a thread.

    Each 10 ms quantum: backend.step (physics up to now), emulator.tick(now), and polls in
    between (select on the transport, sub-millisecond reply latency).
    """

    def __init__(self, emulator: FirmwareEmulator, backend: IdealJointBackend) -> None:
        self.emulator = emulator
        self.backend = backend
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="firmware-emulator", daemon=True)

    def start(self) -> EmulatorRunner:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)

    def _run(self) -> None:
        t0 = time.monotonic()
        next_tick = t0
        emu = self.emulator
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_tick:
                self.backend.step(TICK_S)
                emu.tick(next_tick - t0 + 1e-9)
                next_tick += TICK_S
                if now - next_tick > 0.5:  # fell far behind (suspended): skip ahead, the arm holds
                    next_tick = now
            emu.poll()
            wait = max(0.0, min(next_tick - time.monotonic(), 0.005))
            fd = emu.transport.fileno() if hasattr(emu.transport, "fileno") else None
            if fd is not None and wait > 0:
                try:
                    select.select([fd], [], [], wait)
                except (OSError, ValueError):
                    time.sleep(wait)
            elif wait > 0:
                time.sleep(wait)


def start_standalone(
    *,
    tcp_port: int | None = None,
    link_path: str | None = None,
    faults: FaultConfig | None = None,
    initial_positions: np.ndarray | None = None,
    buffer_capacity: int = 16,
    watchdog_s: float | None = 0.5,
    time_constant_s: float = 0.01,
    record_trace: bool = False,
) -> tuple[EmulatorRunner, str]:
    """Start an emulator thread; returns the runner and the device path (or socket:// URL) to open."""
    if tcp_port is None:
        transport, path = open_pty_transport(link_path)
    else:
        transport, port = open_tcp_transport(port=tcp_port)
        path = f"socket://127.0.0.1:{port}"
    wrapped = FaultyTransport(transport, faults)
    backend = IdealJointBackend(initial_positions, time_constant_s=time_constant_s)
    emulator = FirmwareEmulator(
        wrapped, backend, buffer_capacity=buffer_capacity, watchdog_s=watchdog_s, record_trace=record_trace
    )
    return EmulatorRunner(emulator, backend).start(), path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Katana firmware emulator (katana_driver/PROTOCOL.md)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--pty", action="store_true", help="serve on a pseudo-terminal (default)")
    group.add_argument("--tcp", type=int, metavar="PORT", help="serve on TCP 127.0.0.1:PORT (0 = any free port)")
    parser.add_argument("--link", help="device symlink path for --pty (default: a temp dir)")
    parser.add_argument("--initial", type=float, nargs=N_JOINTS, metavar="Q", help="initial joint angles (rad)")
    parser.add_argument("--capacity", type=int, default=16)
    parser.add_argument("--corrupt-rate", type=float, default=0.0)
    parser.add_argument("--drop-rate", type=float, default=0.0)
    parser.add_argument("--delay-rate", type=float, default=0.0)
    parser.add_argument("--delay-s", type=float, default=0.0)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    faults = FaultConfig(args.corrupt_rate, args.drop_rate, args.delay_rate, args.delay_s, args.seed)
    runner, path = start_standalone(
        tcp_port=args.tcp,
        link_path=args.link,
        faults=faults,
        initial_positions=None if args.initial is None else np.array(args.initial),
        buffer_capacity=args.capacity,
    )
    print(f"DEVICE {path}", flush=True)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    while not stop.is_set():
        stop.wait(0.2)
    runner.stop()
    emu = runner.emulator
    stats = {
        "executed_ids": emu.executed_ids,
        "accepted_ids": emu.accepted_ids,
        "duplicates_received": emu.duplicates,
        "naks_sent": {proto.ERROR_NAMES.get(k, str(k)): v for k, v in emu.naks_sent.items()},
        "underruns": emu.underruns,
        "corrupted_bytes": emu.transport.corrupted,
        "dropped_bytes": emu.transport.dropped,
    }
    print("STATS " + json.dumps(stats), flush=True)
    emu.transport.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
