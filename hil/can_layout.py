"""CAN layout of the annfw link: identifiers, payload packing, segmentation.

Identifier (11-bit standard)::

    bit 10      direction: 0 = host -> target, 1 = target -> host
    bits 9..7   node id (0..7), so up to 8 targets share one bus
    bits 6..0   message type & 0x7F (the direction bit is the type's bit 7)

NACK (type 0xFF) therefore uses ID ``0x400 | node << 7 | 0x7F``.

Data bytes of a classic (<= 8 byte) frame::

    byte 0      seq: low 8 bits of the message's sequence number
    byte 1      PCI: 0x00 single frame        payload = bytes 2..DLC-1 (0..6 bytes)
                     0x40 first segment       byte 2 = payload length L,
                                              bytes 3..7 = first 5 bytes of the stream
                     0x80 | k consecutive k   bytes 2..7 = next 6 bytes (k = 1..63)

A segmented message carries ``payload || check`` as its stream, where the
check is ``crc32le(type u8 | seq8 u8 | payload)`` (CRC-32/ISO-HDLC, the same
function as the UART frames), so that buses
without a bus CRC (slcan over a UART or socket, virtual buses) and frames from
two interleaved messages cannot produce a wrong message.  Single frames carry
no check of their own; on slcan the ASCII hex parser and the fixed DLC of each
message type are their only protection (see docs/hil-protocol.md).
"""

from __future__ import annotations

import struct
from collections import deque
from dataclasses import dataclass, field

from .crc import crc32
from .protocol import MAX_PAYLOAD, Message

DIR_BIT = 0x400
NODE_SHIFT = 7
SINGLE_MAX = 6
FIRST_DATA = 5
CONS_DATA = 6
MAX_SEGMENTS = 63
PCI_SINGLE = 0x00
PCI_FIRST = 0x40
PCI_CONS = 0x80
LATE_WINDOW = 16  # a message up to this many seqs behind the last one is "late"


class CanLayoutError(ValueError):
    """A CAN frame does not follow the annfw layout."""


def can_id(msg_type: int, node: int = 0) -> int:
    """11-bit identifier of ``msg_type`` sent to/from ``node``."""
    if not 0 <= node <= 7:
        raise CanLayoutError("node id must be 0..7")
    return (DIR_BIT if msg_type & 0x80 else 0) | (node << NODE_SHIFT) | (msg_type & 0x7F)


def split_id(arb_id: int) -> tuple[int, int]:
    """``(msg_type, node)`` of an identifier."""
    if not 0 <= arb_id <= 0x7FF:
        raise CanLayoutError("not an 11-bit identifier")
    t = (arb_id & 0x7F) | (0x80 if arb_id & DIR_BIT else 0)
    return t, (arb_id >> NODE_SHIFT) & 7


def _check(msg_type: int, seq8: int, payload: bytes) -> bytes:
    return struct.pack("<I", crc32(bytes([msg_type & 0xFF, seq8 & 0xFF]) + payload))


def segment(msg: Message, node: int = 0) -> list[tuple[int, bytes]]:
    """CAN frames ``(arbitration_id, data)`` that carry ``msg``."""
    arb = can_id(msg.type, node)
    s = msg.seq & 0xFF
    p = bytes(msg.payload)
    if len(p) <= SINGLE_MAX:
        return [(arb, bytes([s, PCI_SINGLE]) + p)]
    stream = p + _check(msg.type, s, p)
    frames = [(arb, bytes([s, PCI_FIRST, len(p)]) + stream[:FIRST_DATA])]
    k = 1
    for off in range(FIRST_DATA, len(stream), CONS_DATA):
        frames.append((arb, bytes([s, PCI_CONS | k]) + stream[off : off + CONS_DATA]))
        k += 1
    if k - 1 > MAX_SEGMENTS:
        raise CanLayoutError("message too long for CAN segmentation")
    return frames


def n_segments(payload_len: int) -> int:
    if payload_len <= SINGLE_MAX:
        return 1
    rest = payload_len + 4 - FIRST_DATA
    return 1 + (rest + CONS_DATA - 1) // CONS_DATA


@dataclass
class ReassemblyStats:
    messages: int = 0
    check_errors: int = 0
    lost_segments: int = 0   # messages abandoned because a segment was missing
    duplicates: int = 0      # duplicate segments / repeated single frames ignored
    malformed: int = 0
    late: int = 0            # complete messages older than the last one on that id


@dataclass
class _Partial:
    seq8: int
    length: int
    data: bytearray
    next_k: int


@dataclass
class Reassembler:
    """Rebuild messages from CAN frames; tolerant of loss, delay and duplication.

    CAN carries only the low byte of the seq; the receiver extends it to the
    16-bit value nearest to the last one seen on that identifier.  A message
    equal to, or at most ``LATE_WINDOW`` behind, the last one on its identifier
    is dropped as a duplicate or late frame; anything else is accepted (a jump
    is a resync, e.g. after a target reset).
    """

    node: int | None = None
    # Drop repeats and late messages per identifier.  Only sound when one
    # identifier carries one contiguous sequence (tests, a telemetry-only
    # stream): the link's seq is shared by all identifiers of a sender, so the
    # host transport leaves this off and its session deduplicates instead.
    dedupe: bool = True
    stats: ReassemblyStats = field(default_factory=ReassemblyStats)
    # the payload length of every message lost to a missing segment or a failed check since
    # the caller last cleared it (the session re-asks for a damaged reply at once)
    damaged: deque = field(default_factory=lambda: deque(maxlen=64))
    _partial: dict[int, _Partial] = field(default_factory=dict)
    _last_seq: dict[int, int] = field(default_factory=dict)
    _first: dict[int, tuple[int, int]] = field(default_factory=dict)  # id -> (seq8, length) of its last first segment

    def _lost(self, part: "_Partial") -> None:
        self.stats.lost_segments += 1
        self.damaged.append(part.length)

    def reset(self) -> None:
        """Forget partial messages and seq history (after a target reset)."""
        self._partial.clear()
        self._last_seq.clear()
        self._first.clear()

    def _extend(self, arb: int, s8: int) -> int:
        last = self._last_seq.get(arb)
        if last is None:
            return s8
        cand = (last & ~0xFF) | s8
        # choose the candidate nearest to last (mod 2**16)
        best = min((cand - 0x100, cand, cand + 0x100), key=lambda c: abs(c - last))
        return best & 0xFFFF

    def _accept(self, arb: int, msg_type: int, seq16: int, payload: bytes) -> Message | None:
        last = self._last_seq.get(arb)
        if last is not None and self.dedupe:
            d = (seq16 - last) & 0xFFFF
            if d == 0:
                self.stats.duplicates += 1
                return None
            if d >= 0x10000 - LATE_WINDOW:  # just behind the last one: late or repeated
                self.stats.late += 1
                return None
        self._last_seq[arb] = seq16
        self.stats.messages += 1
        return Message(msg_type, seq16, payload)

    def feed(self, arb_id: int, data: bytes, is_extended: bool = False) -> Message | None:
        """Process one frame; returns a message once complete, else ``None``."""
        data = bytes(data)
        if is_extended or arb_id > 0x7FF or len(data) < 2:
            self.stats.malformed += 1
            return None
        msg_type, node = split_id(arb_id)
        if self.node is not None and node != self.node:
            return None
        s8, pci = data[0], data[1]
        if pci == PCI_SINGLE:
            return self._accept(arb_id, msg_type, self._extend(arb_id, s8), data[2:])
        if pci == PCI_FIRST:
            if len(data) < 3 or data[2] <= SINGLE_MAX or data[2] > MAX_PAYLOAD:
                self.stats.malformed += 1
                return None
            if arb_id in self._partial:
                old = self._partial[arb_id]
                if old.seq8 == s8 and old.next_k == 1 and bytes(old.data) == data[3:]:
                    self.stats.duplicates += 1
                    return None
                self._lost(old)
            self._partial[arb_id] = _Partial(s8, data[2], bytearray(data[3:]), 1)
            self._first[arb_id] = (s8, data[2])
            return None
        if pci & 0xC0 == PCI_CONS:
            k = pci & 0x3F
            part = self._partial.get(arb_id)
            if part is None and self._first.get(arb_id, (None, 0))[0] != s8:
                # a segment of a message whose first segment never came: lost, counted once
                # (its other segments then match and count as strays)
                length = self._first.get(arb_id, (None, MAX_PAYLOAD))[1]
                self._first[arb_id] = (s8, length)
                self.stats.lost_segments += 1
                self.damaged.append(length)
                return None
            if part is None or part.seq8 != s8:
                self.stats.duplicates += 1 if part is None else 0
                if part is not None:
                    self._lost(part)
                    del self._partial[arb_id]
                return None
            if k < part.next_k:  # a repeat of a segment already taken (duplicated or late)
                self.stats.duplicates += 1
                return None
            if k != part.next_k:
                self._lost(part)
                del self._partial[arb_id]
                return None
            part.data += data[2:]
            part.next_k += 1
            need = part.length + 4
            if len(part.data) < need:
                return None
            del self._partial[arb_id]
            payload, chk = bytes(part.data[: part.length]), bytes(part.data[part.length : need])
            if len(part.data) != need or _check(msg_type, s8, payload) != chk:
                self.stats.check_errors += 1
                self.damaged.append(part.length)
                return None
            return self._accept(arb_id, msg_type, self._extend(arb_id, s8), payload)
        self.stats.malformed += 1
        return None
