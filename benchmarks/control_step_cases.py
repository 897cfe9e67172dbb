#!/usr/bin/env python3
"""Instructions per call of the drive's 400 Hz annfw_control_step on the Cortex-M4, by case.

    .venv/bin/annfw generate --board models/eps_rack.toml -o DIR
    .venv/bin/python benchmarks/control_step_cases.py --source DIR                # the calls of annfw bench
    .venv/bin/python benchmarks/control_step_cases.py --source DIR --calls 16000  # all 8 scenarios
    .venv/bin/python benchmarks/control_step_cases.py --source DIR --json         # + one JSON object last

The measurement is the one of ``annfw bench --board BOARD --target qemu-m4 --source DIR``
(codegen/targets/bench.py): the board's ``control_step`` verify check (its closed-loop vectors,
the same seed: ``--seed`` + the check's index in the board's block list) runs its drive runner
in unicorn with the same UnicornM4Target, which counts the guest instructions of every call
of annfw_control_step (callees and HAL calls included); every output is still compared with
the Python reference.  The calls are then matched, in order, with the control events of the
recorded vectors and grouped by case: the drive state before the call (the state the previous
control step left, DISARMED after annfw_drive_init) and after it (the runner's output record),
the fault bits it latched, and the inputs of the call: an index pulse latched since the
previous control step (the first of a sequence is the homing pulse: the encoder is not homed
yet, so it is accepted and the step keeps the position and the electrical angle continuous;
later ones are in-window corrections or rejected pulses), the current-limit foldback in force (cl > 0) and the steering angle
inside the soft end-stop band (RUN steps only).  Per case: calls, min / median / max
instructions; then the overall mean / max, which are annfw bench's figures for the block
with the same --calls and --seed.

With the default 2000 calls the vectors are one closed-loop sequence (5 s at 400 Hz: arming,
the alignment, homing, then RUN) with one scenario of the check's eight; ``--calls 16000``
(8 sequences) has each scenario once (watchdog starvation, fault pulses, disarm and re-arm,
current spikes, a missing absolute angle, the reference held beyond a steering limit; a late
scenario may end with the sequence before it trips, e.g. the watchdog at seed 1).  A
stale command (control-loop pauses) is only in the commutation_step vectors: no case here.
Deterministic: the same inputs and counts for the same sources, --calls and --seed.

``--xcp-entries N`` (docs/xcp.md, "Cost on the M4"): the runner also holds the XCP slave with one DAQ list of
N 4-byte ODT entries on event 0 (the A2L's 4-byte MEASUREMENTs, then free words of the drive's state),
timestamps on, set up and started by the commands a master sends, and calls annfw_xcp_event right after
every control step as a port does; the cases are then those of annfw_control_step + annfw_xcp_event per
call.  Printed apart: annfw_xcp_event alone, the control step alone, and the main loop's part, every
packet framed for SxI (annfw_xcp_sxi_tx, the slave's annfw_xcp_next_packet included) after each event.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.codegen.checks.control_step import OUT_CTRL, out_ctrl_x  # noqa: E402
from annfw.codegen.reference.control_step import (ALIGN, DISARMED, F_HOMING, F_HW, F_SENSOR, F_STALE,  # noqa: E402
                                            F_WATCHDOG, FAULT, HOMING, RUN)

STATE_NAMES = {DISARMED: "DISARMED", ALIGN: "ALIGN", HOMING: "HOMING", RUN: "RUN", FAULT: "FAULT"}
FAULT_NAMES = ((F_HW, "hw fault"), (F_WATCHDOG, "watchdog"), (F_SENSOR, "sensor"), (F_HOMING, "homing"),
               (F_STALE, "stale command"))


XCP_SOURCES = ["annfw_xcp.c", "annfw_xcp_drive.c", "annfw_xcp_tl.c"]
XCP_FUNCTIONS = ["annfw_xcp_event", "annfw_xcp_sxi_tx"]


def xcp_offsets(fw, n: int) -> list[int]:
    """n offsets of 4-byte words in the drive's state (segment 0): the A2L's 4-byte MEASUREMENTs, then words
    no MEASUREMENT uses (below the struct's last member, its pointer, so the same on ILP32 and LP64)."""
    from annfw.codegen import a2l
    from annfw.codegen.firmware import render_firmware

    files = render_firmware(fw)
    sig = [s for s in a2l.measurements(fw, files) if s.ext == 0]
    size = a2l._Drive(files).size("annfw_drive_t")   # the A2L's segment 0 size
    four = sorted(s.address for s in sig if s.ctype in ("int32_t", "uint32_t"))
    used = {b for s in sig for b in range(s.address, s.address + {"int8_t": 1, "uint8_t": 1, "int16_t": 2,
                                                                    "uint16_t": 2}.get(s.ctype, 4))}
    free = [o for o in range(0, size - 8, 4)
            if not used & set(range(o, o + 4))]
    out = (four + free)[:n]
    if len(out) < n:
        raise SystemExit(f"--xcp-entries: at most {len(four) + len(free)} words")
    return out


def measure(board: str, src: str, calls: int, seed: int, float_abi: str = "soft", opt: str = "-O2",
            progress=None, xcp_entries: int = 0):
    """Run annfw bench's control_step measurement; returns (per-call counts, the check, the verify summary,
    {function: per-call counts} of the XCP functions when ``xcp_entries``)."""
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import firmware_checks, plan_firmware
    from annfw.codegen.targets.bench import UnicornM4Target, _cost_function
    from annfw.codegen.verify import run_checks

    fw = plan_firmware(load_board_and_model(board, warn=False))
    checks = firmware_checks(fw)
    i = next(k for k, c in enumerate(checks) if c.name == "control_step")
    check = checks[i]
    # bench_checks runs check i with seed + i; the vectors first, so that the progress bar has steps
    check.fixed_sets = check.vectors(calls, seed + i)
    if progress:
        progress("vectors")
    target = UnicornM4Target(float_abi, opt)
    target.block = check.name
    if xcp_entries:
        offs = xcp_offsets(fw, xcp_entries)
        target.extra_sources = list(XCP_SOURCES)
        target.extra_functions = list(XCP_FUNCTIONS)
        target.defines = [f"ANNFW_BENCH_XCP_ENTRIES={xcp_entries}",
                          "ANNFW_BENCH_XCP_OFFS={" + ",".join(f"{o}u" for o in offs) + "}"]
    summary = run_checks([check], Path(src), calls, seed + i, target=target)
    if progress:
        progress("unicorn run")
    run = target.runs[check.name]
    counted = {k: v for k, v in run.calls.items() if v.counts}
    xcp = {f: list(counted[f].counts) for f in XCP_FUNCTIONS if f in counted}
    for f in XCP_FUNCTIONS:
        counted.pop(f, None)
    fn = _cost_function(check.name, counted, getattr(check, "bench_function", None))
    return fn, list(counted[fn].counts), check, summary, xcp


def case_label(before: int, after: int, fault: int, index: str, cl: int, soft: bool, brake: bool) -> str:
    b, a = STATE_NAMES.get(before, str(before)), STATE_NAMES.get(after, str(after))
    if before == after:
        label = b
        if before == DISARMED and brake:
            label += " (brake)"
        if before == RUN:
            mods = [m for m, on in (("current foldback", cl > 0), ("soft end-stop band", soft)) if on]
            label += (" + " + " + ".join(mods)) if mods else ""
    else:
        label = f"{b} -> {a}"
        if after == FAULT:
            label += " (" + ", ".join(n for bit, n in FAULT_NAMES if fault & bit) + ")"
        elif before == DISARMED and after == ALIGN:
            label += " (arm)"
        elif after == DISARMED:
            label += " (disarm)"
    if index:
        label += f" + {index}"
    return label


def classify(sets, drive, fw=None) -> list[tuple[tuple, str]]:
    """(sort key, case label) of every control event of the vectors, in the runner's call order.  With a
    calibration page (``fw.cal``), a step at which a calibration write takes effect is its own case
    (" + calibration applied")."""
    out = []
    lo_band, hi_band = drive.lim_lo + drive.band, drive.lim_hi - drive.band
    xd = out_ctrl_x(fw) if fw is not None and getattr(fw, "cal", None) is not None else None
    for v in sets:
        n, ne = v.shape
        for q in range(n):
            rec = v.rec[q]
            ctrl = np.nonzero(rec["type"] == 1)[0]
            rows = v.want[q, ctrl].copy().view(OUT_CTRL).reshape(-1)
            applied = np.zeros(len(ctrl), dtype=bool)
            if xd is not None and v.want_x is not None:
                x = v.want_x[q, ctrl].copy().view(xd).reshape(-1)
                applied = x["cal_applied"] == x["count"]
            idx_ev = (rec["hal"] & 1) != 0         # an event that sets the timer's index latch
            before, prev_e = DISARMED, -1          # annfw_drive_init, no latch
            homed = False   # the encoder; only annfw_drive_init and 5 rejected pulses in a row (no counter
                            # glitches in these vectors) clear it
            for e, o, ap in zip(ctrl, rows, applied):
                after = int(o["state"]) & 0x7F     # bit 7: the fallback PID is active
                index = ""
                if idx_ev[prev_e + 1:e + 1].any():
                    index = "index pulse" if homed else "homing index pulse"
                    homed = True
                steer = int(o["steer"])
                soft = drive.band > 0 and (steer > hi_band or steer < lo_band)
                brake = bool(rec["app"][e] & 8)
                label = case_label(before, after, int(o["fault"]), index, int(o["cl"]), soft, brake)
                if ap:
                    label += " + calibration applied"
                out.append(((before, after != before, after, label), label))
                before, prev_e = after, e
    return out


def group(keys_labels, counts: list[int]) -> dict:
    if len(keys_labels) != len(counts):
        raise SystemExit(f"control_step_cases: {len(counts)} counted calls, {len(keys_labels)} control events")
    groups: dict[str, list[int]] = {}
    order: dict[str, tuple] = {}
    for (key, label), c in zip(keys_labels, counts):
        groups.setdefault(label, []).append(c)
        order.setdefault(label, key)
    cases = {}
    for label in sorted(groups, key=lambda s: order[s]):
        g = groups[label]
        cases[label] = {"calls": len(g), "min": min(g), "median": statistics.median(g), "max": max(g)}
    return cases


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 epilog="\n".join(__doc__.split("\n")[1:]),
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--board", default=str(ROOT / "models" / "eps_rack.toml"),
                    help="board file (default models/eps_rack.toml)")
    ap.add_argument("--source", metavar="DIR", required=True,
                    help="the board's generated C (annfw generate --board BOARD -o DIR)")
    ap.add_argument("--calls", type=int, default=2000,
                    help="control steps, as annfw bench --calls (default 2000)")
    ap.add_argument("--seed", type=int, default=1, help="as annfw bench --seed (default 1)")
    ap.add_argument("--float-abi", choices=("soft", "hard"), default="soft", help="as annfw bench (default soft)")
    ap.add_argument("--opt", default="-O2", help="as annfw bench (default -O2)")
    ap.add_argument("--xcp-entries", type=int, default=0, metavar="N",
                    help="with the XCP slave: a DAQ list of N 4-byte entries on event 0, annfw_xcp_event after "
                         "every control step (1..64; default 0: no XCP)")
    ap.add_argument("--json", action="store_true", help="also print the result as one JSON object last")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    if not 0 <= a.xcp_entries <= 64:
        ap.error(f"--xcp-entries: expected 0..64, got {a.xcp_entries}")

    from annfw.models.training.progress import Progress

    with Progress(3, "control_step_cases", enabled=not a.quiet) as bar:
        fn, counts, check, summary, xcp = measure(a.board, a.source, a.calls, a.seed, a.float_abi, a.opt,
                                                  progress=lambda _stage: bar.update(), xcp_entries=a.xcp_entries)
        step_only = counts
        if a.xcp_entries:
            ev = xcp.get("annfw_xcp_event", [])
            if len(ev) != len(counts):
                raise SystemExit(f"control_step_cases: {len(ev)} annfw_xcp_event calls, {len(counts)} control steps")
            counts = [c + e for c, e in zip(counts, ev)]
        cases = group(classify(check.last_sets, check.fw.drive, check.fw), counts)
        bar.update()
    mean, mx = round(sum(counts) / len(counts), 2), max(counts)
    width = max(len(k) for k in cases)
    what = fn + (f" + annfw_xcp_event ({a.xcp_entries} 4-byte DAQ entries on event 0)" if a.xcp_entries else "")
    print(f"{what} on {summary['target']} ({a.float_abi} float, {a.opt}), {Path(a.board).name}, "
          f"{len(counts)} calls, seed {a.seed}: instructions per call by case")
    print(f"  {'case':<{width}}  {'calls':>5}  {'min':>5}  {'median':>6}  {'max':>5}")
    for label, c in cases.items():
        print(f"  {label:<{width}}  {c['calls']:>5}  {c['min']:>5}  {c['median']:>6g}  {c['max']:>5}")
    top = max(cases, key=lambda k: cases[k]["max"])
    print(f"  all: mean {mean:.1f} max {mx} over {len(counts)} calls (annfw bench's figures); "
          f"max in: {top}")
    apart = {}
    if a.xcp_entries:
        def stats(v: list[int]) -> dict:
            return {"calls": len(v), "min": min(v), "median": statistics.median(v), "max": max(v),
                    "mean": round(sum(v) / len(v), 2)}

        apart = {fn: stats(step_only), **{f: stats(v) for f, v in xcp.items() if v}}
        for f, s in apart.items():
            role = {"annfw_xcp_event": "the event's copy into the DTO queue (the control step's context)",
                    "annfw_xcp_sxi_tx": "per packet framed for SxI, main loop (next_packet + LEN/CTR/fill/checksum)"
                    }.get(f, "the control step alone")
            print(f"  {f}: {s['calls']} calls, min {s['min']} median {s['median']:g} max {s['max']} "
                  f"mean {s['mean']:.1f}: {role}")
    if summary["mismatches"]:
        print(f"control_step_cases: {summary['mismatches']} outputs differ from the Python reference",
              file=sys.stderr)
    if a.json:
        print(json.dumps({"function": fn, "board": Path(a.board).name, "calls": len(counts), "seed": a.seed,
                          "instructions_mean": mean, "instructions_max": mx, "max_case": top,
                          "mismatches": summary["mismatches"], "cases": cases,
                          "xcp_entries": a.xcp_entries, "apart": apart}, sort_keys=True))
    return 1 if summary["mismatches"] else 0


if __name__ == "__main__":
    sys.exit(main())
