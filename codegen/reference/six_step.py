"""Bit-exact Python references of the ``six_step`` and ``hall`` blocks
(firmware_templates/six_step.*.j2, hall.*.j2).  Vectorised over a batch on axis 0.

Phase states are packed two bits per phase (U bits 0-1, V bits 2-3, W bits 4-5):
FLOAT = 0 (both switches off), PWM = 1 (high side switches at the duty), LOW = 2
(low side on).  Constants come from ``params.constants()`` of
:class:`annfw.codegen.checks.six_step.SixStepParams` / :class:`annfw.codegen.checks.hall.HallParams`.
docs/six-step.md describes the table, the sector origin and the rounding.
"""

from __future__ import annotations

import numpy as np

from .. import fixed

FLOAT, PWM, LOW = 0, 1, 2
NO_SECTOR = 0xFF
# input flags
IN_FAULT, IN_SENSOR_INVALID, IN_BRAKE = 1, 2, 4
# output flags
OUT_COAST, OUT_BRAKE, OUT_FAULT, OUT_LIMIT, OUT_DT_GUARD = 1, 2, 4, 8, 16
ALL_LOW = LOW | LOW << 2 | LOW << 4
OUT_FIELDS = ("cmp0", "cmp1", "cmp2", "states", "pins", "sector", "flags", "duty")


class SixStepReference:
    """Sector from the electrical angle, commutation table, duty, dead-time guard, coast and brake."""

    def __init__(self, params):
        self.params = params
        self.k = params.constants()

    def init_state(self, batch: int) -> dict[str, np.ndarray]:
        return {"prev": np.zeros(batch, dtype=np.int64)}

    def reset(self, st, mask=None):
        st["prev"] = np.where(mask, 0, st["prev"]) if mask is not None else np.zeros_like(st["prev"])

    def sector(self, elec):
        """Sector 0..5 of electrical angle 0..CPR-1: (number of thresholds <= elec) mod 6."""
        elec = np.asarray(elec, dtype=np.int64)
        s = np.zeros_like(elec)
        for t in self.k.thresholds[:5]:
            s += elec >= t
        return np.where(elec >= self.k.thresholds[5], 0, s)

    def drive(self, st, sector, cmd, in_flags):
        """One commutation step from a sector (0..5, else invalid).  Returns the output fields."""
        k = self.k
        sector = np.asarray(sector, dtype=np.int64)
        cmd = np.asarray(cmd, dtype=np.int64)
        in_flags = np.asarray(in_flags, dtype=np.int64)
        invalid = (sector > 5) | (sector < 0) | ((in_flags & (IN_FAULT | IN_SENSOR_INVALID)) != 0)
        brake = ~invalid & ((in_flags & IN_BRAKE) != 0)
        idle = ~invalid & ~brake & (cmd == 0)
        run = ~invalid & ~brake & ~idle
        mag = np.abs(cmd)
        d = fixed.rshift_round(mag * k.period, 15)
        lim = (d < k.duty_min) | (d > k.duty_max)
        d = fixed.clamp(d, k.duty_min, k.duty_max)
        neg = (cmd < 0).astype(np.int64)
        sec = np.clip(sector, 0, 5)
        states = np.where(run, k.table[neg, sec], np.where(brake, ALL_LOW, 0))
        flags = np.where(invalid, OUT_COAST | OUT_FAULT, np.where(brake, OUT_BRAKE, np.where(idle, OUT_COAST, 0)))
        flags = flags | np.where(run & lim, OUT_LIMIT, 0)
        # dead-time guard: a phase going PWM <-> LOW floats for one step
        c = states ^ st["prev"]
        conflict = c & (c >> 1) & 0x15
        states = states & ~(conflict * 3)
        flags = flags | np.where(conflict != 0, OUT_DT_GUARD, 0)
        st["prev"] = states
        ph = [(states >> (2 * x)) & 3 for x in range(3)]
        any_pwm = (ph[0] == PWM) | (ph[1] == PWM) | (ph[2] == PWM)
        duty = np.where(any_pwm, d, 0)
        on = duty if k.high_active_high else k.period - duty
        off = 0 if k.high_active_high else k.period
        out = {f"cmp{x}": np.where(ph[x] == PWM, on, off) for x in range(3)}
        logical = sum(np.where(ph[x] == LOW, 1 << (2 * x + 1), 0) for x in range(3))
        out["states"] = states
        out["pins"] = logical ^ k.pol_mask
        out["sector"] = np.where((sector > 5) | (sector < 0), NO_SECTOR, sector)
        out["flags"] = flags
        out["duty"] = duty
        return out

    def commutate(self, st, elec, cmd, in_flags):
        """One commutation step from the electrical angle (0..CPR-1; anything else is an invalid sensor)."""
        elec = np.asarray(elec, dtype=np.int64)
        sec = np.where(elec < self.k.cpr, self.sector(np.minimum(elec, self.k.cpr - 1)), NO_SECTOR)
        return self.drive(st, sec, cmd, in_flags)

    def run(self, elec, cmd, flags):
        """Sequences (batch, steps); flags bit 15 resets the state first.  Returns {field: (batch, steps)}."""
        batch, steps = elec.shape
        st = self.init_state(batch)
        out = {f: np.empty((batch, steps), dtype=np.int64) for f in OUT_FIELDS}
        for j in range(steps):
            self.reset(st, (flags[:, j] & 0x8000) != 0)
            o = self.commutate(st, elec[:, j], cmd[:, j], flags[:, j] & 0xFF)
            for f in OUT_FIELDS:
                out[f][:, j] = o[f]
        return out


HALL_FIELDS = OUT_FIELDS + ("fault", "invalid_count")


class HallReference:
    """Hall code -> sector map in front of the six-step drive; codes 0 and 7 coast and raise a fault."""

    def __init__(self, hall_params, six_params):
        self.params = hall_params
        self.k = hall_params.constants()
        self.six = SixStepReference(six_params)

    def init_state(self, batch: int) -> dict[str, np.ndarray]:
        st = self.six.init_state(batch)
        st["fault"] = np.zeros(batch, dtype=np.int64)
        st["invalid_count"] = np.zeros(batch, dtype=np.int64)
        return st

    def reset(self, st, mask):
        for key in ("prev", "fault", "invalid_count"):
            st[key] = np.where(mask, 0, st[key])

    def clear_fault(self, st, mask):
        st["fault"] = np.where(mask, 0, st["fault"])

    def sector(self, code):
        code = np.asarray(code, dtype=np.int64)
        return np.where((code >= 0) & (code <= 7), self.k.sector_of_code[np.clip(code, 0, 7)], NO_SECTOR)

    def commutate(self, st, code, cmd, in_flags):
        sec = self.sector(code)
        bad = sec == NO_SECTOR
        st["fault"] = np.where(bad, 1, st["fault"])
        st["invalid_count"] = np.where(bad & (st["invalid_count"] < 0xFFFF), st["invalid_count"] + 1,
                                       st["invalid_count"])
        in_flags = np.where(bad, np.asarray(in_flags) | IN_SENSOR_INVALID, in_flags)
        out = self.six.drive(st, sec, cmd, in_flags)
        out["fault"] = st["fault"].copy()
        out["invalid_count"] = st["invalid_count"].copy()
        return out

    def run(self, code, cmd, flags):
        """Sequences (batch, steps); flags bit 15 resets, bit 14 clears the fault, first."""
        batch, steps = code.shape
        st = self.init_state(batch)
        out = {f: np.empty((batch, steps), dtype=np.int64) for f in HALL_FIELDS}
        for j in range(steps):
            self.reset(st, (flags[:, j] & 0x8000) != 0)
            self.clear_fault(st, (flags[:, j] & 0x4000) != 0)
            o = self.commutate(st, code[:, j], cmd[:, j], flags[:, j] & 0xFF)
            for f in HALL_FIELDS:
                out[f][:, j] = o[f]
        return out
