"""The serial protocol between the dacoop host and its robots (version 1), as pure functions.

On the wire every frame is ``00 | COBS(payload) | 00``; the payload is

    version u8 (=1) | type u8 | robot id u8 | sequence u16 | body | CRC-16/CCITT-FALSE u16

with multi-byte fields little-endian and the CRC taken over everything before it. Host to
robot the robot id is the addressee (255 addresses every robot); robot to host it is the
sender. docs/protocol.md is the full manual (bodies, units, sequence and watchdog rules,
example frames); this module is its executable form and imports nothing beyond the
standard library, so firmware authors can read it as a reference.

    >>> frame = encode(HeadingCommand(heading_rad=1.5708, speed_mps=0.3), robot_id=1, seq=7)
    >>> decoder = FrameDecoder()
    >>> [(f.robot_id, f.seq, f.msg.speed_mps) for f in decoder.feed(frame)]
    [(1, 7, 0.3)]
"""

from __future__ import annotations

import binascii
import enum
import math
import numbers
import struct
from dataclasses import dataclass
from typing import Callable, Union

PROTOCOL_VERSION = 1
BROADCAST_ID = 255
"""Robot id that addresses every robot (host to robot only)."""
SEQ_MODULUS = 1 << 16
WATCHDOG_TIMEOUT_S = 0.3
"""A robot stops by itself when no valid HeadingCommand has arrived for this long."""
TELEMETRY_HZ = 20.0
"""The rate at which a robot sends Telemetry unasked (15 to 30 Hz is within the contract)."""
MAX_FRAME_BYTES = 64
"""Longest COBS-encoded frame (delimiters excluded) a receiver buffers; longer is noise."""

ANGLE_UNITS_PER_RAD = 32768 / math.pi
"""Angles travel as int16 "binary angles": one unit is pi / 32768 rad, range [-pi, pi)."""
SPEED_UNITS_PER_MPS = 1000
"""Speeds travel in mm/s."""
VOLTAGE_UNITS_PER_V = 1000
"""Voltages travel in mV."""

_HEADER = struct.Struct("<BBBH")
_CRC = struct.Struct("<H")
_FRAME_OVERHEAD = _HEADER.size + _CRC.size


class RobotState(enum.IntEnum):
    """What a robot is doing, as reported in Telemetry."""

    IDLE = 0
    """Powered up or e-stop cleared, no command since: wheels still."""
    MOVING = 1
    """Tracking the latest HeadingCommand."""
    STOPPED = 2
    """A Stop arrived; wheels still until a newer HeadingCommand."""
    ESTOPPED = 3
    """An EStop arrived; wheels still, commands ignored until ClearEStop."""
    WATCHDOG = 4
    """No HeadingCommand for WATCHDOG_TIMEOUT_S; wheels still until the next one."""


@dataclass(frozen=True)
class HeadingCommand:
    """Track heading_rad (world frame, counter-clockwise from +x) at speed_mps (>= 0)."""

    heading_rad: float
    speed_mps: float


@dataclass(frozen=True)
class Stop:
    """Stop the wheels and hold until a newer HeadingCommand."""


@dataclass(frozen=True)
class EStop:
    """Emergency stop: latched, every command ignored until ClearEStop."""


@dataclass(frozen=True)
class ClearEStop:
    """Release an e-stop; the robot goes IDLE and waits for a new HeadingCommand."""


@dataclass(frozen=True)
class Heartbeat:
    """The host is alive: the robot answers with one Telemetry at once (not a watchdog feed)."""


@dataclass(frozen=True)
class Telemetry:
    """Robot to host: what the robot applies now and the last host sequence it accepted."""

    applied_heading_rad: float
    """Heading reference the PID tracks now (the last accepted command's)."""
    speed_mps: float
    """Forward speed applied now, in [-32.768, 32.767] m/s."""
    battery_v: float
    """Battery voltage, in [0, 65.535] V."""
    state: RobotState
    last_seq: int
    """Sequence number of the last host frame the robot accepted (0 before any)."""


Message = Union[HeadingCommand, Stop, EStop, ClearEStop, Heartbeat, Telemetry]


@dataclass(frozen=True)
class Frame:
    """One decoded frame: who it concerns, its sequence number, and the message."""

    robot_id: int
    seq: int
    msg: Message


@dataclass
class DecoderStats:
    """Counts of what a FrameDecoder has seen; every bad frame lands in exactly one counter."""

    frames_ok: int = 0
    crc_errors: int = 0
    bad_length: int = 0
    """Payload too short, COBS structure broken, or body length wrong for its type."""
    unknown_type: int = 0
    bad_version: int = 0
    bad_value: int = 0
    """Well-formed frame with a field outside its range (an unknown robot state)."""
    oversize: int = 0
    """Runs of more than MAX_FRAME_BYTES bytes without a delimiter."""

    @property
    def bad_frames(self) -> int:
        return (
            self.crc_errors + self.bad_length + self.unknown_type
            + self.bad_version + self.bad_value + self.oversize
        )


# --- field codecs ----------------------------------------------------------------------------


def check_int(name: str, value: int, low: int, high: int) -> int:
    """value as an int (numpy integers welcome); ValueError naming `name` otherwise."""
    integral = isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if not integral or not low <= value <= high:
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    return int(value)


def _fixed(name: str, value: float, units_per_si: float, low: int, high: int) -> int:
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value!r}")
    units = round(value * units_per_si)
    if not low <= units <= high:
        raise ValueError(
            f"{name} must be in [{low / units_per_si:g}, {high / units_per_si:g}], got {value!r}"
        )
    return units


def _angle_to_units(name: str, angle_rad: float) -> int:
    if not math.isfinite(angle_rad):
        raise ValueError(f"{name} must be finite, got {angle_rad!r}")
    # The modulo wraps any angle into the int16 range, i.e. into [-pi, pi).
    return (round(angle_rad * ANGLE_UNITS_PER_RAD) + 32768) % 65536 - 32768


_HEADING_BODY = struct.Struct("<hH")
_TELEMETRY_BODY = struct.Struct("<hhHBH")


def _pack_heading(msg: HeadingCommand) -> bytes:
    return _HEADING_BODY.pack(
        _angle_to_units("heading_rad", msg.heading_rad),
        _fixed("speed_mps", msg.speed_mps, SPEED_UNITS_PER_MPS, 0, 65535),
    )


def _unpack_heading(body: bytes) -> HeadingCommand:
    heading, speed = _HEADING_BODY.unpack(body)
    return HeadingCommand(heading / ANGLE_UNITS_PER_RAD, speed / SPEED_UNITS_PER_MPS)


def _pack_telemetry(msg: Telemetry) -> bytes:
    return _TELEMETRY_BODY.pack(
        _angle_to_units("applied_heading_rad", msg.applied_heading_rad),
        _fixed("speed_mps", msg.speed_mps, SPEED_UNITS_PER_MPS, -32768, 32767),
        _fixed("battery_v", msg.battery_v, VOLTAGE_UNITS_PER_V, 0, 65535),
        RobotState(msg.state),
        check_int("last_seq", msg.last_seq, 0, SEQ_MODULUS - 1),
    )


def _unpack_telemetry(body: bytes) -> Telemetry:
    heading, speed, battery, state, last_seq = _TELEMETRY_BODY.unpack(body)
    return Telemetry(
        heading / ANGLE_UNITS_PER_RAD, speed / SPEED_UNITS_PER_MPS, battery / VOLTAGE_UNITS_PER_V,
        RobotState(state), last_seq,
    )


@dataclass(frozen=True)
class _Codec:
    type_id: int
    body_size: int
    pack: Callable[[Message], bytes]
    unpack: Callable[[bytes], Message]


def _empty(cls: type) -> tuple[Callable[[Message], bytes], Callable[[bytes], Message]]:
    return (lambda msg: b""), (lambda body: cls())


_CODECS: dict[type, _Codec] = {
    HeadingCommand: _Codec(0x01, _HEADING_BODY.size, _pack_heading, _unpack_heading),
    Stop: _Codec(0x02, 0, *_empty(Stop)),
    EStop: _Codec(0x03, 0, *_empty(EStop)),
    ClearEStop: _Codec(0x04, 0, *_empty(ClearEStop)),
    Heartbeat: _Codec(0x05, 0, *_empty(Heartbeat)),
    Telemetry: _Codec(0x81, _TELEMETRY_BODY.size, _pack_telemetry, _unpack_telemetry),
}
_BY_TYPE_ID = {codec.type_id: codec for codec in _CODECS.values()}
MESSAGE_TYPES: dict[type, int] = {cls: codec.type_id for cls, codec in _CODECS.items()}
"""Message class -> its type byte."""


# --- CRC, COBS, sequence numbers --------------------------------------------------------------


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


def cobs_encode(data: bytes) -> bytes:
    """Consistent Overhead Byte Stuffing: the result has no zero bytes and is len(data) + 1
    (+1 per 254 bytes) long."""
    out = bytearray()
    block = bytearray()
    for byte in data:
        if byte == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(byte)
            if len(block) == 254:
                out.append(0xFF)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Inverse of cobs_encode; None when data is not a valid COBS encoding."""
    out = bytearray()
    i = 0
    while i < len(data):
        code = data[i]
        end = i + code
        if code == 0 or end > len(data):
            return None
        out += data[i + 1:end]
        i = end
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


def seq_newer(seq: int, than: int) -> bool:
    """True when seq comes after `than` in the wrapping u16 sequence (RFC 1982 arithmetic):
    up to 32767 steps ahead is newer, so 0 is newer than 65535."""
    return 0 < (seq - than) % SEQ_MODULUS < SEQ_MODULUS // 2


# --- frames -----------------------------------------------------------------------------------


def encode(msg: Message, robot_id: int, seq: int) -> bytes:
    """The wire bytes of one frame, delimiters included. Raises ValueError naming a field that
    is out of range (robot_id 0..255, seq 0..65535, the message's own fields)."""
    codec = _CODECS.get(type(msg))
    if codec is None:
        raise ValueError(f"cannot encode {type(msg).__name__}: not a protocol message")
    header = _HEADER.pack(
        PROTOCOL_VERSION, codec.type_id,
        check_int("robot_id", robot_id, 0, 255), check_int("seq", seq, 0, SEQ_MODULUS - 1),
    )
    payload = header + codec.pack(msg)
    payload += _CRC.pack(crc16(payload))
    return b"\x00" + cobs_encode(payload) + b"\x00"


class FrameDecoder:
    """Turns a byte stream into frames. Never raises on any input: bad frames are counted in
    `stats` and skipped, and decoding resumes at the next zero byte. Holds at most
    MAX_FRAME_BYTES of a partial frame. Not thread-safe: one decoder per reading thread."""

    def __init__(self) -> None:
        self.stats = DecoderStats()
        self._buffer = bytearray()
        self._overflowed = False

    def reset(self) -> None:
        """Forget a partial frame (after reopening a port); the stats are kept."""
        self._buffer.clear()
        self._overflowed = False

    def feed(self, data: bytes) -> list[Frame]:
        """The frames completed by data, in order."""
        data = bytes(data)
        frames: list[Frame] = []
        start = 0
        while True:
            zero = data.find(0, start)
            self._append(data[start:] if zero < 0 else data[start:zero])
            if zero < 0:
                return frames
            self._end_frame(frames)
            start = zero + 1

    def _append(self, chunk: bytes) -> None:
        if self._overflowed or not chunk:
            return
        if len(self._buffer) + len(chunk) > MAX_FRAME_BYTES:
            self.stats.oversize += 1
            self._buffer.clear()
            self._overflowed = True
        else:
            self._buffer += chunk

    def _end_frame(self, frames: list[Frame]) -> None:
        if self._buffer:
            frame = self._parse(cobs_decode(bytes(self._buffer)))
            if frame is not None:
                self.stats.frames_ok += 1
                frames.append(frame)
        self.reset()

    def _parse(self, payload: bytes | None) -> Frame | None:
        stats = self.stats
        if payload is None or len(payload) < _FRAME_OVERHEAD:
            stats.bad_length += 1
            return None
        (crc,) = _CRC.unpack_from(payload, len(payload) - _CRC.size)
        if crc != crc16(payload[:-_CRC.size]):
            stats.crc_errors += 1
            return None
        version, type_id, robot_id, seq = _HEADER.unpack_from(payload)
        if version != PROTOCOL_VERSION:
            stats.bad_version += 1
            return None
        codec = _BY_TYPE_ID.get(type_id)
        if codec is None:
            stats.unknown_type += 1
            return None
        body = payload[_HEADER.size:-_CRC.size]
        if len(body) != codec.body_size:
            stats.bad_length += 1
            return None
        try:
            msg = codec.unpack(body)
        except ValueError:  # an enum value this version does not define
            stats.bad_value += 1
            return None
        return Frame(robot_id, seq, msg)
