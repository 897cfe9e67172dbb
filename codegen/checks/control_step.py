"""The composed drive: closed-loop vectors (a physical rack model), the runner encoding, the ``control_step`` check.

The vectors are long closed-loop runs: the Python reference of the whole drive
(:func:`annfw.codegen.firmware.drive_reference`) runs against a rack model driven by
the phase outputs (the six_step block's ideal trapezoidal machine with the
electrical and mechanical constants of models/eps_rack.py, Coulomb friction,
hard end stops), which produces the HAL inputs: the quadrature counter, index
captures, edge times, the current, the absolute angle.  The recorded HAL
inputs and application calls are replayed to the C runner, and every output
of every event is compared.  Scenarios: arming at a random time, alignment
against a random electrical offset, homing, steps / sines / ramps of the
reference beyond the steering limits (soft end stops), watchdog starvation,
fault pulses, current spikes (foldback), disarm / re-arm, brake while
disarmed, a missing absolute angle, and (commutation_step) a control loop that
stops (stale command words).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from annfw.errors import BuildError, InputError
from ..verify import BlockResult
from . import render_template

NAME = "control_step"
REC = np.dtype([("type", "u1"), ("app", "u1"), ("counter", "<u2"), ("cap", "<u2"), ("hal", "u1"), ("pad", "u1"),
                ("faults", "<u4"), ("cur", "<i4"), ("abs", "<i2"), ("pad2", "<i2"), ("ref", "<i4"),
                ("te", "<u4"), ("tn", "<u4")])
OUT_FAST = np.dtype([("cmp0", "<u2"), ("cmp1", "<u2"), ("cmp2", "<u2"), ("duty", "<u2"), ("states", "u1"),
                     ("pins", "u1"), ("sector", "u1"), ("flags", "u1"), ("elec", "<u2"), ("cmd_age", "<u2")])
OUT_CTRL = np.dtype([("cmd", "<u4"), ("state", "u1"), ("fault", "u1"), ("corr", "<u2"), ("pos", "<i4"),
                     ("steer", "<i2"), ("cl", "<i2")])
FAST_FIELDS = OUT_FAST.names
CTRL_FIELDS = OUT_CTRL.names
# the drive runner writes after each control event's 16 bytes the measurement fields of annfw_drive_t
# (the A2L's MEASUREMENTs): control_step_count, cal_applied_step, meas_angle, meas_current_ma, meas_speed
X_FIELDS = (("count", "<u4"), ("cal_applied", "<u4"), ("meas_angle", "<i4"), ("meas_cur", "<i4"),
            ("meas_speed", "<i4"))


def out_ctrl_x(fw) -> np.dtype:
    """The drive runner's extra record after a control event's 16 bytes: the X_FIELDS; on a board with a
    [calibration] table also the return code of the last annfw_cal_write and the page in force."""
    fields = list(X_FIELDS)
    n = cal_words(fw)
    if n:
        fields += [("cal_rc", "<i4"), ("cal", "<i4", (n,))]
    return np.dtype(fields)


def cal_words(fw) -> int:
    """int32 words of the board's calibration page (0: no [calibration] table)."""
    cal = getattr(fw, "cal", None)
    return len(cal.fields) if cal is not None else 0

# rack model (models/eps_rack.py EpsRackParams defaults)
R_PHASE, KE_PHASE, J_MOTOR, J_RACK = 0.025, 0.02865, 1.5e-4, 0.05


ARM_AT_MAX = 12   # a sequence of drive_vectors arms at control step 0 .. ARM_AT_MAX - 1


def run_lead(fw) -> int:
    """The control step from which every sequence of :func:`drive_vectors` that arms and stays healthy is
    in RUN, on a board homing on the absolute angle: arming (step 0 .. ARM_AT_MAX - 1), the board's
    alignment (``align_ms``: ``fw.drive.align_steps``), one homing step.  Sequences of
    ``run_lead(fw) + N`` control steps exercise the controller for N periods whatever the board's
    ``align_ms``; the late scenarios (watchdog starvation, faults, disarm, pauses) start from here on."""
    return ARM_AT_MAX + fw.drive.align_steps


@dataclass
class DriveVectors:
    kind: str
    rec: np.ndarray        # (n_seq, n_events) REC
    want: np.ndarray       # (n_seq, n_events, 16) uint8: the expected output records
    real: dict             # plant trace for the tests: steer_deg, ref_deg, state (per control event)
    want_x: np.ndarray | None = None   # (n_seq, n_events, out_ctrl_x size) uint8: control events' extra record
    cal: list | None = None            # per sequence: [(event, offset, bytes), ...] annfw_cal_write before the event

    @property
    def shape(self):
        return self.rec.shape

    def count(self, kind: int) -> int:
        return int((self.rec["type"] == kind).sum())


def _pack_fast(o, n):
    a = np.zeros(n, dtype=OUT_FAST)
    for f in ("cmp0", "cmp1", "cmp2", "duty", "states", "pins", "sector", "flags", "elec"):
        a[f] = o[f]
    return a


class RackPlant:
    """Vectorised rack: motor angle/speed, driven by six-step phase outputs; HAL inputs out."""

    def __init__(self, fw, rng, n: int, dt: float):
        b = fw.board
        self.fw, self.n, self.dt = fw, n, dt
        self.cpr, self.P, self.gear = b.counts_per_rev, b.pole_pairs, b.gear_ratio
        self.vbus, self.period = b.supply_v, b.pwm_period_ticks
        self.modulus, self.dirn = b.counter_modulus, b.direction
        self.stop = math.radians(max(-b.steer_min_deg, b.steer_max_deg) + b.home_stop_offset_deg) * self.gear
        self.stop_lo = math.radians(b.steer_min_deg - b.home_stop_offset_deg) * self.gear
        self.stop_hi = math.radians(b.steer_max_deg + b.home_stop_offset_deg) * self.gear
        self.J = (J_MOTOR + J_RACK / self.gear**2) * rng.uniform(0.5, 2.0, n)
        self.tc = rng.uniform(0.1, 0.8, n)                     # N m Coulomb at the motor (20 N m / 26 in eps_rack)
        self.th = np.radians(rng.uniform(b.steer_min_deg * 0.9, b.steer_max_deg * 0.9, n)) * self.gear
        self.w = np.zeros(n)
        self.e_off = rng.uniform(0, 360, n)                     # true electrical angle at count 0 (deg)
        self.c0 = rng.integers(0, self.modulus, n)              # counter value at count 0
        self.idx_at = rng.integers(0, self.cpr, n)              # index position within the revolution
        self.i = np.zeros(n)
        self.t_ticks = rng.integers(0, 2**32, n)                # capture timer
        self.t_edge = self.t_ticks.copy()
        self.cnt = self.count()
        # a levels board samples A/B once per fast step: its rack must not move more than one count
        # between samples (docs/porting.md), so its speed is capped at 0.9 counts per fast step
        self.w_max = 0.9 * 2 * math.pi / self.cpr / dt if fw.drive.enc_input == "levels" else math.inf

    def count(self):
        return np.floor(self.th / (2 * math.pi) * self.cpr).astype(np.int64)

    def counter(self):
        c = self.cnt if self.dirn > 0 else -self.cnt
        return (c + self.c0) % self.modulus

    def levels(self):
        """A/B/I levels (bit 1 A, bit 0 B, bit 2 I) of the AS5x47U ABI output at the count now."""
        from .encoder import GRAY_UP
        c = self.cnt if self.dirn > 0 else -self.cnt
        ab = np.array(GRAY_UP, dtype=np.int64)[c & 3]
        return ab | np.where((self.cnt - self.idx_at) % self.cpr == 0, 4, 0)

    def theta_e_deg(self):
        return (self.th * self.P * 180.0 / math.pi + self.e_off) % 360.0

    def step(self, out, mask):
        """Advance by dt where mask, driven by the six-step outputs; returns (index crossed, captured counter)."""
        from ..reference.six_step import LOW, PWM
        from .six_step import phase_k
        states = np.asarray(out["states"], dtype=np.int64)
        ph = np.stack([(states >> (2 * x)) & 3 for x in range(3)], axis=-1)
        hi, lo = ph == PWM, ph == LOW
        cond = (hi.sum(-1) == 1) & (lo.sum(-1) == 1)
        brake = lo.sum(-1) == 3
        k = phase_k(self.theta_e_deg())
        kd = np.where(cond, (k * hi).sum(-1) - (k * lo).sum(-1), 0.0) * KE_PHASE
        v = np.asarray(out["duty"], dtype=float) / self.period * self.vbus
        r2 = 2 * R_PHASE
        dt, J = self.dt, self.J
        damp = kd * kd / r2 + np.where(brake, (2 * KE_PHASE) ** 2 / (2 * r2), 0.0)
        w = (self.w + dt / J * kd * v / r2) / (1 + dt / J * damp)
        w = np.sign(w) * np.minimum(np.maximum(np.abs(w) - self.tc * dt / J, 0.0), self.w_max)
        i = np.where(cond, (v - kd * w) / r2, 0.0)
        th = self.th + w * dt
        hit = (th < self.stop_lo) | (th > self.stop_hi)
        th = np.clip(th, self.stop_lo, self.stop_hi)
        w = np.where(hit, 0.0, w)
        self.th, self.w, self.i = np.where(mask, th, self.th), np.where(mask, w, self.w), np.where(mask, i, self.i)
        self.torque = np.where(mask, kd * i, 0.0)
        old = self.cnt
        self.cnt = self.count()
        moved = self.cnt != old
        ticks = int(round(dt * self.fw.board.capture_hz))
        self.t_ticks = np.where(mask, (self.t_ticks + ticks) & 0xFFFFFFFF, self.t_ticks)
        self.t_edge = np.where(moved, (self.t_ticks - ticks // 3) & 0xFFFFFFFF, self.t_edge)
        # index: the count crossed idx_at + n * cpr
        a = np.floor_divide(old - self.idx_at, self.cpr)
        bn = np.floor_divide(self.cnt - self.idx_at, self.cpr)
        cross = (a != bn) & mask
        bc = self.idx_at + self.cpr * np.maximum(a, bn)
        c = bc if self.dirn > 0 else -bc
        return cross, (c + self.c0) % self.modulus

    def steer_deg(self):
        return np.degrees(self.th / self.gear)


def _reference_profile(rng, n, steps, fs, lim):
    t = np.arange(steps) / fs
    kind = rng.integers(0, 4, (n, 1))
    amp = rng.uniform(2, lim * 1.15, (n, 1))
    f = rng.uniform(0.1, 1.5, (n, 1))
    ph = rng.uniform(0, 2 * np.pi, (n, 1))
    sine = amp * np.sin(2 * np.pi * f * t + ph)
    square = amp * np.sign(np.sin(2 * np.pi * f * t + ph))
    tri = amp * 2 / np.pi * np.arcsin(np.sin(2 * np.pi * f * t + ph))
    hold = rng.uniform(-lim * 1.1, lim * 1.1, (n, steps))
    sw = rng.random((n, steps)) < 0.004
    sw[:, 0] = True
    idx = np.maximum.accumulate(np.where(sw, np.arange(steps)[None, :], 0), axis=1)
    held = np.take_along_axis(hold, idx, axis=1)
    return np.select([kind == 0, kind == 1, kind == 2], [sine, square, tri], held)


def drive_vectors(fw, n_ctrl: int, seed: int, k_fast: int = 4, seq_ctrl: int = 2000, stress: bool = False):
    """Closed-loop sequences of ``n_ctrl`` control steps in all, ``k_fast`` fast steps per control step.
    ``stress``: also control-loop pauses (stale commands) and counter glitches (commutation_step)."""
    from ..firmware import drive_reference
    from ..reference.commutation_step import CommutationStepReference
    rng = np.random.default_rng(seed)
    b, p = fw.board, fw.drive
    sets = []
    left = n_ctrl
    while left > 0:
        steps = min(seq_ctrl, left)
        n = max(1, min(512, left // steps))
        if n * steps > left:
            n = 1
        sets.append(_one_batch(fw, rng, n, steps, k_fast, stress))
        left -= n * steps
    return sets


def _one_batch(fw, rng, n, steps, k_fast, stress):
    from ..firmware import drive_reference
    b, p = fw.board, fw.drive
    drv, fast = drive_reference(fw)
    st = drv.init_state(n)
    ts = 1.0 / b.loop_hz
    plant = RackPlant(fw, rng, n, ts / k_fast)
    af = 2.0 ** p.angle_frac
    lim = max(-b.steer_min_deg, b.steer_max_deg)
    ref = np.round(_reference_profile(rng, n, steps, b.loop_hz, lim) * af).astype(np.int64)
    ev_per = k_fast + 1
    ne = steps * ev_per
    # scenario per sequence (times in control steps, fault pulses in events): every batch of 8
    # sequences has each of these once, on top of random current sense, brake and missed feeds
    kind = (np.arange(n) + rng.integers(0, 8)) % 8
    arm_at = rng.integers(0, ARM_AT_MAX, n)
    late_lo = min(max(1, steps // 3, run_lead(fw)), max(1, steps - 1))   # in RUN (after the alignment)
    late = rng.integers(late_lo, max(late_lo + 1, steps), n)
    wd_stop = np.where(kind == 1, late, steps + 1)
    fault_at = np.where(kind == 2, late * ev_per + rng.integers(0, ev_per, n), -(10**9))
    fault_len = rng.integers(1, 3 * ev_per, n)
    disarm_at = np.where(kind == 3, late, steps + 1)
    rearm_at = disarm_at + rng.integers(1, 60, n)
    spikes = kind == 4
    cur_sense = (rng.random(n) < 0.7) | spikes
    abs_ok = (kind != 5) | (rng.random(n) < 0.5)
    push = kind == 6           # the reference held beyond a steering limit: the soft end stops act
    ref = np.where(push[:, None], np.round(np.where(rng.random((n, 1)) < 0.5, -1, 1) * lim * 1.1 * af),
                   ref).astype(np.int64)
    pause_at = np.where(stress & (kind == 7), late, steps + 1)
    pause_len = rng.integers(p.fast_timeout // k_fast + 2, 2 * p.fast_timeout // k_fast + 4, n)
    glitch = np.full(n, stress) & (kind == 0)
    brake_on = rng.random(n) < 0.3
    switch_rate = np.where(kind % 2 == 0, 0.02, 0.0)          # half the sequences switch controllers
    sel_now = np.zeros(n, dtype=np.int64)

    rec = np.zeros((n, ne), dtype=REC)
    want = np.zeros((n, ne, 16), dtype=np.uint8)
    xd = out_ctrl_x(fw)
    want_x = np.zeros((n, ne, xd.itemsize), dtype=np.uint8)
    ncal = cal_words(fw)
    cal_plan = cal_schedule(fw, rng, n, steps, ev_per, kind) if ncal else None
    cal_log: list | None = [[] for _ in range(n)] if ncal else None
    steer_tr = np.zeros((n, steps))
    state_tr = np.zeros((n, steps), dtype=np.int64)
    cnt_tr = np.zeros((n, steps), dtype=np.int64)
    cnt_seen = plant.cnt.copy()               # the true count when the fast step last read the counter (levels
                                              # boards; a counter board's control step reads the counter itself)
    last_out = {"states": np.zeros(n, dtype=np.int64), "duty": np.zeros(n, dtype=np.int64)}
    pend = np.zeros(n, dtype=bool)
    pend_cap = np.zeros(n, dtype=np.int64)
    counter_board = p.enc_input != "levels"
    lat_v = np.zeros(n, dtype=bool)            # the timer's index latch (counter boards): set at a capture,
    lat_cap = np.zeros(n, dtype=np.int64)      # read and cleared by the control step
    agree = np.zeros(n, dtype=np.int64)       # RUN fast steps with |u| >= 1 V whose torque has the command's sign
    driven = np.zeros(n, dtype=np.int64)
    hal_bits = np.where(cur_sense, 2, 0) | np.where(abs_ok, 4, 0)
    for kc in range(steps):
        for j in range(ev_per):
            e = kc * ev_per + j
            r = rec[:, e]
            if j == k_fast:
                cm = ~((kc >= pause_at) & (kc < pause_at + pause_len))
            else:
                cm = np.zeros(n, dtype=bool)
            fm = ~cm
            r["type"] = cm
            # application calls, before a control step
            app = np.zeros(n, dtype=np.int64)
            if cm.any():
                feed = (kc < wd_stop) & (rng.random(n) < 0.995)
                arm_now = (kc >= arm_at) & ~((kc >= disarm_at) & (kc < rearm_at))
                br = brake_on & (kc < arm_at)
                app = 1 | np.where(feed, 32, 0) | np.where(arm_now, 2, 0) | 4 | np.where(br, 8, 0) | 16
                if p.fallback:   # controller switches: ANN <-> fallback PID at random times
                    flip = cm & (rng.random(n) < switch_rate)
                    want_pid = np.where(flip, 1 - sel_now, sel_now)
                    sel_now = want_pid
                    app = app | np.where(flip, 128 | np.where(want_pid != 0, 64, 0), 0)
                    drv.select_controller(st, want_pid, flip)
                app = np.where(cm, app, 0)
                drv.set_reference(st, ref[:, kc], cm)
                drv.watchdog_feed(st, cm & feed)
                drv.arm(st, arm_now, cm)
                drv.brake(st, br, cm)
                r["ref"] = np.where(cm, ref[:, kc], 0)
            r["app"] = app
            # HAL inputs: the plant now
            faults = np.where((e >= fault_at) & (e < fault_at + fault_len), rng.integers(1, 2**16, n), 0)
            levels = p.enc_input == "levels"
            counter = plant.levels() if levels else plant.counter()
            if stress:
                counter = np.where(glitch & fm & (rng.random(n) < 0.002), rng.integers(0, 8 if levels else 65536, n),
                                   counter)
            cur_ma = np.round(np.abs(plant.i) * 1000 + np.where(spikes & (rng.random(n) < 0.05),
                                                                 rng.uniform(0, 200e3, n), 0)).astype(np.int64)
            a_q = np.clip(np.round(plant.steer_deg() * af), -32768, 32767).astype(np.int64)
            idx = fm & pend & (p.enc_input != "levels")
            r["faults"], r["counter"], r["cur"], r["abs"] = faults, counter, cur_ma, a_q
            r["cap"] = np.where(idx, pend_cap, 0)
            r["hal"] = hal_bits | np.where(idx, 1, 0)
            r["te"], r["tn"] = plant.t_edge, plant.t_ticks
            if counter_board:
                lat_cap = np.where(idx, pend_cap, lat_cap)
                lat_v = lat_v | idx
            if cal_plan is not None and e in cal_plan:
                # annfw_cal_write from the main loop before this event (it preempts nothing: the steps do)
                for q, off, data in cal_plan[e]:
                    drv.cal_write(st, q, off, data)
                    cal_log[q].append((e, off, data))
            if cm.any():
                # counter boards: the control step reads the counter and the edge times itself, at its own
                # instant (the record's counter, t_edge, t_now: the plant now, after the period's fast steps)
                hal_c = {"faults": faults, "cur_valid": cur_sense, "cur_ma": cur_ma, "abs_valid": abs_ok,
                         "abs_angle": a_q, "idx_valid": lat_v & cm, "idx_cap": lat_cap, "counter": counter,
                         "t_edge": plant.t_edge, "t_now": plant.t_ticks}
                drv.control_step(st, hal_c, cm)
                lat_v = lat_v & ~cm
                o = drv.control_outputs(st)
                rw = np.zeros(n, dtype=OUT_CTRL)
                for f in CTRL_FIELDS:
                    rw[f] = o[f]
                want[cm, e] = rw[cm].view(np.uint8).reshape(-1, 16)
                xo = drv.control_extras(st)
                rx = np.zeros(n, dtype=xd)
                for f in xd.names:
                    rx[f] = xo[f]
                want_x[cm, e] = rx[cm].view(np.uint8).reshape(-1, xd.itemsize)
                steer_tr[:, kc] = plant.steer_deg()
                state_tr[:, kc] = st["state"]
                cnt_tr[:, kc] = plant.cnt if counter_board else cnt_seen   # the count of the position
            if fm.any():
                hal_f = {"counter": counter, "idx_valid": idx, "idx_cap": pend_cap, "faults": faults,
                         "t_edge": plant.t_edge, "t_now": plant.t_ticks}
                out = fast.step(st, hal_f, fm)
                cnt_seen = np.where(fm, plant.cnt, cnt_seen)
                fo = _pack_fast(out, n)
                fo["cmd_age"] = st["cmd_age"]
                want[fm, e] = fo[fm].view(np.uint8).reshape(-1, 16)
                pend = pend & ~fm
                for key in ("states", "duty"):
                    last_out[key] = np.where(fm, out[key], last_out[key])
                cross, cap = plant.step(last_out, fm)
                u_now = st["u_cmd"]
                sel = fm & ((st["state"] & 0x7F) == 3) & (np.abs(u_now) >= 2**p.u_frac)
                driven += sel
                agree += sel & (np.sign(plant.torque) == np.sign(u_now))
                pend_cap = np.where(cross, cap, pend_cap)
                pend = pend | cross
    real = {"steer_deg": steer_tr, "ref_deg": ref / af, "state": state_tr, "count": cnt_tr, "torque_agree": agree,
            "torque_driven": driven}
    return DriveVectors("closed_loop_stress" if stress else "closed_loop", rec, want, real, want_x, cal_log)


def cal_schedule(fw, rng, n: int, steps: int, ev_per: int, kind) -> dict:
    """The calibration writes of a batch (boards with a [calibration] table): {event: [(sequence, offset,
    bytes), ...]}.  Per sequence a few writes at random events (before a fast or a control event), mostly in
    RUN: one field or several contiguous ones, values at the raw limits or random inside them, and refused
    ones (a value one LSB outside its range, a partial field, a misaligned offset, past the page's end)."""
    cal = fw.cal
    words = len(cal.fields)
    lo = np.array([f.raw_min for f in cal.fields], dtype=np.int64)
    hi = np.array([f.raw_max for f in cal.fields], dtype=np.int64)
    lead = run_lead(fw)
    out: dict = {}
    for q in range(n):
        for _ in range(int(rng.integers(2, 9))):
            kc = int(rng.integers(lead, steps)) if steps > lead and rng.random() < 0.85 else int(rng.integers(0, steps))
            e = kc * ev_per + int(rng.integers(0, ev_per))
            a = int(rng.integers(0, words))
            b = int(rng.integers(a + 1, words + 1))
            vals = np.where(rng.random(b - a) < 0.3, np.where(rng.random(b - a) < 0.5, lo[a:b], hi[a:b]),
                            rng.integers(lo[a:b], hi[a:b] + 1))
            data = vals.astype("<i4").tobytes()
            off = 4 * a
            bad = rng.random()
            if bad < 0.08:        # one LSB outside the range
                j = int(rng.integers(0, b - a))
                v = list(vals)
                v[j] = lo[a + j] - 1 if rng.random() < 0.5 else hi[a + j] + 1
                data = np.array(v, dtype=np.int64).astype("<i4").tobytes()
            elif bad < 0.12:      # a partial field
                data = data[:-int(rng.integers(1, 4))] if len(data) > 4 or rng.random() < 0.5 else data[:2]
            elif bad < 0.16:      # misaligned
                off += int(rng.integers(1, 4))
            elif bad < 0.18:      # past the end of the page
                off = 4 * words - 4 * (b - a) + 4
            out.setdefault(e, []).append((q, off, data))
    return out


def trim_vectors(sets: list[DriveVectors], n: int, count_type: int) -> list[DriveVectors]:
    """The sets cut to exactly n events of ``count_type`` (0 fast, 1 control) where they hold more: whole
    sequences from the end, then the last sequence kept cut after its n-th counted event."""
    total = sum(v.count(count_type) for v in sets)
    if total <= n:
        return sets
    out: list[DriveVectors] = []
    left = n
    for v in sets:
        if left <= 0:
            break
        per = (v.rec["type"] == count_type).sum(axis=1)
        full = int(np.searchsorted(np.cumsum(per), left, side="right"))
        if full:
            out.append(DriveVectors(v.kind, v.rec[:full], v.want[:full], {k: a[:full] for k, a in v.real.items()},
                                    None if v.want_x is None else v.want_x[:full],
                                    None if v.cal is None else v.cal[:full]))
            left -= int(per[:full].sum())
        if full < v.shape[0] and left > 0:
            q = full
            hit = np.nonzero(v.rec["type"][q] == count_type)[0]
            ne = int(hit[left - 1]) + 1
            n_ctrl = int((v.rec["type"][q, :ne] == 1).sum())
            real = {k: (a[q:q + 1, :n_ctrl] if a.ndim == 2 else a[q:q + 1]) for k, a in v.real.items()}
            out.append(DriveVectors(v.kind, v.rec[q:q + 1, :ne], v.want[q:q + 1, :ne], real,
                                    None if v.want_x is None else v.want_x[q:q + 1, :ne],
                                    None if v.cal is None else [[c for c in v.cal[q] if c[0] < ne]]))
            left = 0
    return out


CAL_MAX_WRITES = 16    # annfw_cal_write calls per sequence the runner holds (RAM of the M0 runner)
CAL_MAX_BYTES = 32     # bytes per write


def encode(sets: list[DriveVectors]) -> bytes:
    """DRV1 (no calibration page), or DRV2: per sequence also its annfw_cal_write calls before the events."""
    cal = any(v.cal is not None for v in sets)
    parts = [b"DRV2" if cal else b"DRV1", np.array([sum(v.shape[0] for v in sets)], dtype="<i4").tobytes()]
    for v in sets:
        n, ne = v.shape
        if not cal:
            count = np.full((n, 1), ne, dtype="<i4").view(np.uint8).reshape(n, 4)
            parts.append(np.concatenate([count, v.rec.view(np.uint8).reshape(n, -1)], axis=1).tobytes())
            continue
        for q in range(n):
            writes = v.cal[q] if v.cal is not None else []
            if len(writes) > CAL_MAX_WRITES:
                raise ValueError(f"at most {CAL_MAX_WRITES} calibration writes per sequence")
            parts.append(np.array([ne, len(writes)], dtype="<i4").tobytes())
            for e, off, data in writes:
                if len(data) > CAL_MAX_BYTES:
                    raise ValueError(f"at most {CAL_MAX_BYTES} bytes per calibration write")
                parts.append(np.array([e], dtype="<i4").tobytes() + np.array([off, len(data)], dtype="<u2").tobytes()
                             + data.ljust(CAL_MAX_BYTES, b"\0"))
            parts.append(v.rec[q].tobytes())
    return b"".join(parts)


def compare(sets: list[DriveVectors], raw: bytes, res: BlockResult, count_type: int) -> None:
    """Every event's 16 output bytes must agree, and each control event's extra record (the measurement
    fields, the calibration page in force); counts steps of ``count_type`` (1 control, 0 fast)."""
    xs = next((v.want_x.shape[2] for v in sets if v.want_x is not None), 0)
    sizes = [16 + xs * (v.rec["type"].reshape(-1).astype(np.int64)) for v in sets]
    total = sum(int(z.sum()) for z in sizes)
    if len(raw) != total:
        raise BuildError(f"drive runner returned {len(raw)} bytes, expected {total}")
    got_all = np.frombuffer(raw, dtype=np.uint8)
    pos = seq_base = 0
    for v, size in zip(sets, sizes):
        n, ne = v.shape
        start = pos + np.concatenate([[0], np.cumsum(size)[:-1]])
        pos += int(size.sum())
        got = got_all[start[:, None] + np.arange(16)].reshape(n, ne, 16)
        bad = (got != v.want).any(axis=2)
        got_x = None
        if xs:
            ctrl = v.rec["type"].reshape(-1) == 1
            got_x = np.zeros((n * ne, xs), dtype=np.uint8)
            got_x[ctrl] = got_all[start[ctrl][:, None] + 16 + np.arange(xs)]
            got_x = got_x.reshape(n, ne, xs)
            bad = bad | (got_x != v.want_x).any(axis=2)
        res.vectors += v.count(count_type)
        res.mismatches += int(bad.sum())
        if bad.any() and res.first_mismatch is None:
            q, k = map(int, np.argwhere(bad)[0])
            typ = int(v.rec["type"][q, k])
            dt = OUT_CTRL if typ == 1 else OUT_FAST
            exp = v.want[q, k].view(dt)[0]
            gt = got[q, k].copy().view(dt)[0]
            rr = v.rec[q, k]
            res.first_mismatch = {
                "sequence": seq_base + q, "kind": v.kind, "step": k,
                "event": "control_step" if typ == 1 else "commutation_step",
                "inputs": {f: int(rr[f]) for f in REC.names if not f.startswith("pad")},
                "expected": {f: int(exp[f]) for f in dt.names}, "got": {f: int(gt[f]) for f in dt.names},
            }
            if typ == 1 and got_x is not None:
                xd = _x_dtype_of(xs)
                ex, gx = v.want_x[q, k].copy().view(xd)[0], got_x[q, k].copy().view(xd)[0]
                for f in xd.names:
                    res.first_mismatch["expected"][f] = np.asarray(ex[f]).tolist()
                    res.first_mismatch["got"][f] = np.asarray(gx[f]).tolist()
        seq_base += n


def _x_dtype_of(size: int) -> np.dtype:
    """out_ctrl_x's dtype from its size (the extra record's layout is fixed but for the page's words)."""
    base = np.dtype(list(X_FIELDS))
    if size == base.itemsize:
        return base
    return np.dtype(list(X_FIELDS) + [("cal_rc", "<i4"), ("cal", "<i4", ((size - base.itemsize) // 4 - 1,))])


def runner_ctx(fw) -> dict:
    return {"p": fw.drive, "cal": getattr(fw, "cal", None), "cal_max_writes": CAL_MAX_WRITES,
            "cal_max_bytes": CAL_MAX_BYTES}


class ControlStepCheck:
    """Bit-exact check of annfw_control_step (with the fast step interleaved, 4 per control step)."""

    name = NAME
    k_fast = 4
    stress = False
    count_type = 1
    seq_ctrl = 2000       # control steps per sequence (5 s at 400 Hz)
    fixed_sets: list | None = None   # reuse these vectors instead of generating (tests)
    # annfw bench: below 8 sequences (8 * seq_ctrl calls) the vectors are a sample of the scenarios, and
    # at --calls 2000 (one sequence, seed 1) the homing index pulse comes in ALIGN, not in RUN
    bench_full_calls = 8 * seq_ctrl
    bench_note = ("a sample below {full} calls (not every scenario; e.g. no homing index pulse in RUN at "
                  "--calls 2000): the worst case per case is benchmarks/control_step_cases.py --calls {full}")

    def __init__(self, fw):
        self.fw = fw
        self.last_sets: list[DriveVectors] | None = None

    def vectors(self, n: int, seed: int) -> list[DriveVectors]:
        """Exactly ``n`` steps of the counted kind (control steps, or fast steps: ceil(n / k_fast) control
        periods, the last sequence cut after the n-th fast step)."""
        steps = n if self.count_type == 1 else max(1, -(-n // self.k_fast))
        sets = drive_vectors(self.fw, steps, seed, self.k_fast, seq_ctrl=self.seq_ctrl, stress=self.stress)
        return trim_vectors(sets, n, self.count_type)

    def check(self, target, manifest, work: Path, n: int, seed: int, progress=None) -> BlockResult:
        t0 = time.perf_counter()
        res = BlockResult(self.name)
        sets = self.fixed_sets if self.fixed_sets is not None else self.vectors(n, seed)
        self.last_sets = sets
        src = Path(work) / "drive_runner.c"
        src.write_text(render_template("runners/drive_runner.c.j2", runner_ctx(self.fw)))
        drive_src = [manifest.dir / f["path"] for f in manifest.files if f["role"] == "drive"]
        if not drive_src:
            raise InputError(str(manifest.dir), "files", "expected annfw_drive.c (role 'drive') in the manifest: "
                                                         "generate with --board")
        exe = target.build_runner([src, *manifest.sources(), *drive_src], [manifest.dir, Path(work)], Path(work),
                                  "drive_runner")
        raw = target.run(exe, encode(sets))
        compare(sets, raw, res, self.count_type)
        res.seconds = time.perf_counter() - t0
        return res
