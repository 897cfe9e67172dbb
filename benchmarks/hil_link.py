#!/usr/bin/env python3
"""HIL link benchmarks against the C test target (tests/hil/c/test_target.c).

    .venv/bin/python benchmarks/hil_link.py codec              # codec throughput
    .venv/bin/python benchmarks/hil_link.py pil --steps 20000  # PIL lockstep over a pty
    .venv/bin/python benchmarks/hil_link.py stream --minutes 10  # 400 Hz, count lost frames
    .venv/bin/python benchmarks/hil_link.py pil --transport slcan

Prints one JSON object per run.  The composed firmware replaces the test target
once it lands (same link layer, same harness code path).
"""

from __future__ import annotations

import argparse
import json
import random
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.hil.faults import ByteFaultInjector, GroundTruth  # noqa: E402
from annfw.hil.link import LinkSession  # noqa: E402
from annfw.hil.protocol import Deframer, Message, Mode, MsgType, PilStep, encode_frame  # noqa: E402
from annfw.hil.simtarget import SimTarget  # noqa: E402
from annfw.hil.transport import (  # noqa: E402
    CanMessageTransport, CanTransport, SerialMessageTransport, SerialTransport,
)


def _target(tmp: Path) -> Path:
    from tests.hil.conftest import build_target

    return build_target(tmp)


def bench_codec(n: int) -> dict:
    rng = random.Random(0)
    msgs = [Message(MsgType.TELEMETRY, i & 0xFFFF, rng.randbytes(52)) for i in range(n)]
    t0 = time.perf_counter()
    frames = [encode_frame(m) for m in msgs]
    t1 = time.perf_counter()
    stream = b"".join(frames)
    d = Deframer()
    got = []
    for off in range(0, len(stream), 4096):
        got += d.feed(stream[off:off + 4096])
    t2 = time.perf_counter()
    assert got == msgs
    inj = ByteFaultInjector(1e-3, seed=1)
    truth, clean, rx = GroundTruth(), Deframer(), Deframer()
    acc = []
    for off in range(0, len(stream), 4096):
        ch = stream[off:off + 4096]
        truth.expect(clean.feed(ch))
        for _, part in inj.apply(ch):
            acc += rx.feed(part)
    t3 = time.perf_counter()
    return {"bench": "codec", "frames": n, "payload_bytes": 52,
            "encode_frames_per_s": round(n / (t1 - t0)), "decode_frames_per_s": round(n / (t2 - t1)),
            "decode_MB_per_s": round(len(stream) / (t2 - t1) / 1e6, 2),
            "faulted_run_s": round(t3 - t2, 2), "faults_injected": inj.counts.total,
            "frames_accepted": len(acc), "crc_errors": rx.stats.crc_errors,
            "other_rejects": rx.stats.bad_frames - rx.stats.crc_errors,
            "undetected": sum(not truth.verify(m) for m in acc)}


def _open(st: SimTarget) -> LinkSession:
    if st.transport == "slcan":
        return LinkSession(CanMessageTransport(CanTransport("slcan", st.endpoint, bitrate=1_000_000)))
    return LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))


def bench_pil(exe: Path, steps: int, transport: str) -> dict:
    cmd = [str(exe), "serve"] + (["can"] if transport == "slcan" else [])
    with SimTarget(cmd, transport) as st:
        s = _open(st)
        try:
            s.handshake()
            s.set_watchdog(5000)
            s.set_mode(Mode.PIL)
            t0 = time.perf_counter()
            for k in range(steps):
                s.pil_step(k, (k, -k, 2 * k))
            dt = time.perf_counter() - t0
            return {"bench": "pil", "transport": transport, "steps": steps,
                    "steps_per_s": round(steps / dt), **s.summary()}
        finally:
            s.close()


def bench_stream(exe: Path, seconds: float, transport: str, watchdog_ms: int, drive: bool = False) -> dict:
    """400 Hz telemetry for ``seconds``; counts missing ticks and watchdog trips.

    The harness sends a setpoint every 20 ms (it feeds the target's watchdog).
    A watchdog trip (the harness stalled longer than ``watchdog_ms``, e.g. on a
    loaded machine) is counted, and stream mode is re-entered."""
    cmd = [str(exe)] + ([] if drive else ["serve"]) + (["can"] if transport == "slcan" else [])
    with SimTarget(cmd, transport) as st:
        s = _open(st)
        try:
            s.handshake()
            s.set_watchdog(watchdog_ms)
            s.set_mode(Mode.STREAM)
            n = trips = 0
            first = last = None
            t0 = time.monotonic()
            next_sp = t0
            worst_gap = 0.0
            prev_rx = t0
            while time.monotonic() - t0 < seconds:
                m = s.poll(max(0.0, min(0.05, next_sp - time.monotonic())))
                now = time.monotonic()
                if m is not None and m.type == MsgType.TELEMETRY:
                    tick = PilStep.unpack(m.payload).step
                    if first is not None:
                        worst_gap = max(worst_gap, now - prev_rx)
                    first = tick if first is None else first
                    last = tick
                    n += 1
                    prev_rx = now
                elif m is not None and m.type == MsgType.STATUS_EVENT:
                    trips += 1
                    s.set_mode(Mode.STREAM)
                if now >= next_sp:
                    s.setpoint([0 if drive else n])
                    next_sp = max(next_sp + 0.02, now)
            s.set_mode(Mode.IDLE)
            dt = time.monotonic() - t0
            expected = (last - first + 1) if first is not None else 0
            return {"bench": "stream", "target": "sim_drive" if drive else "test_target",
                    "transport": transport, "seconds": round(dt, 1),
                    "telemetry": n, "rate_hz": round(n / dt, 1), "ticks_missing": expected - n,
                    "watchdog_trips": trips, "worst_gap_ms": round(worst_gap * 1000, 1), **s.summary()}
        finally:
            s.close()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("what", choices=["codec", "pil", "stream"])
    p.add_argument("--frames", type=int, default=100_000)
    p.add_argument("--steps", type=int, default=20_000)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--transport", choices=["pty", "tcp", "slcan"], default="pty")
    p.add_argument("--watchdog-ms", type=int, default=500)
    p.add_argument("--drive", action="store_true",
                   help="stream: the simulated drive of models/eps_rack.toml instead of the test target")
    a = p.parse_args()
    if a.what == "codec":
        print(json.dumps(bench_codec(a.frames)))
        return 0
    with tempfile.TemporaryDirectory() as d:
        if a.drive:
            from annfw.hil.drive_target import build_sim_drive

            exe = build_sim_drive(ROOT / "models" / "eps_rack.toml", Path(d))
        else:
            exe = _target(Path(d))
        if a.what == "pil":
            r = bench_pil(exe, a.steps, a.transport)
        else:
            r = bench_stream(exe, a.minutes * 60, a.transport, a.watchdog_ms, a.drive)
    print(json.dumps(r))
    ok = r.get("lost_frames", 0) == 0 and r.get("ticks_missing", 0) == 0 and not r.get("watchdog_trips")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
