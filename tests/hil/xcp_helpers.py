"""pyxcp as the XCP master of the simulated target (tests/hil/test_xcp_*.py, benchmarks/xcp_daq.py)."""

from __future__ import annotations

import contextlib
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any, Iterator

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
LOG = logging.getLogger("annfw.tests.xcp")


def free_port(proto: str = "tcp") -> int:
    """A loopback port nothing listens on now (the target binds it right after)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM if proto == "tcp" else socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def wait_listening(port: int, timeout: float = 60.0, proc: Any = None) -> None:
    """Until a TCP connect to 127.0.0.1:port succeeds (then closed: the target restarts the session)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"the target exited ({proc.returncode}) before serving XCP")
        try:
            with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"nothing serves XCP on 127.0.0.1:{port}")


def config(port: int, protocol: str = "TCP") -> Any:
    """A pyxcp application configured in code (no config file): ETH at 127.0.0.1:port."""
    from pyxcp.config import create_application_from_config, set_application

    app = create_application_from_config(
        {"Transport": {"Eth": {"host": "127.0.0.1", "port": port, "protocol": protocol, "tcp_nodelay": True}},
         "General": {"disable_error_handling": True}}, log_level=logging.WARNING)
    app.transport.layer = "ETH"
    set_application(app)   # the DAQ policies ask for the application (its logger)
    return app


def config_file(path: Path, port: int, protocol: str = "TCP") -> Path:
    """The same as a pyxcp configuration file (for its scripts, e.g. xcp-fetch-a2l -c FILE)."""
    path.write_text("c = get_config()  # noqa\n"
                    "c.Transport.layer = 'ETH'\n"
                    f"c.Transport.Eth.host = '127.0.0.1'\nc.Transport.Eth.port = {port}\n"
                    f"c.Transport.Eth.protocol = '{protocol}'\nc.Transport.Eth.tcp_nodelay = True\n")
    return path


@contextlib.contextmanager
def master(port: int, protocol: str = "TCP", policy: Any = None) -> Iterator[Any]:
    """A pyxcp Master on the target's XCP port, XCP-connected; disconnected and closed at the end."""
    from pyxcp.master import Master

    app = config(port, protocol)
    with Master("eth", config=app, policy=policy) as x:
        x.connect()
        try:
            yield x
        finally:
            with contextlib.suppress(Exception):
                x.disconnect()


def error_code(exc: BaseException) -> int:
    """The XCP error code of a pyxcp XcpResponseError."""
    code = exc.get_error_code() if hasattr(exc, "get_error_code") else exc.args[0]
    return int(getattr(code, "value", code))


def _a2l_signals(board: Path, kind: str) -> dict[str, Any]:
    from annfw.codegen import a2l
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware, render_firmware

    fw = plan_firmware(load_board_and_model(str(board), warn=False))
    return {s.name: s for s in getattr(a2l, kind)(fw, render_firmware(fw))}


def measurements(board: Path = BOARD) -> dict[str, Any]:
    """{name: annfw.codegen.a2l.Signal} of the board's A2L MEASUREMENTs (address, ext, C type)."""
    return _a2l_signals(board, "measurements")


def characteristics(board: Path = BOARD) -> dict[str, Any]:
    """{name: annfw.codegen.a2l.Signal} of the board's A2L CHARACTERISTICs (the calibration page)."""
    return _a2l_signals(board, "characteristics")


_PY_TYPE = {"int8_t": "I8", "uint8_t": "U8", "int16_t": "I16", "uint16_t": "U16", "int32_t": "I32",
            "uint32_t": "U32"}


def daq_collector(names: list[str], sig: dict[str, Any], event: int = 0, timestamps: bool = True) -> Any:
    """A pyxcp DAQ policy with one DAQ list on ``event`` of the signals ``names`` (A2L MEASUREMENTs);
    its ``rows`` get (slave timestamp ns, values in ``columns()`` order) per sample, ``named()`` dicts."""
    from pyxcp.daq_stim import DaqList, DaqOnlinePolicy

    meas = [(n, sig[n].address, sig[n].ext, _PY_TYPE[sig[n].ctype]) for n in names]

    class Collector(DaqOnlinePolicy):
        def __init__(self) -> None:
            super().__init__([DaqList(name="annfw", event_num=event, stim=False, enable_timestamps=timestamps,
                                      measurements=meas, priority=0, prescaler=1)], logger=LOG)
            self.pid_off = False   # DaqProcessor reads it from the application's config unless given a logger
            self.rows: list[tuple[int, ...]] = []
            self.lock = threading.Lock()

        def initialize(self) -> None:
            pass

        def finalize(self) -> None:
            pass

        def columns(self) -> list[str]:
            """The payload's order (pyxcp packs the signals by address into ODT entries)."""
            return [h[0] for h in self.daq_lists[0].headers]

        def named(self) -> list[dict[str, int]]:
            """Every sample as {"ts_ns": ..., signal: value, ...}."""
            cols = ["ts_ns", *self.columns()]
            with self.lock:
                return [dict(zip(cols, r)) for r in self.rows]

        def on_daq_list(self, daq_list: int, ts0: int, ts1: int, payload: list) -> None:
            with self.lock:
                self.rows.append((int(ts1), *(int(v) for v in payload)))

    return Collector()


def gaps(counts: list[int]) -> int:
    """Samples missing from a sequence of consecutive counters (mod 2^32)."""
    return sum(((b - a) & 0xFFFFFFFF) - 1 for a, b in zip(counts, counts[1:]))


# ------------------------------------------------------------------ XCP on CAN (python-can through pyxcp)
CAN_EXT = 0x80000000   # pyxcp's and the A2L's flag of a 29-bit identifier


def can_settings(interface: str, port: int, board: Path = BOARD) -> dict[str, Any]:
    """pyxcp's Transport.Can settings for the board's XCP on CAN through the emulated adapter at 127.0.0.1:port:
    python-can ``slcan`` on ``socket://127.0.0.1:PORT`` (no 2 s sleep after opening), or ``socketcand``
    (channel can0, host and port); the board's 29-bit ids with bit 31 set (CMD master -> slave, RES back)."""
    from annfw.codegen.render_xcp import can_ids
    from annfw.models.board import load_board

    cmd, res = can_ids(load_board(board))
    can: dict[str, Any] = {"interface": interface, "can_id_master": cmd | CAN_EXT, "can_id_slave": res | CAN_EXT,
                           "bitrate": 1_000_000, "max_dlc_required": False}
    if interface == "slcan":
        can.update(channel=f"socket://127.0.0.1:{port}", SlCan={"sleep_after_open": 0.0})
    else:
        can.update(channel="can0", SocketCanD={"host": "127.0.0.1", "port": port})
    return can


def can_config(interface: str, port: int, timeout: float = 2.0, **extra: Any) -> Any:
    """A pyxcp application for XCP on CAN (:func:`can_settings`; ``extra`` updates them), set in code:
    pyxcp's dict form sets only flat attributes, the interface's own (SlCan, SocketCanD) are objects."""
    from pyxcp.config import create_application_from_config, set_application

    app = create_application_from_config({"General": {"disable_error_handling": True}}, log_level=logging.WARNING)
    app.transport.layer = "CAN"
    app.transport.timeout = timeout
    for k, v in {**can_settings(interface, port), **extra}.items():
        if isinstance(v, dict):
            sub = getattr(app.transport.can, k.lower())
            for kk, vv in v.items():
                setattr(sub, kk, vv)
        else:
            setattr(app.transport.can, k, v)
    set_application(app)
    return app


def can_config_file(path: Path, interface: str, port: int) -> Path:
    """The same as a pyxcp configuration file (xcp-fetch-a2l -c FILE)."""
    lines = ["c = get_config()  # noqa", "c.Transport.layer = 'CAN'"]
    for k, v in can_settings(interface, port).items():
        if isinstance(v, dict):
            lines += [f"c.Transport.Can.{k}.{kk} = {vv!r}" for kk, vv in v.items()]
        else:
            lines.append(f"c.Transport.Can.{k} = {v!r}")
    path.write_text("\n".join(lines) + "\n")
    return path


@contextlib.contextmanager
def can_master(interface: str, port: int, policy: Any = None, **extra: Any) -> Iterator[Any]:
    """A pyxcp Master over CAN, XCP-connected; disconnected and closed at the end."""
    from pyxcp.master import Master

    app = can_config(interface, port, **extra)
    with Master("can", config=app, policy=policy) as x:
        x.connect()
        try:
            yield x
        finally:
            with contextlib.suppress(Exception):
                x.disconnect()


# ---------------------------------------------------------------- XCP on SxI (the QEMU M4's UART1)

SXI = {"bitrate": 1_000_000, "header_format": "HEADER_LEN_CTR_WORD", "tail_format": "CHECKSUM_WORD"}


def sxi_config(url: str) -> Any:
    """A pyxcp application for XCP on SxI at ``url`` (configured in code)."""
    from pyxcp.config import create_application_from_config, set_application

    app = create_application_from_config({"Transport": {"SxI": {"port": url, **SXI}, "timeout": 2.0},
                                          "General": {"disable_error_handling": True}}, log_level=logging.WARNING)
    app.transport.layer = "SXI"
    set_application(app)
    return app


def sxi_config_file(path: Path, url: str) -> Path:
    """The same as a pyxcp configuration file (for xcp-fetch-a2l -c FILE)."""
    path.write_text("c = get_config()  # noqa\nc.Transport.layer = 'SXI'\n"
                    f"c.Transport.SxI.port = '{url}'\n"
                    + "".join(f"c.Transport.SxI.{k} = {v!r}\n" for k, v in SXI.items()))
    return path


@contextlib.contextmanager
def sxi_master(url: str, policy: Any = None) -> Iterator[Any]:
    """pyxcp's Master on SxI over pyserial's socket:// (TCP_NODELAY set), XCP-connected."""
    from pyxcp.master import Master

    from annfw.hil.xcp_sxi import open_url

    app = sxi_config(url)
    port = open_url(url)
    try:
        with Master("sxi", config=app, policy=policy, transport_layer_interface=port) as x:
            x.connect()
            try:
                yield x
            finally:
                with contextlib.suppress(Exception):
                    x.disconnect()
    finally:
        port.close()   # pyxcp leaves a port it was given open; QEMU's UART1 takes one client at a time


def u32(b: bytes) -> int:
    """An XCP upload's bytes (Intel order) as an unsigned 32-bit value."""
    return int.from_bytes(b, "little")


def s32(b: bytes) -> int:
    """... as a signed 32-bit value."""
    return int.from_bytes(b, "little", signed=True)
