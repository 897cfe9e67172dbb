"""DAQ over XCP from the simulated drive in real-time closed loop (docs/xcp.md).

``--transport tcp`` (default, ``--target host``): ``annfw hil --sim --mode stream --xcp tcp:127.0.0.1:PORT``,
the host build.  ``--transport sxi --target qemu-m4``: ``annfw hil --sim --target qemu-m4 --mode stream --xcp
sxi:socket://127.0.0.1:PORT``, the drive on the emulated Cortex-M4 serving XCP on SxI on its UART1.  Either
way the shipped board's drive runs at 400 Hz against its rack, annfw's link streaming the reference; pyxcp
attaches as the XCP master, puts ``--signals`` 4-byte signals in one DAQ list on event 0 with timestamps
(control_step_count first, then the A2L's other 4-byte MEASUREMENTs, then, beyond those, consecutive 4-byte
words of the drive's state, segment 0, ``word_OFF``), records for ``--seconds`` and prints: samples, lost
samples (gaps in control_step_count), drive restarts, the sample rate, the timestamp steps (median, 99th
percentile, max), the bytes per sample on the wire and the byte rate.

    python benchmarks/xcp_daq.py                 # 600 s (the issue's 10 minutes) over TCP
    python benchmarks/xcp_daq.py --seconds 60 --json
    python benchmarks/xcp_daq.py --transport sxi --target qemu-m4 --seconds 60 --signals 24
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.hil.xcp_helpers import (daq_collector, free_port, master, measurements, sxi_master,  # noqa: E402
                                   wait_listening)

MAX_SIGNALS = 128   # the slave's 64 ODT entries of up to 8 bytes (pyxcp joins adjacent words)


def drive_words(sig: dict, n: int) -> dict:
    """n more 4-byte signals: consecutive aligned words of segment 0 (the drive's state) that no A2L
    MEASUREMENT uses, as ``word_OFF`` (ILP32 and LP64 alike: below the drive's last member, its pointer)."""
    from dataclasses import replace
    from fractions import Fraction

    base = sig["control_step_count"]
    size = _drive_size()
    used = set()
    for s in sig.values():
        if s.ext == 0:
            used.update(range(s.address, s.address + {"int8_t": 1, "uint8_t": 1, "int16_t": 2,
                                                      "uint16_t": 2}.get(s.ctype, 4)))
    out = {}
    for off in range(0, size - 8, 4):
        if len(out) == n:
            break
        if not used & set(range(off, off + 4)):
            out[f"word_{off}"] = replace(base, name=f"word_{off}", address=off, ctype="uint32_t", factor=Fraction(1))
    if len(out) < n:
        raise SystemExit(f"--signals: only {len(out)} free words in the drive's state")
    return out


def _drive_size() -> int:
    """sizeof(annfw_drive_t), the smaller of ILP32's and LP64's: the A2L's segment 0 size."""
    import re

    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware, render_firmware
    from annfw.models import SHIPPED_BOARD

    files = render_firmware(plan_firmware(load_board_and_model(str(SHIPPED_BOARD), warn=False)))
    a2l = next(text for n, (_, text) in files.items() if n.endswith(".a2l"))
    m = re.search(r'MEMORY_SEGMENT drive_state "[^"]*" \w+ \w+ \w+ 0x[0-9A-Fa-f]+ (0x[0-9A-Fa-f]+)', a2l)
    return int(m.group(1), 16)


def wire_bytes(daq: object, transport: str) -> tuple[int, int]:
    """(ODTs, bytes on the wire) per sample of the collector's DAQ list as pyxcp laid it out (after setup):
    each ODT a packet of PID + (the first: the 4-byte timestamp) + its entries, in its transport frame."""
    odts = daq.daq_lists[0].measurements_opt   # type: ignore[attr-defined]
    pk = [1 + (4 if j == 0 else 0) + sum(e.length for e in odt.entries) for j, odt in enumerate(odts)]
    if transport == "sxi":
        return len(pk), sum(4 + p + (4 + p) % 2 + 2 for p in pk)
    return len(pk), sum(4 + p for p in pk)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="DAQ duration (default 600)")
    ap.add_argument("--signals", type=int, default=8,
                    help=f"4-byte signals in the DAQ list, 1..{MAX_SIGNALS} (default 8): the A2L's, then words of "
                         f"the drive's state")
    ap.add_argument("--transport", choices=["tcp", "sxi"], default="tcp",
                    help="tcp: the host target; sxi: the QEMU M4's UART1 (with --target qemu-m4)")
    ap.add_argument("--target", choices=["host", "qemu-m4"], default=None,
                    help="host (tcp) or qemu-m4 (sxi); default: the transport's")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if not 1.0 <= a.seconds <= 7200.0:
        ap.error(f"--seconds: expected 1..7200, got {a.seconds:g}")
    target = a.target or ("qemu-m4" if a.transport == "sxi" else "host")
    if (a.transport, target) not in (("tcp", "host"), ("sxi", "qemu-m4")):
        ap.error(f"--transport {a.transport} runs on --target {'qemu-m4' if a.transport == 'sxi' else 'host'}, "
                 f"not {target}")
    if not 1 <= a.signals <= MAX_SIGNALS:
        ap.error(f"--signals: expected 1..{MAX_SIGNALS}, got {a.signals}")
    sig = measurements()
    four = [k for k, s in sig.items() if s.ctype in ("int32_t", "uint32_t") and k != "control_step_count"]
    names = ["control_step_count", *four[:a.signals - 1]]
    if len(names) < a.signals:
        extra = drive_words(sig, a.signals - len(names))
        sig = {**sig, **extra}
        names += list(extra)
    port = free_port()
    xcp = f"tcp:127.0.0.1:{port}" if a.transport == "tcp" else f"sxi:socket://127.0.0.1:{port}"
    cli = subprocess.Popen([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--target", target, "--mode", "stream",
                            "--seconds", str(a.seconds + 30), "--xcp", xcp, "--json"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(port, timeout=180, proc=cli)
        time.sleep(1.0)
        daq = daq_collector(names, sig, event=0)
        connect = master(port, policy=daq) if a.transport == "tcp" else sxi_master(xcp[4:], policy=daq)
        with connect as x:
            daq.setup()
            n_odt, per = wire_bytes(daq, a.transport)
            t0 = time.monotonic()
            daq.start()
            time.sleep(a.seconds)
            daq.stop()
            wall = time.monotonic() - t0
            time.sleep(0.3)
        rows = daq.named()
    finally:
        cli.send_signal(signal.SIGINT)
        _, err = cli.communicate(timeout=120)
    counts = [r["control_step_count"] for r in rows]
    ts = np.array([r["ts_ns"] for r in rows], dtype=np.int64)
    dt = np.diff(ts) / 1e6 if len(ts) > 1 else np.zeros(1)
    # a drop of control_step_count is the drive starting again (the harness re-entered stream mode after the
    # link's watchdog tripped on a starved host): counted apart; lost = the gaps between consecutive samples
    resets = sum(1 for a, b in zip(counts, counts[1:]) if b <= a)
    lost = sum(b - a - 1 for a, b in zip(counts, counts[1:]) if b > a)
    out = {"transport": a.transport, "target": target, "seconds": round(wall, 2), "signals": len(names),
           "samples": len(rows), "lost": lost, "odts": n_odt, "bytes_per_sample": per,
           "bytes_per_s": round(per * len(rows) / wall) if wall else 0,
           "drive_restarts": resets,
           "slave_s": round(float(ts[-1] - ts[0]) / 1e9, 2) if len(ts) > 1 else 0.0,   # the slave's clock
           "rate_hz": round(len(rows) / wall, 2) if wall else 0.0,
           "dt_ms_median": round(float(np.median(dt)), 4), "dt_ms_p99": round(float(np.percentile(dt, 99)), 3),
           "dt_ms_max": round(float(dt.max()), 3), "dt_ms_min": round(float(dt.min()), 3),
           "non_monotone": int((dt <= 0).sum()),
           "target_exit": cli.returncode}
    if a.json:
        print(json.dumps(out))
    else:
        for k, v in out.items():
            print(f"{k}: {v}")
    if cli.returncode not in (0, 130):
        print(err[-3000:], file=sys.stderr)
    return 0 if lost == 0 and rows else 1


if __name__ == "__main__":
    sys.exit(main())
