"""Bit-exact Python reference of the fast ``annfw_commutation_step`` (firmware_templates/drive.c.j2).

One call per PWM period (or encoder edge), in the highest-priority interrupt.  On a board whose
encoder is a hardware quadrature counter (``encoder.input = "counter"``) it does only what must
happen at the commutation rate (docs/timing.md):

1. read the 16-bit hardware counter for this step's angle (the control step reads the counter
   again itself, with the edge times, and extends that reading to 32 bits in the encoder block at
   400 Hz);
2. the command's age (``cmd_age``, reset by the control step when it publishes) and the HAL's fault
   inputs: a stale command, a fault (or, with a counter modulus below 2^16, a reading >= the
   modulus) outputs the constant fault entry (coast, ``COAST | FAULT``) at once;
3. the electrical angle ``(ang + K raw) mod C`` (or, with a 16-bit counter and a CPR that does not
   divide 2^16, ``(A + K int16(raw - raw_ref)) mod C``) from the angle word the control step
   published, reduced by a mask (C a power of two) or a per-board reciprocal (no division);
4. the sector by the six_step block's exact thresholds (bucket table), and the output entry of
   that sector in the table of six_step outputs the control step published for its command
   (one aligned pointer load; the control step fills the other half of a double buffer);
5. the six_step block's dead-time guard: an entry that would take a phase directly between PWM
   and LOW is replaced by the constant guard entry (all floating, ``COAST | DT_GUARD``) for one
   step; then the entry goes to the HAL.

A board that samples the A/B/I levels (``encoder.input = "levels"``) must decode every edge in the
fast step; its fast step keeps the full encoder path (:meth:`CommutationStepReference._step_levels`).

State and composition: :class:`annfw.codegen.reference.control_step.DriveReference`.
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from .control_step import ALIGN_SECTORS, M_ALIGN, M_BRAKE, M_COAST, DriveReference, _m
from .six_step import ALL_LOW, IN_BRAKE, IN_FAULT, IN_SENSOR_INVALID, NO_SECTOR, OUT_BRAKE, OUT_COAST, \
    OUT_DT_GUARD, OUT_FAULT, OUT_LIMIT, PWM

AGE_MAX = 0xFFFF
# published tables (C: d->fcmd points at one of them)
P_COAST, P_BRAKE, P_POS, P_NEG, P_ALIGN_POS, P_ALIGN_NEG = 0, 1, 2, 3, 4, 5
ENTRY_BYTES = 16          # sizeof(annfw_out_t): six_step_out_t and the guard word


def v2cmd(plan, u):
    """Command (u LSB, volts) -> six_step command (Q15 of the supply voltage), saturated to +-32767."""
    from .. import fixed
    return fixed.clamp(fixed.rshift_round(np.asarray(u, dtype=np.int64) * plan.v2c_k, plan.v2c_s), -32767, 32767)


def fast_constants(enc_k, six_k) -> SimpleNamespace:
    """Every integer of the fast step's angle and lookup (shared by the reference and drive.c.j2)."""
    C, P, M = enc_k.cpr, enc_k.pole_pairs, enc_k.modulus
    pow2 = C & (C - 1) == 0
    form = "abs" if (pow2 or M == C) else "delta"
    ks = P * enc_k.direction                      # electrical units per count, signed
    ku = ks % C                                   # the same mod C, >= 0
    recip = (1 << 32) // C                        # floor(2^32 / C): q = (y * recip) >> 32 is y / C or one less
    bias = C * -(-P * 32768 // C)                 # delta form: a multiple of C >= P * 32768
    shift, thr, lohi = six_k.buckets
    sec_tab = [t << 16 | ((lh >> 4) * ENTRY_BYTES) << 8 | (lh & 15) * ENTRY_BYTES for t, lh in zip(thr, lohi)]
    return SimpleNamespace(cpr=C, modulus=M, pow2=pow2, form=form, ks=ks, ku=ku, recip=recip, bias=bias,
                           mask=C - 1, bucket_shift=shift, sec_tab=sec_tab)


def reduce_mod(y, fk):
    """y mod C for 0 <= y < 2^32: a mask (C a power of two) or q = (y * floor(2^32 / C)) >> 32, which is
    floor(y / C) or one less, and one conditional subtract (C: annfw_drive.c ``red``)."""
    y = np.asarray(y, dtype=np.int64)
    if fk.pow2:
        return y & fk.mask
    q = (y * fk.recip) >> 32
    r = y - q * fk.cpr
    return np.where(r >= fk.cpr, r - fk.cpr, r)


def fast_angle(fk, ang, raw):
    """The fast step's electrical angle (0 .. C-1) from the published angle word and a counter reading."""
    ang = np.asarray(ang, dtype=np.int64)
    raw = np.asarray(raw, dtype=np.int64) & 0xFFFF
    if fk.form == "abs":
        return reduce_mod((ang + fk.ku * raw) & 0xFFFFFFFF, fk)
    dl = (raw - (ang & 0xFFFF)) & 0xFFFF
    dl = np.where(dl >= 0x8000, dl - 0x10000, dl)
    return reduce_mod((ang >> 16) + fk.ks * dl + fk.bias, fk)


def publish_angle(fk, elec, last_raw):
    """The angle word for the fast step: elec (0 .. C-1, alignment correction included) at counter last_raw."""
    elec = np.asarray(elec, dtype=np.int64)
    last_raw = np.asarray(last_raw, dtype=np.int64) & 0xFFFF
    if fk.form == "delta":
        return elec << 16 | last_raw
    if fk.pow2:
        return (elec - fk.ku * last_raw) & fk.mask
    kr = reduce_mod(fk.ku * last_raw, fk)
    return reduce_mod(elec + fk.cpr - kr, fk)


class CommutationStepReference:
    """The fast step of a :class:`DriveReference` (same state dict)."""

    def __init__(self, drive: DriveReference):
        self.drive = drive
        self.plan = drive.plan
        self.fk = fast_constants(drive.enc.k, drive.six.k)

    def step(self, st, hal: dict, mask=None) -> dict:
        """One fast step where ``mask``.  ``hal``: counter (levels boards: the A/B/I levels), faults; levels
        boards also idx_valid, idx_cap, t_edge, t_now (counter boards read the index latch, and the counter
        again with the edge times, in the control step).  Returns the six_step outputs (for every instance; meaningful where
        mask) and ``elec``."""
        if self.plan.enc_input == "levels":
            return self._step_levels(st, hal, mask)
        p, fk, k6 = self.plan, self.fk, self.drive.six.k
        n = st["cmd"].shape[0]
        m = _m(mask, n)
        w = lambda key, v: st.__setitem__(key, np.where(m, v, st[key]))  # noqa: E731
        raw = np.asarray(hal["counter"], dtype=np.int64) & 0xFFFF
        age = st["cmd_age"]
        w("cmd_age", np.minimum(age + 1, p.fast_timeout + 1))
        f = np.asarray(hal["faults"], dtype=np.int64)
        fault = (f != 0) | (age >= p.fast_timeout)
        if fk.modulus < 65536:
            fault = fault | (raw >= fk.modulus)
        w("fast_faults", np.where(fault, st["fast_faults"] | f, st["fast_faults"]))
        e = fast_angle(fk, st["ang"], raw)
        sector = self.drive.six.sector(e)
        pat = st["pat"]
        tab = k6.table
        align = (pat == P_ALIGN_POS) | (pat == P_ALIGN_NEG)
        drive = (pat == P_POS) | (pat == P_NEG) | align
        neg = ((pat == P_NEG) | (pat == P_ALIGN_NEG)).astype(np.int64)
        sec = np.where(align, st["pub_sec"], sector)
        states = np.where(drive, tab[neg, np.clip(sec, 0, 5)], np.where(pat == P_BRAKE, ALL_LOW, 0))
        flags = np.where(drive, np.where(st["pub_lim"] != 0, OUT_LIMIT, 0),
                         np.where(pat == P_BRAKE, OUT_BRAKE, OUT_COAST))
        duty = np.where(drive, st["pub_duty"], 0)
        # the fault entry, then the dead-time guard against the previous step's states
        states = np.where(fault, 0, states)
        flags = np.where(fault, OUT_COAST | OUT_FAULT, flags)
        sec = np.where(fault, NO_SECTOR, sec)
        duty = np.where(fault, 0, duty)
        x = states ^ st["six"]["prev"]
        guard = (x & (x >> 1) & 0x15) != 0
        states = np.where(guard, 0, states)
        flags = np.where(guard, OUT_COAST | OUT_DT_GUARD, flags)
        sec = np.where(guard, NO_SECTOR, sec)
        duty = np.where(guard, 0, duty)
        st["six"]["prev"] = np.where(m, states, st["six"]["prev"])
        ph = [(states >> (2 * i)) & 3 for i in range(3)]
        on = duty if k6.high_active_high else k6.period - duty
        off = 0 if k6.high_active_high else k6.period
        out = {f"cmp{i}": np.where(ph[i] == PWM, on, off) for i in range(3)}
        out["states"] = states
        out["pins"] = (states & 0x2A) ^ k6.pol_mask
        out["sector"] = sec
        out["flags"] = flags
        out["duty"] = duty
        out["elec"] = (st["elec_fast"] + st["corr"]) % p.cpr
        out["angle"] = e
        return out

    def _step_levels(self, st, hal: dict, mask=None) -> dict:
        """The fast step of a levels board: the whole encoder path at the edge rate."""
        d, p = self.drive, self.plan
        E, S = d.enc, d.six
        n = st["cmd"].shape[0]
        m = _m(mask, n)
        w = lambda key, v: st.__setitem__(key, np.where(m, v, st[key]))  # noqa: E731
        es = st["enc"]
        was = (es["flags"] & 4) != 0
        # hal["counter"] carries the levels (bit 1 A, bit 0 B, bit 2 I): the step first with the
        # index line unchanged, then the index edge, so the homing pulse can be told apart
        abi = np.asarray(hal["counter"], dtype=np.int64) & 7
        E.update_levels(es, (abi & 3) | (es["last_ab"] & 4), m)
        e0, p0 = E.elec_angle(es), E.position(es)
        E.update_levels(es, abi, m)
        im = m
        # the homing index pulse (homed 0 -> 1) moves the count and the angle within the revolution; the
        # electrical angle (the alignment measured it) and the position (homing set it) stay continuous;
        # later in-window corrections are real fixes
        homed = im & ~was & ((es["flags"] & 4) != 0)
        E.set_position(es, p0, homed)
        jc = st["idx_corr"] + e0 - E.elec_angle(es)
        jc = np.where(jc < 0, jc + p.cpr, np.where(jc >= p.cpr, jc - p.cpr, jc))
        w("idx_corr", np.where(homed, jc, st["idx_corr"]))
        sp = m & (st["setpos_req"] != 0)
        E.set_position(es, st["setpos_val"], sp)
        w("setpos_req", np.where(sp, 0, st["setpos_req"]))
        sv = m & (st["speed_req"] != 0)
        E.speed_update(es, hal["t_edge"], hal["t_now"], sv)
        w("speed_req", np.where(sv, 0, st["speed_req"]))
        f = np.asarray(hal["faults"], dtype=np.int64)
        w("fast_faults", st["fast_faults"] | f)
        cmd = st["cmd"]
        seq = (cmd >> 24) & 0xFF
        fresh = seq != st["last_seq"]
        w("last_seq", seq)
        age = np.where(fresh, 0, np.minimum(st["cmd_age"] + 1, AGE_MAX))
        w("cmd_age", age)
        stale = age > p.fast_timeout
        mode = (cmd >> 16) & 0xF
        aux = (cmd >> 20) & 0xF
        u = cmd & 0xFFFF
        u = np.where(u >= 0x8000, u - 0x10000, u)
        flags = np.where((f != 0) | stale | ((mode != M_COAST) & (mode != 1) & (mode != M_BRAKE) & (mode != M_ALIGN)),
                         IN_FAULT, 0)
        have = (es["flags"] & 1) != 0
        flags = flags | np.where(have, 0, IN_SENSOR_INVALID)
        flags = flags | np.where(mode == M_BRAKE, IN_BRAKE, 0)
        c = np.where(mode == M_COAST, 0, v2cmd(p, u))
        e1 = E.elec_angle(es) + st["idx_corr"]
        e1 = np.where(e1 >= p.cpr, e1 - p.cpr, e1)
        w("elec_fast", e1)
        e = e1 + st["corr"]
        e = np.where(e >= p.cpr, e - p.cpr, e)
        sector = S.sector(e)
        al_sec = np.where(aux == 0, ALIGN_SECTORS[0], ALIGN_SECTORS[1])
        sector = np.where(mode == M_ALIGN, al_sec, sector)
        old = dict(st["six"])
        out = S.drive(st["six"], sector, c, flags)
        for k in st["six"]:
            st["six"][k] = np.where(m, st["six"][k], old[k])
        out["elec"] = e
        return out


class ScalarCommutationStep:
    """The counter board's fast step of :class:`CommutationStepReference` at batch size 1 with plain ints.

    A PIL session or ``annfw sim eps`` runs one drive, where numpy's per-call overhead costs more
    than the step.  This is :meth:`CommutationStepReference.step` operation for operation on
    Python ints (the same angle reduction, the sector of ``SixStepReference.sector`` tabulated for
    every angle 0..C-1, the published table entry, fault entry and dead-time guard), writing the
    same state words in place; bit-identical by construction (tests/codegen/test_fast_step.py
    steps both side by side).  ``step(st, counter, idx_valid, idx_cap, faults, t_edge, t_now)``
    (the ``fast_step=`` signature of ``annfw.hil.drive_sim.DrivePeriods``) returns the outputs as
    ints.  A levels board falls back to the numpy reference."""

    def __init__(self, drive: DriveReference):
        self.ref = CommutationStepReference(drive)
        p, fk, k6 = drive.plan, self.ref.fk, drive.six.k
        self.levels = p.enc_input == "levels"
        self.fk, self.cpr, self.timeout = fk, int(p.cpr), int(p.fast_timeout)
        self.sector_lut = [int(x) for x in drive.six.sector(np.arange(fk.cpr, dtype=np.int64))]
        tab = np.asarray(k6.table, dtype=np.int64)
        self.tab = [[int(tab[n, s]) for s in range(6)] for n in range(2)]
        self.hah, self.period, self.pol = bool(k6.high_active_high), int(k6.period), int(k6.pol_mask)
        self._one = np.ones(1, dtype=bool)

    def _numpy(self, st, counter, idx_valid, idx_cap, faults, t_edge, t_now) -> dict:
        arr = lambda v: np.array([v], dtype=np.int64)  # noqa: E731
        return self.ref.step(st, {"counter": arr(counter), "idx_valid": np.array([bool(idx_valid)]),
                                  "idx_cap": arr(idx_cap), "faults": arr(faults), "t_edge": arr(t_edge),
                                  "t_now": arr(t_now)}, self._one)

    def __call__(self, st, counter, idx_valid, idx_cap, faults, t_edge, t_now) -> dict:
        if self.levels:
            return self._numpy(st, counter, idx_valid, idx_cap, faults, t_edge, t_now)
        fk, tmo = self.fk, self.timeout
        raw = counter & 0xFFFF
        a_age = st["cmd_age"]
        age = int(a_age[0])
        a_age[0] = min(age + 1, tmo + 1)
        fault = faults != 0 or age >= tmo
        if fk.modulus < 65536 and raw >= fk.modulus:
            fault = True
        if fault:
            ff = st["fast_faults"]
            ff[0] = int(ff[0]) | faults
        ang = int(st["ang"][0])
        C = fk.cpr
        if fk.form == "abs":
            y = (ang + fk.ku * raw) & 0xFFFFFFFF
        else:
            dl = (raw - (ang & 0xFFFF)) & 0xFFFF
            if dl >= 0x8000:
                dl -= 0x10000
            y = (ang >> 16) + fk.ks * dl + fk.bias
        if fk.pow2:
            e = y & fk.mask
        else:
            e = y - ((y * fk.recip) >> 32) * C
            if e >= C:
                e -= C
        pat = int(st["pat"][0])
        if pat >= P_POS:   # P_POS, P_NEG, P_ALIGN_POS, P_ALIGN_NEG: a drive entry
            sec = int(st["pub_sec"][0]) if pat >= P_ALIGN_POS else self.sector_lut[e]
            neg = 1 if pat == P_NEG or pat == P_ALIGN_NEG else 0
            states = self.tab[neg][min(max(sec, 0), 5)]
            flags = OUT_LIMIT if int(st["pub_lim"][0]) != 0 else 0
            duty = int(st["pub_duty"][0])
        elif pat == P_BRAKE:
            sec, states, flags, duty = self.sector_lut[e], ALL_LOW, OUT_BRAKE, 0
        else:
            sec, states, flags, duty = self.sector_lut[e], 0, OUT_COAST, 0
        if fault:
            states, flags, sec, duty = 0, OUT_COAST | OUT_FAULT, NO_SECTOR, 0
        prev = st["six"]["prev"]
        x = states ^ int(prev[0])
        if x & (x >> 1) & 0x15:
            states, flags, sec, duty = 0, OUT_COAST | OUT_DT_GUARD, NO_SECTOR, 0
        prev[0] = states
        if self.hah:
            on, off = duty, 0
        else:
            on, off = self.period - duty, self.period
        return {"cmp0": on if states & 3 == PWM else off, "cmp1": on if (states >> 2) & 3 == PWM else off,
                "cmp2": on if (states >> 4) & 3 == PWM else off, "states": states,
                "pins": (states & 0x2A) ^ self.pol, "sector": sec, "flags": flags, "duty": duty,
                "elec": (int(st["elec_fast"][0]) + int(st["corr"][0])) % self.cpr, "angle": e}


def scalar_fast_step(drive: DriveReference) -> ScalarCommutationStep:
    """The ``fast_step=`` factory of ``annfw.hil.drive_sim.DrivePeriods``: the scalar fast step of ``drive``."""
    return ScalarCommutationStep(drive)
