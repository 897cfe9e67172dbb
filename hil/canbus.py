"""An emulated CAN bus in the harness process, for XCP on CAN beside annfw's own link (docs/xcp.md).

:class:`CanBus` joins any number of parties: every frame one of them transmits reaches all the others
(not the sender) whose acceptance filter takes it, in the order the bus took them, as on a real bus.
Two kinds of party:

* an adapter emulator's side (:class:`~annfw.hil.slcan_emu.SlcanServer`,
  :class:`~annfw.hil.socketcand_emu.SocketcandServer`): give it ``bus.port()`` as its backend; what its
  client transmits goes onto the bus, what the bus carries goes to its client;
* a device (:class:`~annfw.hil.slcan_emu.SubprocessBackend`, :class:`SocketLineBackend`): ``bus.attach()``
  it; what it sends goes onto the bus, what the bus carries is written into it.

So a simulated target's CAN controller, the harness's slcan adapter and the XCP master's slcan or
socketcand adapter share one bus: annfw's link on the 11-bit identifiers of nodes 0-7, XCP on the
board's 29-bit ones.  The emulated bus has no bit rate: frames pass as fast as the processes move them
(the bus load a real 1 Mbit/s bus would see is computed apart, :func:`frame_bits`).

Each adapter has an acceptance filter, as a USB-CAN dongle's hardware filter would be set: the harness's
link adapter takes the 11-bit frames only (:func:`standard_only`), the master's XCP adapter the 29-bit
ones only (:func:`extended_only`).  Without them each python-can slcan client reads the whole bus one
byte at a time and falls seconds behind the link's stream plus DAQ, and a backlog of the other
protocol's frames (which pyxcp never sees, so its request timeout is not restarted) can hold an XCP
response back past the master's timeout (docs/xcp.md).

:class:`XcpCanEndpoint` is what ``annfw hil --sim --xcp can:IF:CH`` serves for the master.
"""

from __future__ import annotations

import os
import socket
import threading
from typing import Callable

from .slcan_emu import CanBackend, FrameCallback, format_line

Deliver = Callable[[int, bytes, bool], None]
Accept = Callable[[int, bool], bool]
"""An adapter's acceptance filter: (identifier, extended) -> whether the frame reaches its client."""


def standard_only(arb_id: int, extended: bool) -> bool:
    """The harness's link adapter: annfw's link uses 11-bit identifiers only (docs/hil-protocol.md)."""
    return not extended


def extended_only(arb_id: int, extended: bool) -> bool:
    """The XCP master's adapter: XCP on CAN uses the board's 29-bit identifiers only (docs/xcp.md)."""
    return extended


class BusPort(CanBackend):
    """One adapter's connection to a :class:`CanBus` (a :class:`CanBackend` for the servers); ``accept``:
    its acceptance filter (None: every frame)."""

    def __init__(self, bus: "CanBus", accept: Accept | None = None) -> None:
        self.bus = bus
        self.accept = accept

    def start(self, on_frame: FrameCallback) -> None:
        super().start(on_frame)
        self.bus._join(self, on_frame, self.accept)

    def send(self, arb_id: int, data: bytes, extended: bool) -> None:
        self.bus.transmit(self, arb_id, data, extended)

    def close(self) -> None:
        self.bus._leave(self)


class CanBus:
    """Frames from one party to every other one, in one order (a lock around each delivery)."""

    def __init__(self) -> None:
        self._parties: list[tuple[object, Deliver, Accept | None]] = []
        self._lock = threading.Lock()
        self.frames = 0
        self.frames_extended = 0

    def port(self, accept: Accept | None = None) -> BusPort:
        """A backend for an adapter emulator on this bus, ``accept`` its acceptance filter."""
        return BusPort(self, accept)

    def attach(self, device: CanBackend) -> CanBackend:
        """A device on the bus: ``device.start`` is called with the bus as its receiver (its frames go to
        every other party) and the bus writes every other party's frames into ``device.send``."""
        self._join(device, device.send)
        device.start(lambda arb, data, ext: self.transmit(device, arb, data, ext))
        return device

    def _join(self, who: object, deliver: Deliver, accept: Accept | None = None) -> None:
        with self._lock:
            self._parties.append((who, deliver, accept))

    def _leave(self, who: object) -> None:
        with self._lock:
            self._parties = [p for p in self._parties if p[0] is not who]

    def transmit(self, sender: object, arb_id: int, data: bytes, extended: bool) -> None:
        with self._lock:
            self.frames += 1
            self.frames_extended += int(extended)
            for who, deliver, accept in self._parties:
                if who is not sender and (accept is None or accept(arb_id, extended)):
                    deliver(arb_id, data, extended)

    def close(self) -> None:
        with self._lock:
            parties, self._parties = self._parties, []
        for who, _, _ in parties:
            if isinstance(who, CanBackend) and not isinstance(who, BusPort):
                who.close()


class SocketLineBackend(CanBackend):
    """A device speaking ``"ID DLC HEX\\n"`` lines on a socket: the simulated target's XCP CAN side
    when its link runs over the UART (``sim_drive --xcp can:FD``, FD the other end of
    :func:`socketpair_for_target`)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.bad_lines = 0

    def start(self, on_frame: FrameCallback) -> None:
        super().start(on_frame)
        self._thread = threading.Thread(target=self._reader, daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        buf = b""
        while True:
            try:
                chunk = self.sock.recv(65536)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                f = parse_line(line)
                if f is None:
                    self.bad_lines += 1
                elif self.on_frame is not None:
                    self.on_frame(*f)

    def send(self, arb_id: int, data: bytes, extended: bool) -> None:
        with self._lock:
            try:
                self.sock.sendall(format_line(arb_id, data, extended))
            except OSError:
                pass

    def close(self) -> None:
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()
        if self._thread is not None:
            self._thread.join(timeout=2)


def parse_line(line: bytes) -> tuple[int, bytes, bool] | None:
    """``"ID DLC HEX"`` -> (id, data, extended: 8 id digits); ``None`` if malformed."""
    parts = line.split()
    if len(parts) < 2 or len(parts[0]) not in (3, 8):
        return None
    try:
        arb, dlc = int(parts[0], 16), int(parts[1])
        data = bytes.fromhex(parts[2].decode()) if len(parts) > 2 else b""
    except ValueError:
        return None
    if len(data) != dlc or dlc > 8:
        return None
    return arb, data, len(parts[0]) == 8


def socketpair_for_target() -> tuple[socket.socket, int]:
    """(the harness's end, the fd to pass to the target process: ``pass_fds=(fd,)``, then close it)."""
    a, b = socket.socketpair()
    os.set_inheritable(b.fileno(), True)
    return a, b.detach()


def frame_bits(dlc: int, extended: bool) -> int:
    """Bits of one classic CAN data frame on the wire without stuff bits (SOF to IFS): 47 + 8 DLC for an
    11-bit identifier, 67 + 8 DLC for a 29-bit one."""
    return (67 if extended else 47) + 8 * dlc


class XcpCanEndpoint:
    """The XCP master's CAN adapter on an emulated bus: an slcan adapter (``socket://127.0.0.1:PORT``)
    or a socketcand server (``127.0.0.1:PORT``), bridged to ``bus`` (a :class:`CanBus`) or, for the
    link's ``virtual`` mode, to a python-can virtual channel of this process.  Its acceptance filter
    passes the 29-bit frames only (:func:`extended_only`): the link's 11-bit traffic never reaches the
    master."""

    def __init__(self, interface: str, port: int, bus: CanBus | None = None, virtual_channel: str | None = None):
        from .slcan_emu import SlcanServer
        from .socketcand_emu import SocketcandServer

        if (bus is None) == (virtual_channel is None):
            raise ValueError("give the bus or the virtual channel")
        backend: CanBackend = (bus.port(extended_only) if bus is not None
                               else VirtualChannelBackend(str(virtual_channel), extended_only))
        if interface == "slcan":
            self.server: SlcanServer | SocketcandServer = SlcanServer(backend, port=port)
        elif interface == "socketcand":
            self.server = SocketcandServer(backend, port=port)
        else:
            raise ValueError(f"XCP on CAN serves an slcan or socketcand adapter, not {interface!r}")
        self.interface = interface

    def start(self) -> "XcpCanEndpoint":
        self.server.start()
        return self

    def stop(self) -> None:
        self.server.stop()


class VirtualChannelBackend(CanBackend):
    """An adapter's side on a python-can ``virtual`` channel of this process (the link's virtual mode:
    :class:`~annfw.hil.simtarget.VirtualCanTarget` puts the target there); ``accept``: its acceptance
    filter (None: every frame)."""

    def __init__(self, channel: str, accept: Accept | None = None) -> None:
        self.channel = channel
        self.accept = accept
        self._bus = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self, on_frame: FrameCallback) -> None:
        import can

        super().start(on_frame)
        self._bus = can.Bus(interface="virtual", channel=self.channel, receive_own_messages=False)
        bus, accept = self._bus, self.accept

        def pump() -> None:
            while not self._stop.is_set():
                m = bus.recv(timeout=0.1)
                if m is None or m.is_error_frame or self.on_frame is None:
                    continue
                if accept is None or accept(m.arbitration_id, m.is_extended_id):
                    self.on_frame(m.arbitration_id, bytes(m.data), m.is_extended_id)

        self._thread = threading.Thread(target=pump, daemon=True)
        self._thread.start()

    def send(self, arb_id: int, data: bytes, extended: bool) -> None:
        import can

        if self._bus is not None:
            self._bus.send(can.Message(arbitration_id=arb_id, data=data, is_extended_id=extended))

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2)
        if self._bus is not None:
            self._bus.shutdown()


class XcpCanSim:
    """The simulated drive with its XCP slave on CAN, exposed as :class:`~annfw.hil.simtarget.SimTarget`
    is (``start()`` returns the link's endpoint; ``proc``; ``stop()``), plus the master's adapter.

    ``link``: how the harness's own link reaches the target: ``serial`` (a pty; the target's XCP frames
    on a socket of their own, ``sim_drive --xcp can:FD``, the only other party on the bus being the
    master's adapter), ``slcan`` / ``socketcand`` (``sim_drive can --xcp can``: one CAN controller, one
    :class:`CanBus` with the harness's adapter and the master's), ``virtual`` (the target on a
    python-can virtual channel, the master's adapter bridged onto it).  ``interface``/``port``: the
    master's adapter, an slcan adapter on ``socket://127.0.0.1:PORT`` or a socketcand server on
    ``127.0.0.1:PORT``."""

    VIRTUAL_CHANNEL = "annfw-hil-drive"

    def __init__(self, exe: str, link: str, interface: str, port: int) -> None:
        if link not in ("serial", "slcan", "socketcand", "virtual"):
            raise ValueError(f"unknown link {link!r}")
        self.exe, self.link, self.interface, self.port = exe, link, interface, port
        self.bus: CanBus | None = None
        self.target: object = None
        self.endpoint: XcpCanEndpoint | None = None
        self._lines: SocketLineBackend | None = None

    @property
    def proc(self):   # noqa: ANN201 - subprocess.Popen | None
        t = self.target
        proc = getattr(t, "proc", None)
        return proc if proc is not None else getattr(getattr(t, "backend", None), "proc", None)

    def start(self) -> str:
        from .simtarget import SimTarget, VirtualCanTarget

        if self.link == "serial":
            self.bus = CanBus()
            mine, fd = socketpair_for_target()
            try:
                self.target = SimTarget([self.exe, "--xcp", f"can:{fd}"], "pty", pass_fds=(fd,))
                ep = self.target.start()
            finally:
                os.close(fd)
            self._lines = SocketLineBackend(mine)
            self.bus.attach(self._lines)
            self.endpoint = XcpCanEndpoint(self.interface, self.port, bus=self.bus).start()
        elif self.link == "virtual":
            self.target = VirtualCanTarget([self.exe, "can", "--xcp", "can"], channel=self.VIRTUAL_CHANNEL)
            ep = self.target.start()
            self.endpoint = XcpCanEndpoint(self.interface, self.port, virtual_channel=self.VIRTUAL_CHANNEL).start()
        else:
            self.bus = CanBus()
            self.target = SimTarget([self.exe, "can", "--xcp", "can"], self.link, bus=self.bus)
            ep = self.target.start()
            self.endpoint = XcpCanEndpoint(self.interface, self.port, bus=self.bus).start()
        return ep

    def stop(self) -> None:
        if self.endpoint is not None:
            self.endpoint.stop()
            self.endpoint = None
        if self.target is not None:
            self.target.stop()
        if self.bus is not None:
            self.bus.close()


def xcp_can_banner(board_path: str, interface: str, port: int) -> str:
    """The line ``annfw hil`` prints for ``--xcp can:...``: where the master connects and the ids."""
    from annfw.codegen.render_xcp import MAX_CTO, MAX_DTO, can_ids
    from annfw.models.board import load_board

    cmd, res = can_ids(load_board(board_path))
    where = f"slcan socket://127.0.0.1:{port}" if interface == "slcan" else f"socketcand 127.0.0.1:{port} (can0)"
    return (f"XCP slave on CAN through {where}: CMD 0x{cmd:08X}, RES/DAQ 0x{res:08X} (29-bit), "
            f"MAX_CTO {MAX_CTO['can']}, MAX_DTO {MAX_DTO['can']}; docs/xcp.md")
