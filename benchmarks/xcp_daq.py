"""DAQ over XCP on TCP from the simulated host target in real-time closed loop (docs/xcp.md).

Runs ``annfw hil --sim --mode stream --xcp tcp:127.0.0.1:PORT`` (the shipped board's drive at 400 Hz
against its rack, annfw's link streaming the reference), attaches pyxcp as the XCP master, puts
``--signals`` 4-byte MEASUREMENTs of the A2L (control_step_count first) in one DAQ list on event 0
with timestamps, records for ``--seconds`` and prints: samples, lost samples (gaps in
control_step_count), the sample rate, the timestamp steps (median, 99th percentile, max) and the
target's EV_DAQ_OVERLOAD count as pyxcp saw none/some.

    python benchmarks/xcp_daq.py                 # 600 s (the issue's 10 minutes)
    python benchmarks/xcp_daq.py --seconds 60 --json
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

from tests.hil.xcp_helpers import daq_collector, free_port, master, measurements, wait_listening  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="DAQ duration (default 600)")
    ap.add_argument("--signals", type=int, default=8, help="4-byte signals in the DAQ list, 1..16 (default 8)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if not 1.0 <= a.seconds <= 7200.0:
        ap.error(f"--seconds: expected 1..7200, got {a.seconds:g}")
    sig = measurements()
    four = [k for k, s in sig.items() if s.ctype in ("int32_t", "uint32_t") and k != "control_step_count"]
    if not 1 <= a.signals <= 1 + len(four):
        ap.error(f"--signals: expected 1..{1 + len(four)}, got {a.signals}")
    names = ["control_step_count", *four[:a.signals - 1]]
    port = free_port()
    cli = subprocess.Popen([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--mode", "stream", "--seconds",
                            str(a.seconds + 30), "--xcp", f"tcp:127.0.0.1:{port}", "--json"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(port, timeout=180, proc=cli)
        time.sleep(1.0)
        daq = daq_collector(names, sig, event=0)
        with master(port, policy=daq) as x:
            daq.setup()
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
    out = {"seconds": round(wall, 2), "signals": len(names), "samples": len(rows), "lost": lost,
           "drive_restarts": resets,
           "rate_hz": round(len(rows) / wall, 2) if wall else 0.0,
           "dt_ms_median": round(float(np.median(dt)), 4), "dt_ms_p99": round(float(np.percentile(dt, 99)), 3),
           "dt_ms_max": round(float(dt.max()), 3), "non_monotone": int((dt <= 0).sum()),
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
