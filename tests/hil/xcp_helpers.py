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


def measurements(board: Path = BOARD) -> dict[str, Any]:
    """{name: annfw.codegen.a2l.Signal} of the board's A2L MEASUREMENTs (address, ext, C type)."""
    from annfw.codegen import a2l
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware, render_firmware

    fw = plan_firmware(load_board_and_model(str(board), warn=False))
    return {s.name: s for s in a2l.measurements(fw, render_firmware(fw))}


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
