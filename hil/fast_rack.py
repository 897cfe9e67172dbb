"""A scalar twin of the drive check's rack (``codegen.checks.control_step.RackPlant``) for PIL.

``RackPlant`` is vectorised for the verify runs (thousands of racks); a PIL session
drives one, and numpy at batch size 1 costs more than the physics.  :class:`ScalarRack`
takes over the state and the drawn parameters of a one-rack ``RackPlant`` and steps it
with Python floats, operation for operation in the same order, so every state value,
HAL input and index capture is bit-identical to ``RackPlant``'s
(``tests/hil/test_fast_pil.py`` steps both side by side).
"""

from __future__ import annotations

import math
from typing import Any

PWM, LOW = 1, 2


def _backemf(t0: float) -> float:
    """codegen.checks.six_step.backemf_shape for one angle (same operations)."""
    t = (t0 + 180.0) % 360.0 - 180.0
    a = abs(t)
    if a <= 30:
        return -t / 30.0
    s = 1.0 if t > 0 else (-1.0 if t < 0 else 0.0)
    if a <= 150:
        return -s
    return s * (a - 180.0) / 30.0


class ScalarRack:
    """One rack with the RackPlant interface that run_drive_pil uses, in scalars."""

    def __init__(self, plant: Any):
        from codegen.checks.control_step import KE_PHASE, R_PHASE

        if plant.n != 1:
            raise ValueError("ScalarRack takes over a one-rack RackPlant")
        self.ke, self.r2 = KE_PHASE, 2 * R_PHASE
        self.dt = float(plant.dt)
        self.cpr, self.P, self.gear = plant.cpr, plant.P, plant.gear
        self.vbus, self.period = plant.vbus, plant.period
        self.modulus, self.dirn = plant.modulus, plant.dirn
        self.stop_lo, self.stop_hi = plant.stop_lo, plant.stop_hi
        self.J, self.tc = float(plant.J[0]), float(plant.tc[0])
        self.th, self.w, self.i = float(plant.th[0]), float(plant.w[0]), float(plant.i[0])
        self.e_off = float(plant.e_off[0])
        self.c0, self.idx_at = int(plant.c0[0]), int(plant.idx_at[0])
        self.t_ticks, self.t_edge = int(plant.t_ticks[0]), int(plant.t_edge[0])
        self.cnt = int(plant.cnt[0])
        self.w_max = float(plant.w_max)
        self.ticks = int(round(self.dt * plant.fw.board.capture_hz))
        self.torque = 0.0

    def count(self) -> int:
        return math.floor(self.th / (2 * math.pi) * self.cpr)

    def counter(self) -> int:
        c = self.cnt if self.dirn > 0 else -self.cnt
        return (c + self.c0) % self.modulus

    def theta_e_deg(self) -> float:
        return (self.th * self.P * 180.0 / math.pi + self.e_off) % 360.0

    def current_ma(self) -> int:
        return round(abs(self.i) * 1000)

    def steer_deg(self) -> float:
        return math.degrees(self.th / self.gear)

    def abs_q(self, af: float) -> int:
        return min(max(round(self.steer_deg() * af), -32768), 32767)

    def step(self, states: int, duty: int) -> tuple[bool, int]:
        """Advance by dt driven by the phase states and duty; returns (index crossed, captured counter)."""
        ph = (states & 3, (states >> 2) & 3, (states >> 4) & 3)
        n_hi = (ph[0] == PWM) + (ph[1] == PWM) + (ph[2] == PWM)
        n_lo = (ph[0] == LOW) + (ph[1] == LOW) + (ph[2] == LOW)
        cond = n_hi == 1 and n_lo == 1
        if cond:
            te = self.theta_e_deg()
            k = (_backemf(te), _backemf(te - 120.0), _backemf(te - 240.0))
            kd = (k[ph.index(PWM)] - k[ph.index(LOW)]) * self.ke
        else:
            kd = 0.0 * self.ke
        v = float(duty) / self.period * self.vbus
        r2, dt, J = self.r2, self.dt, self.J
        damp = kd * kd / r2 + ((2 * self.ke) ** 2 / (2 * r2) if n_lo == 3 else 0.0)
        w = (self.w + dt / J * kd * v / r2) / (1 + dt / J * damp)
        x = abs(w) - self.tc * dt / J
        x = x if x >= 0.0 else 0.0
        x = x if x <= self.w_max else self.w_max
        w = (1.0 if w > 0 else (-1.0 if w < 0 else 0.0)) * x
        i = (v - kd * w) / r2 if cond else 0.0
        th = self.th + w * dt
        hit = th < self.stop_lo or th > self.stop_hi
        if hit:
            th = self.stop_lo if th < self.stop_lo else self.stop_hi
            w = 0.0
        self.th, self.w, self.i = th, w, i
        self.torque = kd * i
        old = self.cnt
        self.cnt = self.count()
        self.t_ticks = (self.t_ticks + self.ticks) & 0xFFFFFFFF
        if self.cnt != old:
            self.t_edge = (self.t_ticks - self.ticks // 3) & 0xFFFFFFFF
        a = (old - self.idx_at) // self.cpr
        bn = (self.cnt - self.idx_at) // self.cpr
        bc = self.idx_at + self.cpr * max(a, bn)
        c = bc if self.dirn > 0 else -bc
        return a != bn, (c + self.c0) % self.modulus
