"""CRC-32/ISO-HDLC (the zlib/Ethernet CRC), as used on every annfw link frame.

Parameters (Rocksoft model): width 32, poly 0x04C11DB7, init 0xFFFFFFFF,
refin true, refout true, xorout 0xFFFFFFFF, check("123456789") = 0xCBF43926.

``crc32`` uses :func:`zlib.crc32` (same parameters, C speed); ``crc32_nibble``
is the 16-entry-table form the firmware uses, kept here so the two can be
tested against each other.
"""

from __future__ import annotations

import zlib

POLY_REFLECTED = 0xEDB88320
CHECK_VALUE = 0xCBF43926

_NIBBLE_TABLE = []
for _n in range(16):
    _c = _n
    for _ in range(4):
        _c = (_c >> 1) ^ POLY_REFLECTED if _c & 1 else _c >> 1
    _NIBBLE_TABLE.append(_c)
NIBBLE_TABLE: tuple[int, ...] = tuple(_NIBBLE_TABLE)


def crc32(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """CRC-32/ISO-HDLC of ``data``; pass a previous result as ``crc`` to continue."""
    return zlib.crc32(data, crc) & 0xFFFFFFFF


def crc32_nibble(data: bytes | bytearray | memoryview, crc: int = 0) -> int:
    """Same CRC computed with the firmware's 4-bit table (slow; for tests)."""
    c = crc ^ 0xFFFFFFFF
    for b in bytes(data):
        c ^= b
        c = (c >> 4) ^ NIBBLE_TABLE[c & 0xF]
        c = (c >> 4) ^ NIBBLE_TABLE[c & 0xF]
    return c ^ 0xFFFFFFFF
