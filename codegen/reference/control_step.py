"""Bit-exact Python reference of the composed 400 Hz ``annfw_control_step`` (firmware_templates/drive.c.j2).

The drive is one state struct shared by two steps (docs/timing.md):

* ``annfw_commutation_step`` (codegen/reference/commutation_step.py), the fast
  interrupt: HAL encoder counter -> encoder block -> electrical angle ->
  six_step block -> HAL phase outputs;
* ``annfw_control_step`` (this module), the 400 Hz step: the supervisor
  (arming, faults, watchdog, start-up alignment, steering-zero homing), the
  controller (the pid block or the ANN block) with soft end stops and the
  current limit, and the command word handed to the fast step.

Everything is vectorised over a batch of independent drives on axis 0, and
composes the block references (EncoderReference, SixStepReference,
PidReference, MlpReference) exactly as the C composes the blocks.

The command word (one aligned 32-bit write, read once by the fast step)::

    bits  0..15  u, int16 volts * 2^u_frac (average phase voltage command)
    bits 16..19  mode: COAST 0, RUN 1, BRAKE 2, ALIGN 3
    bits 20..23  alignment vector (ALIGN): index into ALIGN_SECTORS
    bits 24..31  sequence number, +1 per control step (the fast step's staleness check)
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from .. import fixed

# supervisor states
DISARMED, ALIGN, HOMING, RUN, FAULT = 0, 1, 2, 3, 4
# command modes
M_COAST, M_RUN, M_BRAKE, M_ALIGN = 0, 1, 2, 3
# fault causes (latched until disarmed)
F_HW, F_WATCHDOG, F_SENSOR, F_HOMING, F_STALE = 1, 2, 4, 8, 16

SOFT_BITS = 16
CL_BITS = 16
EXCESS_LIM = 1 << 20
ALIGN_SECTORS = (2, 0)          # the rotor is pulled first to sector 2's, then to sector 0's equilibrium


@dataclass(frozen=True)
class DrivePlan:
    """Every integer of the composed drive, derived from a board (annfw.codegen.firmware.plan_drive)."""

    name: str
    cpr: int
    angle_frac: int             # steering angle: deg * 2^angle_frac (the encoder's steer format)
    u_frac: int                 # command: V * 2^u_frac
    u_lo: int                   # effective command limits (u LSB)
    u_hi: int
    lim_lo: int                 # steering limits (angle LSB)
    lim_hi: int
    band: int                   # soft end-stop band (angle LSB), 0: hard cut at the limit
    soft_k: int                 # u LSB per angle LSB in Q(SOFT_BITS)
    v2c_k: int                  # u -> six-step command (Q15 of the supply): rshift_round(u * k, v2c_s)
    v2c_s: int
    align_u: int                # u LSB on the alignment vector
    align_steps: int
    align_target: tuple[int, int]   # electrical angle (0..CPR-1) where each ALIGN_SECTORS vector holds the rotor
    watchdog_steps: int
    homing: str                 # "absolute" | "end_stop"
    home_u: int                 # u LSB of the end-stop search (towards the negative stop)
    home_window: int            # control steps without motion that mean "at the stop"
    home_still: int             # counts of motion tolerated while "still"
    home_timeout: int           # control steps before the search gives up (fault)
    home_pos: int               # position (counts, steering zero = 0) of the negative stop
    a2c_k: int                  # steering angle LSB -> position counts: rshift_round(a * k, a2c_s)
    a2c_s: int
    ilim_ma: int                # current limit (mA), 0: none
    cl_k: int                   # foldback: u LSB per mA of excess per step, Q(CL_BITS)
    fast_timeout: int           # commutation steps without a new command word before the fast step coasts
    controller: str             # "pid" | "ann"
    # ANN signal conversions (angle -> model formats, model output -> u)
    ann_r_shift: int = 0        # model_frac - angle_frac (>0: left shift, <0: rounding right shift)
    ann_y_shift: int = 0
    ann_u_shift: int = 0        # u_frac - model u frac
    enc_input: str = "counter"  # "counter": hardware counter + index capture; "levels": A/B/I levels
    fallback: bool = False      # ANN boards: a PID next to the ANN, selected by annfw_select_controller


def shift_signed(x, n: int):
    """x * 2^n: exact left shift for n >= 0, rshift_round for n < 0 (C: the same per constant n)."""
    x = np.asarray(x, dtype=np.int64)
    return x << n if n >= 0 else fixed.rshift_round(x, -n)


def mantissa(exact: Fraction, limit: int = 2**30, smax: int = 40) -> tuple[int, int]:
    """(k, s) with k = round(exact * 2^s) the largest s <= smax where |k| < limit."""
    best = None
    for s in range(smax, -1, -1):
        k = round(exact * 2**s)
        if abs(k) < limit:
            best = (k, s)
            break
    if best is None or best[0] == 0:
        raise ValueError(f"no mantissa for {exact}")
    return best


def _m(mask, n):
    return np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)


class DriveReference:
    """The composed drive: state, the application entry points, and both steps.

    ``enc``, ``six``, ``ctrl`` are the block references (EncoderReference,
    SixStepReference, PidReference or MlpReference)."""

    def __init__(self, plan: DrivePlan, enc, six, ctrl, fallback=None, cal=None):
        self.plan, self.enc, self.six, self.ctrl, self.fallback = plan, enc, six, ctrl, fallback
        self.cal = cal   # annfw.codegen.calibration.CalPlan of a board with a [calibration] table, else None

    # --- state ----------------------------------------------------------------
    def init_state(self, batch: int) -> dict:
        z = lambda: np.zeros(batch, dtype=np.int64)  # noqa: E731
        st = {k: z() for k in ("cmd", "wd", "reference", "arm", "brake", "state", "fault", "timer", "cl", "corr",
                               "home_last", "home_cnt", "home_done", "seq", "fast_faults", "setpos_req", "setpos_val",
                               "speed_req", "cmd_age", "last_seq", "err_prev", "u_applied", "u_cmd", "idx_corr",
                               "elec_fast", "sel", "active", "ang", "pat", "pub_duty", "pub_lim", "pub_sec",
                               "count", "cal_applied", "meas_angle", "meas_cur", "meas_speed")}
        st["enc"] = self.enc.init_state(batch)
        st["six"] = self.six.init_state(batch)
        st["ctrl"] = self._ctrl_init(batch)
        if self.fallback is not None:
            st["pid"] = self.fallback.init_state(batch)
        if self.cal is not None:
            init = np.array([f.raw_init for f in self.cal.fields], dtype=np.int64)
            st["cal"] = np.tile(init, (batch, 1))          # the page in force (d->cal)
            st["cal_stage"] = st["cal"].copy()              # d->cal_stage
            st["cal_pend"] = np.zeros(batch, dtype=bool)    # cal_seq != cal_done
            st["cal_rc"] = np.zeros(batch, dtype=np.int64)  # the last annfw_cal_write's return (the runner's)
            st["soft_k"] = np.full(batch, self.plan.soft_k, dtype=np.int64)
            st["soft_k_stage"] = st["soft_k"].copy()
        return st

    # --- calibration (C: annfw_cal_write, and the hand-over at the start of annfw_control_step) ---
    def cal_write(self, st, q: int, off: int, data: bytes) -> int:
        """annfw_cal_write(d, off, data, len(data)) on drive ``q`` of the batch: whole aligned int32 fields only,
        each in its [raw_min, raw_max], else E_RANGE (0x22) and nothing changes; a valid write is staged and
        takes effect at the start of the next control step (several writes before it: together).  Zero bytes:
        0, nothing staged."""
        from ..calibration import E_RANGE
        cal = self.cal
        n = len(data)
        rc = 0
        if n:
            if off % 4 or n % 4 or off > cal.size or n > cal.size - off:
                rc = E_RANGE
            else:
                vals = np.frombuffer(bytes(data), dtype="<i4").astype(np.int64)
                a = off // 4
                fs = cal.fields[a:a + len(vals)]
                if any(not f.raw_min <= int(v) <= f.raw_max for f, v in zip(fs, vals)):
                    rc = E_RANGE
                else:
                    st["cal_stage"][q, a:a + len(vals)] = vals
                    if cal.field("soft_stop_band_deg") is not None:
                        st["soft_k_stage"][q] = cal.soft_k(int(st["cal_stage"][q, cal.index("soft_stop_band_deg")]))
                    st["cal_pend"][q] = True
        st["cal_rc"][q] = rc
        return rc

    def apply_calibration(self, st, q: int, values: dict, step: int | None = None) -> None:
        """Model a calibration change of drive ``q``: ``values`` {field name: raw} as one annfw_cal_write per
        contiguous run of fields (they take effect together at the next control step; ``step``, when given, is
        checked to be that step's control_step_count + 1, i.e. the write happens before control step ``step``).
        Raises ValueError for a value the C would refuse."""
        if step is not None and int(st["count"][q]) + 1 != step:
            raise ValueError(f"the next control step is {int(st['count'][q]) + 1}, not {step}")
        for name, v in values.items():
            i = self.cal.index(name)
            if self.cal_write(st, q, 4 * i, np.array([v], dtype="<i4").tobytes()) != 0:
                raise ValueError(f"{name} = {v}: outside [{self.cal.fields[i].raw_min}, {self.cal.fields[i].raw_max}]")

    def _cal_col(self, st, name: str):
        """A field of the page in force (per batch element), None when it is not calibrated."""
        if self.cal is None or self.cal.field(name) is None:
            return None
        return st["cal"][:, self.cal.index(name)]

    def _pid_gains(self, st) -> dict | None:
        if self.cal is None or not self.cal.pid_fields:
            return None
        return {f.c_field[4:]: st["cal"][:, i] for i, f in enumerate(self.cal.fields) if f.c_field.startswith("pid.")}

    def _ctrl_init(self, batch):
        if self.plan.controller == "pid":
            return self.ctrl.init_state(batch)
        return self.ctrl.init_state(batch)

    # --- application entry points (C: annfw_set_reference, annfw_arm, annfw_brake, annfw_watchdog_feed) ---
    def set_reference(self, st, r, mask=None):
        m = _m(mask, st["cmd"].shape[0])
        st["reference"] = np.where(m, fixed.clamp(r, fixed.INT32_MIN, fixed.INT32_MAX), st["reference"])

    def arm(self, st, on, mask=None):
        m = _m(mask, st["cmd"].shape[0])
        st["arm"] = np.where(m, (np.asarray(on) != 0).astype(np.int64), st["arm"])

    def brake(self, st, on, mask=None):
        m = _m(mask, st["cmd"].shape[0])
        st["brake"] = np.where(m, (np.asarray(on) != 0).astype(np.int64), st["brake"])

    def select_controller(self, st, pid, mask=None):
        """C: annfw_select_controller: 0 the ANN (primary), 1 the fallback PID; takes effect bumplessly at
        the next control step in RUN.  Ignored without a fallback."""
        if self.fallback is None:
            return
        m = _m(mask, st["cmd"].shape[0])
        st["sel"] = np.where(m, (np.asarray(pid) != 0).astype(np.int64), st["sel"])

    def watchdog_feed(self, st, mask=None):
        m = _m(mask, st["cmd"].shape[0])
        st["wd"] = np.where(m, 0, st["wd"])

    # --- controller ---------------------------------------------------------------
    def _ctrl_enter(self, st, r, y, m, u_now=None):
        """Bumpless start from the command in force (0 V on entering RUN, u(k-1) on a switch)."""
        p = self.plan
        u_now = np.zeros_like(r) if u_now is None else u_now
        if p.controller == "pid":
            self.ctrl.bumpless(st["ctrl"], r, y, u_now, m, self._pid_gains(st))
            return
        mp = self.ctrl.plan
        vals = {}
        for s in mp.model.signals:
            if s == mp.model.output:
                vals[s] = fixed.clamp(shift_signed(u_now, -p.ann_u_shift), -32768, 32767)
            elif s == self.roles[0]:
                vals[s] = fixed.clamp(shift_signed(r, p.ann_r_shift), -32768, 32767)
            else:
                vals[s] = fixed.clamp(shift_signed(y, p.ann_y_shift), -32768, 32767)
        new = self.ctrl.init_state(r.shape[0], vals)
        for s in new:
            st["ctrl"][s] = np.where(m[:, None], new[s], st["ctrl"][s])

    roles = ("r", "y")   # set by annfw.codegen.firmware for the ANN: (reference signal, measured signal)

    def _ctrl_step(self, st, r, y, lo, hi, m):
        p = self.plan
        if p.controller == "pid":
            old = {k: v.copy() for k, v in st["ctrl"].items()}
            u = self.ctrl.step(st["ctrl"], r, y, lo, hi, self._pid_gains(st))
            for k in st["ctrl"]:
                st["ctrl"][k] = np.where(m, st["ctrl"][k], old[k])
            return u
        mp = self.ctrl.plan
        old = {k: v.copy() for k, v in st["ctrl"].items()}
        # the command actually applied last step is the model's u(k-1)
        u_prev_m = shift_signed(st["u_applied"], -p.ann_u_shift)
        self.ctrl.set_last_output(st["ctrl"], fixed.clamp(u_prev_m, -32768, 32767))
        ins = {}
        for s in mp.model.step_signals:
            src, sh = (r, p.ann_r_shift) if s == self.roles[0] else (y, p.ann_y_shift)
            ins[s] = fixed.clamp(shift_signed(src, sh), -32768, 32767)
        um = self.ctrl.step(st["ctrl"], ins)
        for k in st["ctrl"]:
            st["ctrl"][k] = np.where(m[:, None], st["ctrl"][k], old[k])
        return fixed.clamp(fixed.clamp(shift_signed(um, p.ann_u_shift), -32768, 32767), lo, hi)

    # --- the 400 Hz step ------------------------------------------------------------
    def control_step(self, st, hal: dict, mask=None) -> None:
        """One control step where ``mask``.  ``hal``: faults, cur_valid, cur_ma, abs_valid, abs_angle (arrays);
        counter boards also counter, t_edge, t_now (required: the counter and the edge times the control step
        reads at its own instant, annfw_hal_encoder_counter and annfw_hal_encoder_times) and the index
        latch idx_valid, idx_cap (none when absent)."""
        p, E = self.plan, self.enc
        n = st["cmd"].shape[0]
        m = _m(mask, n)
        w = lambda key, v: st.__setitem__(key, np.where(m, v, st[key]))  # noqa: E731
        es = st["enc"]
        counter = p.enc_input != "levels"
        w("count", (st["count"] + 1) & 0xFFFFFFFF)   # first thing
        if self.cal is not None:
            # the staged page takes effect at the start of the step, all fields together
            ap = m & st["cal_pend"]
            st["cal"] = np.where(ap[:, None], st["cal_stage"], st["cal"])
            w("soft_k", np.where(ap, st["soft_k_stage"], st["soft_k"]))
            w("cal_applied", np.where(ap, st["count"], st["cal_applied"]))
            st["cal_pend"] = st["cal_pend"] & ~ap
        if counter:
            self._encoder_in(st, hal, m)
        faults = (np.asarray(hal["faults"], dtype=np.int64) | st["fast_faults"]) != 0
        wd = np.minimum(st["wd"] + 1, 0xFFFF)
        w("wd", wd)
        pos = E.position(es)
        steer = E.steer_angle(es)
        errs = es["errors"]
        new_err = errs != st["err_prev"]
        w("err_prev", errs)
        w("meas_angle", steer)
        w("meas_speed", es["speed"])
        r = fixed.clamp(st["reference"], p.lim_lo, p.lim_hi)
        arm = st["arm"] != 0
        state, fault, timer = st["state"].copy(), st["fault"].copy(), st["timer"].copy()

        # --- arming and faults ---
        off = ~arm
        state = np.where(off, DISARMED, state)
        fault = np.where(off, 0, fault)
        timer = np.where(off, 0, timer)
        w("fast_faults", np.where(off, 0, st["fast_faults"]))
        start = arm & (state == DISARMED)
        state = np.where(start & faults, FAULT, np.where(start, ALIGN, state))
        fault = np.where(start & faults, F_HW, fault)
        timer = np.where(start, 0, timer)
        active = (state == ALIGN) | (state == HOMING) | (state == RUN)
        cause = np.where(faults, F_HW, np.where(wd > p.watchdog_steps, F_WATCHDOG, np.where(new_err, F_SENSOR, 0)))
        trip = active & (cause != 0)
        state = np.where(trip, FAULT, state)
        fault = np.where(trip, fault | cause, fault)

        # --- current limit foldback (every armed step with a reading) ---
        uabs = max(p.u_hi, -p.u_lo)
        if p.ilim_ma > 0:
            cur = np.asarray(hal["cur_ma"], dtype=np.int64)
            ilim = self._cal_col(st, "current_limit_a")
            ilim = p.ilim_ma if ilim is None else ilim
            excess = fixed.clamp(np.abs(fixed.clamp(cur, -2**30, 2**30)) - ilim, -EXCESS_LIM, EXCESS_LIM)
            cl = fixed.clamp(st["cl"] + fixed.rshift_round(excess * p.cl_k, CL_BITS), 0, uabs)
            valid = np.asarray(hal["cur_valid"]) != 0
            w("meas_cur", np.where(valid, cur, 0))
            upd = arm & valid
            w("cl", np.where(upd, cl, st["cl"]))
        else:
            w("cl", np.zeros(n, dtype=np.int64))

        mode = np.full(n, M_COAST, dtype=np.int64)
        aux = np.zeros(n, dtype=np.int64)
        u = np.zeros(n, dtype=np.int64)

        # --- alignment: two vectors, then the electrical offset ---
        al = state == ALIGN
        timer = np.where(al, timer + 1, timer)
        half = p.align_steps // 2
        aux = np.where(al & (timer > half), 1, aux)
        mode = np.where(al, M_ALIGN, mode)
        u = np.where(al, p.align_u, u)
        done = al & (timer >= p.align_steps)
        corr = p.align_target[1] - st["elec_fast"]
        corr = np.where(corr < 0, corr + p.cpr, corr)
        w("corr", np.where(done, corr, st["corr"]))
        state = np.where(done, HOMING, state)
        timer = np.where(done, 0, timer)
        home_start = done.copy()
        w("home_last", np.where(home_start, pos, st["home_last"]))
        w("home_cnt", np.where(home_start, 0, st["home_cnt"]))
        w("home_done", np.where(home_start, 0, st["home_done"]))

        # --- homing ---
        ho = (state == HOMING) & ~home_start
        finished = ho & (st["home_done"] != 0) & (st["setpos_req"] == 0)
        searching = ho & ~finished & (st["home_done"] == 0)
        timer = np.where(searching, timer + 1, timer)
        if p.homing == "absolute":
            ok = searching & (np.asarray(hal["abs_valid"]) != 0)
            a = fixed.clamp(np.asarray(hal["abs_angle"], dtype=np.int64), -32768, 32767)
            target = fixed.rshift_round(a * p.a2c_k, p.a2c_s)
            bad = searching & ~ok
            mode = np.where(searching, M_RUN, mode)
        else:
            moved = np.abs(fixed.wrap32(pos - st["home_last"])) > p.home_still
            hl = np.where(searching & moved, pos, st["home_last"])
            hc = np.where(searching, np.where(moved, 0, np.minimum(st["home_cnt"] + 1, 0xFFFF)), st["home_cnt"])
            w("home_last", hl)
            w("home_cnt", hc)
            ok = searching & (hc >= p.home_window)
            target = np.full(n, p.home_pos, dtype=np.int64)
            bad = searching & ~ok & (timer >= p.home_timeout)
            go = searching & ~ok & ~bad
            mode = np.where(go, M_RUN, mode)
            u = np.where(go, -p.home_u, u)
            mode = np.where(searching & ok, M_RUN, mode)
        if counter:   # the control step owns the encoder: preset now
            E.set_position(es, fixed.wrap32(target), m & ok)
        else:         # the fast step owns it: a mailbox
            w("setpos_val", np.where(ok, fixed.wrap32(target), st["setpos_val"]))
            w("setpos_req", np.where(ok, 1, st["setpos_req"]))
        w("home_done", np.where(ok, 1, st["home_done"]))
        state = np.where(bad, FAULT, state)
        fault = np.where(bad, fault | F_HOMING, fault)
        mode = np.where(ho & (st["home_done"] != 0) & ~finished, M_RUN, mode)   # waiting for the fast step

        # --- run ---
        enter = finished
        state = np.where(enter, RUN, state)
        w("u_applied", np.where(enter, 0, st["u_applied"]))
        ru = state == RUN
        if self.fallback is not None:
            # a new selection, or entering RUN: bumpless start of the selected controller from the command in force
            switch = ru & (enter | (st["sel"] != st["active"]))
            to_pid = switch & (st["sel"] != 0)
            to_ann = switch & (st["sel"] == 0)
            self.fallback.bumpless(st["pid"], r, steer, st["u_applied"], m & to_pid, self._pid_gains(st))
            self._ctrl_enter(st, r, steer, m & to_ann, st["u_applied"])
            w("active", np.where(switch, st["sel"], st["active"]))
        else:
            self._ctrl_enter(st, r, steer, m & enter)
        lo = np.full(n, p.u_lo, dtype=np.int64)
        hi = np.full(n, p.u_hi, dtype=np.int64)
        if p.band > 0:
            sk = st["soft_k"] if self.cal is not None and self.cal.field("soft_stop_band_deg") else p.soft_k
            hi = np.minimum(hi, fixed.clamp(fixed.rshift_round((p.lim_hi - steer) * sk, SOFT_BITS), 0, p.u_hi))
            lo = np.maximum(lo, -fixed.clamp(fixed.rshift_round((steer - p.lim_lo) * sk, SOFT_BITS), 0, -p.u_lo))
        else:
            hi = np.where(steer >= p.lim_hi, 0, hi)
            lo = np.where(steer <= p.lim_lo, 0, lo)
        room = uabs - st["cl"]
        hi = np.minimum(hi, room)
        lo = np.maximum(lo, -room)
        uc = self._ctrl_step(st, r, steer, lo, hi, m & ru & (st["active"] == 0))
        if self.fallback is not None:
            use_pid = m & ru & (st["active"] != 0)
            old = {k: v.copy() for k, v in st["pid"].items()}
            up = self.fallback.step(st["pid"], r, steer, lo, hi, self._pid_gains(st))
            for k in st["pid"]:
                st["pid"][k] = np.where(use_pid, st["pid"][k], old[k])
            uc = np.where(st["active"] != 0, up, uc)
        u = np.where(ru, uc, u)
        mode = np.where(ru, M_RUN, mode)
        w("u_applied", np.where(ru, uc, st["u_applied"]))

        # --- disarmed: brake on request; fault: coast ---
        mode = np.where((state == DISARMED) & (st["brake"] != 0), M_BRAKE, mode)
        u = np.where((state == DISARMED) | (state == FAULT), 0, u)
        mode = np.where(state == FAULT, M_COAST, mode)

        seq = (st["seq"] + 1) & 0xFF
        cmd = (seq << 24) | (aux << 20) | (mode << 16) | (u & 0xFFFF)
        w("seq", seq)
        w("cmd", cmd)
        w("u_cmd", u)
        w("state", state)
        w("fault", fault)
        w("timer", timer)
        if counter:
            self._publish(st, mode, aux, u, m)
        else:
            w("speed_req", np.ones(n, dtype=np.int64))

    def _encoder_in(self, st, hal, m):
        """Counter boards, first in the control step: the index latch, the control step's own counter
        reading and the edge times read with it (``hal["counter"]``, ``hal["t_edge"]``, ``hal["t_now"]``:
        one instant, the control step's; required), the counter into the encoder block (32-bit extension),
        the index, the speed sample, the electrical angle."""
        p, E = self.plan, self.enc
        es = st["enc"]
        n = st["cmd"].shape[0]
        missing = [k for k in ("counter", "t_edge", "t_now") if k not in hal]
        if missing:
            raise KeyError(f"the control step of a counter board reads the counter and the edge times at its own "
                           f"instant (annfw_hal_encoder_counter, annfw_hal_encoder_times): hal needs {missing}")
        E.update_counter(es, np.asarray(hal["counter"], dtype=np.int64) & 0xFFFF, m)
        if E.k.index_present:
            im = m & (np.asarray(hal.get("idx_valid", np.zeros(n)), dtype=np.int64) != 0)
            was = (es["flags"] & 4) != 0
            e0, p0 = E.elec_angle(es), E.position(es)
            E.index_capture(es, np.asarray(hal.get("idx_cap", np.zeros(n)), dtype=np.int64), im)
            # the homing pulse (homed 0 -> 1) moves the count and the angle within the revolution: the
            # position (homing set it) and the electrical angle (alignment measured it) stay continuous
            homed = im & ~was & ((es["flags"] & 4) != 0)
            E.set_position(es, p0, homed)
            jc = st["idx_corr"] + e0 - E.elec_angle(es)
            jc = np.where(jc < 0, jc + p.cpr, np.where(jc >= p.cpr, jc - p.cpr, jc))
            st["idx_corr"] = np.where(homed, jc, st["idx_corr"])
        else:
            im = np.zeros(n, dtype=bool)
        # the speed sample; a step that handles an index skips it (the next sample spans two periods)
        E.speed_update(es, hal["t_edge"], hal["t_now"], m & ~im)
        e1 = E.elec_angle(es) + st["idx_corr"]
        st["elec_fast"] = np.where(m, np.where(e1 >= p.cpr, e1 - p.cpr, e1), st["elec_fast"])

    def _publish(self, st, mode, aux, u, m):
        """Counter boards, last in the control step: the fast step's table of outputs for this command
        (C: the free half of the double buffer, then one aligned pointer store), its angle word, and
        the command's age reset."""
        from .commutation_step import (P_ALIGN_NEG, P_ALIGN_POS, P_BRAKE, P_COAST, P_NEG, P_POS,
                                       fast_constants, publish_angle, v2cmd)
        p, k6 = self.plan, self.six.k
        w = lambda key, v: st.__setitem__(key, np.where(m, v, st[key]))  # noqa: E731
        c = np.where(mode == M_COAST, 0, v2cmd(p, u))
        d = fixed.rshift_round(np.abs(c) * k6.period, 15)
        lim = (d < k6.duty_min) | (d > k6.duty_max)
        d = fixed.clamp(d, k6.duty_min, k6.duty_max)
        al = mode == M_ALIGN
        pat = np.where(c > 0, np.where(al, P_ALIGN_POS, P_POS), np.where(al, P_ALIGN_NEG, P_NEG))
        pat = np.where(c == 0, P_COAST, pat)
        pat = np.where(mode == M_BRAKE, P_BRAKE, np.where(mode == M_COAST, P_COAST, pat))
        w("pat", pat)
        w("pub_duty", d)
        w("pub_lim", lim.astype(np.int64))
        w("pub_sec", np.where(aux == 0, ALIGN_SECTORS[0], ALIGN_SECTORS[1]))
        fk = fast_constants(self.enc.k, k6)
        e = st["elec_fast"] + st["corr"]
        e = np.where(e >= p.cpr, e - p.cpr, e)
        w("ang", publish_angle(fk, e, st["enc"]["last_raw"]))
        w("cmd_age", np.zeros_like(st["cmd_age"]))

    def control_extras(self, st) -> dict:
        """The measurement fields the drive runner reports after a control step besides control_outputs:
        control_step_count, cal_applied_step, meas_angle, meas_current_ma, meas_speed."""
        out = {"count": st["count"].copy(), "cal_applied": st["cal_applied"].copy(),
               "meas_angle": st["meas_angle"].copy(), "meas_cur": st["meas_cur"].copy(),
               "meas_speed": st["meas_speed"].copy()}
        if self.cal is not None:   # and the runner's: the last annfw_cal_write's return, the page in force
            out["cal_rc"] = st["cal_rc"].copy()
            out["cal"] = st["cal"].copy()
        return out

    def control_outputs(self, st) -> dict:
        """What the runner reports after a control step."""
        return {"cmd": st["cmd"].copy(), "state": st["state"] | (st["active"] << 7), "fault": st["fault"].copy(),
                "corr": st["corr"].copy(), "cl": st["cl"].copy(), "pos": self.enc.position(st["enc"]),
                "steer": self.enc.steer_angle(st["enc"])}
