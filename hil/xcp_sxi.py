"""XCP on SxI to the simulated drive on the QEMU Cortex-M4 (docs/xcp.md, "SxI").

The drive's ELF (:func:`annfw.hil.drive_target.build_sim_drive_m4` with ``xcp_sxi=True``) serves XCP on
UART1 of mps2-an386; QEMU makes UART1 a TCP server (``-serial tcp:HOST:PORT,server=on,wait=off,
nodelay=on``) beside UART0, annfw's link.  The master opens ``socket://HOST:PORT`` with pyserial, which
does not set TCP_NODELAY: :func:`open_url` does (without it every exchange waits ~40 ms for the
delayed ACK).

* :func:`sxi_spec`: ``--xcp sxi:socket://HOST:PORT`` -> ("sxi", HOST, PORT), and :func:`check_port`
  (bindable, before any work);
* :class:`QemuSxiTarget`: :class:`annfw.hil.simtarget.QemuTarget` with UART1 on that port;
* :func:`open_url`: the pyserial object for pyxcp (``Master("sxi", config, transport_layer_interface=...)``);
* ``python -m annfw.hil.xcp_sxi SCRIPT ARGS``: one of pyxcp's scripts (``xcp-fetch-a2l``, ``xcp-info``, ...)
  with its SxI ``port`` allowed to be a pyserial URL: pyxcp 0.29's SxI transport opens the port with
  ``serial.Serial``, which takes device names only, so a script given ``socket://...`` would fail.
"""

from __future__ import annotations

import argparse
import ipaddress
import socket
import sys
from typing import Any

from .simtarget import QemuTarget

WANT = "expected sxi:socket://HOST:PORT (HOST an IPv4 address or localhost, PORT 1..65535)"
BAUD = 1_000_000           # the UART1 rate the firmware sets (QEMU does not pace the bytes by it)
PYXCP_SCRIPTS = {"xcp-fetch-a2l": "xcp_fetch_a2l", "xcp-info": "xcp_info", "xcp-id-scanner": "xcp_id_scanner"}


def sxi_spec(text: str) -> tuple[str, str, int]:
    """``sxi:socket://HOST:PORT`` -> ("sxi", HOST, PORT); ``localhost`` becomes 127.0.0.1."""
    proto, _, url = text.partition(":")
    if proto != "sxi" or not url.startswith("socket://"):
        raise argparse.ArgumentTypeError(f"{WANT}, got {text!r}")
    host, _, port = url[len("socket://"):].rpartition(":")
    if not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{WANT}, got {text!r}")
    if host == "localhost":
        host = "127.0.0.1"
    try:
        ipaddress.IPv4Address(host)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{WANT}, got the host {host!r} in {text!r}") from None
    return "sxi", host, int(port)


def check_port(host: str, port: int) -> None:
    """Before any work: QEMU can listen on host:port (InputError naming --xcp otherwise)."""
    from annfw.errors import InputError

    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
    except OSError as exc:
        raise InputError(None, "--xcp", f"expected an address QEMU can serve UART1 (XCP on SxI) on, but "
                                        f"{host}:{port} cannot be bound: {exc.strerror or exc}") from None
    finally:
        s.close()


class QemuSxiTarget(QemuTarget):
    """The drive's ELF in QEMU, UART0 the link (``start()`` returns its URL), UART1 XCP on SxI on a TCP
    server at ``host:port`` (``xcp_url``)."""

    def __init__(self, elf: Any, host: str, port: int, core: str | None = None) -> None:
        super().__init__(elf, core=core)
        self.xcp_host, self.xcp_port = host, port
        self.xcp_url = f"socket://{host}:{port}"

    def start(self) -> str:
        from annfw.codegen.targets.qemu_m4 import spawn_elf

        self._q = spawn_elf(self.elf, self.port, core=self.core, uart1=(self.xcp_host, self.xcp_port))
        self.port = self._q.port
        self.endpoint = self._q.url
        return self.endpoint


def banner(url: str) -> str:
    from annfw.codegen.render_xcp import MAX_CTO, MAX_DTO

    return (f"XCP on SxI on UART1 at {url} (HEADER_LEN_CTR_WORD, CHECKSUM_WORD, MAX_CTO {MAX_CTO['sxi']}, "
            f"MAX_DTO {MAX_DTO['sxi']}; set TCP_NODELAY on the master's socket; docs/xcp.md)")


def open_url(url: str, timeout: float = 0.1, **kw: Any) -> Any:
    """pyserial's ``serial_for_url(url)`` with TCP_NODELAY on a ``socket://`` connection."""
    import serial

    kw.pop("port", None)
    s = serial.serial_for_url(url, timeout=timeout, **kw)
    sock = getattr(s, "_socket", None)
    if sock is not None:
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def _url_serial(original: type) -> type:
    """serial.Serial for pyxcp: a port with ``://`` opened by :func:`open_url`, any other as before (a class:
    pyxcp uses ``serial.Serial`` in annotations too)."""

    class UrlSerial(original):  # type: ignore[misc, valid-type]
        def __new__(cls, port: Any = None, *args: Any, **kw: Any) -> Any:
            if isinstance(port, str) and "://" in port:
                keep = {k: v for k, v in kw.items() if k in ("baudrate", "bytesize", "parity", "stopbits",
                                                             "write_timeout")}
                return open_url(port, timeout=kw.get("timeout", 0.1), **keep)   # not a UrlSerial: no __init__
            return super().__new__(cls)

    return UrlSerial


def main(argv: list[str] | None = None) -> int:
    import runpy

    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] not in PYXCP_SCRIPTS:
        print(f"usage: python -m annfw.hil.xcp_sxi {{{','.join(PYXCP_SCRIPTS)}}} ARGS...\n"
              "runs that pyxcp script with its SxI port allowed to be a pyserial URL (socket://HOST:PORT, "
              "TCP_NODELAY set); docs/xcp.md", file=sys.stderr)
        return 2
    import serial

    serial.Serial = _url_serial(serial.Serial)   # pyxcp's SxI transport calls serial.Serial(port=...)
    sys.argv = [argv[0], *argv[1:]]
    runpy.run_module(f"pyxcp.scripts.{PYXCP_SCRIPTS[argv[0]]}", run_name="__main__")
    return 0


if __name__ == "__main__":
    sys.exit(main())
