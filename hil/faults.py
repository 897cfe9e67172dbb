"""Fault injection with ground truth, for tests and ``--fault-rate P --seed S``.

Serial: each byte is, with probability P, corrupted (1..3 bits flipped),
dropped, preceded by an inserted random byte, or delayed (the stream stalls;
a serial line never reorders).  CAN: each frame is, with probability P,
dropped, delayed (it may arrive after later frames), or duplicated.

:class:`GroundTruth` holds the messages that really were on the wire (decoded
from the clean stream before corruption), so a receiver can count accepted
messages that are not genuine: ``undetected`` faults.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

from .protocol import Message

BYTE_FAULTS = ("corrupt", "drop", "insert", "delay")
FRAME_FAULTS = ("drop", "delay", "duplicate")


@dataclass
class FaultCounts:
    """How many faults of each kind were injected, and into how many frames."""

    by_kind: Counter = field(default_factory=Counter)
    units_in: int = 0          # bytes or CAN frames seen
    frames_hit: int = 0        # frames (delimiter-separated) that got a data fault

    @property
    def total(self) -> int:
        return sum(self.by_kind.values())

    def as_dict(self) -> dict[str, Any]:
        return {"injected": dict(self.by_kind), "total": self.total,
                "units_in": self.units_in, "frames_hit": self.frames_hit}


class ByteFaultInjector:
    """Applies byte faults at ``rate`` with a seeded RNG."""

    def __init__(self, rate: float, seed: int = 0, max_delay: float = 0.002,
                 kinds: tuple[str, ...] = BYTE_FAULTS) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ValueError("fault rate must be within [0, 1]")
        self.rate = rate
        self.rng = random.Random(seed)
        self.max_delay = max_delay
        self.kinds = kinds
        self.counts = FaultCounts()
        self._frame_hit = False

    def apply(self, data: bytes) -> list[tuple[float, bytes]]:
        """Faulty version of ``data`` as ``[(stall_before_s, chunk), ...]``."""
        self.counts.units_in += len(data)
        if self.rate == 0.0:
            return [(0.0, bytes(data))]
        parts: list[tuple[float, bytes]] = []
        cur = bytearray()
        stall = 0.0
        rng = self.rng
        i = 0
        n = len(data)
        nxt = self._next_gap()
        while i < n:
            if nxt > 0:  # copy the clean run up to the next fault
                take = min(nxt, n - i)
                chunk = data[i : i + take]
                if self._frame_hit and 0 in chunk:
                    self._frame_hit = False
                cur += chunk
                i += take
                nxt -= take
                continue
            b = data[i]
            kind = rng.choice(self.kinds)
            self.counts.by_kind[kind] += 1
            if kind != "delay" and not self._frame_hit:
                self.counts.frames_hit += 1
                self._frame_hit = True
            if kind == "corrupt":
                mask = 0
                while mask == 0:
                    mask = rng.getrandbits(8) & rng.getrandbits(8) | (1 << rng.randrange(8))
                cur.append(b ^ mask)
            elif kind == "insert":
                cur.append(rng.randrange(256))
                cur.append(b)
            elif kind == "delay":
                parts.append((stall, bytes(cur)))
                cur = bytearray([b])
                stall = rng.uniform(0, self.max_delay)
            # "drop": nothing appended
            if b == 0:
                self._frame_hit = False
            i += 1
            nxt = self._next_gap()
        parts.append((stall, bytes(cur)))
        return _merge(parts)

    def _next_gap(self) -> int:
        """Bytes until the next fault (geometric with parameter ``rate``)."""
        if self.rate >= 1.0:
            return 0
        u = self.rng.random()
        return int(math.log(1.0 - u) / math.log(1.0 - self.rate))


def _merge(parts: list[tuple[float, bytes]]) -> list[tuple[float, bytes]]:
    """Normalise to (stall, chunk) pairs: a stall entry applies to the next chunk."""
    out: list[tuple[float, bytes]] = []
    stall = 0.0
    for d, chunk in parts:
        stall += d
        if chunk:
            out.append((stall, chunk))
            stall = 0.0
    return out or [(0.0, b"")]


class CanFaultInjector:
    """Drops, delays or duplicates CAN frames at ``rate``."""

    def __init__(self, rate: float, seed: int = 0, max_delay: float = 0.005,
                 kinds: tuple[str, ...] = FRAME_FAULTS) -> None:
        if not 0.0 <= rate <= 1.0:
            raise ValueError("fault rate must be within [0, 1]")
        self.rate = rate
        self.rng = random.Random(seed)
        self.max_delay = max_delay
        self.kinds = kinds
        self.counts = FaultCounts()

    def apply(self, frame: Any) -> list[tuple[float, Any]]:
        """``[(delay_s, frame), ...]`` to deliver instead of ``frame``."""
        self.counts.units_in += 1
        if self.rate == 0.0 or self.rng.random() >= self.rate:
            return [(0.0, frame)]
        kind = self.rng.choice(self.kinds)
        self.counts.by_kind[kind] += 1
        self.counts.frames_hit += 1
        if kind == "drop":
            return []
        if kind == "duplicate":
            return [(0.0, frame), (self.rng.uniform(0, self.max_delay), frame)]
        return [(self.rng.uniform(0, self.max_delay), frame)]


class GroundTruth:
    """Multiset of the genuine messages; ``verify`` consumes one match."""

    def __init__(self) -> None:
        self._expected: Counter = Counter()
        self.genuine = 0
        self.undetected = 0

    def expect(self, msgs: list[Message]) -> None:
        self._expected.update(msgs)

    def verify(self, msg: Message) -> bool:
        if self._expected[msg] > 0:
            self._expected[msg] -= 1
            self.genuine += 1
            return True
        # a retransmitted/duplicated message that was already consumed is genuine
        # only if it was ever expected; a never-sent message is an undetected fault
        if msg in self._expected:
            self.genuine += 1
            return True
        self.undetected += 1
        return False
