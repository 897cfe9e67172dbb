"""Simulated target: a host build of the firmware exposed like a board.

The target program speaks the link on its stdin/stdout: raw UART bytes, or CAN
frames as ``"ID DLC HEX"`` lines (``--can``).  This module exposes it:

* ``pty``: the program gets the pty master as stdin/stdout; the harness opens
  the slave path with pyserial, as it would ``/dev/ttyUSB0``.
* ``tcp``: a loopback TCP server (TCP_NODELAY on the server side, each chunk
  from the target written with one send); the harness uses ``socket://``.
* ``slcan``: an slcan adapter emulator on loopback TCP in front of the CAN
  side; the harness uses python-can ``interface="slcan"``.
* ``socketcand``: a socketcand server on loopback TCP in front of the CAN
  side (endpoint ``127.0.0.1:PORT``); the harness uses python-can
  ``interface="socketcand", host=..., port=...``.

Run as ``python -m annfw.hil.simtarget --transport pty -- ./target serve``; the first
stdout line is the endpoint (pty path or ``socket://127.0.0.1:PORT``).  The
process runs until stdin closes or it is terminated.
"""

from __future__ import annotations

import argparse
import os
import select
import socket
import subprocess
import sys
import threading
import tty
from typing import Any

from .slcan_emu import SlcanServer, SubprocessBackend
from .socketcand_emu import SocketcandServer


class SimTarget:
    """Run ``cmd`` and expose its link; ``endpoint`` is what the harness opens."""

    def __init__(self, cmd: list[str], transport: str = "pty", port: int = 0, bus: Any = None,
                 pass_fds: tuple[int, ...] = ()) -> None:
        """``bus`` (slcan, socketcand): an :class:`annfw.hil.canbus.CanBus` the target's CAN side and
        the harness's adapter join (others may join it too: XCP on CAN, docs/xcp.md); ``pass_fds``
        (pty, tcp): file descriptors the target process inherits."""
        if transport not in ("pty", "tcp", "slcan", "socketcand"):
            raise ValueError(f"unknown transport {transport!r}")
        self.cmd = cmd
        self.transport = transport
        self.port = port
        self.bus = bus
        self.pass_fds = tuple(pass_fds)
        self.endpoint = ""
        self.proc: subprocess.Popen | None = None
        self._slcan: SlcanServer | SocketcandServer | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._fds: list[int] = []
        self._master = -1

    def start(self) -> str:
        if self.transport == "pty":
            master, slave = os.openpty()
            tty.setraw(slave)
            self.proc = subprocess.Popen(self.cmd, stdin=master, stdout=master, close_fds=True,
                                         pass_fds=self.pass_fds)
            self._master = master      # kept: restart() hands it to the next process
            self._fds += [slave, master]  # the slave stays open so the pty never hangs up
            self.endpoint = os.ttyname(slave)
        elif self.transport == "tcp":
            self.proc = subprocess.Popen(self.cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                         bufsize=0, pass_fds=self.pass_fds)
            srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            srv.bind(("127.0.0.1", self.port))
            srv.listen(1)
            self.port = srv.getsockname()[1]
            self.endpoint = f"socket://127.0.0.1:{self.port}"
            t = threading.Thread(target=self._tcp_bridge, args=(srv,), daemon=True)
            t.start()
            self._threads.append(t)
        else:
            dev = SubprocessBackend(self.cmd)
            backend: Any = dev
            if self.bus is not None:   # the target on a shared bus, the harness's adapter one party of it
                from .canbus import standard_only

                backend = self.bus.port(standard_only)   # the link's 11-bit frames only (hil/canbus.py)
            server = SocketcandServer if self.transport == "socketcand" else SlcanServer
            self._slcan = server(backend, port=self.port).start()
            if self.bus is not None:
                self.bus.attach(dev)
            self.port = self._slcan.port
            self.endpoint = f"127.0.0.1:{self.port}" if self.transport == "socketcand" else self._slcan.url
            self.proc = dev.proc
        return self.endpoint

    def restart(self) -> None:
        """Kill the target process and start it again on the same pty: a target
        reset as the harness sees it (the link stays open, a new boot announce)."""
        if self.transport != "pty" or self.proc is None:
            raise NotImplementedError("restart() is implemented for the pty transport")
        self.proc.kill()
        self.proc.wait(timeout=5)
        self.proc = subprocess.Popen(self.cmd, stdin=self._master, stdout=self._master, close_fds=True)

    def _tcp_bridge(self, srv: socket.socket) -> None:
        assert self.proc is not None and self.proc.stdin and self.proc.stdout
        srv.settimeout(0.2)
        out_fd = self.proc.stdout.fileno()
        in_fd = self.proc.stdin.fileno()
        while not self._stop.is_set():
            try:
                conn, _ = srv.accept()
            except socket.timeout:
                continue
            except OSError:
                return
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            while not self._stop.is_set():
                r, _, _ = select.select([conn, out_fd], [], [], 0.2)
                try:
                    if conn in r:
                        data = conn.recv(65536)
                        if not data:
                            break
                        os.write(in_fd, data)
                    if out_fd in r:
                        data = os.read(out_fd, 65536)
                        if not data:
                            self._stop.set()
                            break
                        conn.sendall(data)  # one send per chunk the target wrote
                except OSError:
                    break
            conn.close()
        srv.close()

    def stop(self) -> None:
        self._stop.set()
        if self._slcan is not None:
            self._slcan.stop()
        if self.bus is not None:
            self.bus.close()   # the target's CAN side with it
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=2)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=2)
        for t in self._threads:
            t.join(timeout=2)
        for fd in self._fds:
            try:
                os.close(fd)
            except OSError:
                pass
        self._fds.clear()

    def __enter__(self) -> "SimTarget":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m annfw.hil.simtarget", description=__doc__.split("\n")[0])
    p.add_argument("--transport", choices=["pty", "tcp", "slcan", "socketcand"], default="pty")
    p.add_argument("--port", type=int, default=0, help="TCP port (0 = any free one)")
    p.add_argument("cmd", nargs=argparse.REMAINDER, help="target command (after --)")
    a = p.parse_args(argv)
    cmd = a.cmd[1:] if a.cmd[:1] == ["--"] else a.cmd
    if not cmd:
        p.error("give the target command after --")
    st = SimTarget(cmd, a.transport, a.port)
    print(st.start(), flush=True)
    try:
        while st.proc is not None and st.proc.poll() is None:
            r, _, _ = select.select([sys.stdin], [], [], 0.5)
            if r and not sys.stdin.buffer.read1(1024):
                break  # parent closed our stdin: stop
    except KeyboardInterrupt:
        pass
    finally:
        st.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())


class VirtualCanTarget:
    """In-process bridge: a target process's CAN side on a python-can ``virtual``
    bus channel (one process only; use ``SimTarget(..., "slcan")`` across processes)."""

    def __init__(self, cmd: list[str], channel: str = "annfw") -> None:
        self.cmd = cmd
        self.channel = channel
        self.backend = SubprocessBackend(cmd)
        self._bus = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> str:
        import can

        self._bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        bus = self._bus

        def to_bus(arb: int, data: bytes, ext: bool) -> None:
            bus.send(can.Message(arbitration_id=arb, data=data, is_extended_id=ext))

        self.backend.start(to_bus)

        def pump() -> None:
            while not self._stop.is_set():
                m = bus.recv(timeout=0.1)
                if m is not None and not m.is_error_frame:
                    self.backend.send(m.arbitration_id, bytes(m.data), m.is_extended_id)

        self._thread = threading.Thread(target=pump, daemon=True)
        self._thread.start()
        return self.channel

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        self.backend.close()
        if self._bus is not None:
            self._bus.shutdown()

    def __enter__(self) -> "VirtualCanTarget":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


class QemuTarget:
    """A firmware ELF for the Cortex-M4 running in QEMU (``-M mps2-an386``), its UART0
    (the firmware's link) a loopback TCP server with ``nodelay=on``.  ``start()``
    returns ``socket://127.0.0.1:PORT``, which the harness opens as it opens a board
    (``annfw.hil.transport.SerialTransport`` sets TCP_NODELAY on its side).  QEMU starts the
    guest when the harness connects, so the boot announcement is not lost."""

    def __init__(self, elf: str | os.PathLike, port: int | None = None, core: str | None = None) -> None:
        self.elf = elf
        self.port = port
        self.core = core   # None: the core the ELF was built for (its .target file), else the M4
        self.endpoint = ""
        self._q = None

    def start(self) -> str:
        from annfw.codegen.targets.qemu_m4 import spawn_elf

        self._q = spawn_elf(self.elf, self.port, core=self.core)
        self.port = self._q.port
        self.endpoint = self._q.url
        return self.endpoint

    @property
    def proc(self) -> subprocess.Popen | None:
        return None if self._q is None else self._q.proc

    def stop(self) -> None:
        if self._q is not None:
            self._q.close()
            self._q = None

    def __enter__(self) -> "QemuTarget":
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
