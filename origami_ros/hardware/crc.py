"""The 16-bit CRC both serial protocols use (no rclpy): MSB first, not reflected, no final XOR.

The Dynamixel Protocol 2.0 (polynomial 0x8005, start 0: the servo emulators) and the heater
board's CRC-16/CCITT-FALSE (0x1021, start 0xFFFF: ``docs/heater_protocol.md``) differ only in
the polynomial and the start value.
"""
from __future__ import annotations

__all__ = ['crc16_msb']


def crc16_msb(data: bytes, poly: int, crc: int) -> int:
    """The CRC of ``data`` with polynomial ``poly`` from start value ``crc`` (bitwise, MSB first).

    Args:
        data: the bytes.
        poly: the generator polynomial without its x^16 term (e.g. 0x8005, 0x1021).
        crc: the start value (or the CRC of the bytes before ``data``).

    Returns:
        The 16-bit CRC.
    """
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ poly) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc
