"""How long ``--format mf4`` takes at the end of a session, and how large the file is.

A drive PIL recording (the 8 columns of ``annfw.hil.drive_target.PIL_COLUMNS`` and ``event``,
400 rows per simulated second, values as the harness writes them) of each length is made as
CSV text, then ``annfw.hil.mdf.write_mf4`` turns it into ``session.mf4``; prints the median of
``--repeat`` runs, rows per second, CSV and MF4 bytes, and the peak resident memory of a
child process doing one conversion (the MF4 is built whole in memory before it is renamed
into place).

    .venv/bin/python benchmarks/recording_mf4.py [--minutes 1 10 60] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import annfw  # noqa: F401  (the folder mapping when run from a checkout)
from annfw.hil.drive_target import PIL_COLUMNS
from annfw.hil.mdf import write_mf4

HZ = 400


def make_csv(path: Path, rows: int) -> int:
    """A PIL-like recording of ``rows`` rows at ``path``; returns its size."""
    head = ",".join(f"{n} [{u}]" if u else n for n, u in PIL_COLUMNS) + ",event\n"
    with open(path, "w", newline="") as f:
        f.write(head)
        for k in range(rows):
            x = 10.0 * (1 - math.exp(-k / 40.0)) + 0.01 * math.sin(k)
            f.write(f"{k},{10.0 if k > 40 else 0.0},{round(x, 6)},{3},{round(2.5 * math.cos(k / 7), 6)},"
                    f"{k % 6},0,{round(123.4 * math.sin(k / 50), 6)},{'reset' if k == rows // 2 else ''}\n")
    return path.stat().st_size


def meta() -> dict:
    return {"columns": [{"name": n, "unit": u} for n, u in PIL_COLUMNS], "loop_hz": float(HZ),
            "mode": "pil", "csv": "session.csv", "started": "2026-01-01T00:00:00+0000"}


def child(csv_path: str) -> None:
    import resource

    p = Path(csv_path)
    write_mf4(p, p.stat().st_size, p.with_suffix(".mf4"), meta())
    print(json.dumps({"maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, nargs="+", default=[1, 10, 60], help="recording lengths (simulated)")
    ap.add_argument("--repeat", type=int, default=3, help="conversions per length (median)")
    ap.add_argument("--child", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        child(a.child)
        return 0
    print(f"{'minutes':>8} {'rows':>9} {'CSV MB':>8} {'MF4 MB':>8} {'median s':>9} {'rows/s':>10} {'peak RSS MB':>12}")
    with tempfile.TemporaryDirectory(prefix="annfw-mf4-bench-") as d:
        for minutes in a.minutes:
            rows = int(minutes * 60 * HZ)
            csv_path = Path(d) / "session.csv"
            size = make_csv(csv_path, rows)
            times = []
            for _ in range(a.repeat):
                t0 = time.perf_counter()
                info = write_mf4(csv_path, size, csv_path.with_suffix(".mf4"), meta())
                times.append(time.perf_counter() - t0)
            assert info["rows"] == rows
            r = subprocess.run([sys.executable, __file__, "--child", str(csv_path)], capture_output=True, text=True,
                               check=True, env=dict(os.environ))
            rss = json.loads(r.stdout.strip().splitlines()[-1])["maxrss_kib"] / 1024
            med = statistics.median(times)
            print(f"{minutes:8g} {rows:9d} {size / 1e6:8.1f} {info['bytes'] / 1e6:8.1f} {med:9.2f} "
                  f"{rows / med:10.0f} {rss:12.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
