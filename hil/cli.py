"""``annfw hil``: link sessions with a board or a simulated target (docs/hil-protocol.md).

``--sim`` alone generates the composed drive of ``--board``, builds it for the
host with the link layer, and runs a closed-loop PIL session with the rack
through it (every output compared with the Python reference).  ``--sim
--target-cmd CMD`` runs any other host build that speaks the link on
stdin/stdout (PIL comparisons then take ``--reference MODULE:FACTORY``).
``--serial`` / ``--can`` talk to a board.

Every argument is checked before anything is generated, built or written (exit 2,
naming the option and what was expected), including that ``--record DIR``,
``--plot FILE`` and ``--write-dbc FILE`` can be written.

``--record DIR`` writes ``session.csv`` (one row per control period or telemetry
frame, each row written whole) and ``session.json``, whose ``status`` is
``running`` while the session runs and then always one of ``complete``,
``interrupted`` (Ctrl-C, exit 130) or ``failed`` (the link or the target failed,
exit 4; the build failed, exit 3; the recording itself could not be written, e.g.
a full disk, exit 2, the CSV cut back to its last full row), with ``reason``,
``rows`` (data rows in the CSV) and the ``link`` counters (docs/hil-protocol.md,
"Recordings").
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import shlex
import sys
from pathlib import Path
from typing import Any

from annfw.models import SHIPPED_BOARD

# the shipped board, wherever annfw is installed (not relative to the current directory)
DEFAULT_BOARD = str(SHIPPED_BOARD)


def _kv(items: list[str] | None) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items or []:
        k, sep, v = it.partition("=")
        if not sep:
            from annfw.errors import InputError

            raise InputError(None, "--can-opt", f"expected KEY=VALUE, got {it!r}")
        if v.lower() in ("true", "false"):
            out[k] = v.lower() == "true"
        else:
            out[k] = int(v) if v.lstrip("-").isdigit() else v
    return out


def _load(spec: str) -> Any:
    mod, _, attr = spec.partition(":")
    return getattr(importlib.import_module(mod), attr)


# ------------------------------------------------------------ argument checks (argparse types)
MAX_FAULT_RATE = 0.5     # per byte (UART) or frame (CAN); far above it hardly a frame gets through
MAX_TIMEOUT_S = 60.0
MAX_RETRIES = 100
MAX_STEPS = 100_000_000
MAX_SIGNALS = 12         # values per PIL step or telemetry frame (docs/hil-protocol.md)


def _real(lo: float, hi: float, what: str, lo_open: bool = False) -> Any:
    """An argparse type: a finite number in [lo, hi] (``(lo, hi]`` with ``lo_open``)."""
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            v = math.nan
        if not ((lo < v if lo_open else lo <= v) and v <= hi):
            raise argparse.ArgumentTypeError(f"expected {what} in {'(' if lo_open else '['}{lo:g}, {hi:g}], "
                                             f"got {text!r}")
        return v
    return parse


def _integer(lo: int, hi: int, what: str) -> Any:
    """An argparse type: an integer in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            v = int(text, 10)
        except ValueError:
            v = None
        if v is None or not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"expected {what} in [{lo}, {hi}], got {text!r}")
        return v
    return parse


XCP_CAN_WANT = ("expected can:slcan:socket://127.0.0.1:PORT or can:socketcand:127.0.0.1:PORT (the master's "
                "emulated adapter on loopback, PORT 1..65535)")


def xcp_can_spec(text: str) -> tuple[str, str, int]:
    """``can:IF:CH`` -> ("can", IF, PORT): the XCP master's python-can interface and channel, an slcan
    adapter ``socket://127.0.0.1:PORT`` or a socketcand server ``127.0.0.1:PORT`` (``localhost`` too), which
    the harness emulates on the simulated bus (docs/xcp.md)."""
    _, _, rest = text.partition(":")
    iface, _, ch = rest.partition(":")
    if iface == "virtual":
        raise argparse.ArgumentTypeError(f"{XCP_CAN_WANT}: python-can's virtual bus reaches only the annfw "
                                         f"process, not an external master, got {text!r}")
    if iface == "slcan":
        if not ch.startswith("socket://"):
            raise argparse.ArgumentTypeError(f"{XCP_CAN_WANT}, got the slcan channel {ch!r} in {text!r}")
        ch = ch[len("socket://"):]
    elif iface != "socketcand":
        raise argparse.ArgumentTypeError(f"{XCP_CAN_WANT}, got the interface {iface!r} in {text!r}")
    host, _, port = ch.rpartition(":")
    if host not in ("127.0.0.1", "localhost"):
        raise argparse.ArgumentTypeError(f"{XCP_CAN_WANT}: the emulated adapters listen on loopback only, "
                                         f"got the host {host!r} in {text!r}")
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{XCP_CAN_WANT}, got the port {port!r} in {text!r}")
    return "can", iface, int(port)


def xcp_spec(text: str) -> tuple[str, str, int]:
    """An argparse type for ``--xcp``: ``tcp:HOST:PORT`` or ``udp:HOST:PORT`` -> (protocol, host, port);
    HOST an IPv4 address or ``localhost``, PORT 1..65535.  ``can:IF:CH``: :func:`xcp_can_spec`."""
    import ipaddress

    if text.startswith("can:"):
        return xcp_can_spec(text)
    if text.startswith("sxi:"):   # the QEMU M4's UART1 (hil/xcp_sxi.py)
        from .xcp_sxi import sxi_spec

        return sxi_spec(text)
    proto, _, rest = text.partition(":")
    host, _, port = rest.rpartition(":")
    want = "expected tcp:HOST:PORT or udp:HOST:PORT (HOST an IPv4 address or localhost, PORT 1..65535)"
    if proto not in ("tcp", "udp") or not host or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{want}, got {text!r}")
    if host != "localhost":
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{want}, got the host {host!r} in {text!r}") from None
    return proto, "127.0.0.1" if host == "localhost" else host, int(port)


def _check_xcp_port(spec: tuple[str, str, int]) -> None:
    """Before any work: the --xcp address can be bound (exit 2 naming it otherwise)."""
    import socket

    from annfw.errors import InputError

    proto, host, port = spec
    if proto == "can":   # the master's emulated adapter listens on 127.0.0.1:port
        proto, host = f"can:{host}", "127.0.0.1"
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM if proto == "udp" else socket.SOCK_STREAM)
    try:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind((host, port))
    except OSError as exc:
        raise InputError(None, "--xcp", f"expected an address the simulated target can serve XCP on, but "
                                        f"{proto}:{host}:{port} cannot be bound: {exc.strerror or exc}") from None
    finally:
        s.close()


def _check_output_file(path: str, field: str) -> None:
    """Before any work: ``path`` can be written as a file (its directory exists and is writable)."""
    from annfw.errors import InputError
    from annfw.files import check_output_dir

    p = Path(path)
    if p.is_dir():
        raise InputError(path, field, "expected a file name, got a directory")
    parent = p.parent
    if not parent.is_dir():
        raise InputError(path, field, f"expected a file in an existing directory, but {parent} is "
                                      f"{'not a directory' if os.path.lexists(parent) else 'missing'}")
    check_output_dir(parent, field)


def _check_outputs(args: argparse.Namespace) -> None:
    """Before any work: every output path given can be written (exit 2 otherwise)."""
    from annfw.files import check_output_dir

    if args.record:
        check_output_dir(args.record, "--record")
    if getattr(args, "format", "csv") == "mf4":
        from annfw.errors import InputError

        from .mdf import unavailable

        if not args.record:
            raise InputError(None, "--format", "mf4 is the format of a recording: give --record DIR too")
        if unavailable():
            raise InputError(None, "--format", unavailable())
    if getattr(args, "plot", None):
        _check_output_file(args.plot, "--plot")
    if args.write_dbc:
        _check_output_file(args.write_dbc, "--write-dbc")


def cmd_hil(args: argparse.Namespace) -> int:
    from annfw.errors import InputError

    from .link import (ExpectedIdentity, IdentityMismatch, LinkError, LinkSession,
                       identity_problems, process_status, sha256_file)
    from .protocol import check_baud
    from .recording import Recording
    from .session import RampPlant, run_pil, run_stream
    from .simtarget import SimTarget, VirtualCanTarget
    from .transport import (CanMessageTransport, CanTransport, FaultyCan, FaultySerial,
                            SerialMessageTransport, SerialTransport)

    links = sum(bool(x) for x in (args.serial, args.can, args.sim))
    if links != 1 and not (links == 0 and args.write_dbc):
        raise InputError(None, "link", "give exactly one of --serial URL, --can INTERFACE:CHANNEL, --sim")
    if args.sim and not args.target_cmd:
        return cmd_drive_sim(args)
    if args.xcp:
        raise InputError(None, "--xcp", "serves XCP from the simulated drive (--sim without --target-cmd)")
    if args.target != "host":
        raise InputError(None, "--target", "--target selects the simulated drive's build; not with --target-cmd")
    if getattr(args, "sanitize", False):
        raise InputError(None, "--sanitize", "builds the simulated drive (--sim) with ASan and UBSan; "
                                             "not with --target-cmd, --serial or --can")
    _check_outputs(args)
    if args.write_dbc:
        from .dbc import write_dbc

        print(f"wrote {write_dbc(args.write_dbc, args.node)}", file=sys.stderr)
        if not links:
            return 0
    sim: Any = None
    rec: Recording | None = None
    try:
        if args.record:
            rec = Recording(args.record, meta=_meta(args), fmt=getattr(args, "format", "csv"),
                            can_log=bool(args.can) or (args.sim and args.transport == "can"))
        if args.sim:
            cmd = shlex.split(args.target_cmd)
            can_cmd = cmd if "can" in cmd else cmd + ["can"]
            if args.transport == "serial":
                sim = SimTarget(cmd, "pty")
                args.serial = sim.start()
            elif args.can_mode == "virtual":
                sim = VirtualCanTarget(can_cmd, channel="annfw-hil")
                args.can = f"virtual:{sim.start()}"
            elif args.can_mode == "socketcand":
                sim = SimTarget(can_cmd, "socketcand")
                host, _, port = sim.start().partition(":")
                args.can = "socketcand:can0"
                # tcp_tune: TCP_NODELAY on python-can's client socket (else Nagle + delayed ACK
                # hold every multi-frame message ~40 ms)
                args.can_opt = (args.can_opt or []) + [f"host={host}", f"port={port}", "tcp_tune=true"]
            else:
                sim = SimTarget(can_cmd, "slcan")
                args.can = f"slcan:{sim.start()}"
        if args.serial:
            warn = check_baud(args.baud, args.signals, warn=False)
            if warn:
                print(f"annfw hil: warning: {warn}", file=sys.stderr)
            bt: Any = SerialTransport(args.serial, args.baud)
            if args.fault_rate:
                bt = FaultySerial(bt, args.fault_rate, args.seed)
            transport: Any = SerialMessageTransport(bt)
        else:
            iface, _, channel = args.can.partition(":")
            if not channel:
                raise InputError(None, "--can", "expected INTERFACE:CHANNEL, e.g. slcan:/dev/ttyACM0")
            ft: Any = CanTransport(iface, channel, args.bitrate, log=rec, **_kv(args.can_opt))
            if args.fault_rate:
                ft = FaultyCan(ft, args.fault_rate, args.seed)
            transport = CanMessageTransport(ft, args.node)
        s = LinkSession(transport, timeout=args.timeout, retries=args.retries, step_budget=args.step_budget,
                        target_status=process_status(sim))
        board = Path(args.board or DEFAULT_BOARD)
        expected = ExpectedIdentity(sha256_file(args.model) if args.model else b"",
                                    sha256_file(board) if board.exists() else b"")
        outcome: BaseException | None = None   # how the session ended, for the recording's sidecar
        try:
            ident = s.handshake()
            problems = [p for p in identity_problems(ident, expected)
                        if not (p.startswith("model") and not args.model)
                        and not (p.startswith("board") and not board.exists())]
            if problems and not args.force:
                raise IdentityMismatch("; ".join(problems) + " (use --force to run anyway)")
            summary: dict[str, Any] = {
                "identity": {"fw_version": ident.fw_version, "model_sha256": ident.model_sha256.hex(),
                             "board_sha256": ident.board_sha256.hex(), "inputs": len(ident.inputs),
                             "outputs": len(ident.outputs)},
                "identity_problems": problems}
            if rec is not None:
                n_in, n_out = len(ident.inputs), len(ident.outputs)
                if args.mode != "stream":  # stream: columns from the first telemetry
                    rec.set_columns([("step", "")] + [(f"in{i}", "raw") for i in range(n_in)]
                                    + [(f"out{i}", "raw") for i in range(n_out)])
                rec.meta["identity"] = summary["identity"]
            if args.mode == "probe":
                summary["status"] = s.status().__dict__
                summary.update(s.summary())
            elif args.mode == "pil":
                ref = _load(args.reference) if args.reference else None
                r = run_pil(s, args.steps, RampPlant(len(ident.inputs)), ref, rec)
                summary.update(r.as_dict())
            else:
                r = run_stream(s, 5.0 if args.seconds is None else args.seconds, lambda t: [0], rec)
                summary.update(r.as_dict())
            if args.fault_rate:
                io = transport.io
                summary["faults_injected"] = io.rx_faults.counts.total + io.tx_faults.counts.total
        except LinkError as exc:
            outcome = exc
            print(f"annfw hil: {exc}", file=sys.stderr)
            summary = {"error": str(exc), **s.summary()}
            if args.json:
                print(json.dumps(summary))
            return getattr(exc, "exit_code", 1)   # 4: the link failed (1: the identity was refused)
        except BaseException as exc:
            outcome = exc
            raise
        finally:
            s.close()
            if rec is not None:
                rec.finish(outcome, stats=s.summary(), target=sim)
    except BaseException as exc:
        if rec is not None:
            rec.finish(exc, target=sim)   # an ending before the session (nothing if already closed)
        raise
    finally:
        if sim is not None:
            sim.stop()
    print(f"annfw hil: link: {s.stats_text()}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        for k, v in summary.items():
            print(f"{k}: {v}")
    return 1 if summary.get("mismatches") else 0


def cmd_drive_sim(args: argparse.Namespace) -> int:
    """``--sim`` without ``--target-cmd``: the composed drive of ``--board``, generated
    and built for the host, over a pty, in closed loop with the rack (PIL)."""
    import math
    import tempfile

    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.errors import InputError

    from .cli_sim import scenario_limits
    from .drive_target import (board_identity, build_sim_drive, drive_metrics, run_drive_pil,
                               run_drive_stream, scenario_reference)
    from .link import ExpectedIdentity, LinkError, LinkSession, process_status, sha256_file
    from .recording import Recording
    from .simtarget import SimTarget, VirtualCanTarget
    from .transport import (CanMessageTransport, CanTransport, FaultyCan, FaultySerial,
                            SerialMessageTransport, SerialTransport)

    if args.mode not in ("pil", "stream"):
        raise InputError(None, "--mode", "the simulated drive runs pil or stream sessions")
    on_m4 = args.target.startswith("qemu-")   # qemu-m0/m3/m4/m7/m33: the drive on that core in QEMU
    sanitize = getattr(args, "sanitize", False)   # --sanitize: ASan and UBSan (docs/sanitizers.md)
    if sanitize and on_m4:
        raise InputError(None, "--sanitize", "builds the host simulated drive with ASan and UBSan; "
                                             f"not with --target {args.target}")
    if not on_m4:
        from annfw.codegen.build import host_cc

        host_cc(sanitize)   # $CC names an executable (exit 2 otherwise), before any work
    xcp_sxi = bool(args.xcp) and args.xcp[0] == "sxi"
    if xcp_sxi:   # XCP on SxI: UART1 of the mps2 board in QEMU (docs/xcp.md)
        from .drive_target import XCP_SXI_TARGETS
        from .xcp_sxi import check_port

        if args.target not in XCP_SXI_TARGETS:
            raise InputError(None, "--xcp", f"XCP on SxI is served on UART1 of {', '.join(XCP_SXI_TARGETS)} "
                                            f"(--target {XCP_SXI_TARGETS[0]}), not {args.target}")
        check_port(args.xcp[1], args.xcp[2])
    elif args.xcp and on_m4:
        raise InputError(None, "--xcp", f"XCP on TCP/UDP/CAN is served by the host target (--target host), not "
                                        f"{args.target}; on {args.target}: sxi:socket://HOST:PORT")
    elif args.xcp:
        _check_xcp_port(args.xcp)
    if on_m4:
        from annfw.codegen.targets import qemu_m4

        if args.transport != "serial":
            raise InputError(None, "--target", f"the {args.target} target links over its UART (--transport serial)")
        if qemu_m4.missing_tools():
            raise InputError(None, "--target", f"{args.target} needs " + ", ".join(qemu_m4.missing_tools())
                             + " (scripts/bootstrap.sh installs them)")
    board_path = args.board or DEFAULT_BOARD
    board = load_board_and_model(board_path, args.model, warn=False)
    if args.settle is None:
        from annfw.hil.drive_sim import default_settle_s

        args.settle = default_settle_s(board)
    # the scenario within the rack's stops and the loop's Nyquist limit, settle + duration bounded
    ref, sc = scenario_reference(args.scenario, board.loop_hz, args.settle, args.duration, scenario_limits(board))
    # stream mode: --seconds (if given) is the session's length, the reference held at its end after the scenario
    stream_s = len(ref) / board.loop_hz if args.seconds is None else args.seconds
    _check_outputs(args)   # every output writable, before anything is generated or built
    if args.write_dbc:
        from .dbc import write_dbc

        print(f"wrote {write_dbc(args.write_dbc, args.node)}", file=sys.stderr)
    is_can = args.transport == "can"
    rec = Recording(args.record, meta={**_meta(args), "scenario": args.scenario, "target": args.target,
                                       "loop_hz": board.loop_hz},
                    can_log=is_can, fmt=getattr(args, "format", "csv")) if args.record else None
    sim: Any = None
    try:
        with tempfile.TemporaryDirectory(prefix="annfw-sim-") as d:
            if on_m4:
                from .drive_target import build_sim_drive_m4
                from .simtarget import QemuTarget

                exe = build_sim_drive_m4(board_path, d, args.model, core=args.target, xcp_sxi=xcp_sxi)
            else:
                exe = build_sim_drive(board_path, d, args.model, sanitize=sanitize)
            # --xcp: the target serves XCP on TCP/UDP for an external master (docs/xcp.md)
            xcp_can = bool(args.xcp) and args.xcp[0] == "can"
            xcp = ["--xcp", "{}:{}:{}".format(*args.xcp)] if args.xcp and not (xcp_can or xcp_sxi) else []
            if xcp_sxi:   # UART1 a TCP server beside UART0's (hil/xcp_sxi.py)
                from .xcp_sxi import QemuSxiTarget, banner

                sim = QemuSxiTarget(exe, args.xcp[1], args.xcp[2])
            elif xcp_can:   # on CAN: the master's adapter on the emulated bus the target is on (hil/canbus.py)
                from .canbus import XcpCanSim

                sim = XcpCanSim(str(exe), args.can_mode if is_can else "serial", args.xcp[1], args.xcp[2])
            elif on_m4:
                sim = QemuTarget(exe)    # the harness opens its socket:// URL like a board's
            elif not is_can:
                sim = SimTarget([str(exe), *xcp], "pty")
            elif args.can_mode == "virtual":
                sim = VirtualCanTarget([str(exe), "can", *xcp], channel="annfw-hil-drive")
            else:
                sim = SimTarget([str(exe), "can", *xcp], args.can_mode)
            endpoint = sim.start()
            if xcp:
                print(f"annfw hil: XCP slave on {xcp[1]} (MAX_CTO 255, MAX_DTO 512; docs/xcp.md)", file=sys.stderr)
            elif xcp_sxi:
                print(f"annfw hil: {banner(sim.xcp_url)}", file=sys.stderr)
            elif xcp_can:
                from .canbus import xcp_can_banner

                print(f"annfw hil: {xcp_can_banner(board_path, args.xcp[1], args.xcp[2])}", file=sys.stderr)
            try:
                if not is_can:
                    bt: Any = SerialTransport(endpoint, args.baud)
                    if args.fault_rate:
                        bt = FaultySerial(bt, args.fault_rate, args.seed)
                    transport: Any = SerialMessageTransport(bt)
                else:
                    if args.can_mode == "virtual":
                        ft: Any = CanTransport("virtual", endpoint, log=rec)
                    elif args.can_mode == "slcan":
                        ft = CanTransport("slcan", endpoint, args.bitrate or 1_000_000, log=rec)
                    else:
                        host, _, port = endpoint.partition(":")
                        ft = CanTransport("socketcand", "can0", log=rec, host=host, port=int(port), tcp_tune=True)
                    if args.fault_rate:
                        ft = FaultyCan(ft, args.fault_rate, args.seed)
                    bt = ft
                    transport = CanMessageTransport(ft, args.node)
                s = LinkSession(transport, timeout=args.timeout, retries=args.retries,
                                step_budget=args.step_budget, target_status=process_status(sim))
                outcome: BaseException | None = None   # how the session ended, for the sidecar
                try:
                    model_sha = sha256_file(args.model) if args.model else bytes(32)
                    s.handshake(ExpectedIdentity(model_sha, board_identity(board_path)), force=args.force)
                    if args.mode == "pil":
                        res = run_drive_pil(s, board_path, ref, recording=rec, model_path=args.model)
                    else:
                        def reference(t: float) -> float:
                            k = int(t * board.loop_hz)
                            return float(ref[min(k, len(ref) - 1)])

                        sres, res = run_drive_stream(s, board_path, reference, stream_s, rec)
                        stream_info = {k: v for k, v in sres.as_dict().items()
                                       if k in ("telemetry", "resyncs", "seconds")}
                except LinkError as exc:
                    outcome = exc
                    print(f"annfw hil: {exc}", file=sys.stderr)
                    if args.json:
                        print(json.dumps({"error": str(exc), **s.summary()}))
                    return getattr(exc, "exit_code", 1)   # 4: the link failed (1: the identity was refused)
                except BaseException as exc:
                    outcome = exc
                    raise
                finally:
                    s.close()
                    if rec is not None:   # before the target is stopped: the sidecar says how it ended
                        rec.finish(outcome, stats=s.summary(), target=sim)
            finally:
                sim.stop()
    except BaseException as exc:
        if rec is not None:
            rec.finish(exc, target=sim)   # ended before the session: build, target start (else nothing)
        raise
    metrics = {k: (None if isinstance(v, float) and math.isnan(v) else v)
               for k, v in drive_metrics(res, sc, board.loop_hz, args.settle).items()}
    summary: dict[str, Any] = {"scenario": args.scenario, "mode": args.mode, "target": args.target, **metrics}
    if args.mode == "pil":
        summary.update(res.as_dict())
    else:
        summary.update(stream_info, periods=res.events, steps=res.control_steps, mismatches=0)
    summary.update(s.summary())
    if args.fault_rate:
        summary["faults_injected"] = bt.rx_faults.counts.total + bt.tx_faults.counts.total
    if args.plot:
        _plot(res, board.loop_hz, args.plot, f"{args.mode} {board.name} {args.scenario} ({args.target})")
    print(f"annfw hil: link: {s.stats_text()}", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        for k, v in summary.items():
            print(f"{k}: {v}")
    return 1 if res.mismatches else 0


def _plot(res: Any, loop_hz: float, path: str, title: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("annfw hil: --plot needs matplotlib", file=sys.stderr)
        return
    import numpy as np

    t = np.arange(len(res.ref_deg)) / loop_hz
    fig, ax = plt.subplots(figsize=(8, 4))
    ax.plot(t, res.ref_deg, label="reference")
    ax.plot(t, res.steer_deg, label="steering angle (rack in closed loop with the target)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("angle [deg]")
    ax.set_title(title)
    ax.grid(True)
    ax.legend()
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=100)
    except OSError as exc:
        from annfw.errors import InputError
        from .recording import describe_write_error

        raise InputError(path, "--plot", f"cannot write the plot: {describe_write_error(exc)}") from None
    finally:
        plt.close(fig)


def _meta(args: argparse.Namespace) -> dict[str, Any]:
    return {"mode": args.mode, "board": args.board or DEFAULT_BOARD, "model": args.model,
            "fault_rate": args.fault_rate, "seed": args.seed}


STEP_BUDGET_S = 2.0        # as annfw.hil.link.STEP_BUDGET_S
MAX_STEP_BUDGET_S = 3600.0
HIL_EXIT_CODES = """\
exit codes:
  0    the session ran to its end (pil: every output bit matches the reference)
  1    mismatches: the target and the Python reference differ; or the target's identity
       does not match the board/model files (without --force)
  2    bad input: a file, field or argument, named in the message; nothing is written
  3    the simulated target does not build
  4    the link failed: the target exited (its exit status is given), or a request got no
       clean answer within --step-budget (the link's measured error rate is given, and
       what to change), or the target stayed silent; the link statistics are in the message
  130  interrupted (Ctrl-C); a recording is closed and marked "interrupted"
"""


def register(sub: Any) -> None:
    from annfw.models.closed_loop import MAX_DURATION_S, MAX_SETTLE_S

    p = sub.add_parser("hil", help="HIL sessions over UART or CAN (docs/hil-protocol.md)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter,
                       epilog=HIL_EXIT_CODES)
    g = p.add_argument_group("link (one of)")
    g.add_argument("--serial", metavar="URL", help="pyserial URL: /dev/ttyUSB0, COM3, socket://HOST:PORT, a pty")
    g.add_argument("--baud", type=_integer(1, 100_000_000, "a baud rate"), default=921600,
                   help="UART baud rate (default 921600)")
    g.add_argument("--can", metavar="INTERFACE:CHANNEL", help="python-can bus, e.g. slcan:/dev/ttyACM0")
    g.add_argument("--bitrate", type=_integer(1, 8_000_000, "a CAN bit rate in bit/s"), default=None)
    g.add_argument("--can-opt", action="append", metavar="KEY=VALUE", help="extra python-can settings")
    g.add_argument("--node", type=_integer(0, 7, "a CAN node id"), default=0, help="CAN node id 0..7")
    g.add_argument("--sim", action="store_true", help="simulated target (host build of the firmware)")
    g.add_argument("--target-cmd", help="command of the simulated target's host build")
    g.add_argument("--target", choices=["host", "qemu-m4", "qemu-m0", "qemu-m3", "qemu-m7", "qemu-m33"],
                   default="host",
                   help="simulated drive: built for the host (a pty), or for a Cortex-M core and run in "
                        "QEMU (qemu-m4: mps2-an386; qemu-m0 microbit, qemu-m3 mps2-an385, qemu-m7 mps2-an500, "
                        "qemu-m33 mps2-an505; UART0 on loopback TCP, socket://; docs/cortex-m.md)")
    g.add_argument("--sanitize", action="store_true",
                   help="simulated drive: build it for the host with AddressSanitizer and UBSan (clang, or $CC; "
                        "docs/sanitizers.md); a report aborts the target")
    g.add_argument("--transport", choices=["serial", "can"], default="serial")
    g.add_argument("--can-mode", choices=["slcan", "socketcand", "virtual"], default="slcan")
    p.add_argument("--board", default=None, help="board file to check the identity against (default: the shipped models/eps_rack.toml)")
    p.add_argument("--model", default=None, help="model file to check the identity against")
    p.add_argument("--force", action="store_true", help="run even if the identity does not match")
    p.add_argument("--mode", choices=["probe", "pil", "stream"], default="probe")
    p.add_argument("--steps", type=_integer(1, MAX_STEPS, "a number of PIL steps"), default=1000,
                   help=f"PIL steps (with --target-cmd), 1..{MAX_STEPS:.0e}".replace("e+0", "e"))
    p.add_argument("--scenario", default="step:+10",
                   help="simulated drive: step:A, sine:FREQ:AMP or csv:FILE, as in annfw sim; angles within "
                        "twice the rack's end stop (+-93 deg on the shipped board), FREQ below half the loop "
                        "rate (200 Hz at 400 Hz)")
    p.add_argument("--duration", type=_real(0, MAX_DURATION_S, "a number of seconds", lo_open=True), default=None,
                   metavar="S", help=f"simulated drive: seconds of the scenario after the settle time, at most "
                                     f"{MAX_DURATION_S:g} (1 h; default: as annfw sim)")
    p.add_argument("--settle", type=_real(0, MAX_SETTLE_S, "a number of seconds"), default=None, metavar="S",
                   help=f"simulated drive: seconds at 0 deg before the scenario (alignment, homing), "
                        f"0..{MAX_SETTLE_S:g}")
    p.add_argument("--plot", metavar="FILE", help="simulated drive: plot reference and steering angle")
    p.add_argument("--seconds", type=_real(0, MAX_DURATION_S, "a number of seconds", lo_open=True), default=None,
                   metavar="S", help=f"stream duration, at most {MAX_DURATION_S:g} (with --target-cmd: default 5; "
                                     f"the simulated drive: default the scenario's settle + duration, the "
                                     f"reference held at its end after it)")
    g.add_argument("--xcp", type=xcp_spec, default=None,
                   metavar="tcp:HOST:PORT|udp:HOST:PORT|can:IF:CH|sxi:socket://HOST:PORT",
                   help="simulated drive on the host: also serve XCP there (ASAM MCD-1 XCP; TCP or UDP, loopback "
                        "or any local IPv4 address) for an external master such as pyxcp, CANape or INCA, "
                        "with --mode stream (real time, 400 Hz closed loop) or pil; the A2L is the generated "
                        "NAME.a2l (docs/xcp.md). XCP on CAN: can:slcan:socket://127.0.0.1:PORT or "
                        "can:socketcand:127.0.0.1:PORT, the master's python-can interface and channel: the "
                        "harness emulates that adapter on the target's bus (shared with the link's 11-bit "
                        "frames under --transport can), the board's 29-bit identifiers, MAX_CTO/MAX_DTO 8. "
                        "XCP on SxI (--target qemu-m4): sxi:socket://HOST:PORT, UART1 of mps2-an386 as a TCP "
                        "server there beside the link's UART0 (pyserial URL for the master, which must set "
                        "TCP_NODELAY), HEADER_LEN_CTR_WORD + CHECKSUM_WORD, MAX_CTO/MAX_DTO 64")
    p.add_argument("--signals", type=_integer(1, MAX_SIGNALS, "a number of signals"), default=4,
                   help=f"signals per step/telemetry (baud check, CSV columns), 1..{MAX_SIGNALS}")
    p.add_argument("--reference", metavar="MODULE:FACTORY", help="Python reference for PIL comparison")
    p.add_argument("--fault-rate", type=_real(0, MAX_FAULT_RATE, "a fault probability per byte (UART) or frame (CAN)"),
                   default=0.0, metavar="P",
                   help=f"inject faults with probability P per byte (UART) or frame (CAN), 0..{MAX_FAULT_RATE:g}")
    p.add_argument("--seed", type=_integer(0, 2**32 - 1, "a seed"), default=0, help="seed of the fault injection")
    p.add_argument("--timeout", type=_real(0, MAX_TIMEOUT_S, "a number of seconds", lo_open=True), default=0.2,
                   metavar="S", help=f"seconds to wait for an answer before the round trip is measured, and the "
                                     f"most after: each try then waits 4 times the median round trip (at least "
                                     f"10 ms); in (0, {MAX_TIMEOUT_S:g}] (default 0.2)")
    p.add_argument("--retries", type=_integer(0, MAX_RETRIES, "a number of retries"), default=None,
                   help=f"at most this many re-sends of one request, 0..{MAX_RETRIES} (default: no count, "
                        f"--step-budget bounds them); a damaged frame is re-sent at once, without a timeout")
    p.add_argument("--step-budget", type=_real(0, MAX_STEP_BUDGET_S, "a number of seconds", lo_open=True),
                   default=STEP_BUDGET_S, metavar="S",
                   help=f"seconds one request (a PIL step) may take with all its re-sends before the session "
                        f"stops with exit 4, naming the cause (target exited, the measured error rate, "
                        f"silence); in (0, {MAX_STEP_BUDGET_S:g}] (default {STEP_BUDGET_S:g})")
    p.add_argument("--record", metavar="DIR",
                   help="write session.csv and session.json (status running, then complete, interrupted or "
                        "failed, with reason, rows and the link counters) into DIR (created if missing)")
    p.add_argument("--format", choices=["csv", "mf4"], default="csv",
                   help="recording format: csv (default), or mf4: the CSV as always (kill-safe, written row by "
                        "row) and, at the end of the session whatever the ending, an MDF4 copy session.mf4 "
                        "(asammdf; one channel per column with its unit, the time master), recorded in "
                        "session.json's mf4 (docs/hil-protocol.md, section 9)")
    p.add_argument("--write-dbc", metavar="FILE", help="write the DBC of the CAN layout")
    p.add_argument("--json", action="store_true", help="last line: one JSON object")
    p.set_defaults(func=cmd_hil)
