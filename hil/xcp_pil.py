"""PIL of the simulated drive while an XCP master calibrates it, checked bit for bit (docs/xcp.md).

In PIL mode every control step is one PIL_STEP, so the control step at which a calibration write takes
effect is known exactly: the target's ``cal_applied_step`` (the control_step_count of that step).  The
check the issue asks for is

1. :func:`run_pil_calibrated`: a PIL session in period records (docs/hil-protocol.md) while a master
   DOWNLOADs to the calibration page at any time (another thread, another process).  The harness's Python
   reference follows the target: when a period's answer differs from the reference's, the harness asks
   ``poll()`` (the master's side: the values it wrote and the target's ``cal_applied_step`` N); if N is
   within the periods since the last change, the reference goes back to its state before control step
   N, applies the same values there (:meth:`DriveReference.apply_calibration`, the C's
   ``annfw_cal_write``), and runs those periods again: their inputs must come out as sent and their
   outputs as the target answered.  So the rack keeps being driven by what the drive with the new gains
   does: the recorded trajectory is the target's closed loop.  Every answer is kept.
2. :func:`replay`: the reference alone in closed loop with the same rack, the same scenario and the same
   changes at the steps given; its output records per period.  :func:`compare` counts the periods where
   they differ from the recorded ones: 0 with the changes at the reported steps; a change one step late,
   or one LSB off, shows.

Why rewind rather than assume "the next step": a write from another thread lands between two PIL steps
the harness cannot name in advance, and a gain can change nothing for a while (the drive aligning).
The step comes from the target; the check is that the reference given it reproduces every bit.
"""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np


@dataclass
class CalChange:
    """Raw calibration values (A2L CHARACTERISTIC name -> the int32 the page holds) in force from control step
    ``step`` on (its control_step_count, as ``cal_applied_step`` reports it)."""

    values: dict[str, int]
    step: int


@dataclass
class CalibratedPil:
    """What :func:`run_pil_calibrated` recorded."""

    got: list[tuple[int, ...]] = field(default_factory=list)     # per period: the target's answer
    words: list[list[int]] = field(default_factory=list)         # per period: the PIL record sent
    changes: list[CalChange] = field(default_factory=list)       # as the target applied them
    mismatches: int = 0                                          # periods unexplained by any change
    first_mismatch: dict[str, Any] | None = None
    rewound: int = 0                                             # periods run again after a change
    steer_deg: list[float] = field(default_factory=list)
    state: list[int] = field(default_factory=list)
    seconds: float = 0.0


Poll = Callable[[], "tuple[dict[str, int], int] | None"]
HISTORY = 2000   # periods of reference snapshots kept (5 s at 400 Hz): how far back a change may be placed


def _answer(cur: dict[str, Any]) -> tuple[int, ...]:
    """The reference's answer to a period record: the k fast records, the control record, the speed."""
    return tuple(w for rec in cur["want"] for w in rec) + (cur["speed"],)


def _periods(board_path: str | Path, k_fast: int, plant: Any, seed: int, model_path: str | None = None) -> Any:
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware

    from .drive_sim import DrivePeriods

    fw = plan_firmware(load_board_and_model(str(board_path), model_path, warn=False))
    per = DrivePeriods(fw, k_fast, plant, seed)
    if per.drv.cal is None:
        raise ValueError(f"{board_path}: no [calibration] table: nothing to calibrate over XCP")
    return per


def _snapshot(per: Any) -> tuple:
    return copy.deepcopy((per.st, per.rack, per.pend, per.pend_cap))


def _restore(per: Any, snap: tuple) -> None:
    per.st, per.rack, per.pend, per.pend_cap = copy.deepcopy(snap)


def run_pil_calibrated(session: Any, board_path: str | Path, ref_deg: Any, poll: Poll, k_fast: int = 4,
                       plant: Any = "calibrated", seed: int = 0,
                       hook: Callable[[int], None] | None = None) -> CalibratedPil:
    """Closed-loop PIL of the simulated drive through ``session`` (a handshaken LinkSession), one PIL_STEP
    per control period, with calibration writes of an external master followed (module docstring).

    ``poll()``: after a period the reference cannot explain, the newest write not yet reported, as (raw values
    by A2L name, the target's cal_applied_step), or None.  ``hook(kc)`` runs before period kc (a test may
    write from it, or from its own thread).  A target reset is not resynchronised here: it raises."""
    from .drive_target import _watchdog_ms
    from .protocol import Mode

    per = _periods(board_path, k_fast, plant, seed)
    ref_deg = np.asarray(ref_deg, dtype=float)
    ref_q = per.quantise(ref_deg)
    out = CalibratedPil()
    snaps: list[tuple] = []        # snaps[kc]: the reference before period kc (since the last change)
    base = 0                       # the first period a change may still be placed at
    session.set_watchdog(_watchdog_ms(session))
    session.set_mode(Mode.PIL)
    t0 = time.monotonic()
    try:
        for kc in range(len(ref_q)):
            if hook is not None:
                hook(kc)
            snaps.append(_snapshot(per))
            cur = per.prepare(kc, ref_q[kc])
            got = tuple(session.pil_step(kc, cur["words"]).values)
            out.words.append(list(cur["words"]))
            out.got.append(got)
            if got != _answer(cur):
                cur = _follow(per, out, snaps, base, kc, ref_q, poll) or cur
                if out.changes and out.changes[-1].step - 1 > base:
                    base = out.changes[-1].step - 1
            out.steer_deg.append(cur["steer"])
            out.state.append(cur["state"])
            if len(snaps) - base > HISTORY:   # a write takes effect within HISTORY periods, or not at all here
                snaps[base] = ()
                base += 1
    finally:
        out.seconds = time.monotonic() - t0
    session.set_mode(Mode.IDLE)
    return out


def _follow(per: Any, out: CalibratedPil, snaps: list, base: int, kc: int, ref_q: list[int],
            poll: Poll) -> dict[str, Any] | None:
    """Period kc's answer differs from the reference's: place the master's newest write at the step the target
    reports, run the periods since then again; returns period kc's new result, or None (a mismatch)."""
    got = out.got[kc]
    found = poll()
    if found is not None:
        values, step = found
        first = step - 1                    # control step N is period N - 1's (count counts from 1)
        if base <= first <= kc and snaps[first]:
            _restore(per, snaps[first])
            try:
                per.drv.apply_calibration(per.st, 0, values, step=step)
            except ValueError as exc:       # a value the C refuses: the target cannot have applied it
                _mismatch(out, kc, {"error": str(exc)}, got)
                return None
            out.changes.append(CalChange(dict(values), step))
            cur = None
            for j in range(first, kc + 1):
                snaps[j] = _snapshot(per)
                cur = per.prepare(j, ref_q[j])
                out.rewound += 1
                if list(cur["words"]) != out.words[j] or _answer(cur) != out.got[j]:
                    _mismatch(out, j, cur, out.got[j])
                    return None
            return cur
    _mismatch(out, kc, None, got)
    return None


def _mismatch(out: CalibratedPil, kc: int, cur: Any, got: tuple) -> None:
    out.mismatches += 1
    if out.first_mismatch is None:
        want = _answer(cur) if isinstance(cur, dict) and "want" in cur else cur
        out.first_mismatch = {"period": kc, "target": list(got), "reference": want}


def replay(board_path: str | Path, ref_deg: Any, changes: list[CalChange], k_fast: int = 4,
           plant: Any = "calibrated", seed: int = 0) -> list[tuple[int, ...]]:
    """The reference alone, closed loop with the same rack and scenario, ``changes`` applied before their
    control steps: its answer to each period record (what a target would have to answer)."""
    per = _periods(board_path, k_fast, plant, seed)
    ref_q = per.quantise(np.asarray(ref_deg, dtype=float))
    at = {}
    for c in changes:
        at.setdefault(c.step, {}).update(c.values)
    answers = []
    for kc in range(len(ref_q)):
        if kc + 1 in at:                    # before control step kc + 1 (period kc's)
            per.drv.apply_calibration(per.st, 0, at[kc + 1], step=kc + 1)
        answers.append(_answer(per.prepare(kc, ref_q[kc])))
    return answers


def compare(recorded: list[tuple[int, ...]], answers: list[tuple[int, ...]]) -> tuple[int, int | None]:
    """(periods whose answers differ in any bit, the first of them or None)."""
    bad = [k for k, (a, b) in enumerate(zip(recorded, answers)) if a != b]
    bad += list(range(min(len(recorded), len(answers)), max(len(recorded), len(answers))))
    return len(bad), (bad[0] if bad else None)
