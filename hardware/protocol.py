"""The wire protocol between the host and the rig's microcontroller (firmware in ``hardware/firmware/``).

Framing
    Every message is one frame: ``COBS(payload + crc) + b"\\x00"``. ``payload`` is
    ``type (u8) | seq (u16) | body``, ``crc`` the CRC-16/CCITT-FALSE of ``payload``
    (``binascii.crc_hqx(payload, 0xFFFF)``). All integers are little-endian. COBS removes every
    zero byte from the frame, so ``0x00`` only ever delimits frames and a receiver resynchronises at
    the next delimiter after any corruption.

Exchange
    The host speaks first and the device answers each valid frame with exactly one frame carrying
    the same ``seq``: ``HELLO`` -> ``INFO``; ``ARM``, ``DISARM``, ``COMMAND``, ``CLEAR_FAULT`` ->
    ``STATE`` (or ``NACK`` with a reason). A frame that fails COBS, CRC, length or type checks is
    counted (``STATE.rx_errors`` on the device, :attr:`Decoder.errors` on the host) and never acted
    on. The host matches each answer to the sequence number it waits for and drops (and counts)
    any other: a late answer to a timed-out request is never taken for the current one.

Messages (body layouts; ``n`` = number of channels, at most :data:`MAX_CHANNELS`)
    ========== ====== ====================================================================
    HELLO      0x01   protocol u8
    ARM        0x02   (empty)
    DISARM     0x03   (empty)
    COMMAND    0x04   n u8, servo pulse width u16 x n (microseconds)
    CLEAR_FAULT 0x05  (empty) - clears a latched over-pressure trip once the pressure is back
    INFO       0x81   protocol u8, firmware major/minor/patch u8 x 3, board id u32,
                      watchdog period u16 (ms), n u8, servo min u16, servo max u16 (us),
                      hard pressure limit u16 (ADC counts)
    STATE      0x84   device time u32 (us), flags u16, rx_errors u16, n u8,
                      pressure u16 x n (raw ADC counts), servo u16 x n (us)
    NACK       0x8F   reason u8 (:class:`Nack`)
    ========== ====== ====================================================================

``hardware/protocol_vectors.txt`` holds encoded frames (valid and corrupt) that both this module's
tests and the firmware's host tests check, so the two ends cannot drift apart.
"""

from __future__ import annotations

import binascii
import struct
from collections import Counter
from dataclasses import dataclass, field
from enum import IntEnum, IntFlag
from importlib.resources import files
from pathlib import Path

from cobs import cobs

__all__ = [
    "PROTOCOL_VERSION", "MAX_CHANNELS", "MAX_FRAME", "VECTORS", "MsgType", "Flag", "Nack",
    "Hello", "Arm", "Disarm", "Command", "ClearFault", "Info", "State", "NackMsg", "Message",
    "FrameError", "crc16", "encode", "decode", "Decoder", "describe_flags",
]

PROTOCOL_VERSION = 1
MAX_CHANNELS = 4
#: Longest encoded frame (the largest payload, CRC, COBS overhead and the delimiter), bytes.
MAX_FRAME = 64
#: The shared test-vector file.
VECTORS = Path(str(files("softpneu.hardware") / "protocol_vectors.txt"))


class MsgType(IntEnum):
    HELLO = 0x01
    ARM = 0x02
    DISARM = 0x03
    COMMAND = 0x04
    CLEAR_FAULT = 0x05
    INFO = 0x81
    STATE = 0x84
    NACK = 0x8F


class Flag(IntFlag):
    """Device status bits in ``STATE.flags``."""

    ARMED = 0x01  # commands reach the servos
    WATCHDOG = 0x02  # the communication watchdog closed the valves (cleared by the next ARM)
    OVERPRESSURE = 0x04  # hard pressure limit tripped (latched until CLEAR_FAULT below the limit)
    BOOT = 0x08  # not armed since power-up (safe state)
    HW_RESET = 0x10  # the last reset came from the hardware watchdog
    SENSOR_FAULT = 0x20  # a pressure reading at the ADC rail (sensor unplugged or shorted)


class Nack(IntEnum):
    """Why the device refused a frame."""

    VERSION = 1  # HELLO with a protocol version the firmware does not speak
    NOT_ARMED = 2  # COMMAND while disarmed
    TRIPPED = 3  # ARM while the over-pressure trip is latched
    LENGTH = 4  # a body of the wrong length for its type
    TYPE = 5  # a type the device does not accept
    RANGE = 6  # a servo pulse outside the configured range, or a wrong channel count
    STILL_HIGH = 7  # CLEAR_FAULT while the pressure is still above the hard limit


def describe_flags(flags: int) -> str:
    """``"ARMED|OVERPRESSURE"`` for a flags word (``"-"`` for none)."""
    names = [f.name for f in Flag if flags & f]
    return "|".join(names) if names else "-"


# --- messages -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Hello:
    seq: int
    protocol: int = PROTOCOL_VERSION
    TYPE = MsgType.HELLO


@dataclass(frozen=True)
class Arm:
    seq: int
    TYPE = MsgType.ARM


@dataclass(frozen=True)
class Disarm:
    seq: int
    TYPE = MsgType.DISARM


@dataclass(frozen=True)
class ClearFault:
    seq: int
    TYPE = MsgType.CLEAR_FAULT


@dataclass(frozen=True)
class Command:
    seq: int
    servo_us: tuple[int, ...]
    TYPE = MsgType.COMMAND


@dataclass(frozen=True)
class Info:
    seq: int
    protocol: int
    firmware: tuple[int, int, int]
    board_id: int
    watchdog_ms: int
    channels: int
    servo_min_us: int
    servo_max_us: int
    hard_limit_counts: int
    TYPE = MsgType.INFO

    @property
    def firmware_version(self) -> str:
        return ".".join(str(v) for v in self.firmware)


@dataclass(frozen=True)
class State:
    seq: int
    t_us: int
    flags: int
    rx_errors: int
    pressure_counts: tuple[int, ...]
    servo_us: tuple[int, ...]
    TYPE = MsgType.STATE

    @property
    def armed(self) -> bool:
        return bool(self.flags & Flag.ARMED)


@dataclass(frozen=True)
class NackMsg:
    seq: int
    reason: int
    TYPE = MsgType.NACK


Message = Hello | Arm | Disarm | ClearFault | Command | Info | State | NackMsg

_EMPTY = {MsgType.ARM: Arm, MsgType.DISARM: Disarm, MsgType.CLEAR_FAULT: ClearFault}
_INFO = struct.Struct("<BBBBIHBHHH")
_STATE_HEAD = struct.Struct("<IHHB")
_HEAD = struct.Struct("<BH")


class FrameError(ValueError):
    """A frame that must not be acted on. ``reason``: cobs, crc, length, type, value, overflow."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


def crc16(data: bytes) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


def _u16(name: str, v: int) -> int:
    if not isinstance(v, int) or not 0 <= v <= 0xFFFF:
        raise ValueError(f"{name} must be an integer in [0, 65535], not {v!r}")
    return v


def _channels(name: str, values: tuple[int, ...]) -> bytes:
    if not 1 <= len(values) <= MAX_CHANNELS:
        raise ValueError(f"{name} must have 1..{MAX_CHANNELS} channels, not {len(values)}")
    return struct.pack(f"<{len(values)}H", *(_u16(name, v) for v in values))


def _body(msg: Message) -> bytes:
    if isinstance(msg, Hello):
        return bytes([msg.protocol & 0xFF])
    if isinstance(msg, Arm | Disarm | ClearFault):
        return b""
    if isinstance(msg, Command):
        return bytes([len(msg.servo_us)]) + _channels("servo_us", msg.servo_us)
    if isinstance(msg, Info):
        return _INFO.pack(msg.protocol, *msg.firmware, msg.board_id, msg.watchdog_ms, msg.channels,
                          msg.servo_min_us, msg.servo_max_us, msg.hard_limit_counts)
    if isinstance(msg, State):
        if len(msg.pressure_counts) != len(msg.servo_us):
            raise ValueError("pressure_counts and servo_us must have the same number of channels")
        return (_STATE_HEAD.pack(msg.t_us & 0xFFFFFFFF, msg.flags, min(msg.rx_errors, 0xFFFF),
                                 len(msg.servo_us))
                + _channels("pressure_counts", msg.pressure_counts) + _channels("servo_us", msg.servo_us))
    if isinstance(msg, NackMsg):
        return bytes([msg.reason])
    raise TypeError(f"not a protocol message: {msg!r}")


def encode(msg: Message) -> bytes:
    """The frame for ``msg``, delimiter included."""
    payload = _HEAD.pack(msg.TYPE, _u16("seq", msg.seq)) + _body(msg)
    return cobs.encode(payload + struct.pack("<H", crc16(payload))) + b"\x00"


def _split_channels(body: bytes, at: int, n: int, count: int, what: str) -> list[tuple[int, ...]]:
    if not 1 <= n <= MAX_CHANNELS:
        raise FrameError("value", f"{what}: {n} channels (1..{MAX_CHANNELS})")
    if len(body) != at + 2 * n * count:
        raise FrameError("length", f"{what}: body of {len(body)} bytes for {n} channels")
    vals = struct.unpack_from(f"<{n * count}H", body, at)
    return [tuple(vals[i * n:(i + 1) * n]) for i in range(count)]


def decode(frame: bytes) -> Message:
    """Decode one frame (without its delimiter). Raises :class:`FrameError` for anything invalid."""
    if len(frame) + 1 > MAX_FRAME:
        raise FrameError("overflow", f"frame of {len(frame)} bytes (at most {MAX_FRAME - 1})")
    try:
        raw = cobs.decode(frame)
    except cobs.DecodeError as e:
        raise FrameError("cobs", f"COBS: {e}") from None
    if len(raw) < _HEAD.size + 2:
        raise FrameError("length", f"frame of {len(raw)} bytes is shorter than header and CRC")
    payload, (crc,) = raw[:-2], struct.unpack("<H", raw[-2:])
    if crc16(payload) != crc:
        raise FrameError("crc", f"CRC {crc:#06x} != {crc16(payload):#06x}")
    kind, seq = _HEAD.unpack_from(payload)
    body = payload[_HEAD.size:]
    try:
        t = MsgType(kind)
    except ValueError:
        raise FrameError("type", f"unknown message type {kind:#04x}") from None

    def need(n: int) -> None:
        if len(body) != n:
            raise FrameError("length", f"{t.name}: body of {len(body)} bytes, expected {n}")

    if t in _EMPTY:
        need(0)
        return _EMPTY[t](seq)
    if t is MsgType.HELLO:
        need(1)
        return Hello(seq, body[0])
    if t is MsgType.NACK:
        need(1)
        return NackMsg(seq, body[0])
    if t is MsgType.COMMAND:
        if not body:
            raise FrameError("length", "COMMAND: empty body")
        (servo,) = _split_channels(body, 1, body[0], 1, "COMMAND")
        return Command(seq, servo)
    if t is MsgType.INFO:
        need(_INFO.size)
        p, a, b, c, board, wd, n, smin, smax, hard = _INFO.unpack(body)
        return Info(seq, p, (a, b, c), board, wd, n, smin, smax, hard)
    # STATE
    if len(body) < _STATE_HEAD.size:
        raise FrameError("length", f"STATE: body of {len(body)} bytes")
    t_us, flags, rx_errors, n = _STATE_HEAD.unpack_from(body)
    pressure, servo = _split_channels(body, _STATE_HEAD.size, n, 2, "STATE")
    return State(seq, t_us, flags, rx_errors, pressure, servo)


@dataclass
class Decoder:
    """Incremental decoder for a byte stream: :meth:`feed` bytes, get the valid messages.

    Invalid frames are dropped and counted in :attr:`errors` by reason (``cobs``, ``crc``,
    ``length``, ``type``, ``value``, ``overflow``); an over-long run of bytes without a delimiter is
    discarded up to the next delimiter (a line of noise cannot grow the buffer without bound).
    """

    errors: Counter = field(default_factory=Counter)
    frames: int = 0
    _buf: bytearray = field(default_factory=bytearray)
    _overflow: bool = False

    def feed(self, data: bytes) -> list[Message]:
        out: list[Message] = []
        start = 0
        while True:
            end = data.find(b"\x00", start)
            if end < 0:
                self._buf += data[start:]
                if len(self._buf) >= MAX_FRAME:
                    self._buf.clear()
                    self._overflow = True
                return out
            chunk, start = bytes(self._buf) + data[start:end], end + 1
            self._buf.clear()
            if self._overflow:
                self._overflow = False
                self.errors["overflow"] += 1
                continue
            if not chunk:
                continue  # back-to-back delimiters (a sender flushing) carry nothing
            try:
                out.append(decode(chunk))
                self.frames += 1
            except FrameError as e:
                self.errors[e.reason] += 1

    @property
    def rejected(self) -> int:
        return sum(self.errors.values())
