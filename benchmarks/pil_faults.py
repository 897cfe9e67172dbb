#!/usr/bin/env python3
"""PIL under injected faults: steps/s against the fault-free run, completion and bit-exactness per seed.

    .venv/bin/python benchmarks/pil_faults.py                     # serial and CAN, 0 / 1e-3 / 1e-2 / 5e-2
    .venv/bin/python benchmarks/pil_faults.py --transports serial --rates 0,0.01 --repeat 1

Each run is ``annfw hil --sim --mode pil`` with the shipped defaults, in-process: the host
build of the composed drive (``build_sim_drive``) behind a pty (serial) or the slcan emulator
(CAN), ``FaultySerial`` / ``FaultyCan`` at the rate (per byte on serial, per frame on CAN)
with the seed, ``LinkSession`` with its defaults (step budget 2 s, round-trip timeouts) and
``run_drive_pil`` comparing every output bit with the Python reference, on the first
``--steps`` control periods of ``sine:1:10``.  A round is every transport x rate x seed once,
back to back; ``--repeat`` rounds (default 3) in one process, so that the fault-free and the
faulty runs share the machine's load.  steps/s of a rate in a round = its control steps over
its seconds, all seeds together (an aborted run counts the periods it finished); the figure is
the median over the rounds, the ratio that median over the fault-free one.  At 5e-2 a run is
``--steps-high`` periods (serial then needs about 100 round trips a period).

Prints one line per run, a table, and one JSON object last.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.hil.drive_target import (board_identity, build_sim_drive, run_drive_pil,  # noqa: E402
                                    scenario_reference)
from annfw.hil.link import ExpectedIdentity, LinkError, LinkSession, process_status  # noqa: E402
from annfw.hil.simtarget import SimTarget  # noqa: E402
from annfw.hil.transport import (CanMessageTransport, CanTransport, FaultyCan, FaultySerial,  # noqa: E402
                                 SerialMessageTransport, SerialTransport)

PIL_STEPS = 6  # sim_drive.c PARAM_GET 6: PIL steps executed since boot


def one_run(exe: Path, board: str, ref, transport: str, rate: float, seed: int) -> dict:
    if transport == "serial":
        sim = SimTarget([str(exe)], "pty")
        bt = SerialTransport(sim.start())
        io = FaultySerial(bt, rate, seed) if rate else bt
        tr = SerialMessageTransport(io)
    else:
        sim = SimTarget([str(exe), "can"], "slcan")
        ft = CanTransport("slcan", sim.start(), 1_000_000)
        io = FaultyCan(ft, rate, seed) if rate else ft
        tr = CanMessageTransport(io)
    s = LinkSession(tr, target_status=process_status(sim))
    done = [0]
    t0 = [0.0]
    out: dict = {"transport": transport, "rate": rate, "seed": seed}

    def hook(kc: int) -> None:
        if kc == 0:
            t0[0] = time.monotonic()
        done[0] = kc

    try:
        s.handshake(ExpectedIdentity(bytes(32), board_identity(board)))
        try:
            res = run_drive_pil(s, board, ref, hook=hook)
            ran = s.param_get(PIL_STEPS).value
            out.update(complete=True, steps=res.control_steps, seconds=res.seconds,
                       mismatches=res.mismatches, ran_once=ran == res.control_steps)
        except LinkError as exc:
            out.update(complete=False, steps=done[0], seconds=time.monotonic() - t0[0], mismatches=None,
                       ran_once=None, error=str(exc).split("; link:")[0])
        q = s.summary()
        out.update(error_rate=q["error_rate"], per_unit=q["error_rate_per_unit"], unit=q["unit"],
                   retries=q["retries"], timeouts=q["timeouts"], undetected=q["undetected"],
                   injected=(io.rx_faults.counts.total + io.tx_faults.counts.total) if rate else 0)
    finally:
        s.close()
        sim.stop()
    out["steps_per_s"] = out["steps"] / out["seconds"] if out["seconds"] > 0 else 0.0
    return out


def _seeds(text: str) -> list[int]:
    lo, sep, hi = text.partition("-")
    return list(range(int(lo), int(hi) + 1)) if sep else [int(x) for x in text.split(",")]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--board", default=str(ROOT / "models" / "eps_rack.toml"))
    ap.add_argument("--transports", default="serial,can")
    ap.add_argument("--rates", default="0,0.001,0.01,0.05")
    ap.add_argument("--seeds", default="0-9", help="e.g. 0-9 or 0,3,7")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (the figure is their median)")
    ap.add_argument("--steps", type=int, default=400, help="control periods per run")
    ap.add_argument("--steps-high", type=int, default=50, help="control periods per run at rates >= 5e-2")
    a = ap.parse_args(argv)
    transports = a.transports.split(",")
    rates = [float(r) for r in a.rates.split(",")]
    seeds = _seeds(a.seeds)
    full, _ = scenario_reference("sine:1:10", 400.0, 0.0, max(a.steps, a.steps_high) / 400.0)
    runs: list[dict] = []
    t_start = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="annfw-pilfaults-") as d:
        exe = build_sim_drive(a.board, d)
        for rnd in range(a.repeat):
            for transport in transports:
                for rate in rates:
                    for seed in seeds:
                        n = a.steps_high if rate >= 0.05 else a.steps
                        r = one_run(exe, a.board, full[:n], transport, rate, seed)
                        r["round"] = rnd
                        runs.append(r)
                        print(f"round {rnd} {transport:6s} rate {rate:g} seed {seed}: "
                              f"{'complete' if r['complete'] else 'ABORTED at period %d' % r['steps']}, "
                              f"{r['steps_per_s']:.1f} steps/s, mismatches {r['mismatches']}, "
                              f"ran once {r['ran_once']}, error rate {100 * r['error_rate']:.1f} % of messages "
                              f"({r['per_unit']:.2g} per {r['unit']}), {r['retries']} re-sends, "
                              f"{r['timeouts']} timeouts" + (f"; {r['error']}" if not r["complete"] else ""),
                              flush=True)
    summary: dict = {"steps": a.steps, "steps_high": a.steps_high, "seeds": a.seeds, "repeat": a.repeat,
                     "seconds": round(time.monotonic() - t_start, 1), "transports": {}}
    print("\ntransport  rate    steps/s (median of rounds)  ratio  complete  bit-exact  ran once  measured per unit")
    for transport in transports:
        per: dict = {}
        base = None
        for rate in rates:
            rr = [r for r in runs if r["transport"] == transport and r["rate"] == rate]
            rounds = []
            for rnd in range(a.repeat):
                x = [r for r in rr if r["round"] == rnd]
                steps, secs = sum(r["steps"] for r in x), sum(r["seconds"] for r in x)
                rounds.append(steps / secs if secs > 0 else 0.0)
            med = statistics.median(rounds)
            if rate == 0:
                base = med
            by_seed = {}
            for seed in seeds:
                x = [r for r in rr if r["seed"] == seed]
                by_seed[seed] = {"complete": sum(r["complete"] for r in x),
                                 "bit_exact": sum(bool(r["complete"] and r["mismatches"] == 0) for r in x),
                                 "ran_once": sum(bool(r["ran_once"]) for r in x), "runs": len(x)}
            n_runs = len(rr)
            entry = {"steps_per_s": round(med, 1), "rounds": [round(v, 1) for v in rounds],
                     "ratio": round(med / base, 3) if base else None,
                     "complete": sum(r["complete"] for r in rr), "bit_exact": sum(v["bit_exact"] for v in by_seed.values()),
                     "ran_once": sum(v["ran_once"] for v in by_seed.values()), "runs": n_runs,
                     "undetected": sum(r["undetected"] for r in rr),
                     "per_unit_median": statistics.median(r["per_unit"] for r in rr),
                     "by_seed": by_seed}
            aborts = [r["error"] for r in rr if not r["complete"]]
            if aborts:
                entry["first_abort"] = aborts[0]
            per[f"{rate:g}"] = entry
            print(f"{transport:9s}  {rate:<6g}  {med:9.1f} ({', '.join(f'{v:.0f}' for v in rounds)})"
                  f"{'':6s}  {entry['ratio'] if entry['ratio'] is not None else '-':<5}  "
                  f"{entry['complete']}/{n_runs}     {entry['bit_exact']}/{n_runs}      "
                  f"{entry['ran_once']}/{n_runs}     {entry['per_unit_median']:.2g}")
        summary["transports"][transport] = per
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
