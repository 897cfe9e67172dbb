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
import time

from .slcan_emu import CanBackend, LoopbackCanServer

_SEND = re.compile(r"<\s*send\s+([0-9A-Fa-f]{1,8})\s+([0-9A-Fa-f])\s*((?:[0-9A-Fa-f]{1,2}\s*)*)>")


class SocketcandServer(LoopbackCanServer):
    """A socketcand server (rawmode) on 127.0.0.1:port, one client at a time."""

    def __init__(self, backend: CanBackend, port: int = 0) -> None:
        super().__init__(backend, port=port)
        self._raw = False
        self._buf = ""

    def _text(self, text: str) -> None:
        self._send(text.encode("ascii"))

    def _on_connect(self) -> None:
        self._raw = False
        self._buf = ""
        self._text("< hi >")

    def _on_disconnect(self) -> None:
        self._raw = False

    def _on_data(self, chunk: bytes) -> None:
        buf = self._buf + chunk.decode("ascii", errors="replace")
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
        self._buf = buf

    def _from_bus(self, arb_id: int, data: bytes, extended: bool) -> None:
        if self._raw:
            ident = f"{arb_id:08X}" if extended else f"{arb_id:03X}"
            self._text(f"< frame {ident} {time.time():.6f} {data.hex().upper()} >")

    def _command(self, cmd: str) -> None:
        body = cmd.strip("<> \t\r\n")
        if body.startswith("open "):
            self._text("< ok >")
        elif body == "rawmode":
            self._text("< ok >")
            self._raw = True
        elif body.startswith("send"):
            m = _SEND.fullmatch(cmd.strip())
            if m is None:
                self.errors += 1
                self._text("< error malformed send >")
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
            self._text("< error unknown command >")
