"""The composed firmware in closed loop with a rack, without a link: ``annfw sim eps``.

:class:`DrivePeriods` is the harness side of one control period of the composed
drive's bit-exact reference (``annfw.codegen.firmware.drive_reference``): the
application calls (reference, watchdog feed, arm from period 2), ``k_fast``
commutation steps each followed by one fast period of the rack driven by their
phase outputs, then the 400 Hz control step on the HAL readings of that instant.
It returns the period's HAL inputs as the PIL period record (the words
``annfw.hil.drive_target.run_drive_pil`` sends to the target) and the reference's
output records (the words the target must answer).

:func:`simulate_drive` runs it alone (``annfw sim eps``); ``run_drive_pil`` runs
the very same object against a target and compares.  So a PIL session and
``annfw sim`` give the same trajectory for the same board, controller, plant and
reference, bit for bit (tests/hil/test_drive_sim.py).

The control step reads the counter and the edge times itself, at its own instant
(after the period's fast steps: the rack's then, as a real timer gives them), so
the speed sample's count and times belong together; the record's ``speed`` is the
encoder's estimate after it, the extra word a PIL target answers per period."""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

HAL_BITS = 2 | 4   # current sense and absolute angle present
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)

_FAST_FMT = struct.Struct("<4H4B2H")   # OUT_FAST
_CTRL_FMT = struct.Struct("<I2BHI2H")  # OUT_CTRL
_WORDS = struct.Struct("<4i")


def _s32(x: int) -> int:
    x &= 0xFFFFFFFF
    return x - 0x100000000 if x & 0x80000000 else x


def _int(x: Any) -> int:
    return x if isinstance(x, int) else int(np.asarray(x).reshape(-1)[0])


def fast_words(o: dict, cmd_age: int) -> tuple[int, ...]:
    v = [_int(o[f]) for f in ("cmp0", "cmp1", "cmp2", "duty", "states", "pins", "sector", "flags", "elec")]
    return _WORDS.unpack(_FAST_FMT.pack(*(x & 0xFFFF for x in v[:4]), *(x & 0xFF for x in v[4:8]),
                                        v[8] & 0xFFFF, cmd_age & 0xFFFF))


def _fast_words_int(o: dict, cmd_age: int) -> tuple[int, ...]:
    """fast_words of a scalar fast step's outputs (plain ints)."""
    return _WORDS.unpack(_FAST_FMT.pack(o["cmp0"] & 0xFFFF, o["cmp1"] & 0xFFFF, o["cmp2"] & 0xFFFF,
                                        o["duty"] & 0xFFFF, o["states"] & 0xFF, o["pins"] & 0xFF,
                                        o["sector"] & 0xFF, o["flags"] & 0xFF, o["elec"] & 0xFFFF,
                                        cmd_age & 0xFFFF))


def ctrl_words(o: dict) -> tuple[int, ...]:
    v = [int(o[f][0]) for f in ("cmd", "state", "fault", "corr", "pos", "steer", "cl")]
    return _WORDS.unpack(_CTRL_FMT.pack(v[0] & 0xFFFFFFFF, v[1] & 0xFF, v[2] & 0xFF, v[3] & 0xFFFF,
                                        v[4] & 0xFFFFFFFF, v[5] & 0xFFFF, v[6] & 0xFFFF))


class DrivePeriods:
    """The composed reference and the rack, one control period per :meth:`prepare`.

    ``fw``: ``annfw.codegen.firmware.plan_firmware(board)``; ``plant``: ``"calibrated"``,
    ``"test"`` or a rack object (``annfw.hil.drive_plant.make_drive_plant``).
    ``fast_step``: ``"scalar"`` (default: ``annfw.codegen.reference.commutation_step.scalar_fast_step``,
    the plain-int twin of the numpy reference, several times cheaper at batch size 1),
    ``None`` (the numpy ``CommutationStepReference``) or a factory
    ``f(drive_reference) -> step(st, counter, idx_valid, idx_cap, faults, t_edge, t_now)``
    of a bit-identical scalar fast step returning the outputs as ints."""

    def __init__(self, fw: Any, k_fast: int = 4, plant: Any = "calibrated", seed: int = 0,
                 fast_step: Any = "scalar"):
        from annfw.hil.drive_plant import make_drive_plant
        from annfw.codegen.firmware import drive_reference
        from annfw.codegen.reference.commutation_step import scalar_fast_step

        if fast_step == "scalar":
            fast_step = scalar_fast_step

        self.fw, self.k_fast = fw, k_fast
        self.drv, self.fast = drive_reference(fw)
        self.st = self.drv.init_state(1)
        self.fast_step = fast_step(self.drv) if fast_step is not None else self._numpy_fast
        self._scalar = fast_step is not None   # the fast step returns plain ints
        self.rack = make_drive_plant(fw, plant, 1.0 / fw.board.loop_hz / k_fast, seed)
        self.af = 2.0 ** fw.drive.angle_frac
        # the timer's index latch (docs/hil-protocol.md, period records): set at an index edge during any
        # fast step of the period, read and cleared by the control step
        self.pend, self.pend_cap = False, 0
        self._one = np.ones(1, dtype=bool)
        self._no = np.zeros(1, dtype=bool)
        self._zero = np.zeros(1, dtype=np.int64)

    def _numpy_fast(self, st, counter, idx_valid, idx_cap, faults, t_edge, t_now) -> dict:
        arr = lambda v: np.array([v], dtype=np.int64)  # noqa: E731
        return self.fast.step(st, {"counter": arr(counter), "idx_valid": self._one if idx_valid else self._no,
                                   "idx_cap": arr(idx_cap), "faults": arr(faults), "t_edge": arr(t_edge),
                                   "t_now": arr(t_now)}, self._one)

    def restart_drive(self) -> None:
        """The drive from init (a target reset); the rack carries on."""
        self.st = self.drv.init_state(1)
        self.pend, self.pend_cap = False, 0

    def quantise(self, ref_deg: Any) -> list[int]:
        """The reference per control step in the drive's angle format."""
        return [int(x) for x in np.round(np.asarray(ref_deg, dtype=float) * self.af).astype(np.int64)]

    def prepare(self, kc: int, ref_q: int) -> dict[str, Any]:
        """Period kc: the rack between the commutation steps (on the reference's phase
        outputs), then the control step; the reference's output records and the PIL record."""
        st, drv, rack = self.st, self.drv, self.rack
        one, no, zero = self._one, self._no, self._zero
        arr = lambda v: np.array([v], dtype=np.int64)  # noqa: E731
        words: list[int] = []
        want: list[tuple[int, ...]] = []
        fast_in: list[dict[str, int]] = []
        mask = 0
        new, new_cap = False, 0   # an index edge in the fast period before this event (its record's capture)
        for j in range(self.k_fast):
            counter, te, tn = rack.counter(), rack.t_edge, rack.t_ticks
            cap = new_cap if new else 0
            out = self.fast_step(st, counter, new, new_cap, 0, te, tn)
            want.append((_fast_words_int if self._scalar else fast_words)(out, int(st["cmd_age"][0])))
            fast_in.append({"counter": counter, "cap": cap, "idx": int(new), "te": te, "tn": tn})
            mask |= int(new) << j
            words += [_s32(counter | cap << 16), 0, _s32(te), _s32(tn)]
            cross, c = rack.step(_int(out["states"]), _int(out["duty"]))
            new, new_cap = cross, c if cross else 0
            if cross:   # the timer's index latch: the count at the edge, held until the control step reads it
                self.pend, self.pend_cap = True, c
        app = 1 | 32 | 4 | 16 | (2 if kc >= 2 else 0)   # reference, feed, arm from step 2
        drv.set_reference(st, arr(ref_q), one)
        drv.watchdog_feed(st, one)
        drv.arm(st, np.array([kc >= 2]), one)
        drv.brake(st, no, one)
        cur_ma, a_q = rack.current_ma(), rack.abs_q(self.af)
        # the control step's own counter reading and the edge times read with it (annfw_hal_encoder_counter,
        # annfw_hal_encoder_times, counter boards): the rack's at the control instant, after the fast steps,
        # as a real timer gives them (docs/porting.md).  The count and the times of one instant: the speed
        # sample's M/T window ends at the latest edge that count includes
        counter, te, tn = rack.counter(), rack.t_edge, rack.t_ticks
        # the control step reads the latch (annfw_hal_encoder_index) and clears it: a pulse anywhere in
        # the period's fast steps is seen once, with the count the timer captured at its edge
        drv.control_step(st, {"faults": zero, "cur_valid": one, "cur_ma": arr(cur_ma), "abs_valid": one,
                              "abs_angle": arr(a_q), "idx_valid": one if self.pend else no,
                              "idx_cap": arr(self.pend_cap), "counter": arr(counter), "t_edge": arr(te),
                              "t_now": arr(tn)}, one)
        self.pend, self.pend_cap = False, 0
        want.append(ctrl_words(drv.control_outputs(st)))
        speed = int(st["enc"]["speed"][0])
        words = [_s32(2 | app << 8 | counter << 16), (new_cap if new else 0) | (HAL_BITS | int(new)) << 16 | mask << 24,
                 0, cur_ma, a_q & 0xFFFF, ref_q, _s32(te), _s32(tn)] + words
        meas = rack.measured_deg() if hasattr(rack, "measured_deg") else rack.steer_deg()
        return {"kc": kc, "words": words, "want": want, "speed": speed, "fast_in": fast_in, "app": app,
                "cur": cur_ma, "abs": a_q, "counter": counter, "te": te, "tn": tn, "steer": rack.steer_deg(), "meas": meas,
                "w": float(getattr(rack, "w", math.nan)), "state": int(st["state"][0]),
                "u": int(np.int16(st["u_cmd"][0])), "states": want[-2][2] & 0xFF if self.k_fast else 0}


@dataclass
class DriveTrajectory:
    """One closed-loop run of the composed reference, per control period ``k`` (``t = k / loop_hz``).

    ``steer_deg`` is the rack's true steering angle, ``meas_deg`` the angle its encoder
    resolves, both sampled at the control step (after the period's fast steps);
    ``u_v`` the command the control step hands to the fast step (V); ``state`` the
    supervisor state; ``speed`` the encoder block's M/T speed estimate after the
    control step (int32, mechanical rpm * 2^speed_frac, motor sense: the word a PIL
    target answers after each period record), ``speed_rpm`` it in rpm and
    ``true_rpm`` the rack motor's true speed at the same instant; ``words`` /
    ``want`` the PIL period records and the reference's output records (what a
    target is compared against)."""

    t: np.ndarray
    ref_deg: np.ndarray
    steer_deg: np.ndarray
    meas_deg: np.ndarray
    u_v: np.ndarray
    state: np.ndarray
    current_ma: np.ndarray
    loop_hz: float
    speed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    speed_rpm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    true_rpm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    words: list = field(default_factory=list)
    want: list = field(default_factory=list)


def simulate_drive(board_path: str | Path, model_path: str | None, ref_deg: Any, k_fast: int = 4,
                   plant: Any = "calibrated", seed: int = 0, keep_records: bool = False,
                   progress: Any = None) -> DriveTrajectory:
    """The composed firmware reference of ``board_path`` (with ``model_path`` as its
    controller, if given) in closed loop with ``plant`` for ``len(ref_deg)`` control
    periods, ``k_fast`` commutation steps per period (the PIL period records carry 1..4)."""
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware

    if not 1 <= k_fast <= 64:
        raise ValueError("k_fast must be 1..64")
    fw = plan_firmware(load_board_and_model(str(board_path), model_path, warn=False))
    per = DrivePeriods(fw, k_fast, plant, seed)
    ref = np.asarray(ref_deg, dtype=float)
    ref_q = per.quantise(ref)
    n = len(ref)
    steer, meas, u, state, cur = (np.empty(n), np.empty(n), np.empty(n), np.empty(n, dtype=np.int64),
                                  np.empty(n, dtype=np.int64))
    speed, w = np.empty(n, dtype=np.int64), np.empty(n)
    uf = 2.0 ** fw.drive.u_frac
    words, want = [], []
    for kc in range(n):
        rec = per.prepare(kc, ref_q[kc])
        steer[kc], meas[kc], u[kc], state[kc], cur[kc] = rec["steer"], rec["meas"], rec["u"] / uf, rec["state"], \
            rec["cur"]
        speed[kc], w[kc] = rec["speed"], rec["w"]
        if keep_records:
            words.append(rec["words"])
            want.append(rec["want"])
        if progress is not None:
            progress(kc)
    return DriveTrajectory(t=np.arange(n) / fw.board.loop_hz, ref_deg=ref, steer_deg=steer, meas_deg=meas, u_v=u,
                           state=state, current_ma=cur, loop_hz=fw.board.loop_hz, speed=speed,
                           speed_rpm=speed / 2.0 ** per.drv.enc.k.speed_frac, true_rpm=w * RPM_PER_RAD_S,
                           words=words, want=want)


# ------------------------------------------------------------ scenarios, metrics
SETTLE_S = 1.0          # default time at 0 deg before the scenario ...
SETTLE_HOLD_S = 0.5     # ... and at least this long in RUN after arming, alignment and homing


def run_period(board: Any) -> int:
    """The control period from which the drive of :class:`DrivePeriods` is in RUN on a board
    homing on the absolute angle (arming at period 2, ``align_ms``, homing, one spare)."""
    return 2 + board.align_steps + 2


def default_settle_s(board: Any) -> float:
    """The default settle time of a board: 1 s, or longer when the drive needs it to
    reach RUN and hold 0 deg for 0.5 s (arming at period 2, ``align_ms``, homing)."""
    need = run_period(board) / board.loop_hz + SETTLE_HOLD_S
    return max(SETTLE_S, math.ceil(need * 10) / 10)


def scenario_reference(spec: str, loop_hz: float, settle_s: float = 1.0,
                       duration: float | None = None, limits: Any = None) -> tuple[np.ndarray, Any]:
    """Reference (deg per control step) for an ``annfw sim`` scenario (``step:A``,
    ``sine:F:A``, ``csv:FILE``) of ``duration`` s (default: the scenario's), preceded
    by ``settle_s`` at 0 deg while the drive aligns, homes and settles.  Returns
    (reference, scenario).

    Checked before anything is allocated (bad input raises ``InputError``): the scenario
    against ``limits`` (``annfw.models.closed_loop.ScenarioLimits``, default: the plant's
    46 deg stops at ``loop_hz``), ``settle_s`` within ``[0, MAX_SETTLE_S]``, the duration
    within ``(0, MAX_DURATION_S]``, both together at most ``MAX_PERIODS`` control periods."""
    from annfw.errors import InputError
    from annfw.models.closed_loop import (MAX_PERIODS, MAX_SETTLE_S, ScenarioLimits, parse_scenario,
                                          scenario_duration)

    if not (0 <= settle_s <= MAX_SETTLE_S):
        raise InputError(None, "--settle", f"expected a number of seconds in [0, {MAX_SETTLE_S:g}], got {settle_s}")
    sc = parse_scenario(spec, limits if limits is not None else ScenarioLimits(loop_hz=loop_hz))
    d = scenario_duration(sc, duration)
    n_settle = int(round(settle_s * loop_hz))
    n = int(round(d * loop_hz))
    if n_settle + n > MAX_PERIODS:
        raise InputError(None, "--duration", f"{settle_s:g} s of settle time and {d:g} s of scenario are "
                                             f"{n_settle + n} control periods at {loop_hz:g} Hz, more than the "
                                             f"{MAX_PERIODS} allowed")
    t = np.arange(n) / loop_hz
    return np.concatenate([np.zeros(n_settle), sc.reference(t)]), sc


def drive_metrics(res: Any, scenario: Any, loop_hz: float, settle_s: float) -> dict[str, float]:
    """The ``annfw sim`` metrics of the scenario part of a drive run (``res.ref_deg``,
    ``res.steer_deg``: a DriveTrajectory or a drive PIL result), on the rack's angle."""
    from annfw.models.metrics import sine_metrics, step_metrics

    k = int(round(settle_s * loop_hz))
    r = np.asarray(res.ref_deg[k:], dtype=float)
    y = np.asarray(res.steer_deg[k:], dtype=float)
    t = np.arange(len(r)) / loop_hz
    if len(r) < 3:
        return {}
    return step_metrics(t, r, y) if scenario.kind == "step" else sine_metrics(t, r, y)
