"""The serial protocol: COBS, CRC, every message's round trip, and a decoder that survives
any byte stream without ever accepting a frame that was not sent."""

from __future__ import annotations

import math
import random
import re
import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dacoop.robots.protocol import (
    ANGLE_UNITS_PER_RAD,
    BROADCAST_ID,
    MAX_FRAME_BYTES,
    ClearEStop,
    EStop,
    Frame,
    FrameDecoder,
    HeadingCommand,
    Heartbeat,
    RobotState,
    Stop,
    Telemetry,
    cobs_decode,
    cobs_encode,
    crc16,
    encode,
    seq_newer,
)

DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

angles = st.floats(-10.0, 10.0, allow_nan=False)
messages = st.one_of(
    st.builds(HeadingCommand, angles, st.floats(0.0, 65.535)),
    st.just(Stop()),
    st.just(EStop()),
    st.just(ClearEStop()),
    st.just(Heartbeat()),
    st.builds(
        Telemetry, angles, st.floats(-32.768, 32.767), st.floats(0.0, 65.535),
        st.sampled_from(RobotState), st.integers(0, 65535),
    ),
)
frames = st.builds(Frame, st.integers(0, 255), st.integers(0, 65535), messages)


def wire(frame: Frame) -> bytes:
    return encode(frame.msg, frame.robot_id, frame.seq)


def decode_all(data: bytes) -> list[Frame]:
    return FrameDecoder().feed(data)


def reframe(payload: bytes) -> bytes:
    """A frame around payload with its CRC recomputed, to forge well-checked bad frames."""
    payload += struct.pack("<H", crc16(payload))
    return b"\x00" + cobs_encode(payload) + b"\x00"


def assert_same_message(got: Frame, sent: Frame) -> None:
    """Equal up to the fixed-point resolution of each field."""
    assert (got.robot_id, got.seq, type(got.msg)) == (sent.robot_id, sent.seq, type(sent.msg))
    if isinstance(sent.msg, HeadingCommand):
        heading_error = math.remainder(got.msg.heading_rad - sent.msg.heading_rad, 2 * math.pi)
        assert abs(heading_error) <= 0.5 / ANGLE_UNITS_PER_RAD + 1e-12
        assert got.msg.speed_mps == pytest.approx(sent.msg.speed_mps, abs=0.0005 + 1e-12)
    elif isinstance(sent.msg, Telemetry):
        heading_error = math.remainder(
            got.msg.applied_heading_rad - sent.msg.applied_heading_rad, 2 * math.pi
        )
        assert abs(heading_error) <= 0.5 / ANGLE_UNITS_PER_RAD + 1e-12
        assert got.msg.speed_mps == pytest.approx(sent.msg.speed_mps, abs=0.0005 + 1e-12)
        assert got.msg.battery_v == pytest.approx(sent.msg.battery_v, abs=0.0005 + 1e-12)
        assert (got.msg.state, got.msg.last_seq) == (sent.msg.state, sent.msg.last_seq)
    else:
        assert got.msg == sent.msg


# --- building blocks --------------------------------------------------------------------------


def test_crc_check_value():
    assert crc16(b"123456789") == 0x29B1


@pytest.mark.parametrize(
    "raw, encoded",
    [
        (b"", b"\x01"),
        (b"\x00", b"\x01\x01"),
        (b"\x00\x00", b"\x01\x01\x01"),
        (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
        (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
        (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
        (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255)) + b"\x01"),
        (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    ],
)
def test_cobs_known_encodings(raw, encoded):
    assert cobs_encode(raw) == encoded
    assert cobs_decode(encoded) == raw


@given(st.binary(max_size=600))
def test_cobs_round_trip_has_no_zero_bytes(raw):
    encoded = cobs_encode(raw)
    assert 0 not in encoded
    assert len(encoded) <= len(raw) + 1 + len(raw) // 254
    assert cobs_decode(encoded) == raw


def test_cobs_decode_rejects_a_code_past_the_end():
    assert cobs_decode(b"\x05\x11\x22") is None


def test_sequence_numbers_wrap():
    assert seq_newer(1, 0) and seq_newer(0, 65535) and seq_newer(10, 65530)
    assert not seq_newer(5, 5)
    assert not seq_newer(65535, 0)
    assert seq_newer(32767, 0) and not seq_newer(32768, 0)


# --- messages ---------------------------------------------------------------------------------


@given(frames)
def test_every_message_round_trips(frame):
    data = wire(frame)
    (got,) = decode_all(data)
    assert_same_message(got, frame)
    assert wire(got) == data  # decoding lands exactly on the fixed-point grid


def test_numpy_numbers_are_accepted():
    data = encode(HeadingCommand(np.float32(0.5), np.float64(0.2)), np.uint8(3), np.int64(7))
    assert data == encode(HeadingCommand(0.5, 0.2), 3, 7)


def test_wire_sizes():
    assert len(encode(HeadingCommand(1.0, 0.3), 1, 1)) == 14  # 11-byte payload + COBS + 2 zeros
    assert len(encode(Stop(), 1, 1)) == 10
    assert len(encode(Telemetry(0.0, 0.0, 7.4, RobotState.IDLE, 0), 1, 1)) == 19


def test_angles_are_sent_wrapped():
    (a,) = decode_all(encode(HeadingCommand(3 * math.pi / 2, 0.1), 1, 1))
    assert a.msg.heading_rad == pytest.approx(-math.pi / 2)
    (b,) = decode_all(encode(HeadingCommand(math.pi, 0.1), 1, 1))
    assert b.msg.heading_rad == pytest.approx(-math.pi)  # [-pi, pi): pi is sent as -pi


@pytest.mark.parametrize(
    "msg, robot_id, seq, field",
    [
        (Stop(), 256, 0, "robot_id"),
        (Stop(), -1, 0, "robot_id"),
        (Stop(), 1, 65536, "seq"),
        (HeadingCommand(0.0, -0.1), 1, 0, "speed_mps"),
        (HeadingCommand(0.0, 70.0), 1, 0, "speed_mps"),
        (HeadingCommand(math.nan, 0.1), 1, 0, "heading_rad"),
        (Telemetry(0.0, 0.0, -1.0, RobotState.IDLE, 0), 1, 0, "battery_v"),
        (Telemetry(0.0, 0.0, 7.0, RobotState.IDLE, 70000), 1, 0, "last_seq"),
        ("stop", 1, 0, "str"),
    ],
)
def test_encode_names_the_bad_field(msg, robot_id, seq, field):
    with pytest.raises(ValueError, match=field):
        encode(msg, robot_id, seq)


# --- the decoder on bad input -----------------------------------------------------------------


def test_each_kind_of_bad_frame_is_counted_once():
    good = encode(Stop(), 1, 1)
    decoder = FrameDecoder()
    bad_crc = bytearray(good)
    bad_crc[-2] ^= 0x01
    stream = (
        bytes(bad_crc)
        + reframe(bytes([2, 0x02, 1, 1, 0]))  # version 2
        + reframe(bytes([1, 0x42, 1, 1, 0]))  # type 0x42
        + reframe(bytes([1, 0x02, 1, 1, 0, 0xAA]))  # Stop with a body byte
        + reframe(bytes([1, 0x81, 1, 1, 0]) + struct.pack("<hhHBH", 0, 0, 7400, 9, 0))  # state 9
        + b"\x00\x03\x01\x00"  # payload shorter than header + CRC
        + b"\x00" + b"\x55" * (MAX_FRAME_BYTES + 1) + b"\x00"
        + b"\x00\x00\x00"  # idle line: not frames at all
        + good
    )
    assert decoder.feed(stream) == [Frame(1, 1, Stop())]
    s = decoder.stats
    assert (s.crc_errors, s.bad_version, s.unknown_type, s.bad_length, s.bad_value, s.oversize) == (
        1, 1, 1, 2, 1, 1,
    )
    assert (s.bad_frames, s.frames_ok) == (7, 1)


def test_a_long_run_of_noise_is_dropped_and_the_next_frame_kept():
    decoder = FrameDecoder()
    for _ in range(100):
        assert decoder.feed(b"\x7f" * 1000) == []
    assert decoder.feed(encode(Heartbeat(), 3, 9)) == [Frame(3, 9, Heartbeat())]
    assert decoder.stats.oversize == 1


def test_reset_drops_a_partial_frame():
    data = encode(Stop(), 1, 1)
    decoder = FrameDecoder()
    decoder.feed(data[:5])
    decoder.reset()
    assert decoder.feed(data[5:]) == []
    assert decoder.feed(data) == [Frame(1, 1, Stop())]


@given(st.binary(max_size=400))
def test_random_bytes_never_raise_nor_yield_a_frame(noise):
    assert decode_all(noise) == []


@given(st.binary(max_size=300), frames)
def test_a_frame_after_any_garbage_is_received(garbage, frame):
    (got,) = decode_all(garbage + wire(frame))
    assert wire(got) == wire(frame)


@given(st.lists(st.tuples(frames, st.binary(max_size=40)), max_size=8), st.data())
def test_concatenated_frames_arrive_in_order_whatever_the_chunking(pairs, data):
    stream = b"".join(garbage + wire(frame) for frame, garbage in pairs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = FrameDecoder()
    got = []
    for start, end in zip([0] + cuts, cuts + [len(stream)]):
        got += decoder.feed(stream[start:end])
    assert [wire(f) for f in got] == [wire(f) for f, _ in pairs]


@given(frames, frames, st.data())
def test_a_truncated_frame_is_dropped(frame, after, data):
    sent = wire(frame)
    # Keep the leading zero and lose at least one byte before the closing zero.
    cut = data.draw(st.integers(1, len(sent) - 2))
    got = decode_all(sent[:cut] + wire(after))
    assert [wire(f) for f in got] == [wire(after)]


def flip(data: bytes, bits: list[int]) -> bytes:
    out = bytearray(data)
    for bit in bits:
        out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


@given(frames, st.data())
def test_payload_errors_of_up_to_three_bits_are_always_detected(frame, data):
    """CRC-16/CCITT-FALSE has Hamming distance 4 at these lengths: a guarantee, not a rate."""
    payload = cobs_decode(wire(frame)[1:-1])
    bit_indices = st.integers(0, 8 * len(payload) - 1)
    bits = data.draw(st.lists(bit_indices, min_size=1, max_size=3, unique=True))
    assert decode_all(b"\x00" + cobs_encode(flip(payload, bits)) + b"\x00") == []


@given(frames, st.data())
def test_payload_error_bursts_of_up_to_16_bits_are_always_detected(frame, data):
    payload = cobs_decode(wire(frame)[1:-1])
    length = data.draw(st.integers(1, 16))
    start = data.draw(st.integers(0, 8 * len(payload) - length))
    inner = data.draw(st.lists(st.integers(start, start + length - 1), max_size=14))
    bits = sorted({start, start + length - 1, *inner})  # a burst: its first and last bit flipped
    assert decode_all(b"\x00" + cobs_encode(flip(payload, bits)) + b"\x00") == []


# Fixed examples: a flip in a COBS code byte rearranges the payload, which a 16-bit CRC then
# misses with probability 1 / 65536, so a random search could (very rarely) find one.
@settings(derandomize=True)
@given(frames, frames, frames, st.data())
def test_a_corrupted_frame_is_dropped_and_its_neighbours_kept(before, frame, after, data):
    sent = wire(frame)
    body_bits = range(8, 8 * (len(sent) - 1))  # between the delimiters
    bits = data.draw(st.lists(st.sampled_from(body_bits), min_size=1, max_size=3, unique=True))
    got = decode_all(wire(before) + flip(sent, bits) + wire(after))
    assert [wire(f) for f in got] == [wire(before), wire(after)]


def test_no_false_accept_in_20000_corrupted_frames():
    """Seeded bulk check: 1 to 3 flipped bits anywhere between the delimiters."""
    rng = random.Random(20240613)
    decoder = FrameDecoder()
    sentinel = encode(Heartbeat(), BROADCAST_ID, 1)
    for i in range(20000):
        msg = rng.choice([
            HeadingCommand(rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 0.4)),
            Stop(),
            EStop(),
            Telemetry(rng.uniform(-3, 3), rng.uniform(-0.4, 0.4), 7.4, RobotState.MOVING, i),
        ])
        sent = encode(msg, rng.randrange(255), i)
        corrupted = flip(sent, rng.sample(range(8, 8 * (len(sent) - 1)), rng.randint(1, 3)))
        assert decoder.feed(corrupted + sentinel) == [Frame(BROADCAST_ID, 1, Heartbeat())]
    assert decoder.stats.frames_ok == 20000
    assert decoder.stats.bad_frames >= 20000


# --- the manual's examples --------------------------------------------------------------------

DOC_EXAMPLES = [
    Frame(1, 7, HeadingCommand(math.pi / 2, 0.3)),
    Frame(2, 0, HeadingCommand(-math.pi / 4, 0.25)),
    Frame(1, 8, Stop()),
    Frame(BROADCAST_ID, 9, EStop()),
    Frame(1, 10, ClearEStop()),
    Frame(BROADCAST_ID, 11, Heartbeat()),
    Frame(1, 42, Telemetry(math.pi / 2, 0.3, 7.4, RobotState.MOVING, 7)),
]


def test_the_docs_example_frames_decode_to_what_they_say():
    text = DOC.read_text()

    def hex_lines(label: str) -> list[bytes]:
        pattern = rf"^\s*{label}\s+((?:[0-9a-f]{{2}} ?)+)$"
        return [bytes.fromhex(h) for h in re.findall(pattern, text, re.M)]

    wires, payloads = hex_lines("wire"), hex_lines("payload")
    assert len(wires) == len(payloads) == len(DOC_EXAMPLES)
    for wire_bytes, payload, expected in zip(wires, payloads, DOC_EXAMPLES):
        (got,) = decode_all(wire_bytes)
        assert_same_message(got, expected)
        assert wire_bytes == wire(expected)
        assert cobs_decode(wire_bytes[1:-1]) == payload
