"""annfw link protocol: messages, UART framing and payload codecs.

A UART frame is ``COBS(type u8 | seq u16le | payload | crc32le) 0x00`` where the
CRC-32/ISO-HDLC covers type, seq and payload.  See ``docs/hil-protocol.md``.
All multi-byte fields are little-endian.
"""

from __future__ import annotations

import enum
import struct
import warnings
from collections import deque
from dataclasses import dataclass, field

from . import cobs
from .crc import crc32

HEADER_LEN = 3
CRC_LEN = 4
MAX_PAYLOAD = 120
MAX_RAW_FRAME = HEADER_LEN + MAX_PAYLOAD + CRC_LEN
MAX_ENCODED_FRAME = cobs.max_encoded_len(MAX_RAW_FRAME) + 1  # + delimiter
DEFAULT_BAUD = 921600
TELEMETRY_HZ = 400
DELIMITER = b"\x00"
RESPONSE_BIT = 0x80
FW_VERSION_LEN = 16
SHA256_LEN = 32
MAX_IO = 12


class MsgType(enum.IntEnum):
    """Message types; bit 7 set = sent by the target."""

    HELLO = 0x01
    MODE_SET = 0x02
    PIL_STEP = 0x03
    SETPOINT = 0x04
    PARAM_GET = 0x05
    PARAM_SET = 0x06
    STATUS_GET = 0x07
    HEARTBEAT = 0x08
    IDENTITY = 0x81
    MODE_ACK = 0x82
    PIL_RESULT = 0x83
    TELEMETRY = 0x84
    PARAM_VALUE = 0x85
    STATUS = 0x87
    HEARTBEAT_ACK = 0x88
    STATUS_EVENT = 0x89
    NACK = 0xFF


class Mode(enum.IntEnum):
    IDLE = 0
    PIL = 1
    STREAM = 2


class Result(enum.IntEnum):
    """Status codes in MODE_ACK, PARAM_VALUE and NACK."""

    OK = 0
    UNKNOWN_TYPE = 1
    BAD_LENGTH = 2
    WRONG_MODE = 3
    BAD_PARAM = 4
    REJECTED = 5
    BUSY = 6
    # protocol 2: the target got a damaged frame (NACKed at once, seq of its last request);
    # and: an empty request asked for a cached reply the target does not hold
    BAD_FRAME = 7
    NOT_CACHED = 8


class Fault(enum.IntFlag):
    """Link-level fault bits in STATUS (bits 16..31 are the application's)."""

    NONE = 0
    WATCHDOG = 1 << 0
    RX_OVERFLOW = 1 << 1
    RX_CRC = 1 << 2
    TX_FAILED = 1 << 3


# Request type -> the response type it expects.
RESPONSE_OF: dict[MsgType, MsgType] = {
    MsgType.HELLO: MsgType.IDENTITY,
    MsgType.MODE_SET: MsgType.MODE_ACK,
    MsgType.PIL_STEP: MsgType.PIL_RESULT,
    MsgType.PARAM_GET: MsgType.PARAM_VALUE,
    MsgType.PARAM_SET: MsgType.PARAM_VALUE,
    MsgType.STATUS_GET: MsgType.STATUS,
    MsgType.HEARTBEAT: MsgType.HEARTBEAT_ACK,
}


class ProtocolError(ValueError):
    """A frame or payload does not follow the protocol."""


@dataclass(frozen=True)
class Message:
    """One link message: type, 16-bit sequence number and raw payload."""

    type: int
    seq: int
    payload: bytes = b""

    def __post_init__(self) -> None:
        if not 0 <= self.type <= 0xFF:
            raise ProtocolError(f"type {self.type} out of range")
        if not 0 <= self.seq <= 0xFFFF:
            raise ProtocolError(f"seq {self.seq} out of range")
        if len(self.payload) > MAX_PAYLOAD:
            raise ProtocolError(f"payload of {len(self.payload)} bytes > {MAX_PAYLOAD}")

    @property
    def name(self) -> str:
        try:
            return MsgType(self.type).name
        except ValueError:
            return f"0x{self.type:02X}"


# --------------------------------------------------------------------------- framing

def raw_frame(msg: Message) -> bytes:
    """Unstuffed frame: header, payload and CRC."""
    body = struct.pack("<BH", msg.type, msg.seq) + bytes(msg.payload)
    return body + struct.pack("<I", crc32(body))


def encode_frame(msg: Message) -> bytes:
    """Wire bytes of ``msg``: COBS block followed by the 0x00 delimiter."""
    return cobs.encode(raw_frame(msg)) + DELIMITER


def decode_raw(raw: bytes) -> Message:
    """Parse an unstuffed frame; raises :class:`ProtocolError` on a bad length or CRC."""
    if len(raw) < HEADER_LEN + CRC_LEN:
        raise ProtocolError(f"frame of {len(raw)} bytes is too short")
    if len(raw) > MAX_RAW_FRAME:
        raise ProtocolError(f"frame of {len(raw)} bytes is too long")
    body, (crc,) = raw[:-CRC_LEN], struct.unpack("<I", raw[-CRC_LEN:])
    if crc32(body) != crc:
        raise CrcError("CRC mismatch")
    t, seq = struct.unpack_from("<BH", body)
    return Message(t, seq, bytes(body[HEADER_LEN:]))


class CrcError(ProtocolError):
    """The frame's CRC-32 does not match."""


def decode_frame(block: bytes) -> Message:
    """Decode one COBS block (with or without its trailing delimiter)."""
    if block.endswith(DELIMITER):
        block = block[:-1]
    try:
        raw = cobs.decode(block)
    except cobs.CobsError as exc:
        raise ProtocolError(f"COBS: {exc}") from exc
    return decode_raw(raw)


@dataclass
class DeframerStats:
    """Receive-side counters of a :class:`Deframer`."""

    frames: int = 0
    crc_errors: int = 0
    cobs_errors: int = 0
    length_errors: int = 0
    overflows: int = 0
    bytes_in: int = 0

    @property
    def bad_frames(self) -> int:
        return self.crc_errors + self.cobs_errors + self.length_errors + self.overflows


class Deframer:
    """Streaming receiver: feed any byte chunks, get whole, CRC-checked messages.

    Bytes are collected up to the next 0x00; a block that fails COBS, length or
    CRC checks is counted and dropped, and reception resumes with the byte after
    the delimiter.  A block longer than the largest legal frame is dropped
    without being buffered (``overflows``).  Empty blocks (back-to-back
    delimiters, used as a sync preamble) are ignored silently.
    """

    def __init__(self) -> None:
        self._buf = bytearray()
        self._overflow = False
        self.stats = DeframerStats()
        # encoded length of every block dropped since the caller last cleared it: the
        # session tells a damaged reply (long) from a damaged NACK (short) by it
        self.damaged: deque[int] = deque(maxlen=64)

    def reset(self) -> None:
        self._buf.clear()
        self._overflow = False

    def pending(self) -> int:
        """Bytes of a block still waiting for its delimiter."""
        return len(self._buf) or (MAX_ENCODED_FRAME if self._overflow else 0)

    def feed(self, data: bytes | bytearray) -> list[Message]:
        out: list[Message] = []
        self.stats.bytes_in += len(data)
        start = 0
        mv = bytes(data)
        while True:
            idx = mv.find(0, start)
            if idx < 0:
                self._append(mv[start:])
                return out
            self._append(mv[start:idx])
            start = idx + 1
            msg = self._finish()
            if msg is not None:
                out.append(msg)

    def _append(self, chunk: bytes) -> None:
        if self._overflow or not chunk:
            return
        if len(self._buf) + len(chunk) > MAX_ENCODED_FRAME:
            self._overflow = True
            self._buf.clear()
            return
        self._buf += chunk

    def _finish(self) -> Message | None:
        if self._overflow:
            self._overflow = False
            self.stats.overflows += 1
            self.damaged.append(MAX_ENCODED_FRAME)
            return None
        block = bytes(self._buf)
        self._buf.clear()
        if not block:
            return None
        try:
            raw = cobs.decode(block)
        except cobs.CobsError:
            self.stats.cobs_errors += 1
            self.damaged.append(len(block))
            return None
        try:
            msg = decode_raw(raw)
        except CrcError:
            self.stats.crc_errors += 1
            self.damaged.append(len(block))
            return None
        except ProtocolError:
            self.stats.length_errors += 1
            self.damaged.append(len(block))
            return None
        self.stats.frames += 1
        return msg


# --------------------------------------------------------------------------- payloads

_WIDTH_CODE = {8: 0, 16: 1, 32: 2}
_CODE_WIDTH = {0: 8, 1: 16, 2: 32, 3: 64}


@dataclass(frozen=True)
class IoFormat:
    """Fixed-point format of one PIL/telemetry signal, packed in one byte.

    Byte layout: bit 7 signed, bits 6..5 storage width (0 = 8, 1 = 16, 2 = 32
    bits), bits 4..0 fractional bits (0..31).  On the wire every signal travels
    as an int32 regardless of its storage width.
    """

    total_bits: int = 32
    frac_bits: int = 0
    signed: bool = True

    def pack(self) -> bytes:
        if self.total_bits not in _WIDTH_CODE or not 0 <= self.frac_bits <= 31:
            raise ProtocolError(f"unsupported format {self}")
        return bytes([(0x80 if self.signed else 0) | _WIDTH_CODE[self.total_bits] << 5 | self.frac_bits])

    @classmethod
    def unpack(cls, b: int) -> "IoFormat":
        return cls(_CODE_WIDTH[(b >> 5) & 3], b & 0x1F, bool(b & 0x80))


@dataclass(frozen=True)
class Identity:
    """Target identity (IDENTITY payload)."""

    protocol_version: int
    fw_version: str
    model_sha256: bytes
    board_sha256: bytes
    inputs: tuple[IoFormat, ...] = ()
    outputs: tuple[IoFormat, ...] = ()
    announce: bool = False  # sent unsolicited at boot (reset marker)

    def pack(self) -> bytes:
        v = self.fw_version.encode()[:FW_VERSION_LEN].ljust(FW_VERSION_LEN, b"\0")
        if len(self.model_sha256) != SHA256_LEN or len(self.board_sha256) != SHA256_LEN:
            raise ProtocolError("SHA-256 digests must be 32 bytes")
        if len(self.inputs) > MAX_IO or len(self.outputs) > MAX_IO:
            raise ProtocolError("too many I/O signals")
        flags = 1 if self.announce else 0
        out = bytes([self.protocol_version, flags]) + v + self.model_sha256 + self.board_sha256
        out += bytes([len(self.inputs), len(self.outputs)])
        for f in self.inputs + self.outputs:
            out += f.pack()
        return out

    @classmethod
    def unpack(cls, p: bytes) -> "Identity":
        base = 2 + FW_VERSION_LEN + 2 * SHA256_LEN + 2
        if len(p) < base:
            raise ProtocolError("IDENTITY too short")
        ver, flags = p[0], p[1]
        fw = p[2 : 2 + FW_VERSION_LEN].split(b"\0", 1)[0].decode(errors="replace")
        o = 2 + FW_VERSION_LEN
        model, board = p[o : o + 32], p[o + 32 : o + 64]
        n_in, n_out = p[o + 64], p[o + 65]
        if n_in > MAX_IO or n_out > MAX_IO or len(p) != base + n_in + n_out:
            raise ProtocolError("IDENTITY I/O list inconsistent")
        fmts = [IoFormat.unpack(p[base + i]) for i in range(n_in + n_out)]
        return cls(ver, fw, bytes(model), bytes(board), tuple(fmts[:n_in]), tuple(fmts[n_in:]), bool(flags & 1))


def pack_i32s(values: list[int] | tuple[int, ...]) -> bytes:
    return struct.pack(f"<{len(values)}i", *values)


def unpack_i32s(b: bytes) -> tuple[int, ...]:
    if len(b) % 4:
        raise ProtocolError("int32 array length not a multiple of 4")
    return struct.unpack(f"<{len(b) // 4}i", b)


@dataclass(frozen=True)
class PilStep:
    """PIL_STEP / PIL_RESULT / TELEMETRY body: a step index and int32 signals."""

    step: int
    values: tuple[int, ...] = field(default_factory=tuple)

    def pack(self) -> bytes:
        if 4 + 4 * len(self.values) > MAX_PAYLOAD:
            raise ProtocolError("too many values")
        return struct.pack("<I", self.step & 0xFFFFFFFF) + pack_i32s(self.values)

    @classmethod
    def unpack(cls, p: bytes) -> "PilStep":
        if len(p) < 4:
            raise ProtocolError("step body too short")
        return cls(struct.unpack_from("<I", p)[0], unpack_i32s(p[4:]))


@dataclass(frozen=True)
class ParamValue:
    """PARAM_VALUE body: id, result code and the (applied) value."""

    param_id: int
    result: int
    value: int

    def pack(self) -> bytes:
        return struct.pack("<BBi", self.param_id, self.result, self.value)

    @classmethod
    def unpack(cls, p: bytes) -> "ParamValue":
        if len(p) != 6:
            raise ProtocolError("PARAM_VALUE must be 6 bytes")
        return cls(*struct.unpack("<BBi", p))


@dataclass(frozen=True)
class Status:
    """STATUS body: target mode, fault bits, uptime and link counters."""

    mode: int
    faults: int
    uptime_ms: int
    rx_frames: int
    rx_errors: int
    rx_lost: int

    FMT = "<BIIIHH"

    def pack(self) -> bytes:
        return struct.pack(self.FMT, self.mode, self.faults, self.uptime_ms,
                           self.rx_frames, self.rx_errors & 0xFFFF, self.rx_lost & 0xFFFF)

    @classmethod
    def unpack(cls, p: bytes) -> "Status":
        if len(p) != struct.calcsize(cls.FMT):
            raise ProtocolError("STATUS length")
        return cls(*struct.unpack(cls.FMT, p))


def mode_set(seq: int, mode: Mode) -> Message:
    return Message(MsgType.MODE_SET, seq, bytes([int(mode)]))


def param_get(seq: int, pid: int) -> Message:
    return Message(MsgType.PARAM_GET, seq, bytes([pid]))


def param_set(seq: int, pid: int, value: int) -> Message:
    return Message(MsgType.PARAM_SET, seq, struct.pack("<Bi", pid, value))


def heartbeat(seq: int, counter: int) -> Message:
    return Message(MsgType.HEARTBEAT, seq, struct.pack("<I", counter & 0xFFFFFFFF))


def hello(seq: int) -> Message:
    from . import PROTOCOL_VERSION

    return Message(MsgType.HELLO, seq, bytes([PROTOCOL_VERSION]))


# --------------------------------------------------------------------------- link budget

def uart_frame_bits(payload_len: int) -> int:
    """Worst-case line bits of one frame with ``payload_len`` bytes (8N1)."""
    raw = HEADER_LEN + payload_len + CRC_LEN
    return 10 * (cobs.max_encoded_len(raw) + 1)


def telemetry_payload_len(n_values: int) -> int:
    return 4 + 4 * n_values


def baud_utilisation(baud: int, n_values: int, rate_hz: float = TELEMETRY_HZ,
                     uplink_payload: int = 8) -> float:
    """Fraction of the line used by telemetry of ``n_values`` at ``rate_hz``.

    Counts the telemetry frames plus one heartbeat/setpoint frame of
    ``uplink_payload`` bytes per period (the line is full duplex, so the worse
    direction is what matters).
    """
    down = uart_frame_bits(telemetry_payload_len(n_values)) * rate_hz
    up = uart_frame_bits(uplink_payload) * rate_hz
    return max(down, up) / float(baud)


def check_baud(baud: int, n_values: int, rate_hz: float = TELEMETRY_HZ,
               margin: float = 0.7, warn: bool = True) -> str | None:
    """Return (and by default ``warnings.warn``) a message when ``baud`` cannot
    carry ``rate_hz`` telemetry of ``n_values`` int32 signals with the given
    margin (default: use at most 70 % of the line); ``None`` when it can."""
    u = baud_utilisation(baud, n_values, rate_hz)
    if u <= margin:
        return None
    msg = (f"{baud} baud cannot carry {rate_hz:g} Hz telemetry of {n_values} signals: "
           f"needs {u * 100:.0f} % of the line (limit {margin * 100:.0f} %); "
           f"use at least {int(baud * u / margin) + 1} baud")
    if warn:
        warnings.warn(msg, RuntimeWarning, stacklevel=2)
    return msg
