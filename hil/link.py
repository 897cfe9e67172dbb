"""Host side of an annfw link session: handshake, requests, counters, resets.

:class:`LinkSession` talks to any :class:`~hil.transport.MessageTransport`
(serial or CAN, board or simulated target) and never waits without a timeout.

Counters (``LinkSession.counters``):

* ``frames_sent`` / ``frames_received``: messages sent / accepted.
* ``crc_errors``: frames dropped for a bad CRC-32 (UART) or segment check (CAN).
* ``timeouts``: request attempts that got no answer in time.
* ``retries``: requests re-sent (same seq; the target answers from its cache
  and does not execute a PIL step twice).
* ``lost_frames``: gaps in the target's sequence of unsolicited messages
  (telemetry, announcements, status) plus requests that failed all retries.
* ``resets``: target resets seen (an unsolicited IDENTITY mid-session).
"""

from __future__ import annotations

import hashlib
import struct
import time
from collections import deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

from . import PROTOCOL_VERSION
from .protocol import (
    RESPONSE_OF, Identity, Message, Mode, MsgType, ParamValue, PilStep, ProtocolError,
    Result, Status,
)
from .transport import MessageTransport

WATCHDOG_PARAM = 0xF0  # ANNFW_PARAM_WATCHDOG_MS, owned by the link layer
UNSOLICITED = (MsgType.TELEMETRY, MsgType.STATUS_EVENT, MsgType.IDENTITY)


class LinkError(Exception):
    """Base class of link-session failures."""


class LinkTimeout(LinkError):
    """No answer after all retries."""


class LinkNack(LinkError):
    """The target refused a request."""

    def __init__(self, request: int, code: int) -> None:
        try:
            name = Result(code).name
        except ValueError:
            name = str(code)
        super().__init__(f"target refused 0x{request:02X}: {name}")
        self.request = request
        self.code = code


class TargetReset(LinkError):
    """The target announced itself again: it was reset mid-session."""

    def __init__(self, identity: Identity) -> None:
        super().__init__("target reset detected (new handshake)")
        self.identity = identity


class IdentityMismatch(LinkError):
    """The firmware was not generated from the files the harness was given."""


@dataclass
class LinkCounters:
    frames_sent: int = 0
    frames_received: int = 0
    crc_errors: int = 0
    framing_errors: int = 0
    timeouts: int = 0
    retries: int = 0
    lost_frames: int = 0
    resets: int = 0
    nacks: int = 0
    stale: int = 0
    duplicates: int = 0
    undetected: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True)
class ExpectedIdentity:
    """What the harness was given: SHA-256 of the model and of the board file."""

    model_sha256: bytes
    board_sha256: bytes

    @classmethod
    def from_files(cls, model: str | Path, board: str | Path) -> "ExpectedIdentity":
        return cls(sha256_file(model), sha256_file(board))


def sha256_file(path: str | Path) -> bytes:
    return hashlib.sha256(Path(path).read_bytes()).digest()


def identity_problems(ident: Identity, expected: ExpectedIdentity) -> list[str]:
    """Human-readable differences between a target's identity and the files."""
    out = []
    if ident.protocol_version != PROTOCOL_VERSION:
        out.append(f"protocol version {ident.protocol_version} != {PROTOCOL_VERSION}")
    if ident.model_sha256 != expected.model_sha256:
        out.append(f"model sha256 {ident.model_sha256.hex()[:16]}... != {expected.model_sha256.hex()[:16]}...")
    if ident.board_sha256 != expected.board_sha256:
        out.append(f"board sha256 {ident.board_sha256.hex()[:16]}... != {expected.board_sha256.hex()[:16]}...")
    return out


@dataclass
class LinkSession:
    """A session with one target over ``transport``."""

    transport: MessageTransport
    timeout: float = 0.2
    retries: int = 3
    on_reset: Callable[[Identity], None] | None = None
    counters: LinkCounters = field(default_factory=LinkCounters)
    identity: Identity | None = None
    _seq: int = 0
    _last_unsolicited: int | None = None
    _inbox: deque = field(default_factory=deque)

    # ------------------------------------------------------------ plumbing

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    def _sync_counters(self) -> None:
        s = self.transport.stats
        self.counters.frames_sent = s.frames_sent
        self.counters.frames_received = s.frames_received
        self.counters.crc_errors = s.crc_errors
        self.counters.framing_errors = s.framing_errors
        self.counters.undetected = s.undetected

    def _widen(self, seq: int) -> int:
        """The 16-bit unsolicited seq nearest the last one with these low bits."""
        bits = getattr(self.transport, "seq_bits", 16)
        if bits >= 16 or self._last_unsolicited is None:
            return seq
        mask = (1 << bits) - 1
        last = self._last_unsolicited
        d = (seq - last) & mask
        if d >= (mask + 1) // 2:
            d -= mask + 1
        return (last + d) & 0xFFFF

    def _unsolicited(self, msg: Message) -> None:
        """Book-keep a message the target sent on its own; may raise TargetReset.

        Counts gaps in the target's sequence as lost frames; repeats and late
        messages (not newer than the last one) are counted and dropped."""
        if msg.type == MsgType.IDENTITY:
            try:
                ident = Identity.unpack(msg.payload)
            except ProtocolError:
                return
            if ident.announce:
                if self.identity is None:
                    return  # the boot announcement before our first handshake
                self.counters.resets += 1
                self._last_unsolicited = msg.seq
                reset = getattr(self.transport, "reset", None)
                if reset is not None:
                    reset()
                if self.on_reset is not None:
                    self.on_reset(ident)
                raise TargetReset(ident)
        seq = self._widen(msg.seq)
        if self._last_unsolicited is not None:
            d = (seq - self._last_unsolicited) & 0xFFFF
            if d == 0 or d >= 0x8000:
                self.counters.duplicates += 1
                return
            self.counters.lost_frames += d - 1
        self._last_unsolicited = seq
        self._inbox.append(Message(msg.type, seq, msg.payload))

    def _route(self, r: Message) -> None:
        """A message that is not the awaited response: unsolicited or stale."""
        if r.type in UNSOLICITED:
            if r.type == MsgType.IDENTITY:
                try:
                    if not Identity.unpack(r.payload).announce:
                        self.counters.stale += 1  # answer to an earlier HELLO
                        return
                except ProtocolError:
                    self.counters.stale += 1
                    return
            self._unsolicited(r)  # may raise TargetReset
        else:
            self.counters.stale += 1

    _pending: tuple[int, int] | None = None

    def request(self, msg_type: int, payload: bytes = b"", timeout: float | None = None,
                retries: int | None = None, overlap: Callable[[], None] | None = None) -> Message:
        """Send a request and return its response (NACK raises :class:`LinkNack`).

        ``overlap()``, when given, runs once while the first attempt is in flight
        (the harness's work for the next step); the timeout starts after it."""
        timeout = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        seq = self._next_seq()
        want = int(RESPONSE_OF.get(msg_type, MsgType.NACK))  # type: ignore[call-overload]
        msg = Message(msg_type, seq, payload)
        mask = (1 << getattr(self.transport, "seq_bits", 16)) - 1
        self._pending = (int(want), seq)
        try:
            for attempt in range(retries + 1):
                if attempt:
                    self.counters.retries += 1
                self.transport.send(msg)
                if overlap is not None and not attempt:
                    overlap()
                deadline = time.monotonic() + timeout
                while True:
                    left = deadline - time.monotonic()
                    if left <= 0:
                        break
                    r = self.transport.recv(left)
                    if r is None:
                        break
                    if (r.seq & mask) == (seq & mask) and r.type in (want, MsgType.NACK):
                        # CAN carries 8 bits of seq; widen to what we sent
                        r = Message(r.type, seq, r.payload)
                        if r.type == MsgType.NACK:
                            self.counters.nacks += 1
                            code = r.payload[0] if r.payload else 0
                            self._sync_counters()
                            raise LinkNack(msg_type, code)
                        self._sync_counters()
                        return r
                    self._route(r)
                self.counters.timeouts += 1
            self.counters.lost_frames += 1
            self._sync_counters()
            raise LinkTimeout(f"no answer to 0x{msg_type:02X} seq {seq} after {retries} retries")
        finally:
            self._pending = None

    def send(self, msg_type: int, payload: bytes = b"") -> None:
        """Fire-and-forget message (setpoints)."""
        self.transport.send(Message(msg_type, self._next_seq(), payload))
        self._sync_counters()

    def poll(self, timeout: float) -> Message | None:
        """Next unsolicited message (telemetry, status, ...) within ``timeout``."""
        if self._inbox:
            return self._inbox.popleft()
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            r = self.transport.recv(max(0.0, left))
            if r is None:
                self._sync_counters()
                return None
            self._route(r)
            if self._inbox:
                self._sync_counters()
                return self._inbox.popleft()
            if left <= 0:
                self._sync_counters()
                return None

    # ------------------------------------------------------------ messages

    def handshake(self, expected: ExpectedIdentity | None = None, force: bool = False,
                  attempts: int = 3) -> Identity:
        """HELLO until answered; checks the identity against ``expected``."""
        last: Exception | None = None
        for _ in range(attempts):
            try:
                r = self.request(MsgType.HELLO, bytes([PROTOCOL_VERSION]))
                break
            except TargetReset as exc:  # booted while we asked: ask again
                last = exc
        else:
            raise LinkTimeout(f"no handshake: {last}")
        ident = Identity.unpack(r.payload)
        self.identity = ident
        self._last_unsolicited = None
        if expected is not None:
            problems = identity_problems(ident, expected)
            if problems and not force:
                raise IdentityMismatch("; ".join(problems) + " (use --force to run anyway)")
        return ident

    def set_mode(self, mode: Mode) -> int:
        r = self.request(MsgType.MODE_SET, bytes([int(mode)]))
        if len(r.payload) != 2:
            raise ProtocolError("MODE_ACK length")
        if r.payload[1] != Result.OK:
            raise LinkNack(MsgType.MODE_SET, r.payload[1])
        return r.payload[0]

    def pil_step(self, step: int, values: tuple[int, ...] | list[int],
                 overlap: Callable[[], None] | None = None) -> PilStep:
        r = self.request(MsgType.PIL_STEP, PilStep(step, tuple(values)).pack(), overlap=overlap)
        res = PilStep.unpack(r.payload)
        if res.step != step & 0xFFFFFFFF:
            raise ProtocolError(f"PIL_RESULT for step {res.step}, expected {step}")
        return res

    def param_get(self, pid: int) -> ParamValue:
        return ParamValue.unpack(self.request(MsgType.PARAM_GET, bytes([pid])).payload)

    def param_set(self, pid: int, value: int) -> ParamValue:
        r = self.request(MsgType.PARAM_SET, struct.pack("<Bi", pid, value))
        return ParamValue.unpack(r.payload)

    def set_watchdog(self, ms: int) -> int:
        """Set the target's link watchdog (ms); returns the value in force.

        Keep it well above ``(retries + 1) * timeout`` so that a request being
        retried does not trip it."""
        r = self.param_set(WATCHDOG_PARAM, ms)
        if r.result != Result.OK:
            raise LinkNack(MsgType.PARAM_SET, r.result)
        return r.value

    def status(self) -> Status:
        return Status.unpack(self.request(MsgType.STATUS_GET).payload)

    def heartbeat(self, counter: int = 0) -> int:
        r = self.request(MsgType.HEARTBEAT, struct.pack("<I", counter & 0xFFFFFFFF))
        return struct.unpack("<I", r.payload)[0] if len(r.payload) == 4 else -1

    def setpoint(self, values: tuple[int, ...] | list[int]) -> None:
        self.send(MsgType.SETPOINT, struct.pack(f"<{len(values)}i", *values))

    def summary(self) -> dict[str, int]:
        self._sync_counters()
        return self.counters.as_dict()

    def close(self) -> None:
        self.transport.close()
