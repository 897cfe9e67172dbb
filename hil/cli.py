"""``annfw hil``: link sessions with a board or a simulated target (docs/hil-protocol.md).

``--sim`` alone generates the composed drive of ``--board``, builds it for the
host with the link layer, and runs a closed-loop PIL session with the rack
through it (every output compared with the Python reference).  ``--sim
--target-cmd CMD`` runs any other host build that speaks the link on
stdin/stdout (PIL comparisons then take ``--reference MODULE:FACTORY``).
``--serial`` / ``--can`` talk to a board.
"""

from __future__ import annotations

import argparse
import importlib
import json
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


def cmd_hil(args: argparse.Namespace) -> int:
    from annfw.errors import InputError

    from .link import (ExpectedIdentity, IdentityMismatch, LinkError, LinkSession,
                       identity_problems, sha256_file)
    from .protocol import check_baud
    from .recording import Recording
    from .session import RampPlant, run_pil, run_stream
    from .simtarget import SimTarget, VirtualCanTarget
    from .transport import (CanMessageTransport, CanTransport, FaultyCan, FaultySerial,
                            SerialMessageTransport, SerialTransport)

    if args.write_dbc:
        from .dbc import write_dbc

        print(f"wrote {write_dbc(args.write_dbc, args.node)}", file=sys.stderr)
        if not (args.serial or args.can or args.sim):
            return 0
    if sum(bool(x) for x in (args.serial, args.can, args.sim)) != 1:
        raise InputError(None, "link", "give exactly one of --serial URL, --can INTERFACE:CHANNEL, --sim")
    if args.sim and not args.target_cmd:
        return cmd_drive_sim(args)
    if args.target != "host":
        raise InputError(None, "--target", "--target selects the simulated drive's build; not with --target-cmd")
    if getattr(args, "sanitize", False):
        raise InputError(None, "--sanitize", "builds the simulated drive (--sim) with ASan and UBSan; "
                                             "not with --target-cmd, --serial or --can")
    sim: Any = None
    rec: Recording | None = None
    try:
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
        if args.record:
            rec = Recording(args.record, meta=_meta(args), can_log=bool(args.can))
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
        s = LinkSession(transport, timeout=args.timeout, retries=args.retries)
        board = Path(args.board or DEFAULT_BOARD)
        expected = ExpectedIdentity(sha256_file(args.model) if args.model else b"",
                                    sha256_file(board) if board.exists() else b"")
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
                r = run_stream(s, args.seconds, lambda t: [0], rec)
                summary.update(r.as_dict())
            if args.fault_rate:
                io = transport.io
                summary["faults_injected"] = io.rx_faults.counts.total + io.tx_faults.counts.total
        except LinkError as exc:
            print(f"annfw hil: {exc}", file=sys.stderr)
            summary = {"error": str(exc), **s.summary()}
            if args.json:
                print(json.dumps(summary))
            return 1
        finally:
            s.close()
            if rec is not None:
                rec.close(stats=s.summary())
    finally:
        if sim is not None:
            sim.stop()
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

    from .drive_target import (board_identity, build_sim_drive, drive_metrics, run_drive_pil,
                               run_drive_stream, scenario_reference)
    from .link import ExpectedIdentity, LinkError, LinkSession, sha256_file
    from .recording import Recording
    from .simtarget import SimTarget, VirtualCanTarget
    from .transport import (CanMessageTransport, CanTransport, FaultyCan, FaultySerial,
                            SerialMessageTransport, SerialTransport)

    if args.mode not in ("pil", "stream"):
        raise InputError(None, "--mode", "the simulated drive runs pil or stream sessions")
    on_m4 = args.target == "qemu-m4"
    sanitize = getattr(args, "sanitize", False)   # --sanitize: ASan and UBSan (docs/sanitizers.md)
    if sanitize and on_m4:
        raise InputError(None, "--sanitize", "builds the host simulated drive with ASan and UBSan; "
                                             "not with --target qemu-m4")
    if not on_m4:
        from annfw.codegen.build import host_cc

        host_cc(sanitize)   # $CC names an executable (exit 2 otherwise), before any work
    if on_m4:
        from annfw.codegen.targets import qemu_m4

        if args.transport != "serial":
            raise InputError(None, "--target", "the qemu-m4 target links over its UART (--transport serial)")
        if qemu_m4.missing_tools():
            raise InputError(None, "--target", "qemu-m4 needs " + ", ".join(qemu_m4.missing_tools())
                             + " (scripts/bootstrap.sh installs them)")
    board_path = args.board or DEFAULT_BOARD
    board = load_board_and_model(board_path, args.model, warn=False)
    if args.settle is None:
        from annfw.hil.drive_sim import default_settle_s

        args.settle = default_settle_s(board)
    ref, sc = scenario_reference(args.scenario, board.loop_hz, args.settle, args.duration)
    is_can = args.transport == "can"
    with tempfile.TemporaryDirectory(prefix="annfw-sim-") as d:
        if on_m4:
            from .drive_target import build_sim_drive_m4
            from .simtarget import QemuTarget

            exe = build_sim_drive_m4(board_path, d, args.model)
        else:
            exe = build_sim_drive(board_path, d, args.model, sanitize=sanitize)
        rec = Recording(args.record, meta={**_meta(args), "scenario": args.scenario},
                        can_log=is_can) if args.record else None
        if on_m4:
            sim: Any = QemuTarget(exe)    # the harness opens its socket:// URL like a board's
        elif not is_can:
            sim = SimTarget([str(exe)], "pty")
        elif args.can_mode == "virtual":
            sim = VirtualCanTarget([str(exe), "can"], channel="annfw-hil-drive")
        else:
            sim = SimTarget([str(exe), "can"], args.can_mode)
        endpoint = sim.start()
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
            s = LinkSession(transport, timeout=args.timeout, retries=args.retries)
            try:
                model_sha = sha256_file(args.model) if args.model else bytes(32)
                s.handshake(ExpectedIdentity(model_sha, board_identity(board_path)), force=args.force)
                if args.mode == "pil":
                    res = run_drive_pil(s, board_path, ref, recording=rec, model_path=args.model)
                else:
                    def reference(t: float) -> float:
                        k = int(t * board.loop_hz)
                        return float(ref[min(k, len(ref) - 1)])

                    sres, res = run_drive_stream(s, board_path, reference, len(ref) / board.loop_hz, rec)
                    stream_info = {k: v for k, v in sres.as_dict().items()
                                   if k in ("telemetry", "resyncs", "seconds")}
            except LinkError as exc:
                print(f"annfw hil: {exc}", file=sys.stderr)
                if args.json:
                    print(json.dumps({"error": str(exc), **s.summary()}))
                return 1
            finally:
                s.close()
                if rec is not None:
                    rec.close(stats=s.summary())
        finally:
            sim.stop()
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
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _meta(args: argparse.Namespace) -> dict[str, Any]:
    return {"mode": args.mode, "board": args.board, "model": args.model,
            "fault_rate": args.fault_rate, "seed": args.seed}


def register(sub: Any) -> None:
    p = sub.add_parser("hil", help="HIL sessions over UART or CAN (docs/hil-protocol.md)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_argument_group("link (one of)")
    g.add_argument("--serial", metavar="URL", help="pyserial URL: /dev/ttyUSB0, COM3, socket://HOST:PORT, a pty")
    g.add_argument("--baud", type=int, default=921600)
    g.add_argument("--can", metavar="INTERFACE:CHANNEL", help="python-can bus, e.g. slcan:/dev/ttyACM0")
    g.add_argument("--bitrate", type=int, default=None)
    g.add_argument("--can-opt", action="append", metavar="KEY=VALUE", help="extra python-can settings")
    g.add_argument("--node", type=int, default=0, help="CAN node id 0..7")
    g.add_argument("--sim", action="store_true", help="simulated target (host build of the firmware)")
    g.add_argument("--target-cmd", help="command of the simulated target's host build")
    g.add_argument("--target", choices=["host", "qemu-m4"], default="host",
                   help="simulated drive: built for the host (a pty), or for the Cortex-M4 and run in "
                        "QEMU mps2-an386 (UART0 on loopback TCP, socket://)")
    g.add_argument("--sanitize", action="store_true",
                   help="simulated drive: build it for the host with AddressSanitizer and UBSan (clang, or $CC; "
                        "docs/sanitizers.md); a report aborts the target")
    g.add_argument("--transport", choices=["serial", "can"], default="serial")
    g.add_argument("--can-mode", choices=["slcan", "socketcand", "virtual"], default="slcan")
    p.add_argument("--board", default=None, help="board file to check the identity against (default: the shipped models/eps_rack.toml)")
    p.add_argument("--model", default=None, help="model file to check the identity against")
    p.add_argument("--force", action="store_true", help="run even if the identity does not match")
    p.add_argument("--mode", choices=["probe", "pil", "stream"], default="probe")
    p.add_argument("--steps", type=int, default=1000, help="PIL steps (with --target-cmd)")
    p.add_argument("--scenario", default="step:+10",
                   help="simulated drive: step:A, sine:FREQ:AMP or csv:FILE, as in annfw sim")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="simulated drive: seconds of the scenario after the settle time (default: as annfw sim)")
    p.add_argument("--settle", type=float, default=None,
                   help="simulated drive: seconds at 0 deg before the scenario (alignment, homing)")
    p.add_argument("--plot", metavar="FILE", help="simulated drive: plot reference and steering angle")
    p.add_argument("--seconds", type=float, default=5.0, help="stream duration")
    p.add_argument("--signals", type=int, default=4, help="signals per step/telemetry (baud check, CSV columns)")
    p.add_argument("--reference", metavar="MODULE:FACTORY", help="Python reference for PIL comparison")
    p.add_argument("--fault-rate", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--timeout", type=float, default=0.2)
    p.add_argument("--retries", type=int, default=3)
    p.add_argument("--record", metavar="DIR")
    p.add_argument("--write-dbc", metavar="FILE", help="write the DBC of the CAN layout")
    p.add_argument("--json", action="store_true", help="last line: one JSON object")
    p.set_defaults(func=cmd_hil)
