"""Transports: serial (pyserial URLs) and CAN (python-can), one message interface.

Byte level: :class:`ByteTransport` (``write``/``read`` with timeouts).
Frame level: :class:`FrameTransport` (``send``/``recv`` of CAN frames).
Message level, the one the link session uses: :class:`MessageTransport`, with
:class:`SerialMessageTransport` (COBS framing) and :class:`CanMessageTransport`
(CAN segmentation) behind it, like python-can's ``Bus`` hides its interfaces.

Every wait takes a timeout; nothing blocks forever.
"""

from __future__ import annotations

import os
import select
import socket
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

from . import can_layout
from .faults import ByteFaultInjector, CanFaultInjector, GroundTruth
from .protocol import CRC_LEN, DEFAULT_BAUD, HEADER_LEN, Deframer, Message, encode_frame

# --------------------------------------------------------------------------- bytes


class ByteTransport(ABC):
    """A full-duplex byte stream."""

    @abstractmethod
    def write(self, data: bytes) -> None: ...

    @abstractmethod
    def read(self, timeout: float) -> bytes:
        """Bytes available within ``timeout`` seconds (``b""`` when none)."""

    def close(self) -> None:  # pragma: no cover - trivial
        pass


def set_tcp_nodelay(ser: Any) -> bool:
    """Set TCP_NODELAY on a pyserial ``socket://`` port (pyserial #768)."""
    sock = getattr(ser, "_socket", None)
    if sock is None:
        return False
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return True


class SerialTransport(ByteTransport):
    """Any URL ``serial.serial_for_url`` accepts: a device, ``COM3``, ``socket://``,
    ``loop://``, a pty path.  TCP_NODELAY is set on ``socket://`` connections."""

    def __init__(self, url: str, baud: int = DEFAULT_BAUD, **kwargs: Any) -> None:
        import serial

        self.url = url
        self.baud = baud
        self.ser = serial.serial_for_url(url, baudrate=baud, timeout=0, write_timeout=2.0, **kwargs)
        if url.startswith("socket://"):
            set_tcp_nodelay(self.ser)

    def write(self, data: bytes) -> None:
        self.ser.write(data)
        self.ser.flush()

    def read(self, timeout: float) -> bytes:
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            n = self.ser.in_waiting
            if n:
                return bytes(self.ser.read(n))
            left = deadline - time.monotonic()
            if left <= 0:
                return b""
            fd = self._fileno()
            if fd is not None:
                select.select([fd], [], [], min(left, 0.05))
            else:
                time.sleep(min(left, 0.0005))

    def _fileno(self) -> int | None:
        try:
            return int(self.ser.fileno())
        except Exception:
            return None

    def close(self) -> None:
        self.ser.close()


class FdTransport(ByteTransport):
    """Two raw file descriptors (pipes to a subprocess, a pty master)."""

    def __init__(self, rfd: int, wfd: int) -> None:
        self.rfd, self.wfd = rfd, wfd

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        deadline = time.monotonic() + 2.0
        while view:
            _, w, _ = select.select([], [self.wfd], [], 0.1)
            if w:
                n = os.write(self.wfd, view)
                view = view[n:]
            elif time.monotonic() > deadline:
                raise TimeoutError("write timed out")

    def read(self, timeout: float) -> bytes:
        r, _, _ = select.select([self.rfd], [], [], max(0.0, timeout))
        if not r:
            return b""
        try:
            return os.read(self.rfd, 65536)
        except OSError:
            return b""


class FaultySerial(ByteTransport):
    """Wraps a :class:`ByteTransport` and injects byte faults in either direction.

    Faults on the read side are checked against ground truth: the clean bytes
    are deframed before corruption, so every message the harness accepts can be
    classified as genuine or as an undetected fault.
    """

    def __init__(self, inner: ByteTransport, rate: float, seed: int = 0,
                 directions: str = "rw", max_delay: float = 0.002) -> None:
        self.inner = inner
        self.rx_faults = ByteFaultInjector(rate if "r" in directions else 0.0, seed, max_delay)
        self.tx_faults = ByteFaultInjector(rate if "w" in directions else 0.0, seed + 1, max_delay)
        self.ground_truth = GroundTruth()
        self._truth_deframer = Deframer()
        self._pending: list[tuple[float, bytes]] = []

    def write(self, data: bytes) -> None:
        for delay, chunk in self.tx_faults.apply(data):
            if delay:
                time.sleep(delay)
            if chunk:
                self.inner.write(chunk)

    def read(self, timeout: float) -> bytes:
        now = time.monotonic()
        if not self._pending or self._pending[-1][0] <= now:
            data = self.inner.read(timeout if not self._pending else 0.0)
            if data:
                self.ground_truth.expect(self._truth_deframer.feed(data))
                t = max(now, self._pending[-1][0]) if self._pending else now
                for delay, chunk in self.rx_faults.apply(data):
                    t += delay
                    self._pending.append((t, chunk))
        out = bytearray()
        now = time.monotonic()
        while self._pending and self._pending[0][0] <= now:
            out += self._pending.pop(0)[1]
        if not out and self._pending:
            wait = min(self._pending[0][0] - now, max(0.0, timeout))
            if wait > 0:
                time.sleep(wait)
            now = time.monotonic()
            while self._pending and self._pending[0][0] <= now:
                out += self._pending.pop(0)[1]
        return bytes(out)

    def close(self) -> None:
        self.inner.close()


# --------------------------------------------------------------------------- CAN frames


@dataclass(frozen=True)
class CanFrame:
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    timestamp: float = 0.0


class FrameTransport(ABC):
    @abstractmethod
    def send(self, frame: CanFrame) -> None: ...

    @abstractmethod
    def recv(self, timeout: float) -> CanFrame | None: ...

    def close(self) -> None:  # pragma: no cover - trivial
        pass


class CanTransport(FrameTransport):
    """python-can bus: any interface, channel and bitrate, plus extra kwargs.

    ``log`` is an optional python-can writer/listener (e.g. ``can.ASCWriter``)
    that sees every frame sent and received.
    """

    def __init__(self, interface: str, channel: str, bitrate: int | None = None,
                 log: Any = None, **kwargs: Any) -> None:
        import can

        if interface == "slcan":
            kwargs.setdefault("sleep_after_open", 0)
        if bitrate is not None:
            kwargs["bitrate"] = bitrate
        self.bus = can.Bus(interface=interface, channel=channel, **kwargs)
        self.log = log
        self._can = can

    def send(self, frame: CanFrame) -> None:
        msg = self._can.Message(arbitration_id=frame.arbitration_id, data=frame.data,
                                is_extended_id=frame.is_extended_id, timestamp=time.time())
        self.bus.send(msg, timeout=1.0)
        if self.log is not None:
            msg.is_rx = False
            self.log(msg)

    def recv(self, timeout: float) -> CanFrame | None:
        msg = self.bus.recv(timeout=max(0.0, timeout))
        if msg is None or msg.is_error_frame or msg.is_remote_frame:
            return None
        if self.log is not None:
            self.log(msg)
        return CanFrame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.timestamp)

    def close(self) -> None:
        self.bus.shutdown()


class FaultyCan(FrameTransport):
    """Wraps a :class:`FrameTransport`; drops, delays and duplicates frames."""

    def __init__(self, inner: FrameTransport, rate: float, seed: int = 0,
                 directions: str = "rw", max_delay: float = 0.005) -> None:
        self.inner = inner
        self.rx_faults = CanFaultInjector(rate if "r" in directions else 0.0, seed, max_delay)
        self.tx_faults = CanFaultInjector(rate if "w" in directions else 0.0, seed + 1, max_delay)
        self.ground_truth = GroundTruth()
        self._truth = can_layout.Reassembler(dedupe=False)
        self._pending: list[tuple[float, CanFrame]] = []
        self._tx_pending: list[tuple[float, CanFrame]] = []

    def send(self, frame: CanFrame) -> None:
        now = time.monotonic()
        for delay, f in self.tx_faults.apply(frame):
            if delay:
                self._tx_pending.append((now + delay, f))
            else:
                self.inner.send(f)
        self._flush_tx()

    def _flush_tx(self) -> None:
        now = time.monotonic()
        due = [p for p in self._tx_pending if p[0] <= now]
        self._tx_pending = [p for p in self._tx_pending if p[0] > now]
        for _, f in due:
            self.inner.send(f)

    def recv(self, timeout: float) -> CanFrame | None:
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            self._flush_tx()
            now = time.monotonic()
            self._pending.sort(key=lambda p: p[0])
            if self._pending and self._pending[0][0] <= now:
                return self._pending.pop(0)[1]
            wait = deadline - now
            if self._pending:
                wait = min(wait, self._pending[0][0] - now)
            if self._tx_pending:
                wait = min(wait, min(p[0] for p in self._tx_pending) - now)
            f = self.inner.recv(max(0.0, wait))
            if f is not None:
                m = self._truth.feed(f.arbitration_id, f.data, f.is_extended_id)
                if m is not None:
                    self.ground_truth.expect([Message(m.type, m.seq & 0xFF, m.payload)])
                t = time.monotonic()
                for delay, g in self.rx_faults.apply(f):
                    self._pending.append((t + delay, g))
                continue
            if time.monotonic() >= deadline and not (self._pending and self._pending[0][0] <= time.monotonic()):
                return None

    def close(self) -> None:
        self.inner.close()


# --------------------------------------------------------------------------- messages


@dataclass
class TransportStats:
    frames_sent: int = 0
    frames_received: int = 0
    crc_errors: int = 0        # UART CRC failures, CAN segmented-check failures
    framing_errors: int = 0    # COBS/length/overflow, malformed CAN frames
    duplicates: int = 0        # CAN duplicates/late frames dropped
    lost_segments: int = 0     # CAN messages abandoned for a missing segment
    undetected: int = 0        # accepted messages that ground truth says are wrong
    units_sent: int = 0        # wire bytes (UART) or CAN frames sent ...
    units_received: int = 0    # ... and received (the unit of the measured error rate)


class MessageTransport(ABC):
    """Send and receive whole link messages, whatever carries them.

    ``seq_bits``: how many bits of the seq the carrier delivers (16 on serial,
    8 on CAN); the session widens received seqs to 16 bits."""

    stats: TransportStats
    seq_bits: int = 16
    unit: str = "byte"         # what a fault hits: a wire byte (UART) or a CAN frame

    @abstractmethod
    def send(self, msg: Message) -> None: ...

    long_units: int = 24       # a damaged message this long was a data reply, not a NACK

    def take_damage(self) -> list[int]:
        """The lengths (in ``unit``) of the messages from the target lost to damage (bad CRC,
        framing, a missing CAN segment) since the last call."""
        return []

    def units_of(self, msg: Message) -> int:
        """Length of ``msg`` on the wire, in ``unit``."""
        return HEADER_LEN + len(msg.payload) + CRC_LEN + 2

    def resync(self) -> None:
        """After a timeout: drop a half-received message, and (UART) send a delimiter that
        closes whatever partial block the target holds, so the re-sent request arrives whole."""

    @abstractmethod
    def recv(self, timeout: float) -> Message | None:
        """Next accepted message within ``timeout`` seconds, else ``None``."""

    @abstractmethod
    def close(self) -> None: ...

    def check_truth(self, msg: Message, truth: GroundTruth | None) -> None:
        if truth is not None and not truth.verify(msg):
            self.stats.undetected += 1


class SerialMessageTransport(MessageTransport):
    """COBS/CRC-32 framing over a :class:`ByteTransport`."""

    def __init__(self, io: ByteTransport, sync: bool = True) -> None:
        self.io = io
        self.deframer = Deframer()
        self.stats = TransportStats()
        self._queue: list[Message] = []
        self._last_msg: Message | None = None
        self._last_frame = b""
        if sync:
            io.write(b"\x00")  # closes whatever partial block the target holds

    long_units = 24  # a damaged block this long (encoded) was a data reply; a NACK takes 11 bytes

    def send(self, msg: Message) -> None:
        # a second delimiter (an empty block, ignored): a delimiter lost on the line then costs
        # only this frame, NACKed at once, instead of a silence until the next one
        if msg is self._last_msg:
            frame = self._last_frame   # a re-send: encoded once
        else:
            frame = encode_frame(msg) + b"\x00"
            self._last_msg, self._last_frame = msg, frame
        self.io.write(frame)
        self.stats.frames_sent += 1
        self.stats.units_sent += len(frame)

    def take_damage(self) -> list[int]:
        d = self.deframer.damaged
        if not d:
            return []
        out = [n + 1 for n in d]  # with the delimiter
        d.clear()
        return out

    def units_of(self, msg: Message) -> int:
        return len(encode_frame(msg)) + 1

    def resync(self) -> None:
        if self.deframer.pending():
            self.deframer.stats.length_errors += 1  # a truncated block, given up
            self.deframer.reset()
            s = self.deframer.stats
            self.stats.framing_errors = s.cobs_errors + s.length_errors + s.overflows
        self.io.write(b"\x00")
        self.stats.units_sent += 1

    def recv(self, timeout: float) -> Message | None:
        deadline = time.monotonic() + max(0.0, timeout)
        while not self._queue:
            left = deadline - time.monotonic()
            data = self.io.read(max(0.0, left))
            if data:
                self.stats.units_received += len(data)
                got = self.deframer.feed(data)
                truth = getattr(self.io, "ground_truth", None)
                for m in got:
                    self.check_truth(m, truth)
                self._queue += got
                s = self.deframer.stats
                self.stats.crc_errors = s.crc_errors
                self.stats.framing_errors = s.cobs_errors + s.length_errors + s.overflows
                if not self._queue and self.deframer.damaged:
                    return None  # a damaged frame: the caller may ask again at once (take_damage)
            elif left <= 0:
                return None
        self.stats.frames_received += 1
        return self._queue.pop(0)

    def close(self) -> None:
        self.io.close()


class CanMessageTransport(MessageTransport):
    """annfw CAN layout over a :class:`FrameTransport` (host side, node ``node``)."""

    seq_bits = 8
    unit = "CAN frame"

    def __init__(self, io: FrameTransport, node: int = 0) -> None:
        self.io = io
        self.node = node
        self.reassembler = can_layout.Reassembler(node=node, dedupe=False)
        self.stats = TransportStats()

    def send(self, msg: Message) -> None:
        for arb, data in can_layout.segment(msg, self.node):
            self.io.send(CanFrame(arb, data))
            self.stats.units_sent += 1
        self.stats.frames_sent += 1

    long_units = 2  # only segmented messages (data, never a NACK) can be damaged

    def take_damage(self) -> list[int]:
        d = self.reassembler.damaged
        if not d:
            return []
        out = [can_layout.n_segments(n) for n in d]
        d.clear()
        return out

    def units_of(self, msg: Message) -> int:
        return can_layout.n_segments(len(msg.payload))

    def resync(self) -> None:
        r = self.reassembler
        if r._partial:  # half-received messages: their missing segments are not coming
            r.stats.lost_segments += len(r._partial)
            r._partial.clear()
            self.stats.lost_segments = r.stats.lost_segments

    def recv(self, timeout: float) -> Message | None:
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            left = deadline - time.monotonic()
            f = self.io.recv(max(0.0, left))
            if f is not None:
                if not f.arbitration_id & can_layout.DIR_BIT or f.is_extended_id:
                    continue  # host-to-target traffic (our own echo) or foreign
                self.stats.units_received += 1
                m = self.reassembler.feed(f.arbitration_id, f.data, f.is_extended_id)
                s = self.reassembler.stats
                self.stats.crc_errors = s.check_errors
                self.stats.framing_errors = s.malformed
                self.stats.duplicates = s.duplicates + s.late
                self.stats.lost_segments = s.lost_segments
                if m is not None:
                    # CAN carries 8 bits of seq: the session widens them
                    m = Message(m.type, m.seq & 0xFF, m.payload)
                    self.check_truth(m, getattr(self.io, "ground_truth", None))
                    self.stats.frames_received += 1
                    return m
                if self.reassembler.damaged:
                    return None  # a damaged message: the caller may ask again at once (take_damage)
            elif left <= 0:
                return None

    def reset(self) -> None:
        self.reassembler.reset()

    def close(self) -> None:
        self.io.close()


def open_transport(serial: str | None = None, baud: int = DEFAULT_BAUD,
                   can: str | None = None, bitrate: int | None = None,
                   can_opts: dict[str, Any] | None = None, node: int = 0,
                   fault_rate: float = 0.0, seed: int = 0, can_log: Any = None) -> MessageTransport:
    """Open a link from command-line style settings.

    ``serial`` is a pyserial URL; ``can`` is ``INTERFACE:CHANNEL`` (the channel
    may itself contain colons, e.g. ``slcan:socket://127.0.0.1:5000``).
    """
    if (serial is None) == (can is None):
        raise ValueError("give exactly one of serial= or can=")
    if serial is not None:
        bt: ByteTransport = SerialTransport(serial, baud)
        if fault_rate > 0:
            bt = FaultySerial(bt, fault_rate, seed)
        return SerialMessageTransport(bt)
    assert can is not None
    interface, _, channel = can.partition(":")
    ft: FrameTransport = CanTransport(interface, channel, bitrate, log=can_log, **(can_opts or {}))
    if fault_rate > 0:
        ft = FaultyCan(ft, fault_rate, seed)
    return CanMessageTransport(ft, node)
