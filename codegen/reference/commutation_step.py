"""Bit-exact Python reference of the fast ``annfw_commutation_step`` (firmware_templates/drive.c.j2).

One call per PWM period (or encoder edge), in the highest-priority interrupt:

1. the HAL's hardware counter (and a latched index capture) into the encoder block;
2. the control step's mailboxes: a position preset (homing) and the speed sample;
3. the HAL's fault inputs, latched into ``fast_faults`` for the control step;
4. the command word, read once; a word whose sequence number has not changed
   for ``fast_timeout`` calls (the control loop died) coasts;
5. electrical angle (encoder block + the start-up alignment correction) ->
   six_step block -> phase states and compare values to the HAL.

State and composition: :class:`codegen.reference.control_step.DriveReference`
(this module adds the fast step to it, see :func:`commutation_step`).
"""

from __future__ import annotations

import numpy as np

from .control_step import ALIGN_SECTORS, M_ALIGN, M_BRAKE, M_COAST, DriveReference, _m
from .six_step import IN_BRAKE, IN_FAULT, IN_SENSOR_INVALID

AGE_MAX = 0xFFFF


def v2cmd(plan, u):
    """Command (u LSB, volts) -> six_step command (Q15 of the supply voltage), saturated to +-32767."""
    from .. import fixed
    return fixed.clamp(fixed.rshift_round(np.asarray(u, dtype=np.int64) * plan.v2c_k, plan.v2c_s), -32767, 32767)


class CommutationStepReference:
    """The fast step of a :class:`DriveReference` (same state dict)."""

    def __init__(self, drive: DriveReference):
        self.drive = drive
        self.plan = drive.plan

    def step(self, st, hal: dict, mask=None) -> dict:
        """One fast step where ``mask``.  ``hal``: counter, idx_valid, idx_cap, faults, t_edge, t_now.
        Returns the six_step outputs (for every instance; meaningful where mask)."""
        d, p = self.drive, self.plan
        E, S = d.enc, d.six
        n = st["cmd"].shape[0]
        m = _m(mask, n)
        w = lambda key, v: st.__setitem__(key, np.where(m, v, st[key]))  # noqa: E731
        es = st["enc"]
        was = (es["flags"] & 4) != 0
        if p.enc_input == "levels":
            # hal["counter"] carries the levels (bit 1 A, bit 0 B, bit 2 I): the step first with the
            # index line unchanged, then the index edge, so the homing pulse can be told apart
            abi = np.asarray(hal["counter"], dtype=np.int64) & 7
            E.update_levels(es, (abi & 3) | (es["last_ab"] & 4), m)
            e0, p0 = E.elec_angle(es), E.position(es)
            E.update_levels(es, abi, m)
            im = m
        else:
            E.update_counter(es, hal["counter"], m)
            im = m & (np.asarray(hal["idx_valid"]) != 0)
            e0, p0 = E.elec_angle(es), E.position(es)
            E.index_capture(es, hal["idx_cap"], im)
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
        have_raw = (es["flags"] & (1 if p.enc_input == "levels" else 2)) != 0
        flags = flags | np.where(have_raw, 0, IN_SENSOR_INVALID)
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
