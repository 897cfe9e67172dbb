#!/usr/bin/env python3
"""Closed-loop PIL rate of the composed drive: control steps per second, medians.

    .venv/bin/python benchmarks/pil_rate.py                       # host target over a pty, both framings
    .venv/bin/python benchmarks/pil_rate.py --steps 2000 --repeat 5
    .venv/bin/python benchmarks/pil_rate.py --target qemu-m4      # the M4 build in QEMU (socket://)
    .venv/bin/python benchmarks/pil_rate.py --frames period --reference-only

Each run is ``annfw.hil.drive_target.run_drive_pil`` (every target output compared bit for
bit with the Python reference) on a step:+10 reference after 0.3 s at 0 deg.
``--frames event``: one PIL_STEP per drive event (4 commutation steps + 1 control step
per period); ``period``: one PIL_STEP per control period.  ``--reference-only``: the
harness side alone (reference + rack, no link), the ceiling of the lockstep rate.
Prints one line per run and one JSON object of medians last.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.hil.drive_target import board_identity, build_sim_drive, build_sim_drive_m4, run_drive_pil  # noqa: E402
from annfw.hil.link import ExpectedIdentity, LinkSession  # noqa: E402
from annfw.hil.simtarget import QemuTarget, SimTarget  # noqa: E402
from annfw.hil.transport import SerialMessageTransport, SerialTransport  # noqa: E402


def reference_only(board: str, ref: np.ndarray) -> float:
    """Seconds for the harness side of a period-framed run without a target: the same
    ``annfw.hil.drive_sim.DrivePeriods`` (reference + calibrated rack) run_drive_pil runs."""
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.hil.drive_sim import DrivePeriods
    from annfw.codegen.firmware import plan_firmware

    per = DrivePeriods(plan_firmware(load_board_and_model(board, warn=False)))
    ref_q = per.quantise(ref)
    t0 = time.perf_counter()
    for kc, r in enumerate(ref_q):
        per.prepare(kc, r)
    return time.perf_counter() - t0


def one_run(target: str, exe: Path, board: str, ref: np.ndarray, frames: str) -> dict:
    sim = QemuTarget(exe) if target == "qemu-m4" else SimTarget([str(exe)], "pty")
    with sim:
        s = LinkSession(SerialMessageTransport(SerialTransport(sim.endpoint)), timeout=1.0)
        try:
            s.handshake(ExpectedIdentity(bytes(32), board_identity(board)))
            res = run_drive_pil(s, board, ref, frames=frames)
            link = s.summary()
        finally:
            s.close()
    return {"frames": frames, "steps": res.control_steps, "mismatches": res.mismatches,
            "steps_per_s": res.control_steps / res.seconds, "events_per_s": res.events / res.seconds,
            "frames_sent": link["frames_sent"], "timeouts": link["timeouts"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--board", default=str(ROOT / "models" / "eps_rack.toml"))
    ap.add_argument("--target", choices=["host", "qemu-m4"], default="host")
    ap.add_argument("--frames", choices=["event", "period", "both"], default="both")
    ap.add_argument("--steps", type=int, default=1200, help="control steps per run")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--reference-only", action="store_true", help="also time the harness side alone")
    a = ap.parse_args(argv)
    ref = np.where(np.arange(a.steps) >= 120, 10.0, 0.0)
    frames = ["event", "period"] if a.frames == "both" else [a.frames]
    summary: dict = {"target": a.target, "steps": a.steps, "repeat": a.repeat}
    with tempfile.TemporaryDirectory(prefix="annfw-pilrate-") as d:
        exe = (build_sim_drive_m4 if a.target == "qemu-m4" else build_sim_drive)(a.board, d)
        for fr in frames:
            runs = []
            for _ in range(a.repeat):
                r = one_run(a.target, exe, a.board, ref, fr)
                print(json.dumps({k: round(v, 1) if isinstance(v, float) else v for k, v in r.items()}),
                      flush=True)
                if r["mismatches"]:
                    print(f"pil_rate: {r['mismatches']} mismatches", file=sys.stderr)
                    return 1
                runs.append(r)
            summary[fr] = {"steps_per_s_median": round(statistics.median(r["steps_per_s"] for r in runs), 1),
                           "events_per_s_median": round(statistics.median(r["events_per_s"] for r in runs), 1),
                           "mismatches": 0}
    if a.reference_only:
        secs = [reference_only(a.board, ref) for _ in range(a.repeat)]
        summary["reference_only_steps_per_s_median"] = round(a.steps / statistics.median(secs), 1)
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
