"""Verify the encoder, six_step and hall blocks bit-exact over many steps, for the rack and for
awkward boards (counts not divisible by 6 x pole pairs, ARR-wrapped counters, inverted polarity).

    .venv/bin/python benchmarks/verify_motor_blocks.py --vectors 1000000 [--board rack|all] [--json]

Renders each block into a temporary directory (as `annfw generate` will), then runs
codegen.verify.run_checks on the host compiler: the same path as `annfw verify`.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from annfw.codegen.checks import encoder, hall, six_step
from annfw.codegen.render import write_sources
from annfw.codegen.verify import run_checks

BOARDS = {
    # the rack: 4 pole pairs, AS5247U at 1024 ppr = 4096 counts (170.67 counts per sector), 16-bit timer
    "rack": (dict(counts_per_rev=4096, pole_pairs=4, counter_modulus=65536, index_count=0, align_offset=0),
             dict(counts_per_rev=4096, pwm_period=4200, dead_time=84, mode="complementary")),
    "arr_wrap_1000ppr": (dict(counts_per_rev=4000, pole_pairs=4, counter_modulus=4000, index_count=1234,
                              align_offset=321, direction=-1, steer_sign=-1),
                         dict(counts_per_rev=4000, pwm_period=1800, dead_time=20, mode="high_side",
                              high_active_high=False)),
    "odd_7pp": (dict(counts_per_rev=1001, pole_pairs=7, counter_modulus=65536, index_count=500, align_offset=77,
                     gear_ratio=59.8),
                dict(counts_per_rev=1001, pwm_period=999, dead_time=9, low_active_high=False)),
    "tiny": (dict(counts_per_rev=4, pole_pairs=1, counter_modulus=4), dict(counts_per_rev=4, pwm_period=16)),
    "max": (dict(counts_per_rev=65536, pole_pairs=50, counter_modulus=65536, index_count=65535, direction=-1),
            dict(counts_per_rev=65536, pwm_period=65535, dead_time=500)),
}


def verify_board(name: str, n: int, seed: int) -> dict:
    ekw, skw = BOARDS[name]
    ep, sp, hp = encoder.EncoderParams(**ekw), six_step.SixStepParams(**skw), hall.HallParams()
    files = {}
    files.update(encoder.render(ep))
    files.update(hall.render(hp, sp))
    with tempfile.TemporaryDirectory(prefix="annfw-motor-") as d:
        write_sources(Path(d), files, {}, [])
        return run_checks([encoder.EncoderCheck(ep), six_step.SixStepCheck(sp), hall.HallCheck(hp, sp)],
                          Path(d), n, seed)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vectors", type=int, default=100000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--board", default="rack", choices=[*BOARDS, "all"])
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    names = list(BOARDS) if a.board == "all" else [a.board]
    total_bad = 0
    report = {}
    for nm in names:
        t0 = time.perf_counter()
        s = verify_board(nm, a.vectors, a.seed)
        report[nm] = s
        total_bad += s["mismatches"]
        for blk, b in s["blocks"].items():
            print(f"{nm:<18} {blk:<9} {b['vectors']:>9} steps {b['mismatches']:>6} mismatches"
                  f"  (steering vs float64 {b['max_lsb_error_vs_float']:.3f} LSB)" if blk == "encoder" else
                  f"{nm:<18} {blk:<9} {b['vectors']:>9} steps {b['mismatches']:>6} mismatches", flush=True)
        print(f"{nm:<18} {time.perf_counter() - t0:.1f} s", flush=True)
    if a.json:
        print(json.dumps(report, sort_keys=True))
    return 0 if total_bad == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
