"""A small slcan (LAWICEL) USB-CAN adapter emulator on a loopback TCP socket.

python-can's own ``slcan`` interface connects to it with
``can.Bus(interface="slcan", channel="socket://127.0.0.1:PORT")``, exactly as
it would to a real adapter.  Frames the client transmits go to a
:class:`CanBackend` (the "bus" behind the adapter: a simulated target process,
a python-can bus, an echo); frames from the backend are sent to the client
while the channel is open.

Commands understood (each ends with CR; OK = CR, error = BEL)::

    Sn  set bitrate (n = 0..8)      sXXYY  set BTR       O / L  open / listen-only
    C   close                       V / v  version       N      serial number
    F   status flags                Z0/Z1  timestamps    tIIILDD.. / TIIIIIIIILDD..
    rIIIL / RIIIIIIIIL  remote frames (accepted, forwarded with no data)

Transmit replies ``z`` / ``Z`` + CR like a real adapter.  Only loopback
addresses are accepted.  Every reply is written with one ``send`` and the
socket has TCP_NODELAY set.
"""

from __future__ import annotations

import os
import select
import socket
import subprocess
import threading
import time
from abc import ABC, abstractmethod
from typing import Callable

FrameCallback = Callable[[int, bytes, bool], None]


class CanBackend(ABC):
    """The CAN bus behind the emulated adapter."""

    on_frame: FrameCallback | None = None

    @abstractmethod
    def send(self, arb_id: int, data: bytes, extended: bool) -> None:
        """A frame transmitted by the slcan client."""

    def start(self, on_frame: FrameCallback) -> None:
        self.on_frame = on_frame

    def close(self) -> None:
        pass


class EchoBackend(CanBackend):
    """Returns every frame with its identifier or'ed with ``id_xor`` (tests)."""

    def __init__(self, id_xor: int = 0) -> None:
        self.id_xor = id_xor

    def send(self, arb_id: int, data: bytes, extended: bool) -> None:
        if self.on_frame is not None:
            self.on_frame(arb_id ^ self.id_xor, data, extended)


class SubprocessBackend(CanBackend):
    """A target process speaking CAN frames as ``"ID DLC HEX\\n"`` lines on stdio.

    This is the host port of the firmware's CAN HAL (tests/hil/c/test_target.c
    ``serve can``; the composed firmware's host build will do the same).
    """

    def __init__(self, cmd: list[str]) -> None:
        self.cmd = cmd
        self.proc: subprocess.Popen | None = None
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    def start(self, on_frame: FrameCallback) -> None:
        super().start(on_frame)
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     bufsize=0)
        self._thread = threading.Thread(target=self._reader, daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        buf = b""
        fd = self.proc.stdout.fileno()
        while True:
            try:
                chunk = os.read(fd, 4096)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                parts = line.split()
                if len(parts) < 2:
                    continue
                try:
                    arb, dlc = int(parts[0], 16), int(parts[1])
                    data = bytes.fromhex(parts[2].decode()) if len(parts) > 2 else b""
                except ValueError:
                    continue
                if len(data) == dlc and self.on_frame is not None:
                    self.on_frame(arb, data, len(parts[0]) == 8 or arb > 0x7FF)   # 8 digits: 29-bit

    def send(self, arb_id: int, data: bytes, extended: bool) -> None:
        if self.proc is None or self.proc.stdin is None:
            return
        line = format_line(arb_id, data, extended)
        with self._lock:
            try:
                self.proc.stdin.write(line)
            except (BrokenPipeError, OSError):
                pass

    def close(self) -> None:
        if self.proc is not None:
            try:
                if self.proc.stdin:
                    self.proc.stdin.close()
            except OSError:
                pass
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=2)


def format_line(arb_id: int, data: bytes, extended: bool) -> bytes:
    """A frame as the simulated targets' line ``"ID DLC HEX\\n"``: 3 hex digits for an 11-bit
    identifier, 8 for a 29-bit one (XCP on CAN, docs/xcp.md)."""
    ident = f"{arb_id:08X}" if extended else f"{arb_id:03X}"
    return f"{ident} {len(data)} {data.hex().upper()}\n".encode()


def format_frame(arb_id: int, data: bytes, extended: bool) -> bytes:
    """slcan line for a received frame (without CR)."""
    if extended:
        return f"T{arb_id:08X}{len(data)}{data.hex().upper()}".encode()
    return f"t{arb_id:03X}{len(data)}{data.hex().upper()}".encode()


def parse_frame(cmd: bytes) -> tuple[int, bytes, bool] | None:
    """Parse an slcan transmit command; ``None`` if malformed."""
    try:
        kind = chr(cmd[0])
        if kind in "tr":
            arb, dlc, rest, ext = int(cmd[1:4], 16), int(cmd[4:5]), cmd[5:], False
        elif kind in "TR":
            arb, dlc, rest, ext = int(cmd[1:9], 16), int(cmd[9:10]), cmd[10:], True
        else:
            return None
        if dlc > 8 or (not ext and arb > 0x7FF) or arb > 0x1FFFFFFF:
            return None
        if kind in "rR":
            return arb, b"", ext
        if len(rest) != 2 * dlc:
            return None
        return arb, bytes.fromhex(rest.decode()), ext
    except (ValueError, IndexError, UnicodeDecodeError):
        return None


class LoopbackCanServer:
    """One client at a time on ``127.0.0.1:port`` (0 = any free port), bridged to a CanBackend.

    Subclasses speak the protocol: ``_on_connect()``, ``_on_data(chunk)`` (raw bytes as they
    arrive), ``_on_disconnect()`` and ``_from_bus(arb_id, data, extended)``; ``_send(bytes)``
    writes to the client in one send (TCP_NODELAY is set on every accepted socket).
    """

    def __init__(self, backend: CanBackend, host: str = "127.0.0.1", port: int = 0) -> None:
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError("the CAN adapter emulators listen on loopback only")
        self.backend = backend
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(1)
        self.port: int = self.sock.getsockname()[1]
        self._client: socket.socket | None = None
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self.frames_from_client = 0
        self.errors = 0

    @property
    def url(self) -> str:
        return f"socket://127.0.0.1:{self.port}"

    def start(self):
        self.backend.start(self._from_bus)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        return self

    def _send(self, data: bytes) -> None:
        with self._lock:
            c = self._client
            if c is not None:
                try:
                    c.sendall(data)
                except OSError:
                    pass

    def _on_connect(self) -> None:
        pass

    def _on_data(self, chunk: bytes) -> None:
        raise NotImplementedError

    def _on_disconnect(self) -> None:
        pass

    def _from_bus(self, arb_id: int, data: bytes, extended: bool) -> None:
        raise NotImplementedError

    def _serve(self) -> None:
        self.sock.settimeout(0.2)
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._client = conn
            self._on_connect()
            while not self._stop.is_set():
                r, _, _ = select.select([conn], [], [], 0.2)
                if not r:
                    continue
                try:
                    chunk = conn.recv(65536)
                except OSError:
                    break
                if not chunk:
                    break
                self._on_data(chunk)
            with self._lock:
                self._client = None
            self._on_disconnect()
            conn.close()

    def stop(self) -> None:
        self._stop.set()
        try:
            self.sock.close()
        except OSError:
            pass
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.backend.close()


class SlcanServer(LoopbackCanServer):
    """An slcan adapter (what a USB-CAN dongle speaks) on ``127.0.0.1:port``."""

    def __init__(self, backend: CanBackend, host: str = "127.0.0.1", port: int = 0) -> None:
        super().__init__(backend, host, port)
        self._open = False
        self._buf = b""
        self.frames_to_client = 0

    def _on_connect(self) -> None:
        self._open = False
        self._buf = b""

    def _on_disconnect(self) -> None:
        self._open = False

    def _on_data(self, chunk: bytes) -> None:
        buf = self._buf + chunk
        replies = b""
        while b"\r" in buf:
            cmd, buf = buf.split(b"\r", 1)
            replies += self._command(cmd.strip(b"\n"))
        if len(buf) > 64:  # garbage without CR
            buf = b""
            replies += b"\a"
        self._buf = buf
        if replies:
            self._send(replies)

    def _from_bus(self, arb_id: int, data: bytes, extended: bool) -> None:
        if self._open:
            self.frames_to_client += 1
            self._send(format_frame(arb_id, data, extended) + b"\r")

    def _command(self, cmd: bytes) -> bytes:
        if not cmd:
            return b"\r"
        c = chr(cmd[0])
        if c in "tTrR":
            if not self._open:
                self.errors += 1
                return b"\a"
            f = parse_frame(cmd)
            if f is None:
                self.errors += 1
                return b"\a"
            self.frames_from_client += 1
            self.backend.send(*f)
            return b"Z\r" if c in "TR" else b"z\r"
        if c == "S" and len(cmd) == 2 and cmd[1:2].isdigit() and int(cmd[1:2]) <= 8:
            return b"\r"
        if c == "s" and len(cmd) == 5:
            return b"\r"
        if c in "OL":
            self._open = True
            return b"\r"
        if c == "C":
            self._open = False
            return b"\r"
        if c in "Vv":
            return b"V1013\r"
        if c == "N":
            return b"NA123\r"
        if c == "F":
            return b"F00\r"
        if c == "Z":
            return b"\r"
        self.errors += 1
        return b"\a"



def wait_port(port: int, timeout: float = 5.0) -> None:
    """Wait until something listens on 127.0.0.1:port."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
            return
        except OSError:
            time.sleep(0.02)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")
