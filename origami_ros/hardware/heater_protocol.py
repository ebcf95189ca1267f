"""The heater board's wire protocol, version 1 (``docs/heater_protocol.md`` is its reference).

Frame (all multi-byte fields little endian)::

    A5 5A | VER | SEQ | TYPE | LEN | PAYLOAD (LEN bytes) | CRC_L CRC_H

``VER`` = :data:`PROTOCOL_VERSION`; ``SEQ`` chosen by the host, echoed by the board; ``CRC`` =
CRC-16/CCITT-FALSE (polynomial 0x1021, initial 0xFFFF, no reflection, no final XOR) over
``VER .. PAYLOAD``. Temperatures are int16 centi-degrees Celsius; -32768 means "no reading:
thermistor open", 32767 "thermistor shorted". Both sides use this module; the board emulator and
a real board's firmware implement the same document.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass, field

from origami_ros.hardware.crc import crc16_msb

__all__ = ['PROTOCOL_VERSION', 'SOF', 'MsgType', 'Nack', 'crc16_ccitt', 'encode_frame',
           'FrameParser', 'Frame', 'BoardInfo', 'BoardState', 'ChannelState',
           'encode_set', 'decode_set', 'encode_state', 'decode_state', 'encode_hello_reply',
           'decode_hello_reply', 'centi', 'from_centi', 'BOARD_FLAGS', 'CHANNEL_FLAGS',
           'T_OPEN', 'T_SHORT']

PROTOCOL_VERSION = 1
SOF = b'\xa5\x5a'
MAX_PAYLOAD = 250
T_OPEN, T_SHORT = -32768, 32767


class MsgType:
    """Message types: host -> board below 0x80, board -> host from 0x80."""

    HELLO = 0x01          # -> HELLO_REPLY
    SET = 0x02            # enable + setpoints -> STATE
    GET_STATE = 0x03      # -> STATE
    SET_WATCHDOG = 0x04   # u16 ms -> STATE
    CLEAR_FAULTS = 0x05   # -> STATE
    HELLO_REPLY = 0x81
    STATE = 0x82
    NACK = 0x7F


class Nack:
    """NACK error codes."""

    BAD_CRC = 1
    BAD_VERSION = 2
    UNKNOWN_TYPE = 3
    BAD_LENGTH = 4
    OUT_OF_RANGE = 5
    FAULTED = 6          # SET with enable while a fault is latched (clear it first)
    NAMES = {1: 'bad CRC', 2: 'bad version', 3: 'unknown type', 4: 'bad length',
             5: 'value out of range', 6: 'fault latched (CLEAR_FAULTS first)'}


#: board flags (STATE byte 0)
BOARD_FLAGS = {0: 'enabled', 1: 'watchdog_lapsed', 2: 'overtemp', 3: 'fault_latched'}
#: channel flags
CHANNEL_FLAGS = {0: 'thermistor_open', 1: 'thermistor_short', 2: 'heating', 3: 'overtemp'}


def crc16_ccitt(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE (check value of ``b'123456789'``: 0x29B1)."""
    return crc16_msb(data, 0x1021, crc)


def encode_frame(msg_type: int, payload: bytes = b'', seq: int = 0,
                 version: int = PROTOCOL_VERSION) -> bytes:
    """One complete frame."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f'payload of {len(payload)} bytes, at most {MAX_PAYLOAD}')
    body = bytes([version & 0xFF, seq & 0xFF, msg_type & 0xFF, len(payload)]) + bytes(payload)
    return SOF + body + struct.pack('<H', crc16_ccitt(body))


@dataclass(frozen=True)
class Frame:
    """A received frame (``crc_ok`` false: the checksum did not match)."""

    version: int
    seq: int
    type: int
    payload: bytes
    crc_ok: bool = True


class FrameParser:
    """Bytes in, frames out (resynchronises on the next ``A5 5A`` after garbage)."""

    def __init__(self) -> None:
        self.buf = bytearray()
        self.dropped = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Append ``data``; return every complete frame (bad CRC ones with ``crc_ok`` false)."""
        self.buf.extend(data)
        out = []
        while True:
            i = self.buf.find(SOF)
            if i < 0:
                keep = 1 if self.buf[-1:] == SOF[:1] else 0
                self.dropped += len(self.buf) - keep
                del self.buf[:len(self.buf) - keep]
                return out
            if i:
                self.dropped += i
                del self.buf[:i]
            if len(self.buf) < 8:
                return out
            n = self.buf[5]
            total = 8 + n
            if n > MAX_PAYLOAD:
                del self.buf[:2]
                self.dropped += 2
                continue
            if len(self.buf) < total:
                return out
            body = bytes(self.buf[2:6 + n])
            crc = struct.unpack_from('<H', self.buf, 6 + n)[0]
            del self.buf[:total]
            out.append(Frame(body[0], body[1], body[2], body[4:], crc16_ccitt(body) == crc))


def centi(t_c: float) -> int:
    """DegC -> int16 centi-degrees (clamped short of the sentinels)."""
    return max(-32767, min(32766, int(round(float(t_c) * 100.0))))


def from_centi(v: int) -> float:
    """int16 centi-degrees -> degC (the sentinels: -inf for open, +inf for shorted)."""
    if v == T_OPEN:
        return float('-inf')
    if v == T_SHORT:
        return float('inf')
    return v / 100.0


# payloads ----------------------------------------------------------------------------------
def encode_set(enable: bool, setpoints_c: Sequence[float]) -> bytes:
    """SET payload: ``u8 enable, u8 n, n x i16 setpoint``."""
    sp = [centi(t) for t in setpoints_c]
    return struct.pack(f'<BB{len(sp)}h', 1 if enable else 0, len(sp), *sp)


def decode_set(payload: bytes) -> tuple[bool, list[float]]:
    """Inverse of :func:`encode_set`; ``ValueError`` on a bad length."""
    if len(payload) < 2 or len(payload) != 2 + 2 * payload[1]:
        raise ValueError('bad SET length')
    n = payload[1]
    return bool(payload[0]), [v / 100.0 for v in struct.unpack_from(f'<{n}h', payload, 2)]


@dataclass(frozen=True)
class BoardInfo:
    """HELLO_REPLY: ``u8 protocol, u16 firmware, u8 channels, u16 watchdog_ms, i16 hard_max``."""

    protocol: int
    firmware: int
    channels: int
    watchdog_ms: int
    hard_max_c: float


def encode_hello_reply(info: BoardInfo) -> bytes:
    """HELLO_REPLY payload of a :class:`BoardInfo`."""
    return struct.pack('<BHBHh', info.protocol, info.firmware, info.channels, info.watchdog_ms,
                       centi(info.hard_max_c))


def decode_hello_reply(payload: bytes) -> BoardInfo:
    """HELLO_REPLY payload -> :class:`BoardInfo` (``ValueError`` on a bad length)."""
    if len(payload) != 8:
        raise ValueError(f'HELLO_REPLY of {len(payload)} bytes, expected 8')
    p, fw, n, wd, hm = struct.unpack('<BHBHh', payload)
    return BoardInfo(p, fw, n, wd, hm / 100.0)


@dataclass(frozen=True)
class ChannelState:
    """One heater channel: ``i16 temperature, i16 setpoint, u8 duty (0..255), u8 flags``."""

    temperature_c: float
    setpoint_c: float
    duty: float
    flags: int

    def flag(self, name: str) -> bool:
        """Whether the named flag is set."""
        bit = {v: k for k, v in CHANNEL_FLAGS.items()}[name]
        return bool(self.flags & (1 << bit))


@dataclass(frozen=True)
class BoardState:
    """STATE: ``u8 board flags, u32 uptime_ms, u8 n, n x channel``."""

    flags: int
    uptime_ms: int
    channels: tuple[ChannelState, ...] = field(default_factory=tuple)

    def flag(self, name: str) -> bool:
        """Whether the named flag is set."""
        bit = {v: k for k, v in BOARD_FLAGS.items()}[name]
        return bool(self.flags & (1 << bit))

    @property
    def temperatures(self) -> list[float]:
        """Every channel's reading, degC."""
        return [c.temperature_c for c in self.channels]

    @property
    def duties(self) -> list[float]:
        """Every channel's duty, 0..1."""
        return [c.duty for c in self.channels]


def encode_state(state: BoardState, raw_temps: list[int] | None = None) -> bytes:
    """STATE payload (``raw_temps``: int16 readings as they are, sentinels included)."""
    out = bytearray(struct.pack('<BIB', state.flags, state.uptime_ms & 0xFFFFFFFF,
                                len(state.channels)))
    for i, c in enumerate(state.channels):
        t = raw_temps[i] if raw_temps is not None else centi(c.temperature_c)
        out += struct.pack('<hhBB', t, centi(c.setpoint_c),
                           max(0, min(255, int(round(c.duty * 255)))), c.flags)
    return bytes(out)


def decode_state(payload: bytes) -> BoardState:
    """STATE payload -> :class:`BoardState` (``ValueError`` on a bad length)."""
    if len(payload) < 6 or len(payload) != 6 + 6 * payload[5]:
        raise ValueError(f'STATE of {len(payload)} bytes does not match its channel count')
    flags, up, n = struct.unpack_from('<BIB', payload, 0)
    chans = []
    for i in range(n):
        t, sp, duty, f = struct.unpack_from('<hhBB', payload, 6 + 6 * i)
        chans.append(ChannelState(from_centi(t), sp / 100.0, duty / 255.0, f))
    return BoardState(flags, up, tuple(chans))
