"""Katana segment-streaming serial protocol: framing, messages, incremental decoder (PROTOCOL.md).

Frame: A5 5A | LEN u8 | SEQ u8 | TYPE u8 | PAYLOAD (LEN bytes) | CRC u32 LE.
CRC-32/ISO-HDLC (zlib's crc32) over LEN..PAYLOAD. All integers little-endian.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass, field

import numpy as np

# The encoder units and joint limits are part of the protocol: segments and states are in encoder
# counts of these joints. Re-exported so the firmware side needs this module only.
from katana_driver.encoders import COUNTS_PER_RAD as COUNTS_PER_RAD
from katana_driver.encoders import angles_to_counts as angles_to_counts
from katana_driver.encoders import counts_to_angles as counts_to_angles
from katana_driver.limits import POSITION_LOWER as POSITION_LOWER
from katana_driver.limits import POSITION_UPPER as POSITION_UPPER
from katana_driver.limits import TICK_S as TICK_S
from katana_driver.limits import VELOCITY_LIMIT as VELOCITY_LIMIT

PROTOCOL_VERSION = 2  # 2: CRC-32 instead of version 1's CRC-16 (PROTOCOL.md, "Why CRC-32")
SOF = b"\xa5\x5a"
HEADER_LEN = 5  # SOF(2) LEN SEQ TYPE
CRC_LEN = 4
_CRC = struct.Struct("<I")
MAX_PAYLOAD = 250
N_JOINTS = 5

# Message types: host -> firmware
HELLO = 0x01
SEGMENT = 0x02
GET_STATE = 0x03
STOP = 0x04
CLEAR = 0x05
# firmware -> host
HELLO_REPLY = 0x81
ACK = 0x82
NAK = 0x83
STATE = 0x84

TYPE_NAMES = {
    HELLO: "HELLO",
    SEGMENT: "SEGMENT",
    GET_STATE: "GET_STATE",
    STOP: "STOP",
    CLEAR: "CLEAR",
    HELLO_REPLY: "HELLO_REPLY",
    ACK: "ACK",
    NAK: "NAK",
    STATE: "STATE",
}

# Segment flags
FLAG_FIRST = 0x01
FLAG_LAST = 0x02
FLAG_REPLACE = 0x04

# NAK error codes
E_CRC = 0x01
E_LENGTH = 0x02
E_UNKNOWN_TYPE = 0x03
E_SEQUENCE = 0x04
E_BUFFER_FULL = 0x05
E_LIMIT = 0x06
E_DISCONTINUITY = 0x07
E_STOPPED = 0x08
E_TOO_LATE = 0x09
E_VERSION = 0x0A
E_DURATION = 0x0B
ERROR_NAMES = {
    E_CRC: "crc error",
    E_LENGTH: "wrong payload length",
    E_UNKNOWN_TYPE: "unknown message type",
    E_SEQUENCE: "segment out of sequence",
    E_BUFFER_FULL: "segment buffer full",
    E_LIMIT: "segment leaves the joint position or velocity limits",
    E_DISCONTINUITY: "segment does not start where the previous one ends",
    E_STOPPED: "firmware stopped or frozen; send CLEAR first",
    E_TOO_LATE: "replacement boundary already executed",
    E_VERSION: "unsupported protocol version",
    E_DURATION: "segment duration must be 1..65535 ticks",
}
RETRYABLE_ERRORS = frozenset({E_CRC, E_SEQUENCE, E_BUFFER_FULL})

# Firmware status
ST_IDLE = 0
ST_MOVING = 1
ST_UNDERRUN = 2
ST_STOPPED = 3
ST_LINK_LOST = 4
STATUS_NAMES = {
    ST_IDLE: "idle",
    ST_MOVING: "moving",
    ST_UNDERRUN: "underrun",
    ST_STOPPED: "stopped",
    ST_LINK_LOST: "link lost",
}
# Motor status bits
MOTOR_MOVING = 0x01
MOTOR_AT_LIMIT = 0x02
MOTOR_TRACKING = 0x04

NO_SEGMENT = 0xFFFFFFFF

# Fixed point of the coefficients p0..p3 (encoder counts per tick^k): value * 2^bits, int64.
# Finer than the public driver's round(64 p1), round(1024 p2), round(32768 p3) (see PROTOCOL.md).
FIXED_POINT_BITS = (16, 24, 32, 40)
_SCALES = np.array([2.0**b for b in FIXED_POINT_BITS])
_INT64_MAX = 2.0**63 - 1


class ProtocolError(ValueError):
    """A frame or payload that does not follow the protocol; the message says what is wrong."""


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC (zlib's, poly 0x04C11DB7 reflected); check value of b'123456789' is 0xCBF43926.

    A 16-bit CRC passed about one in 40,000 checks of frames damaged by a lost byte (measured),
    and a lost byte inside a segment's coefficients makes a different motion of the same length.
    """
    return binascii.crc32(data)


@dataclass(frozen=True)
class Frame:
    seq: int
    type: int
    payload: bytes = b""


def encode_frame(seq: int, msg_type: int, payload: bytes = b"") -> bytes:
    if not 0 <= seq <= 255 or not 0 <= msg_type <= 255:
        raise ProtocolError(f"seq {seq} / type {msg_type} must fit one byte")
    if len(payload) > MAX_PAYLOAD:
        raise ProtocolError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD}")
    body = bytes((len(payload), seq, msg_type)) + payload
    return SOF + body + _CRC.pack(crc32(body))


def _checked_body(buf: bytearray, start: int, length: int) -> bytes | None:
    """LEN..PAYLOAD of the complete frame at buf[start] with payload length `length`, or None if
    its CRC is wrong."""
    body = bytes(buf[start + 2 : start + HEADER_LEN + length])
    (crc,) = _CRC.unpack_from(buf, start + HEADER_LEN + length)
    return body if crc == crc32(body) else None


@dataclass
class DecoderStats:
    frames: int = 0
    crc_errors: int = 0
    garbage_bytes: int = 0
    oversize: int = 0


class StreamDecoder:
    """Incremental frame decoder: feed any bytes, get whole frames; resynchronises after garbage.

    Bytes before a start marker are skipped; a frame with a bad CRC or an oversize length is
    dropped by advancing one byte past its start marker (a true frame hidden inside it is still
    found). While a frame is incomplete, a complete CRC-valid frame that starts later in the
    buffer is taken and the bytes before it dropped, so a false start marker with a large length
    cannot stall the stream. Never raises on input bytes.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self.stats = DecoderStats()
        self.crc_error_pending = False  # set when a CRC error happened since the caller last cleared it

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        frames: list[Frame] = []
        buf = self._buf
        while True:
            start = buf.find(SOF)
            if start < 0:
                keep = 1 if buf.endswith(SOF[:1]) else 0
                self.stats.garbage_bytes += len(buf) - keep
                del buf[: len(buf) - keep]
                break
            if start:
                self.stats.garbage_bytes += start
                del buf[:start]
            if len(buf) < HEADER_LEN:
                break
            length = buf[2]
            if length > MAX_PAYLOAD:
                self.stats.oversize += 1
                self.stats.garbage_bytes += 1
                del buf[:1]
                continue
            total = HEADER_LEN + length + CRC_LEN
            if len(buf) < total:
                # Incomplete: maybe a false start marker with a large length. A complete frame with a
                # valid CRC starting later in the buffer wins (look-ahead resync), else wait for bytes.
                later = self._later_valid_frame(buf)
                if later < 0:
                    break
                self.stats.garbage_bytes += later
                del buf[:later]
                continue
            body = _checked_body(buf, 0, length)
            if body is None:
                self.stats.crc_errors += 1
                self.crc_error_pending = True
                self.stats.garbage_bytes += 1
                del buf[:1]
                continue
            frames.append(Frame(seq=body[1], type=body[2], payload=body[3:]))
            self.stats.frames += 1
            del buf[:total]
        return frames

    @staticmethod
    def _later_valid_frame(buf: bytearray) -> int:
        pos = buf.find(SOF, 1)
        while pos >= 0:
            if len(buf) - pos >= HEADER_LEN:
                length = buf[pos + 2]
                end = pos + HEADER_LEN + length + CRC_LEN
                if length <= MAX_PAYLOAD and end <= len(buf) and _checked_body(buf, pos, length) is not None:
                    return pos
            pos = buf.find(SOF, pos + 1)
        return -1

    def reset(self) -> None:
        self._buf.clear()


# ---------------------------------------------------------------- messages
_SEGMENT_HEAD = struct.Struct("<IIBH")  # seg_id, after_id, flags, duration_ticks
_SEGMENT_COEFFS = struct.Struct("<" + "q" * (4 * N_JOINTS))
SEGMENT_PAYLOAD_LEN = _SEGMENT_HEAD.size + _SEGMENT_COEFFS.size
_ACK = struct.Struct("<BIBB")  # acked type, seg_id, fill, capacity
_NAK = struct.Struct("<BBIB")  # nak'd type, error, seg_id (expected id for E_SEQUENCE), fill
_HELLO_REPLY = struct.Struct("<BBBBI")  # version, joints, capacity, tick_ms, next expected seg id
_STATE = struct.Struct("<IBIHBI" + "i" * N_JOINTS + "i" * N_JOINTS + "B" * N_JOINTS)
_CLEAR = struct.Struct("<I")


@dataclass(frozen=True)
class SegmentMsg:
    """One cubic segment of all joints; coeffs (J, 4) in encoder counts per tick^k (float)."""

    seg_id: int
    duration_ticks: int
    coeffs: np.ndarray
    flags: int = 0
    after_id: int = 0

    def fixed_point(self) -> np.ndarray:
        scaled = np.rint(np.asarray(self.coeffs, dtype=float) * _SCALES)
        if not np.all(np.isfinite(scaled)) or np.any(np.abs(scaled) > _INT64_MAX):
            raise ProtocolError("segment coefficient does not fit the int64 fixed point")
        return scaled.astype(np.int64)

    def encode_payload(self) -> bytes:
        if not 1 <= self.duration_ticks <= 0xFFFF:
            raise ProtocolError(f"segment duration {self.duration_ticks} ticks outside 1..65535")
        coeffs = self.fixed_point()
        if coeffs.shape != (N_JOINTS, 4):
            raise ProtocolError(f"segment coeffs must be ({N_JOINTS}, 4), got {coeffs.shape}")
        return _SEGMENT_HEAD.pack(self.seg_id, self.after_id, self.flags, self.duration_ticks) + _SEGMENT_COEFFS.pack(
            *coeffs.reshape(-1).tolist()
        )

    @classmethod
    def decode_payload(cls, payload: bytes) -> SegmentMsg:
        if len(payload) != SEGMENT_PAYLOAD_LEN:
            raise ProtocolError(f"SEGMENT payload must be {SEGMENT_PAYLOAD_LEN} bytes, got {len(payload)}")
        seg_id, after_id, flags, duration = _SEGMENT_HEAD.unpack_from(payload)
        raw = np.array(_SEGMENT_COEFFS.unpack_from(payload, _SEGMENT_HEAD.size), dtype=np.float64)
        coeffs = raw.reshape(N_JOINTS, 4) / _SCALES
        return cls(seg_id=seg_id, duration_ticks=duration, coeffs=coeffs, flags=flags, after_id=after_id)


@dataclass(frozen=True)
class AckMsg:
    acked_type: int
    seg_id: int
    fill: int
    capacity: int

    def encode_payload(self) -> bytes:
        return _ACK.pack(self.acked_type, self.seg_id, self.fill, self.capacity)

    @classmethod
    def decode_payload(cls, payload: bytes) -> AckMsg:
        if len(payload) != _ACK.size:
            raise ProtocolError(f"ACK payload must be {_ACK.size} bytes, got {len(payload)}")
        return cls(*_ACK.unpack(payload))


@dataclass(frozen=True)
class NakMsg:
    nak_type: int
    error: int
    seg_id: int
    fill: int

    def encode_payload(self) -> bytes:
        return _NAK.pack(self.nak_type, self.error, self.seg_id, self.fill)

    @classmethod
    def decode_payload(cls, payload: bytes) -> NakMsg:
        if len(payload) != _NAK.size:
            raise ProtocolError(f"NAK payload must be {_NAK.size} bytes, got {len(payload)}")
        return cls(*_NAK.unpack(payload))

    @property
    def reason(self) -> str:
        return ERROR_NAMES.get(self.error, f"error 0x{self.error:02x}")


@dataclass(frozen=True)
class HelloReplyMsg:
    version: int
    joints: int
    capacity: int
    tick_ms: int
    next_seg_id: int

    def encode_payload(self) -> bytes:
        return _HELLO_REPLY.pack(self.version, self.joints, self.capacity, self.tick_ms, self.next_seg_id)

    @classmethod
    def decode_payload(cls, payload: bytes) -> HelloReplyMsg:
        if len(payload) != _HELLO_REPLY.size:
            raise ProtocolError(f"HELLO_REPLY payload must be {_HELLO_REPLY.size} bytes, got {len(payload)}")
        return cls(*_HELLO_REPLY.unpack(payload))


@dataclass(frozen=True)
class StateMsg:
    tick: int
    status: int
    exec_seg_id: int
    elapsed_ticks: int
    fill: int
    next_seg_id: int
    encoders: np.ndarray
    setpoints: np.ndarray
    motor_flags: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS, dtype=np.int64))

    def encode_payload(self) -> bytes:
        return _STATE.pack(
            self.tick & 0xFFFFFFFF,
            self.status,
            self.exec_seg_id,
            min(self.elapsed_ticks, 0xFFFF),
            self.fill,
            self.next_seg_id,
            *[int(x) for x in self.encoders],
            *[int(x) for x in self.setpoints],
            *[int(x) for x in self.motor_flags],
        )

    @classmethod
    def decode_payload(cls, payload: bytes) -> StateMsg:
        if len(payload) != _STATE.size:
            raise ProtocolError(f"STATE payload must be {_STATE.size} bytes, got {len(payload)}")
        v = _STATE.unpack(payload)
        n = N_JOINTS
        return cls(
            tick=v[0],
            status=v[1],
            exec_seg_id=v[2],
            elapsed_ticks=v[3],
            fill=v[4],
            next_seg_id=v[5],
            encoders=np.array(v[6 : 6 + n], dtype=np.int64),
            setpoints=np.array(v[6 + n : 6 + 2 * n], dtype=np.int64),
            motor_flags=np.array(v[6 + 2 * n : 6 + 3 * n], dtype=np.int64),
        )


def encode_hello(version: int = PROTOCOL_VERSION) -> bytes:
    return bytes((version,))


def encode_clear(next_seg_id: int) -> bytes:
    return _CLEAR.pack(next_seg_id)


def decode_clear(payload: bytes) -> int:
    if len(payload) != _CLEAR.size:
        raise ProtocolError(f"CLEAR payload must be {_CLEAR.size} bytes, got {len(payload)}")
    return _CLEAR.unpack(payload)[0]


REPLY_DECODERS = {
    HELLO_REPLY: HelloReplyMsg.decode_payload,
    ACK: AckMsg.decode_payload,
    NAK: NakMsg.decode_payload,
    STATE: StateMsg.decode_payload,
}


def decode_reply(frame: Frame) -> HelloReplyMsg | AckMsg | NakMsg | StateMsg:
    """Firmware -> host message of a frame; ProtocolError for unknown types or bad payloads."""
    decoder = REPLY_DECODERS.get(frame.type)
    if decoder is None:
        raise ProtocolError(f"unknown firmware message type 0x{frame.type:02x}")
    return decoder(frame.payload)
