"""Protocol codec and stream decoder: round trips, CRC, resynchronisation, fuzzing."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from katana_driver import protocol as proto


def test_crc_check_value():
    assert proto.crc32(b"123456789") == 0xCBF43926  # CRC-32/ISO-HDLC


def make_segment(seg_id=7, flags=proto.FLAG_FIRST, rng=None):
    rng = rng or np.random.default_rng(0)
    coeffs = rng.normal(size=(5, 4)) * np.array([30000.0, 50.0, 1.0, 0.01])
    return proto.SegmentMsg(seg_id=seg_id, duration_ticks=13, coeffs=coeffs, flags=flags, after_id=3)


def test_segment_round_trip_keeps_fixed_point_precision():
    msg = make_segment()
    frame = proto.encode_frame(9, proto.SEGMENT, msg.encode_payload())
    (decoded_frame,) = proto.StreamDecoder().feed(frame)
    assert (decoded_frame.seq, decoded_frame.type) == (9, proto.SEGMENT)
    back = proto.SegmentMsg.decode_payload(decoded_frame.payload)
    assert (back.seg_id, back.duration_ticks, back.flags, back.after_id) == (7, 13, proto.FLAG_FIRST, 3)
    resolution = 2.0 ** -np.array(proto.FIXED_POINT_BITS)
    assert np.all(np.abs(back.coeffs - msg.coeffs) <= resolution / 2 + 1e-12)
    # position error at the end of a 10 s segment (1000 ticks) stays below 1e-3 count
    k = 1000.0 ** np.arange(4)
    assert np.max(np.abs((back.coeffs - msg.coeffs) @ k)) < 1e-3


def test_state_ack_nak_hello_round_trip():
    state = proto.StateMsg(
        tick=123456,
        status=proto.ST_MOVING,
        exec_seg_id=42,
        elapsed_ticks=3,
        fill=9,
        next_seg_id=50,
        encoders=np.array([1, -2, 30000, 4, 5]),
        setpoints=np.array([6, 7, 8, -9, 10]),
        motor_flags=np.array([1, 0, 2, 0, 4]),
    )
    for msg in (
        state,
        proto.AckMsg(proto.SEGMENT, 41, 9, 16),
        proto.NakMsg(proto.SEGMENT, proto.E_SEQUENCE, 40, 8),
        proto.HelloReplyMsg(1, 5, 16, 10, 77),
    ):
        mtype = {
            proto.StateMsg: proto.STATE,
            proto.AckMsg: proto.ACK,
            proto.NakMsg: proto.NAK,
            proto.HelloReplyMsg: proto.HELLO_REPLY,
        }[type(msg)]
        (frame,) = proto.StreamDecoder().feed(proto.encode_frame(1, mtype, msg.encode_payload()))
        back = proto.decode_reply(frame)
        for name in msg.__dataclass_fields__:
            assert np.array_equal(getattr(back, name), getattr(msg, name)), name


def test_decoder_resyncs_after_garbage_and_bad_crc():
    good = [proto.encode_frame(i, proto.GET_STATE) for i in range(3)]
    broken = bytearray(proto.encode_frame(99, proto.STOP))
    broken[-1] ^= 0xFF  # bad CRC
    stream = b"\x00\xa5garbage\xa5\x5a\xff" + good[0] + bytes(broken) + good[1] + b"\xa5" + good[2]
    dec = proto.StreamDecoder()
    frames = []
    for k in range(0, len(stream), 3):  # byte-wise arrival in small chunks
        frames += dec.feed(stream[k : k + 3])
    assert [f.seq for f in frames] == [0, 1, 2]
    assert dec.stats.crc_errors >= 1


def test_bad_payloads_raise_protocol_error():
    with pytest.raises(proto.ProtocolError, match="SEGMENT payload"):
        proto.SegmentMsg.decode_payload(b"\x00" * 10)
    with pytest.raises(proto.ProtocolError, match="unknown firmware message type"):
        proto.decode_reply(proto.Frame(0, 0x7F, b""))
    with pytest.raises(proto.ProtocolError, match="duration"):
        proto.SegmentMsg(1, 0, np.zeros((5, 4))).encode_payload()
    with pytest.raises(proto.ProtocolError, match="fit"):
        proto.SegmentMsg(1, 1, np.full((5, 4), 1e30)).encode_payload()


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=600), st.integers(0, 2**32 - 1))
def test_fuzz_host_side_decoder_never_crashes(data, seed):
    """Random bytes, and random bytes around valid firmware frames, into the host's decoder."""
    rng = np.random.default_rng(seed)
    ack = proto.encode_frame(5, proto.ACK, proto.AckMsg(proto.SEGMENT, 1, 2, 16).encode_payload())
    cut = int(rng.integers(0, len(data) + 1))
    stream = data[:cut] + ack + data[cut:]
    dec = proto.StreamDecoder()
    frames = []
    pos = 0
    while pos < len(stream):
        n = int(rng.integers(1, 64))
        frames += dec.feed(stream[pos : pos + n])
        pos += n
    for frame in frames:
        try:
            proto.decode_reply(frame)
        except proto.ProtocolError:
            pass
    assert any(f.type == proto.ACK and f.payload == ack[proto.HEADER_LEN : -proto.CRC_LEN] for f in frames)


def test_lost_bytes_never_let_a_different_frame_through():
    """Segment frames with one byte in 500 lost, in random chunks: every frame delivered was sent.

    A lost byte shifts the rest of its frame, so the decoder checks the CRC of a body that ends
    in the next frame's first bytes. With protocol version 1's CRC-16 about one such check in
    40,000 passed (a segment with shifted coefficients, refused by the firmware's limit check or,
    worse, executed); this stream makes about 140,000 of them.
    """
    rng = np.random.default_rng(7)
    frames = [
        proto.encode_frame(i & 0xFF, proto.SEGMENT, make_segment(seg_id=i, flags=0, rng=rng).encode_payload())
        for i in range(2000)
    ]
    sent = set(frames)
    stream = np.frombuffer(b"".join(frames), dtype=np.uint8)
    delivered = damaged = crc_errors = 0
    for _ in range(230):
        received = stream[rng.random(stream.size) >= 2e-3].tobytes()
        dec = proto.StreamDecoder()
        pos = 0
        while pos < len(received):
            n = int(rng.integers(1, 400))
            for f in dec.feed(received[pos : pos + n]):
                delivered += 1
                damaged += proto.encode_frame(f.seq, f.type, f.payload) not in sent
            pos += n
        crc_errors += dec.stats.crc_errors
    assert crc_errors > 130_000  # the stream did exercise the check
    assert delivered > 0.6 * 230 * len(frames)
    assert damaged == 0
