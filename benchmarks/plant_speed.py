"""Simulated seconds per wall-clock second of the plant simulators (median of several runs).

    .venv/bin/python benchmarks/plant_speed.py [--repeat N]

Cases: the EPS rack's fast path (averaged voltage) and six-step phase path,
each in closed loop with the float PID on a 2 s +10 deg step at 400 Hz, and
the gantry crane's RK4 simulator on 100 samples at Ts = 0.06 s.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from annfw.models.closed_loop import run_scenario  # noqa: E402
from annfw.models.gantry import Gantry  # noqa: E402
from annfw.models.pid_float import PidFloat  # noqa: E402


def _time(fn, repeat: int) -> float:
    walls = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        walls.append(time.perf_counter() - t0)
    return statistics.median(walls)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per case (median is reported)")
    args = ap.parse_args(argv)
    rows = []
    w = _time(lambda: run_scenario("step:+10", PidFloat()), args.repeat)
    rows.append(("eps fast path, 2 s closed-loop step", 2.0, w))
    w = _time(lambda: run_scenario("step:+10", PidFloat(), six_step=True), max(1, args.repeat // 2))
    rows.append(("eps six-step phase path, 2 s closed-loop step", 2.0, w))
    u = np.random.default_rng(0).standard_normal(100)
    w = _time(lambda: Gantry().simulate(u, Ts=0.06), args.repeat)
    rows.append(("gantry RK4, 100 samples at 0.06 s", 6.0, w))
    for name, sim_s, wall in rows:
        print(f"{name:<48} {sim_s / wall:10.1f} simulated s per wall s  ({wall * 1e3:.1f} ms per run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
