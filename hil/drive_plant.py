"""The calibrated rack (``annfw.models.eps_rack.EpsRack``) behind the composed drive's HAL.

:class:`CalibratedRack` has the interface of :class:`annfw.hil.drive_plant.ScalarRack`
(the scalar twin of the randomised test plant ``annfw.codegen.checks.control_step.RackPlant``),
so the per-period loop of :mod:`annfw.hil.drive_sim` (``annfw sim eps``) and the
drive PIL of :mod:`annfw.hil.drive_target` (``annfw hil --sim --mode pil``) run either:

* ``step(states, duty)``: the firmware's six-step outputs of one commutation step
  (phase states packed two bits per phase, U bits 0-1: FLOAT 0, PWM 1, LOW 2; the
  duty in PWM timer ticks of ``pwm_period_ticks``) held for one fast period ``dt``.
  The rack is advanced by :meth:`EpsRack.run_commutated` at its phase rate (20 kHz,
  one sub-step per PWM period): per PWM period the terminal voltages are averaged
  exactly (complementary PWM: a PWM phase sits at ``duty / period * v_bus`` on
  average, LOW at 0, FLOAT through the body diodes), as eps_rack documents.
  Dead time is not modelled (48 ticks of 2400, 2 % of the period).  Returns
  ``(index crossed, captured counter)`` as ScalarRack does.
* HAL readings at the current instant: ``counter()`` (the 16-bit quadrature timer,
  ``direction`` applied, 0 at the physical count 0), ``current_ma()`` (the largest
  phase current, the one the shunt of the conducting pair sees), ``abs_q(af)`` (the
  absolute steering angle, ``homing = "absolute"``), ``t_edge`` / ``t_ticks`` (the
  capture timer at ``capture_hz``: now, and the last encoder edge to the PWM period
  it happened in) and the index capture when the board has an index (the index
  sits at physical count ``index_count`` modulo the counts per revolution).

The rack starts at rest at ``theta_s0_deg`` (0 deg: the ``annfw sim`` steps start
from rest at 0), with the board's electrical offset (``EpsRackParams.from_board``).
"""

from __future__ import annotations

import math
from typing import Any

from annfw.models.eps_rack import DEG, TWO_PI, EpsRack, EpsRackParams, Phase, _mech_advance

# firmware phase state (codegen/reference/six_step.py: FLOAT 0, PWM 1, LOW 2) -> eps_rack Phase
_PHASE = (Phase.FLOAT, Phase.PWM, Phase.LOW, Phase.FLOAT)
_K6 = 6.0 / math.pi   # trapezoid()'s scale, the same double

PLANTS = ("calibrated", "test")


class CalibratedRack:
    """One calibrated rack with the ScalarRack interface (see the module docstring)."""

    def __init__(self, fw: Any, dt: float, params: EpsRackParams | None = None, theta_s0_deg: float = 0.0):
        b = fw.board
        if fw.drive.enc_input != "counter":
            raise ValueError("the calibrated rack feeds a hardware counter (encoder.input = \"counter\")")
        self.p = params or EpsRackParams.from_board(b)
        self.rack = EpsRack(self.p, theta_s0_deg=theta_s0_deg)
        self.dt = float(dt)
        self.cpr, self.gear, self.period = b.counts_per_rev, b.gear_ratio, b.pwm_period_ticks
        self.modulus, self.dirn = b.counter_modulus, b.direction
        self.index = bool(b.index_present)
        self.idx_at = int(b.index_count)
        self.ticks = int(round(self.dt * b.capture_hz))
        self.sub = max(1, int(round(self.dt * self.p.phase_rate_hz)))   # PWM periods per fast step
        self.sub_ticks = [int(round(j * self.ticks / self.sub)) for j in range(self.sub + 1)]
        self.t_ticks = 0
        self.t_edge = 0
        self.cnt = self.rack.encoder_count
        p = self.p
        h = self.dt / self.sub
        # EpsRack._phase_loop's constants for this step length
        self._loop = (self.sub, h, 1.0 + h * p.r_phase / p.l_phase, h / p.l_phase, self.rack._consts, p.pole_pairs,
                      p.theta_e_offset_deg * DEG, p.ke_phase, p.encoder_cpr)
        self.torque = 0.0

    # --- state (ScalarRack's names) ----------------------------------------------
    @property
    def th(self) -> float:
        """Motor angle (rad)."""
        return self.rack.state.theta_m

    @property
    def w(self) -> float:
        return self.rack.state.omega_m

    @property
    def i(self) -> float:
        """The largest phase current (A, signed)."""
        ia, ib, ic = self.rack.state.i_abc
        return max((ia, ib, ic), key=abs)

    # --- HAL readings -------------------------------------------------------------
    def count(self) -> int:
        return self.rack.encoder_count

    def counter(self) -> int:
        c = self.cnt if self.dirn > 0 else -self.cnt
        return c % self.modulus

    def current_ma(self) -> int:
        return round(abs(self.i) * 1000)

    def steer_deg(self) -> float:
        return self.rack.steering_angle_deg

    def measured_deg(self) -> float:
        """The steering angle the encoder resolves (deg), as ``annfw sim --float`` measures it."""
        return self.cnt * self.p.deg_per_count

    def abs_q(self, af: float) -> int:
        return min(max(round(self.steer_deg() * af), -32768), 32767)

    # --- one fast period ----------------------------------------------------------
    def step(self, states: int, duty: int) -> tuple[bool, int]:
        """Hold the phase outputs for dt; returns (index crossed, captured counter).

        ``EpsRack.step_phases(states, duties, dt)`` operation for operation (its
        ``_phase_loop`` with the outputs fixed, the same module functions in the same
        order, so bit-identical: tests/hil/test_drive_sim.py), with the encoder
        count followed per PWM period for the edge timestamp."""
        rk = self.rack
        s = rk.state
        st = [int(_PHASE[states & 3]), int(_PHASE[(states >> 2) & 3]), int(_PHASE[(states >> 4) & 3])]
        d = min(max(duty / self.period, 0.0), 1.0)
        vb = self.p.v_bus
        v = min(max(float(d), 0.0), 1.0) * vb
        n, h, den, hl, c, pp, off, ke, k_cnt = self._loop
        th, w, ths, ws, stuck = s.theta_m, s.omega_m, s.theta_s, s.omega_s, (s.stuck, s.motor_stuck)
        ia, ib, ic = s.i_abc
        tm = 0.0
        old = self.cnt
        cnt, edge = old, -1
        floor = math.floor
        s0, s1, s2 = st
        rigid = not c[0] and not c[8]  # inlined: the plain centring law (a peak goes through _mech_advance)
        if rigid:
            g, kc_, kmax = c[1], c[5], c[6]
            inv_j, tc_pos, tc_neg, ts, wss, b_v, lim, stribeck, exp_ = c[7]
            rs = stuck[0]
            tanh, copysign = math.tanh, math.copysign
        vp = v
        k6 = _K6
        for j in range(n):
            te = pp * th + off
            # trapezoid() of the three phases, inlined
            x = (te % TWO_PI) * k6
            fa = x if x < 1.0 else 1.0 if x < 5.0 else 6.0 - x if x < 7.0 else -1.0 if x < 11.0 else x - 12.0
            x = ((te - 2.0943951023931953) % TWO_PI) * k6
            fb = x if x < 1.0 else 1.0 if x < 5.0 else 6.0 - x if x < 7.0 else -1.0 if x < 11.0 else x - 12.0
            x = ((te - 4.1887902047863905) % TWO_PI) * k6
            fc = x if x < 1.0 else 1.0 if x < 5.0 else 6.0 - x if x < 7.0 else -1.0 if x < 11.0 else x - 12.0
            kw = ke * w
            e0, e1, e2 = kw * fa, kw * fb, kw * fc
            # _phase_currents(st, v_pwm, vb, (ia, ib, ic), (e0, e1, e2), den, hl), inlined on scalars
            o0 = o1 = o2 = False
            if s0 == 2:
                v0 = vp
            elif s0 == 1 or ia > 0.0:
                v0 = 0.0
            elif ia < 0.0:
                v0 = vb
            else:
                v0, o0 = 0.0, True
            if s1 == 2:
                v1 = vp
            elif s1 == 1 or ib > 0.0:
                v1 = 0.0
            elif ib < 0.0:
                v1 = vb
            else:
                v1, o1 = 0.0, True
            if s2 == 2:
                v2 = vp
            elif s2 == 1 or ic > 0.0:
                v2 = 0.0
            elif ic < 0.0:
                v2 = vb
            else:
                v2, o2 = 0.0, True
            nopen = o0 + o1 + o2
            full = True
            if nopen == 1:
                if o0:
                    vx = 0.5 * (v1 + v2 - e1 - e2) + e0
                elif o1:
                    vx = 0.5 * (v0 + v2 - e0 - e2) + e1
                else:
                    vx = 0.5 * (v0 + v1 - e0 - e1) + e2
                if vx > vb or vx < 0.0:
                    vx = vb if vx > vb else 0.0
                    if o0:
                        v0 = vx
                    elif o1:
                        v1 = vx
                    else:
                        v2 = vx
                else:
                    full = False
                    if o0:
                        ip = (ib + hl * 0.5 * ((v1 - e1) - (v2 - e2))) / den
                        if (s1 == 0 and ip * ib < 0.0) or (s2 == 0 and -ip * ic < 0.0):
                            ip = 0.0
                        ia, ib, ic = 0.0, ip, -ip
                    elif o1:
                        ip = (ia + hl * 0.5 * ((v0 - e0) - (v2 - e2))) / den
                        if (s0 == 0 and ip * ia < 0.0) or (s2 == 0 and -ip * ic < 0.0):
                            ip = 0.0
                        ia, ib, ic = ip, 0.0, -ip
                    else:
                        ip = (ia + hl * 0.5 * ((v0 - e0) - (v1 - e1))) / den
                        if (s0 == 0 and ip * ia < 0.0) or (s1 == 0 and -ip * ib < 0.0):
                            ip = 0.0
                        ia, ib, ic = ip, -ip, 0.0
            elif nopen >= 2:
                full = False
                ia, ib, ic = 0.0, 0.0, 0.0
            if full:
                vn = (v0 + v1 + v2 - e0 - e1 - e2) / 3.0
                n0 = (ia + hl * (v0 - vn - e0)) / den
                n1 = (ib + hl * (v1 - vn - e1)) / den
                n2 = (ic + hl * (v2 - vn - e2)) / den
                b0 = s0 == 0 and n0 * ia <= 0.0
                b1 = s1 == 0 and n1 * ib <= 0.0
                b2 = s2 == 0 and n2 * ic <= 0.0
                if b0 or b1 or b2:
                    if b0:
                        n0 = 0.0
                    if b1:
                        n1 = 0.0
                    if b2:
                        n2 = 0.0
                    nf = 3 - (b0 + b1 + b2)
                    if nf < 2:
                        n0, n1, n2 = 0.0, 0.0, 0.0
                    else:
                        res = (n0 + n1 + n2) / nf
                        if not b0:
                            n0 -= res
                        if not b1:
                            n1 -= res
                        if not b2:
                            n2 -= res
                ia, ib, ic = n0, n1, n2
            tm = ke * (fa * ia + fb * ib + fc * ic)
            if rigid:
                # _mech_advance of a rigid rack with its _mech_substep, inlined
                tq = tm - (kc_ * th if kmax == math.inf else kmax * tanh(kc_ * th / kmax))
                if rs or w == 0.0:
                    if abs(tq) <= ts:
                        w = 0.0
                        rs = True
                    else:
                        w = h * inv_j * (tq - copysign(ts, tq))
                        rs = False
                else:
                    if w > 0.0:
                        tf = tc_pos
                    else:
                        tf = tc_neg
                    if stribeck:
                        xs = w / wss
                        tf = tf + (ts - tf) * exp_(-xs * xs)
                    tf = copysign(tf, w) + b_v * w
                    w_new = w + h * inv_j * (tq - tf)
                    if w_new * w <= 0.0:
                        w_new = 0.0
                        rs = abs(tq) <= ts
                    w = w_new
                th = th + h * w
                if th > lim:
                    th, w, rs = lim, 0.0, tq >= 0.0 or abs(tq) <= ts
                elif th < -lim:
                    th, w, rs = -lim, 0.0, tq <= 0.0 or abs(tq) <= ts
            else:
                th, w, ths, ws, stuck = _mech_advance(th, w, ths, ws, stuck, tm, h, c)
            k = floor(th / TWO_PI * k_cnt)
            if k != cnt:
                cnt, edge = k, j + 1
        if rigid:
            ths, ws, stuck = th / g, w / g, (rs, False)
        s.theta_m, s.omega_m, s.theta_s, s.omega_s = th, w, ths, ws
        s.stuck, s.motor_stuck = stuck
        s.i_abc = [ia, ib, ic]
        rk.torque_m = tm
        rk.t += n * h
        t0 = self.t_ticks
        self.t_ticks = (t0 + self.ticks) & 0xFFFFFFFF
        if edge >= 0:
            self.t_edge = (t0 + self.sub_ticks[edge]) & 0xFFFFFFFF
        new = cnt
        self.cnt = new
        self.torque = tm
        if not self.index:
            return False, 0
        a = (old - self.idx_at) // self.cpr
        bn = (new - self.idx_at) // self.cpr
        bc = self.idx_at + self.cpr * max(a, bn)
        c = bc if self.dirn > 0 else -bc
        return a != bn, c % self.modulus


def make_drive_plant(fw: Any, kind: str, dt: float, seed: int = 0) -> Any:
    """The rack behind the drive's HAL: ``"calibrated"`` (:class:`CalibratedRack`, the
    calibrated physics of models/eps_rack.py, from rest at 0 deg), an ``EpsRackParams``
    (:class:`CalibratedRack` with those physics: ``annfw sim eps --no-stribeck``, rack variants)
    or ``"test"`` (the randomised test plant of the drive vectors, ``RackPlant`` drawn from
    ``seed``, as :class:`annfw.hil.drive_plant.ScalarRack`).  Any object with that interface is passed through."""
    if isinstance(kind, EpsRackParams):
        return CalibratedRack(fw, dt, kind)
    if not isinstance(kind, str):
        return kind
    if kind == "calibrated":
        return CalibratedRack(fw, dt)
    if kind == "test":
        import numpy as np

        from annfw.codegen.checks.control_step import RackPlant
        return ScalarRack(RackPlant(fw, np.random.default_rng(seed), 1, dt))
    raise ValueError(f"plant must be one of {', '.join(PLANTS)}, not {kind!r}")


# --- the test plant, scalar ---
_PWM, _LOW = 1, 2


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
        from annfw.codegen.checks.control_step import KE_PHASE, R_PHASE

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
        n_hi = (ph[0] == _PWM) + (ph[1] == _PWM) + (ph[2] == _PWM)
        n_lo = (ph[0] == _LOW) + (ph[1] == _LOW) + (ph[2] == _LOW)
        cond = n_hi == 1 and n_lo == 1
        if cond:
            te = self.theta_e_deg()
            k = (_backemf(te), _backemf(te - 120.0), _backemf(te - 240.0))
            kd = (k[ph.index(_PWM)] - k[ph.index(_LOW)]) * self.ke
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
