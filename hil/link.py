"""Host side of an annfw link session: handshake, requests, counters, resets.

:class:`LinkSession` talks to any :class:`~hil.transport.MessageTransport`
(serial or CAN, board or simulated target) and never waits without a timeout.

Recovery (docs/hil-protocol.md, "Recovering from faults").  A request is re-sent
(same seq) at once when the target NACKs a damaged frame (``BAD_FRAME``), and a
damaged reply is asked for again at once, with the request's type and seq and no
payload, which the target answers from its response cache (a PIL step never runs
twice, and only the damaged direction travels again).  Only silence waits out a
per-try timeout, a few times the measured round trip (``rtt_factor`` times the
median of the last replies of that type, at least ``min_timeout``, at most
``timeout``, doubling while nothing comes back).  A request may take
``step_budget`` seconds in all; then :class:`LinkDown` names the cause: the
target process exited (its status), the measured error rate, or silence.

Counters (``LinkSession.counters``):

* ``frames_sent`` / ``frames_received``: messages sent / accepted.
* ``crc_errors``: frames dropped for a bad CRC-32 (UART) or segment check (CAN).
* ``rx_damaged``: messages from the target lost to damage (CRC, framing, a
  missing CAN segment), each answered by a re-send at once.
* ``target_rx_errors``: NACK(BAD_FRAME) from the target: a request arrived damaged.
* ``timeouts``: request attempts that got no answer in time.
* ``retries``: requests re-sent, for whatever reason (same seq; the target
  answers from its cache and does not execute a PIL step twice); ``resends``:
  those sent at once on a NACK or a damaged reply, no timeout waited;
  ``reply_requests``: those of them that asked for the cached reply only.
* ``lost_frames``: gaps in the target's sequence of unsolicited messages
  (telemetry, announcements, status) plus requests that failed for good.
* ``resets``: target resets seen (an unsolicited IDENTITY mid-session).
* ``units_sent`` / ``units_received``: wire bytes (UART) or CAN frames.

:meth:`LinkSession.summary` adds the measured ``error_rate`` (damaged or lost
messages over all messages, both directions), ``error_rate_per_unit`` (the same
per byte or per CAN frame) and the median round trip ``rtt_ms``.
"""

from __future__ import annotations

import hashlib
import signal
import statistics
import struct
import time
from collections import Counter, deque
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from annfw.errors import AnnfwError

from . import PROTOCOL_VERSION
from .protocol import (
    RESPONSE_OF, Identity, Message, Mode, MsgType, ParamValue, PilStep, ProtocolError,
    Result, Status,
)
from .transport import MessageTransport

WATCHDOG_PARAM = 0xF0  # ANNFW_PARAM_WATCHDOG_MS, owned by the link layer
UNSOLICITED = (MsgType.TELEMETRY, MsgType.STATUS_EVENT, MsgType.IDENTITY)


class LinkError(AnnfwError):
    """Base class of link-session failures; ``annfw`` exits 4 (the link failed)."""

    exit_code = 4


class LinkTimeout(LinkError):
    """A request got no answer: its step budget (or ``retries``) is used up."""


class LinkDown(LinkTimeout):
    """A request's step budget ran out.  ``cause``: ``"exited"`` (the target process
    ended; ``status`` says how), ``"error rate"`` (answers came, damaged; ``error_rate``
    is the measured rate), ``"silence"`` (nothing came back) or ``"transport"`` (the port or
    bus itself failed: an OS or driver error).  The message names the
    cause, what to change, and carries the link statistics."""

    def __init__(self, message: str, cause: str, stats: dict[str, Any] | None = None,
                 status: str | None = None) -> None:
        super().__init__(message)
        self.cause = cause
        self.stats = stats or {}
        self.status = status
        self.error_rate = self.stats.get("error_rate")


class TargetExited(LinkDown):
    """The target process exited (or was killed) during the session."""

    def __init__(self, message: str, status: str, stats: dict[str, Any] | None = None) -> None:
        super().__init__(message, "exited", stats, status)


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
    """The firmware was not generated from the files the harness was given (exit 1)."""

    exit_code = 1


def describe_exit(status: int | str | None) -> str | None:
    """``exited with status 3`` / ``was killed by SIGKILL`` for a process return code."""
    if status is None or isinstance(status, str):
        return status
    if status < 0:
        try:
            return f"was killed by {signal.Signals(-status).name}"
        except ValueError:
            return f"was killed by signal {-status}"
    return f"exited with status {status}"


def process_status(target: Any) -> Callable[[], str | None]:
    """A ``LinkSession.target_status`` for a simulated target (SimTarget, QemuTarget,
    VirtualCanTarget): how its process ended, or None while it runs.  Reads the
    process at each call (``SimTarget.restart()`` replaces it)."""
    def status() -> str | None:
        proc = getattr(target, "proc", None)
        if proc is None:
            proc = getattr(getattr(target, "backend", None), "proc", None)
        if proc is None:
            return None
        try:
            return describe_exit(proc.poll())
        except Exception:  # pragma: no cover - a foreign process object
            return None
    return status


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
    rx_damaged: int = 0
    target_rx_errors: int = 0
    resends: int = 0
    reply_requests: int = 0
    lost_segments: int = 0
    units_sent: int = 0
    units_received: int = 0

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


class ErrorModel:
    """Per-unit error rate (byte on a UART, frame on CAN) from which messages came through.

    Each observation is a message of ``n`` units that arrived clean or not; the estimate
    is the rate p that maximises the likelihood, a message of n units being clean with
    probability (1 - p)^n.  Messages of very different lengths (a 109-byte PIL step, an
    11-byte NACK) are weighed correctly, which a rate from averages is not."""

    def __init__(self) -> None:
        self.ok: Counter = Counter()
        self.bad: Counter = Counter()

    def add(self, n: int, clean: bool) -> None:
        if n > 0:
            (self.ok if clean else self.bad)[n] += 1

    def estimate(self) -> float:
        if not self.bad:
            return 0.0
        ok_units = sum(n * k for n, k in self.ok.items())
        if not ok_units:
            return 1.0

        def slope(p: float) -> float:  # d/dp of the log-likelihood, decreasing in p
            q = 1.0 - p
            return -ok_units / q + sum(k * n * q ** (n - 1) / (1.0 - q ** n) for n, k in self.bad.items())

        lo, hi = 1e-9, 0.999
        if slope(hi) > 0:
            return hi
        for _ in range(60):  # bisection on a log scale
            mid = (lo * hi) ** 0.5
            if slope(mid) > 0:
                lo = mid
            else:
                hi = mid
        return (lo * hi) ** 0.5


# requests whose payload is never empty: sent empty, they ask for the cached reply (protocol 2)
REPLY_REQUESTS = (MsgType.MODE_SET, MsgType.PIL_STEP, MsgType.PARAM_GET, MsgType.PARAM_SET)
STEP_BUDGET_S = 2.0


@dataclass
class LinkSession:
    """A session with one target over ``transport``.

    ``timeout``: the per-try timeout until round trips are measured, and its upper
    bound after; ``step_budget``: seconds one request (a PIL step) may take with all
    its re-sends; ``retries``: an optional cap on the re-sends of one request (None:
    only the budget bounds them); ``target_status``: a callable that says how the
    target process ended, None while it runs (:func:`process_status`)."""

    transport: MessageTransport
    timeout: float = 0.2
    retries: int | None = None
    on_reset: Callable[[Identity], None] | None = None
    counters: LinkCounters = field(default_factory=LinkCounters)
    identity: Identity | None = None
    step_budget: float = STEP_BUDGET_S
    min_timeout: float = 0.010
    rtt_factor: float = 4.0
    target_status: Callable[[], int | str | None] | None = None
    _seq: int = 0
    _last_unsolicited: int | None = None
    _inbox: deque = field(default_factory=deque)
    _rtt: dict = field(default_factory=dict)      # request type (None: any) -> recent round trips (s)
    _rtt_med: dict = field(default_factory=dict)  # ... -> their median
    _errors: "ErrorModel" = field(default_factory=lambda: ErrorModel())

    # ------------------------------------------------------------ plumbing

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFFFF
        return self._seq

    def _sync_counters(self) -> None:
        s = self.transport.stats
        c = self.counters
        c.frames_sent = s.frames_sent
        c.frames_received = s.frames_received
        c.crc_errors = s.crc_errors
        c.framing_errors = s.framing_errors
        c.undetected = s.undetected
        c.lost_segments = s.lost_segments
        c.units_sent = s.units_sent
        c.units_received = s.units_received

    # ------------------------------------------------------------ round trips, link quality

    def _rtt_sample(self, key: int | str | None, dt: float) -> None:
        """A round trip: ``key`` the request type (a first try's reply), None (a first try's
        reply, any type) or ``"nack"`` (a re-send to the NACK it got: the link alone)."""
        q = self._rtt.get(key)
        if q is None:
            q = self._rtt[key] = deque(maxlen=31)
        q.append(dt)
        if len(q) < 8 or len(q) % 4 == 0:
            # the median and the largest recent round trip (a loaded host's jitter)
            self._rtt_med[key] = (statistics.median(q), max(q))
        elif dt > self._rtt_med[key][1]:
            self._rtt_med[key] = (self._rtt_med[key][0], dt)

    def try_timeout(self, msg_type: int, cap: float | None = None) -> float:
        """The per-try timeout of a request of ``msg_type``: ``rtt_factor`` times the median
        round trip of that type (of the link while it has fewer than 3), and at least twice
        the largest of the recent ones (jitter) and ``min_timeout``; at most ``cap``
        (default ``timeout``, also used before any round trip is known)."""
        cap = self.timeout if cap is None else cap
        for key in (msg_type, None, "nack"):
            q = self._rtt.get(key)
            if q is not None and len(q) >= 3:
                med, mx = self._rtt_med[key]
                return min(cap, max(self.min_timeout, self.rtt_factor * med, 2.0 * mx))
        return cap

    def rtt_ms(self) -> float | None:
        """Median round trip (ms) of the first tries answered (of NACKed re-sends while none is)."""
        q = self._rtt.get(None) or self._rtt.get("nack")
        return round(1000 * statistics.median(q), 3) if q else None

    def quality(self) -> dict[str, Any]:
        """Measured link quality.  ``error_rate``: damaged or lost messages (both directions:
        damaged replies, BAD_FRAME NACKs, timeouts) over all messages on the link.
        ``error_rate_per_unit``: the rate per byte (UART) or per CAN frame that explains which
        messages of which lengths came through and which did not (maximum likelihood over
        the sent ones the target NACKed or answered and the received ones, clean or damaged)."""
        self._sync_counters()
        c = self.counters
        bad = c.rx_damaged + c.target_rx_errors + c.timeouts
        msgs = c.frames_sent + c.frames_received + c.rx_damaged
        rate = min(1.0, bad / msgs) if msgs else 0.0
        return {"error_rate": round(rate, 4), "error_rate_per_unit": float(f"{self._errors.estimate():.3g}"),
                "unit": getattr(self.transport, "unit", "byte"), "rtt_ms": self.rtt_ms()}

    def stats_text(self) -> str:
        """One line of link statistics, for the end of a session and every abort message."""
        q = self.quality()
        c = self.counters
        rtt = f", round trip {q['rtt_ms']:.2f} ms" if q["rtt_ms"] is not None else ""
        return (f"{c.frames_sent} messages sent, {c.frames_received} received, {c.rx_damaged} damaged "
                f"on the way in ({c.crc_errors} CRC, {c.framing_errors} framing"
                + (f", {c.lost_segments} lost segments" if c.lost_segments else "")
                + f"), {c.target_rx_errors} NACKed damaged by the target, {c.timeouts} timeouts, "
                f"{c.retries} re-sends ({c.reply_requests} for the reply only); measured error rate "
                f"{100 * q['error_rate']:.1f} % of messages (about {q['error_rate_per_unit']:.1e} per "
                f"{q['unit']}){rtt}")

    def _io(self, fn, arg):
        """One transport call; an OS or driver error of the port or bus becomes a :class:`LinkError`
        that names it (and the target's exit, when it is gone): exit 4, never a traceback."""
        try:
            return fn(arg)
        except LinkError:
            raise
        except Exception as exc:  # serial.SerialException is an OSError; python-can raises CanError
            if not isinstance(exc, OSError) and type(exc).__module__.split(".")[0] not in ("serial", "can"):
                raise
            what = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            gone = self._target_gone()
            line = self.stats_text()
            if gone is not None:
                raise TargetExited(f"the target {gone}: the link failed ({what}); link: {line}", gone,
                                   self.summary()) from None
            raise LinkDown(f"the link failed: {what}; check the port or bus and that the target runs; "
                           f"link: {line}", "transport", self.summary()) from None

    def _target_gone(self) -> str | None:
        if self.target_status is None:
            return None
        try:
            return describe_exit(self.target_status())
        except Exception:  # pragma: no cover - a status callable that fails says nothing
            return None

    def _down(self, msg_type: int, seq: int, t0: float, heard: int, resent: int,
              budget: float, by_count: bool) -> LinkDown:
        """The error for a request whose budget (or re-send cap) is used up: names the cause."""
        self.counters.lost_frames += 1
        try:
            name = MsgType(msg_type).name
        except ValueError:
            name = f"0x{msg_type:02X}"
        spent = time.monotonic() - t0
        what = f"{name} seq {seq}"
        stats = self.summary()
        line = self.stats_text()
        gone = self._target_gone()
        if gone is not None:
            return TargetExited(f"the target {gone}: no answer to {what}; link: {line}", gone, stats)
        limit = (f"after {resent} re-sends (the --retries cap)" if by_count
                 else f"within the step budget of {budget:g} s ({resent} re-sends)")
        if heard == 0:
            return LinkDown(f"no answer to {what} {limit}: the target was silent for {spent:.2f} s; check that "
                            f"it runs and is connected (port, baud rate, CAN bitrate and node id); link: {line}",
                            "silence", stats)
        q = stats
        return LinkDown(f"no clean answer to {what} {limit}: the link's measured error rate is "
                        f"{100 * q['error_rate']:.0f} % of messages (about {q['error_rate_per_unit']:.1e} per "
                        f"{q['unit']}); lower the injected --fault-rate, use a cleaner link (cable, "
                        f"termination, a lower baud rate), or give each step more time with --step-budget S "
                        f"(now {budget:g} s); link: {line}", "error rate", stats)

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
        if r.type == MsgType.NACK and r.payload[:1] == bytes([Result.BAD_FRAME]):
            self.counters.target_rx_errors += 1  # the target got a damaged frame
            return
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
                retries: int | None = None, overlap: Callable[[], None] | None = None,
                budget: float | None = None) -> Message:
        """Send a request and return its response (a refusing NACK raises :class:`LinkNack`).

        Re-sent with the same seq at once on NACK(BAD_FRAME); a damaged reply is asked for
        again at once (empty payload, the target answers from its cache; whole requests
        when the target is older than protocol 2 or the request is short); silence waits
        out the per-try timeout (:meth:`try_timeout`, doubling while nothing comes back,
        at most ``timeout``).  ``budget`` seconds (default ``step_budget``) in all, at most
        ``retries`` re-sends when given; then :class:`LinkDown` (or :class:`TargetExited`).

        ``overlap()``, when given, runs once while the first attempt is in flight
        (the harness's work for the next step); the timeout starts after it."""
        cap = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        budget = self.step_budget if budget is None else budget
        seq = self._next_seq()
        want = int(RESPONSE_OF.get(msg_type, MsgType.NACK))  # type: ignore[call-overload]
        msg = Message(msg_type, seq, payload)
        short = None
        if (msg_type in REPLY_REQUESTS and len(payload) > 8 and self.identity is not None
                and self.identity.protocol_version >= 2):
            short = Message(msg_type, seq, b"")
        mask = (1 << getattr(self.transport, "seq_bits", 16)) - 1
        tr = self.transport
        units = getattr(tr, "units_of", None)
        err = self._errors
        c = self.counters
        tr.take_damage()  # damage seen before this request is not about it
        self._pending = (int(want), seq)
        t0 = time.monotonic()
        end = t0 + budget
        heard = resent = 0
        last = msg          # what went out last
        delivered = False   # the target has the request: a long damaged message (its reply) came
        asked_short = False  # an empty re-send (asking for the cached reply) went out
        t_sent = None       # when a re-send went out in answer to a clean message (the link's
                            # round trip is then the time to the next clean one: unambiguous)
        try:
            self._io(tr.send, msg)
            if overlap is not None:
                overlap()
            per_try = self.try_timeout(msg_type, cap)
            deadline = time.monotonic() + per_try
            while True:
                now = time.monotonic()
                again: Message | None = None
                if now >= deadline or now >= end:
                    if now >= deadline:
                        c.timeouts += 1
                    if now >= end or (retries is not None and resent >= retries):
                        raise self._down(msg_type, seq, t0, heard, resent, budget, now < end)
                    if self._target_gone() is not None:
                        raise self._down(msg_type, seq, t0, heard, resent, budget, False)
                    # silence: which direction failed is unknown; the request goes again (whole,
                    # unless the target is known to have it)
                    per_try = min(cap, 2 * per_try)
                    tr.resync()
                    again = short if (short is not None and delivered) else msg
                    clean = False
                else:
                    r = self._io(tr.recv, min(deadline, end) - now)
                    damage = tr.take_damage()
                    clean = not damage  # what a re-send now answers is one clean message
                    if r is not None:
                        heard += 1
                        if r.type == MsgType.NACK and r.payload[:1] == bytes([Result.BAD_FRAME]):
                            c.target_rx_errors += 1  # the target got a damaged frame: send it again
                            if t_sent is not None and clean:
                                self._rtt_sample("nack", time.monotonic() - t_sent)
                            again = last
                            if units is not None:
                                err.add(units(last), False)
                                err.add(units(r), True)
                        elif (r.seq & mask) == (seq & mask) and r.type in (want, MsgType.NACK):
                            # CAN carries 8 bits of seq; widen to what we sent
                            r = Message(r.type, seq, r.payload)
                            if units is not None:
                                err.add(units(last), True)
                                err.add(units(r), True)
                            if r.type == MsgType.NACK:
                                code = r.payload[0] if r.payload else 0
                                if code == Result.NOT_CACHED and asked_short:
                                    if t_sent is not None and clean:
                                        self._rtt_sample("nack", time.monotonic() - t_sent)
                                    again = msg  # the request itself never arrived
                                    delivered = False
                                else:
                                    c.nacks += 1
                                    self._sync_counters()
                                    raise LinkNack(msg_type, code)
                            else:
                                if not resent:  # a first try's reply: the round trip (Karn)
                                    dt = time.monotonic() - t0
                                    self._rtt_sample(msg_type, dt)
                                    self._rtt_sample(None, dt)
                                self._sync_counters()
                                return r
                        else:
                            self._route(r)
                            clean = False
                    if damage:
                        heard += len(damage)
                        c.rx_damaged += len(damage)
                        for n in damage:
                            err.add(n, False)
                        if sum(damage) >= tr.long_units:
                            delivered = True  # longer than a NACK: (part of) a damaged reply
                        if again is None:
                            # once the target has the request, its reply is asked for again (the
                            # target answers from its cache); else the request goes again
                            again = short if (short is not None and delivered) else msg
                    if again is None:
                        continue
                    if retries is not None and resent >= retries:
                        raise self._down(msg_type, seq, t0, heard, resent, budget, True)
                    c.resends += 1
                    c.reply_requests += again is short
                    per_try = self.try_timeout(msg_type, cap)  # the link answers: no back-off
                if time.monotonic() >= end:
                    raise self._down(msg_type, seq, t0, heard, resent, budget, False)
                self._io(tr.send, again)
                asked_short |= again is short
                # re-sent on one clean NACK: the next clean NACK or reply answers this re-send
                t_sent = time.monotonic() if clean else None
                last = again
                resent += 1
                c.retries += 1
                deadline = time.monotonic() + per_try
        finally:
            self._pending = None

    def send(self, msg_type: int, payload: bytes = b"") -> None:
        """Fire-and-forget message (setpoints)."""
        self._io(self.transport.send, Message(msg_type, self._next_seq(), payload))
        self._sync_counters()

    def poll(self, timeout: float) -> Message | None:
        """Next unsolicited message (telemetry, status, ...) within ``timeout``."""
        if self._inbox:
            return self._inbox.popleft()
        deadline = time.monotonic() + timeout
        while True:
            left = deadline - time.monotonic()
            r = self._io(self.transport.recv, max(0.0, left))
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

        Keep it well above ``step_budget`` so that a request being retried does not
        trip it."""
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

    def summary(self) -> dict[str, Any]:
        """The counters, the measured error rate and the round trip (:meth:`quality`)."""
        q = self.quality()
        return {**self.counters.as_dict(), **q}

    def close(self) -> None:
        self.transport.close()
