"""Link layer: streams cubic segments to the firmware over a pyserial URL (PROTOCOL.md).

One thread owns the port. It keeps the firmware buffer between a low and a high mark (refill
starts at or below the low mark, or when less than `min_lookahead_s` of motion is buffered - short
segments - and stops at the high mark), keeps up to `window` segments in
flight, retransmits on NAK or reply timeout (go-back-N from the id the firmware expects; the
firmware acknowledges duplicates without queueing them, so nothing is lost or duplicated),
polls the firmware state every `state_period_s`, and reconnects when the port disappears.
"""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import serial

from katana_driver import protocol as proto
from katana_driver.encoders import counts_to_angles
from katana_driver.limits import TICK_S

log = logging.getLogger("katana_driver.link")


@dataclass(frozen=True)
class FirmwareState:
    stamp: float  # time.monotonic() when received
    sampled: float  # time.monotonic() when the firmware took the reading (FirmwareClock)
    tick: int
    status: int
    exec_seg_id: int
    elapsed_ticks: int
    fill: int
    next_seg_id: int
    encoders: np.ndarray
    positions: np.ndarray  # rad, from the encoders
    setpoints: np.ndarray  # rad, the firmware's current setpoint
    motor_flags: np.ndarray

    @property
    def status_name(self) -> str:
        return proto.STATUS_NAMES.get(self.status, f"status {self.status}")


class FirmwareClock:
    """Host (monotonic) time of the firmware's quanta, from the tick count of its STATE replies.

    A reading arrives some latency after the firmware took it: the transmission, plus however long
    this process was not scheduled. Arrival minus tick time is the clock offset plus that latency,
    so the smallest value over the last `window_s` estimates the offset (a sliding minimum: a
    late reading moves nothing; a firmware that skipped quanta, or a drifting clock, is followed
    within `window_s`). A tick count that goes backwards (firmware restart, wrap) starts afresh.
    """

    def __init__(self, window_s: float = 1.0, tick_s: float = TICK_S) -> None:
        self.window_s = window_s
        self.tick_s = tick_s
        self._offsets: deque[tuple[float, float]] = deque()  # (arrival, offset), offsets increasing
        self._last_tick: int | None = None

    def reset(self) -> None:
        self._offsets.clear()
        self._last_tick = None

    def sample_time(self, tick: int, arrival: float) -> float:
        """Estimated monotonic time of quantum `tick`, for a reading that arrived at `arrival`."""
        if self._last_tick is not None and tick < self._last_tick:
            self.reset()
        self._last_tick = tick
        firmware_time = tick * self.tick_s
        offset = arrival - firmware_time
        while self._offsets and self._offsets[-1][1] >= offset:
            self._offsets.pop()
        self._offsets.append((arrival, offset))
        while self._offsets[0][0] < arrival - self.window_s:
            self._offsets.popleft()
        return min(arrival, firmware_time + self._offsets[0][1])


@dataclass
class LinkStats:
    frames_sent: int = 0
    segments_sent: int = 0
    segments_acked: int = 0
    retransmissions: int = 0
    timeouts: int = 0
    naks: dict[int, int] = field(default_factory=dict)
    connects: int = 0
    disconnects: int = 0
    states: int = 0
    low_mark_hits: int = 0


@dataclass
class _OutSegment:
    seg_id: int
    duration: int
    coeffs: np.ndarray
    flags: int
    after_id: int = 0
    frame: bytes = b""
    sent_at: float = 0.0
    first_sent: float = 0.0
    retries: int = 0


@dataclass
class _Command:
    msg_type: int
    payload: bytes
    done: threading.Event = field(default_factory=threading.Event)
    ok: bool = False
    message: str = ""
    seq: int = -1
    sent_at: float = 0.0
    retries: int = 0


class LinkFaultError(RuntimeError):
    """The link is down or the firmware refused a command."""


class KatanaLink:
    def __init__(
        self,
        url: str,
        *,
        baudrate: int = 57600,
        low_mark: int = 6,
        high_mark: int = 14,
        window: int = 8,
        reply_timeout_s: float = 0.04,
        max_retries: int = 25,
        give_up_s: float = 1.0,
        redundant_start: int = 2,
        min_lookahead_s: float = 0.15,
        state_period_s: float = 0.01,
        state_timeout_s: float = 1.0,
        reconnect_period_s: float = 0.2,
        on_state: Callable[[FirmwareState], None] | None = None,
        on_fault: Callable[[str], None] | None = None,
    ) -> None:
        if not 0 <= low_mark < high_mark:
            raise ValueError(f"need 0 <= low_mark < high_mark, got {low_mark}, {high_mark}")
        self.url = url
        self.baudrate = baudrate
        self.low_mark, self.high_mark, self.window = low_mark, high_mark, window
        self.reply_timeout_s = reply_timeout_s
        self.max_retries = max_retries
        self.give_up_s = give_up_s
        self.redundant_start = redundant_start
        self.min_lookahead_s = min_lookahead_s
        self.state_period_s = state_period_s
        self.state_timeout_s = state_timeout_s
        self.reconnect_period_s = reconnect_period_s
        self.on_state = on_state
        self.on_fault = on_fault
        self.stats = LinkStats()
        self._clock = FirmwareClock()
        self.capacity = 16
        self.last_error = ""
        self._ser: serial.SerialBase | None = None
        self._decoder = proto.StreamDecoder()
        # What came back for the last handshake request (for _no_reply): bytes read, and the
        # decoder's frame and CRC error counts when it was sent.
        self._handshake_rx_bytes = 0
        self._handshake_counts = (0, 0)
        self._seq = 0
        self._lock = threading.RLock()
        self._outbox: deque[_OutSegment] = deque()
        self._inflight: dict[int, _OutSegment] = {}
        self._next_id = 0
        self._last_sent_id = -1
        self._fw_fill = 0
        self._refilling = False
        self._go_back_at: dict[int, float] = {}
        self._commands: deque[_Command] = deque()
        self._deferred_faults: list[str] = []
        self._redundant_left = 0
        self._sent_ticks: dict[int, int] = {}  # duration of each sent segment the firmware has not started
        self._exec_id = -1
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._pending: dict[int, _Command] = {}
        self._state: FirmwareState | None = None
        self._last_state_req = 0.0
        self._last_rx = 0.0
        self._connected = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="katana-link", daemon=True)

    # ---------------------------------------------------------------- public API
    def start(self) -> KatanaLink:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._wake()
        self._thread.join(timeout=5)
        self._close_port()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"!")

    @property
    def connected(self) -> bool:
        return self._connected.is_set()

    def wait_connected(self, timeout: float) -> bool:
        return self._connected.wait(timeout)

    @property
    def state(self) -> FirmwareState | None:
        return self._state

    def wait_state(self, after: float, timeout: float) -> FirmwareState | None:
        """First state received after monotonic time `after` (None on timeout)."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            s = self._state
            if s is not None and s.stamp > after:
                return s
            time.sleep(0.002)
        return None

    def pending_segments(self) -> int:
        with self._lock:
            return len(self._outbox) + len(self._inflight)

    def append(self, durations: np.ndarray, coeffs: np.ndarray, *, first: bool, last: bool) -> list[int]:
        """Queue segments (durations (S,), coeffs (S, J, 4) in counts) behind what is queued; their ids."""
        with self._lock:
            ids = self._queue_segments(durations, coeffs, first=first, last=last, replace_after=None)
            self._refilling = True
            if first:
                self._redundant_left = self.redundant_start
        self._wake()
        return ids

    def replace_after(self, after_id: int, durations: np.ndarray, coeffs: np.ndarray, *, last: bool) -> list[int]:
        """Replace everything queued after segment `after_id` by new segments (the online plan change).

        If `after_id` has not been transmitted yet the tail is cut locally; otherwise the first new
        segment carries FLAG_REPLACE and the firmware drops its queue behind `after_id`.
        """
        with self._lock:
            if any(s.seg_id == after_id for s in self._outbox):
                while self._outbox and self._outbox[-1].seg_id != after_id:
                    self._outbox.pop()
                self._next_id = after_id + 1
                ids = self._queue_segments(durations, coeffs, first=False, last=last, replace_after=None)
            else:
                self._outbox.clear()
                for sid in [i for i in self._inflight if i > after_id]:
                    del self._inflight[sid]
                for sid in [i for i in self._sent_ticks if i > after_id]:
                    del self._sent_ticks[sid]
                self._next_id = max(self._next_id, self._last_sent_id + 1)
                ids = self._queue_segments(durations, coeffs, first=False, last=last, replace_after=after_id)
            self._refilling = True
        self._wake()
        return ids

    def stop(self, timeout: float = 1.0) -> tuple[bool, str]:
        """STOP: the firmware freezes and drops its buffer; local queues are dropped too."""
        with self._lock:
            self._outbox.clear()
            self._inflight.clear()
            self._sent_ticks.clear()
        return self._command(proto.STOP, b"", timeout)

    def clear(self, timeout: float = 1.0) -> tuple[bool, str]:
        """CLEAR: drop the firmware buffer, leave stop/link-lost hold, resynchronise segment ids."""
        with self._lock:
            self._outbox.clear()
            self._inflight.clear()
            self._sent_ticks.clear()
            self._next_id = max(self._next_id, self._last_sent_id + 1)
            payload = proto.encode_clear(self._next_id)
        return self._command(proto.CLEAR, payload, timeout)

    # ---------------------------------------------------------------- internals
    def _queue_segments(self, durations, coeffs, *, first: bool, last: bool, replace_after: int | None) -> list[int]:
        durations = np.asarray(durations)
        ids = []
        for k in range(durations.shape[0]):
            flags = 0
            if first and k == 0:
                flags |= proto.FLAG_FIRST
            if last and k == durations.shape[0] - 1:
                flags |= proto.FLAG_LAST
            after = 0
            if replace_after is not None and k == 0:
                flags |= proto.FLAG_REPLACE
                after = replace_after
            seg = _OutSegment(self._next_id, int(durations[k]), np.asarray(coeffs[k], float), flags, after)
            # encode now: a segment that does not fit the protocol is refused before anything is sent
            proto.SegmentMsg(seg.seg_id, seg.duration, seg.coeffs, seg.flags, seg.after_id).encode_payload()
            ids.append(self._next_id)
            self._next_id += 1
            self._outbox.append(seg)
        return ids

    def _command(self, msg_type: int, payload: bytes, timeout: float) -> tuple[bool, str]:
        if not self.connected:
            return False, f"link down: {self.last_error or 'not connected'}"
        cmd = _Command(msg_type, payload)
        with self._lock:
            self._commands.append(cmd)
        self._wake()
        if not cmd.done.wait(timeout):
            return False, f"no reply to {proto.TYPE_NAMES[msg_type]} within {timeout} s"
        return cmd.ok, cmd.message

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _write(self, data: bytes) -> None:
        self._ser.write(data)
        self.stats.frames_sent += 1

    def _close_port(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()
        self._ser = None

    def _fault(self, reason: str) -> None:
        self.last_error = reason
        log.warning("katana link: %s", reason)
        if self.on_fault is not None:
            try:
                self.on_fault(reason)
            except Exception:  # a callback must not kill the link thread
                log.exception("on_fault callback failed")

    def _disconnect(self, reason: str) -> None:
        was = self.connected
        self._connected.clear()
        self._close_port()
        with self._lock:
            self._outbox.clear()
            self._inflight.clear()
            self._sent_ticks.clear()
            for cmd in list(self._pending.values()) + list(self._commands):
                cmd.ok, cmd.message = False, f"link lost: {reason}"
                cmd.done.set()
            self._pending.clear()
            self._commands.clear()
        if was:
            self.stats.disconnects += 1
            self._fault(f"link lost: {reason}")

    def _connect(self) -> bool:
        try:
            ser = serial.serial_for_url(self.url, baudrate=self.baudrate, timeout=0, write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            self.last_error = f"cannot open {self.url}: {exc}"
            return False
        self._ser = ser
        self._decoder.reset()
        self._clock.reset()  # a new connection may be a restarted firmware
        try:
            with contextlib.suppress(Exception):
                ser.reset_input_buffer()
            hello = self._handshake_request(proto.HELLO, proto.encode_hello(), proto.HELLO_REPLY)
            if hello is None:
                raise OSError(self._no_reply("HELLO"))
            reply = proto.HelloReplyMsg.decode_payload(hello.payload)
            if reply.version != proto.PROTOCOL_VERSION or reply.joints != proto.N_JOINTS:
                raise OSError(f"firmware speaks version {reply.version} with {reply.joints} joints")
            self.capacity = reply.capacity
            self.high_mark = min(self.high_mark, reply.capacity)
            with self._lock:
                self._next_id = max(self._next_id, self._last_sent_id + 1, reply.next_seg_id)
                clear_payload = proto.encode_clear(self._next_id)
            if self._handshake_request(proto.CLEAR, clear_payload, proto.ACK) is None:
                raise OSError(self._no_reply("CLEAR"))
        except (serial.SerialException, OSError, proto.ProtocolError) as exc:
            self.last_error = f"handshake with {self.url} failed: {exc}"
            self._close_port()
            return False
        self._last_rx = time.monotonic()
        self.stats.connects += 1
        self._connected.set()
        log.info("katana link: connected to %s (buffer %d)", self.url, self.capacity)
        return True

    def _no_reply(self, request: str) -> str:
        """Why the last handshake request went unanswered, as far as the bytes that came back tell:
        none at all (firmware off, wrong port), frames of this protocol but not the reply, or bytes
        that are no frame of this protocol version (wrong baud rate, a firmware of another version:
        their CRCs do not check)."""
        if self._handshake_rx_bytes == 0:
            return f"no reply to {request}: no byte received (firmware off, or the wrong port?)"
        frames = self._decoder.stats.frames - self._handshake_counts[0]
        if frames:
            return f"no reply to {request}: {frames} other frames received"
        crc_errors = self._decoder.stats.crc_errors - self._handshake_counts[1]
        return (
            f"no reply to {request}: {self._handshake_rx_bytes} bytes received, no frame of protocol "
            f"version {proto.PROTOCOL_VERSION} among them ({crc_errors} with a bad CRC; wrong baud rate, "
            "or a firmware of another protocol version?)"
        )

    def _handshake_request(self, msg_type: int, payload: bytes, reply_type: int, tries: int = 8) -> proto.Frame | None:
        self._handshake_rx_bytes = 0
        self._handshake_counts = (self._decoder.stats.frames, self._decoder.stats.crc_errors)
        for _ in range(tries):
            seq = self._next_seq()
            self._write(proto.encode_frame(seq, msg_type, payload))
            deadline = time.monotonic() + 0.1
            while time.monotonic() < deadline:
                data = self._ser.read(max(1, self._ser.in_waiting))
                if not data:
                    time.sleep(0.001)
                self._handshake_rx_bytes += len(data)
                for frame in self._decoder.feed(data):
                    if frame.seq == seq and frame.type == reply_type:
                        return frame
        return None

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._ser is None:
                if not self._connect():
                    self._stop.wait(self.reconnect_period_s)
                continue
            try:
                self._service()
            except (serial.SerialException, OSError) as exc:
                self._disconnect(str(exc) or type(exc).__name__)
            except Exception as exc:  # keep the link alive whatever happens, but say so
                log.exception("katana link: unexpected error")
                self._disconnect(f"internal error: {exc}")

    def _wait_time(self, now: float) -> float:
        """Seconds until the next thing the link must do on its own (state poll, a retransmission)."""
        due = self._last_state_req + self.state_period_s
        with self._lock:
            for item in list(self._inflight.values()) + list(self._pending.values()):
                due = min(due, item.sent_at + self.reply_timeout_s)
            if self._commands:
                due = now
        return min(max(due - now, 0.0), 0.01)

    def _service(self) -> None:
        ser = self._ser
        # sleep until bytes arrive, an API call wakes us, or a deadline comes up
        ready, _, _ = select.select([ser.fileno(), self._wake_r], [], [], self._wait_time(time.monotonic()))
        if self._wake_r in ready:
            with contextlib.suppress(OSError):
                os.read(self._wake_r, 4096)
        data = ser.read(max(1, ser.in_waiting)) if ser.fileno() in ready else b""
        now = time.monotonic()
        if data:
            frames = self._decoder.feed(data)
            for frame in frames:
                self._last_rx = now
                self._handle(frame, now)
        if now - self._last_rx > self.state_timeout_s:
            raise OSError(f"firmware silent for {now - self._last_rx:.2f} s")
        with self._lock:
            if now - self._last_state_req >= self.state_period_s:
                self._last_state_req = now
                self._write(proto.encode_frame(self._next_seq(), proto.GET_STATE))
            while self._commands:
                cmd = self._commands.popleft()
                cmd.seq = self._next_seq()
                cmd.sent_at = now
                self._pending[cmd.seq] = cmd
                self._write(proto.encode_frame(cmd.seq, cmd.msg_type, cmd.payload))
            for cmd in list(self._pending.values()):
                if now - cmd.sent_at > self.reply_timeout_s:
                    cmd.retries += 1
                    if cmd.retries > self.max_retries:
                        raise OSError(f"no reply to {proto.TYPE_NAMES[cmd.msg_type]}")
                    cmd.sent_at = now
                    self._write(proto.encode_frame(cmd.seq, cmd.msg_type, cmd.payload))
            self._retransmit_timed_out(now)
            self._pump(now)
            faults, self._deferred_faults = self._deferred_faults, []
        for reason in faults:
            self._fault(reason)

    def _estimated_fill(self) -> int:
        return self._fw_fill + len(self._inflight)

    def _buffered_s(self) -> float:
        """Seconds of motion sent but not yet started by the firmware (segments after the executing one)."""
        for sid in [i for i in self._sent_ticks if i <= self._exec_id]:
            del self._sent_ticks[sid]
        return sum(self._sent_ticks.values()) * TICK_S

    def _pump(self, now: float) -> None:
        fill = self._estimated_fill()
        short = self.min_lookahead_s > 0 and self._buffered_s() < self.min_lookahead_s
        if (fill <= self.low_mark or short) and self._outbox:
            if not self._refilling and self._inflight == {} and self._fw_fill < self.low_mark:
                self.stats.low_mark_hits += 1
            self._refilling = True
        while self._refilling and self._outbox:
            if len(self._inflight) >= self.window or self._estimated_fill() >= self.high_mark:
                self._refilling = self._estimated_fill() < self.high_mark
                break
            head = self._outbox[0]
            if any(s.flags & proto.FLAG_REPLACE for s in self._inflight.values()):
                break  # nothing goes behind a replacement until the firmware has taken it
            if head.flags & proto.FLAG_REPLACE and any(i <= head.after_id for i in self._inflight):
                break  # the boundary segment must be in the firmware before the replacement
            self._outbox.popleft()
            head.frame = proto.encode_frame(
                self._next_seq(),
                proto.SEGMENT,
                proto.SegmentMsg(head.seg_id, head.duration, head.coeffs, head.flags, head.after_id).encode_payload(),
            )
            head.sent_at = head.first_sent = now
            self._inflight[head.seg_id] = head
            self._sent_ticks[head.seg_id] = head.duration
            self._last_sent_id = max(self._last_sent_id, head.seg_id)
            self._write(head.frame)
            self.stats.segments_sent += 1
            if self._redundant_left > 0:  # start of a trajectory: send twice, latency-critical
                self._redundant_left -= 1
                self._write(head.frame)

    def _retransmit_timed_out(self, now: float) -> None:
        for seg in sorted(self._inflight.values(), key=lambda s: s.seg_id):
            if now - seg.sent_at > self.reply_timeout_s:
                self._resend(seg, now)
                self.stats.timeouts += 1

    def _resend(self, seg: _OutSegment, now: float) -> None:
        seg.retries += 1
        if now - seg.first_sent > self.give_up_s:
            raise OSError(f"segment {seg.seg_id} not acknowledged for {self.give_up_s} s ({seg.retries} tries)")
        seg.sent_at = now
        self._write(seg.frame)
        self.stats.retransmissions += 1

    def _handle(self, frame: proto.Frame, now: float) -> None:
        try:
            msg = proto.decode_reply(frame)
        except proto.ProtocolError:
            return  # a corrupted frame that passed the CRC, or a type we do not know: ignore
        if isinstance(msg, proto.StateMsg):
            self._on_state_msg(msg, now)
            return
        with self._lock:
            if isinstance(msg, proto.AckMsg):
                self._fw_fill = msg.fill
                if msg.acked_type == proto.SEGMENT:
                    for sid in [i for i in self._inflight if i <= msg.seg_id]:
                        del self._inflight[sid]
                        self.stats.segments_acked += 1
                    return
                cmd = self._pending.get(frame.seq)
                if cmd is not None and cmd.msg_type == msg.acked_type:
                    del self._pending[frame.seq]
                    cmd.ok, cmd.message = True, "ok"
                    cmd.done.set()
            elif isinstance(msg, proto.NakMsg):
                self._on_nak(frame, msg, now)

    def _on_nak(self, frame: proto.Frame, msg: proto.NakMsg, now: float) -> None:
        self.stats.naks[msg.error] = self.stats.naks.get(msg.error, 0) + 1
        self._fw_fill = msg.fill
        if msg.nak_type != proto.SEGMENT:
            cmd = self._pending.get(frame.seq)
            if msg.error in (proto.E_CRC, proto.E_LENGTH) or cmd is None:
                # hint: a frame got corrupted. Resend the oldest unacknowledged segment now (if it
                # left more than 1 ms ago); later ones that are missing come back via E_SEQUENCE.
                if self._inflight:
                    oldest = self._inflight[min(self._inflight)]
                    if now - oldest.sent_at > 0.001:
                        self._resend(oldest, now)
                return
            if cmd.msg_type == msg.nak_type:
                del self._pending[frame.seq]
                cmd.ok, cmd.message = False, msg.reason
                cmd.done.set()
            return
        if msg.error == proto.E_SEQUENCE:
            expected = msg.seg_id
            for sid in [i for i in self._inflight if i < expected]:
                del self._inflight[sid]
                self.stats.segments_acked += 1
            if now - self._go_back_at.get(expected, -1.0) > self.reply_timeout_s / 2:
                self._go_back_at = {expected: now}
                for seg in sorted(self._inflight.values(), key=lambda s: s.seg_id):
                    if seg.seg_id >= expected:
                        self._resend(seg, now)
            return
        if msg.error in (proto.E_BUFFER_FULL, proto.E_LENGTH, proto.E_CRC, proto.E_UNKNOWN_TYPE):
            return  # the timeout retransmits it
        if msg.seg_id not in self._inflight:
            return  # a late answer about a segment we already dropped
        reason = f"firmware refused segment {msg.seg_id}: {msg.reason}"
        self._outbox.clear()
        self._inflight.clear()
        self._sent_ticks.clear()
        self._deferred_faults.append(reason)  # reported outside the lock (callbacks take their own locks)

    def _on_state_msg(self, msg: proto.StateMsg, now: float) -> None:
        self.stats.states += 1
        self._fw_fill = msg.fill
        if msg.exec_seg_id != proto.NO_SEGMENT:
            self._exec_id = msg.exec_seg_id
        state = FirmwareState(
            stamp=now,
            sampled=self._clock.sample_time(msg.tick, now),
            tick=msg.tick,
            status=msg.status,
            exec_seg_id=msg.exec_seg_id,
            elapsed_ticks=msg.elapsed_ticks,
            fill=msg.fill,
            next_seg_id=msg.next_seg_id,
            encoders=msg.encoders,
            positions=counts_to_angles(msg.encoders),
            setpoints=counts_to_angles(msg.setpoints),
            motor_flags=msg.motor_flags,
        )
        self._state = state
        if self.on_state is not None:
            try:
                self.on_state(state)
            except Exception:
                log.exception("on_state callback failed")
