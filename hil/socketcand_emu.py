"""A small socketcand server (raw mode) on loopback TCP, for python-can's
``socketcand`` client: ``can.Bus(interface="socketcand", channel="can0",
host="127.0.0.1", port=PORT)``.

Protocol subset: the server greets ``< hi >``; the client sends
``< open CHANNEL >`` and ``< rawmode >`` (each answered ``< ok >``); then
``< send ID DLC B0 B1 ... >`` transmits a frame and the server pushes
``< frame ID SECS.USECS HEXDATA >`` for every frame from the bus.  Frames go
to and come from a :class:`~hil.slcan_emu.CanBackend`, like the slcan emulator.
"""

from __future__ import annotations

import re
import select
import socket
import threading
import time

from .slcan_emu import CanBackend

_SEND = re.compile(r"<\s*send\s+([0-9A-Fa-f]{1,8})\s+([0-9A-Fa-f])\s*((?:[0-9A-Fa-f]{1,2}\s*)*)>")


class SocketcandServer:
    """Serve one socketcand client at a time on 127.0.0.1:port."""

    def __init__(self, backend: CanBackend, port: int = 0) -> None:
        self.backend = backend
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind(("127.0.0.1", port))
        self.sock.listen(1)
        self.port: int = self.sock.getsockname()[1]
        self._client: socket.socket | None = None
        self._raw = False
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames_from_client = 0
        self.errors = 0

    def start(self) -> "SocketcandServer":
        self.backend.start(self._from_bus)
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()
        return self

    def _send(self, text: str) -> None:
        with self._lock:
            if self._client is not None:
                try:
                    self._client.sendall(text.encode("ascii"))
                except OSError:
                    pass

    def _from_bus(self, arb_id: int, data: bytes, extended: bool) -> None:
        if self._raw:
            ident = f"{arb_id:08X}" if extended else f"{arb_id:03X}"
            self._send(f"< frame {ident} {time.time():.6f} {data.hex().upper()} >")

    def _command(self, cmd: str) -> None:
        body = cmd.strip("<> \t\r\n")
        if body.startswith("open "):
            self._send("< ok >")
        elif body == "rawmode":
            self._send("< ok >")
            self._raw = True
        elif body.startswith("send"):
            m = _SEND.fullmatch(cmd.strip())
            if m is None:
                self.errors += 1
                self._send("< error malformed send >")
                return
            ident = m.group(1)
            data = bytes(int(b, 16) for b in m.group(3).split())
            if len(data) != int(m.group(2), 16) or len(data) > 8:
                self.errors += 1
                return
            self.frames_from_client += 1
            self.backend.send(int(ident, 16), data, len(ident) > 3)
        else:
            self.errors += 1
            self._send("< error unknown command >")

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
            self._raw = False
            with self._lock:
                self._client = conn
            self._send("< hi >")
            buf = ""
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
                buf += chunk.decode("ascii", errors="replace")
                while ">" in buf:
                    end = buf.index(">") + 1
                    start = buf.find("<")
                    cmd, buf = buf[max(start, 0):end], buf[end:]
                    if start < 0 or start >= end:
                        self.errors += 1
                        continue
                    self._command(cmd)
                if len(buf) > 256:
                    buf = ""
                    self.errors += 1
            with self._lock:
                self._client = None
            self._raw = False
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
