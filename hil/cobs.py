"""Consistent Overhead Byte Stuffing (Cheshire & Baker, 1999).

An encoded block contains no 0x00 byte, so 0x00 delimits frames on the wire.
Overhead is one byte per started 254 bytes of input.
"""

from __future__ import annotations


class CobsError(ValueError):
    """The input is not a valid COBS encoding."""


def encode(data: bytes | bytearray) -> bytes:
    """COBS-encode ``data`` (without the trailing 0x00 delimiter)."""
    out = bytearray()
    segs = bytes(data).split(b"\x00")
    last = len(segs) - 1
    for k, seg in enumerate(segs):
        n = len(seg)
        pos = 0
        while n - pos >= 254:   # full blocks: code 0xFF, no zero consumed
            out.append(0xFF)
            out += seg[pos:pos + 254]
            pos += 254
        if pos < n or k < last or n == 0:
            out.append(n - pos + 1)
            out += seg[pos:]
    return bytes(out)


def decode(block: bytes | bytearray) -> bytes:
    """Decode one COBS block (delimiter already removed); raises :class:`CobsError`."""
    block = bytes(block)
    out = bytearray()
    pos = 0
    n = len(block)
    if n == 0:
        raise CobsError("empty block")
    while pos < n:
        code = block[pos]
        if code == 0:
            raise CobsError(f"zero byte at {pos}")
        end = pos + code
        if end > n:
            raise CobsError("code runs past the end of the block")
        chunk = block[pos + 1 : end]
        if 0 in chunk:
            raise CobsError("zero byte inside a block")
        out += chunk
        pos = end
        if code != 0xFF and pos < n:
            out.append(0)
    return bytes(out)


def max_encoded_len(n: int) -> int:
    """Upper bound of ``len(encode(x))`` for ``len(x) == n``."""
    return n + n // 254 + 1
