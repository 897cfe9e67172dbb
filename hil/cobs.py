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
    data = bytes(data)
    pos = 0
    n = len(data)
    while True:
        # longest run of non-zero bytes, at most 254
        end = pos
        limit = min(n, pos + 254)
        while end < limit and data[end] != 0:
            end += 1
        out.append(end - pos + 1)
        out += data[pos:end]
        if end == n:
            break
        if end - pos == 254:
            pos = end  # block full, no zero consumed
            if pos == n:
                break
        else:
            pos = end + 1  # skip the zero
            if pos == n:
                out.append(1)  # data ended with a zero
                break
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
