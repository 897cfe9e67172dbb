"""EPS rack simulator: a 12 V six-step BLDC, a 26:1 gear, the rack, friction and end stops.

Physics, not a transfer function (``000_3e97e16e7bdeaa94.txt`` Sec. II and Table 1;
issue 4).  Parameters and their sources are in :class:`EpsRackParams` and
``docs/plants.md``.

Coordinates
-----------
``theta_m`` is the motor shaft angle (rad), ``theta_s = theta_m / gear`` the
steering (wheel) angle (with the optional compliance, the rack's own angle).  Positive is clockwise (the paper's sign).  The
encoder sits on the motor shaft (AS5247U over ABI): the quadrature counter
reads ``floor(theta_m / 2 pi * cpr)`` counts.  The electrical angle is
``theta_e = pole_pairs * theta_m + theta_e_offset``.

Back-EMF convention: phase A's trapezoidal back-EMF is at its positive flat top
for ``theta_e`` in [30 deg, 150 deg] (in phase with ``sin theta_e``); B and C lag by
120 deg and 240 deg.  :func:`six_step_outputs` is the matching ideal commutation.

Two ways to drive it
--------------------
(a) :meth:`EpsRack.step_phases`: per phase one of PWM-high (duty d), LOW or
    FLOAT, as the firmware's commutation produces them.  PWM is
    complementary (synchronous rectification), so a PWM phase's terminal is
    at ``v_bus`` for ``d`` of the period and at 0 for the rest whatever the
    current's sign; its average is ``d * v_bus``.  The winding is linear (R, L,
    back-EMF constant over a period much shorter than L/R), so the cycle
    average of the current obeys exactly the circuit with averaged terminal
    voltages: that average is what is integrated.  A FLOAT phase carrying
    current conducts through a body diode (ideal, no drop) until its current
    reaches zero, then is open (its terminal follows the neutral plus its
    back-EMF).
(b) :meth:`EpsRack.step_voltage`: a signed average line voltage with ideal
    commutation: the conducting pair always faces the flat tops of the
    back-EMF, so the motor is the DC machine ``2L di/dt = v - 2R i - 2 k_e w``,
    torque ``2 k_e i``.  This is the fast path (calibration, training data).

Integration
-----------
The electrical time constant is ``L/R`` = 1.1 ms, the 400 Hz loop period
2.5 ms, so the current must be integrated well inside a control period (and
stick/slip events located to a fraction of it).  The fast path uses
10 kHz (25 sub-steps per control period, 11 per L/R): the current is
advanced by the exact exponential of its RL circuit with the speed frozen
over the sub-step, then the mechanics by semi-implicit Euler with a
Karnopp stick/slip friction model.  The phase path uses 20 kHz, one
sub-step per PWM period (the usual 20 kHz PWM), backward Euler on the
phase currents.

Friction (at the steering axis, N m)::

    T_f(w) = sign(w) * (T_c + (T_s - T_c) * exp(-(w / w_s)**2)) + b * w

with ``T_c`` direction dependent (``coulomb_pos_nm``, ``coulomb_neg_nm``);
while stuck it holds up to the breakaway torque (``T_s``, or ``T_c`` with the
Stribeck term switched off).  A centring torque (tie rods and tyres,
saturating like a tyre's aligning moment) pulls the rack to 0 deg.  End stops
at +-46 deg are hard and inelastic.  Optionally (``belt_nm_per_rad > 0``) the
motor and the rack are two masses coupled by the belt's compliance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Callable, Sequence

TWO_PI = 2.0 * math.pi
DEG = math.pi / 180.0


class Phase(IntEnum):
    """State of one half-bridge for the duration of a step."""

    FLOAT = 0  # both switches off (body diodes only)
    LOW = 1  # low-side switch on
    PWM = 2  # complementary PWM, high-side duty d


@dataclass(frozen=True)
class EpsRackParams:
    """Physical parameters; see docs/plants.md for sources and calibration."""

    # --- supply and drive (000 Table 1 and Sec. II-B: 12 VDC, PWM) -----------
    v_bus: float = 12.0  # V, supply
    v_limit: float = 12.0  # V, largest |average line voltage| the drive applies
    # --- motor (600 W, 8 poles, 2000 rpm; R, L, k_e assumed for that class) --
    pole_pairs: int = 4
    r_phase: float = 0.023  # ohm per phase (line-to-line 0.046)
    l_phase: float = 25e-6  # H per phase (L/R = 1.1 ms)
    ke_phase: float = 0.0222  # V s/rad per phase (flat top); 600 W out at 1950 rpm on 12 V
    j_motor: float = 1.5e-4  # kg m^2, rotor
    # --- gear and rack (26:1 motor to wheel, 000 Sec. II-A) ------------------
    gear: float = 26.0
    j_rack: float = 2.06  # kg m^2 at the steering axis (rack, pinion, pulley, tie rods, wheels)
    # --- friction at the steering axis --------------------------------------
    coulomb_pos_nm: float = 2.65  # N m, Coulomb level while turning clockwise (+)
    coulomb_neg_nm: float = 2.65  # N m, Coulomb level while turning counter-clockwise (-)
    static_nm: float = 5.44  # N m, Stribeck peak (breakaway) torque
    stribeck_rad_s: float = 0.25  # rad/s at the steering axis, Stribeck velocity
    viscous_nms: float = 0.61  # N m s/rad at the steering axis
    stribeck: bool = True  # False: no Stribeck term, breakaway = Coulomb
    # --- centring (tie rods and tyres, or the testbed's load) ----------------
    centring_nm_per_rad: float = 464.0  # N m/rad at the steering axis, restoring torque about 0 deg
    centring_max_nm: float = 150.0  # N m, saturation: T = T_max tanh(K theta / T_max) (tyre aligning torque)
    # optional peak (0 = off): beyond +-centring_peak_deg the centring torque falls from its value there
    # towards centring_fall of it over centring_fall_deg (a tyre's aligning moment past its peak slip angle)
    centring_peak_deg: float = 0.0
    centring_fall: float = 1.0
    centring_fall_deg: float = 5.0
    # --- drive-train compliance (HTD belt, gears, column) between the motor
    # (where the encoder sits) and the rack; 0 = rigid ------------------------
    belt_nm_per_rad: float = 0.0  # N m/rad at the steering axis
    belt_damping_nms: float = 0.0  # N m s/rad at the steering axis
    motor_coulomb_nm: float = 0.0  # N m at the motor shaft (bearings, helical gear), compliant model only
    motor_static_nm: float = 0.0  # N m at the motor shaft, breakaway (Stribeck peak)
    # --- end stops (000 Sec. II-A: +-46 deg) ---------------------------------
    stop_deg: float = 46.0
    end_stops: bool = True
    # --- encoder (AS5247U over ABI) -----------------------------------------
    encoder_cpr: int = 4096  # counts per motor revolution (x4 decoded)
    counter_modulus: int = 65536  # the hardware quadrature counter wraps here (16-bit timer)
    theta_e_offset_deg: float = 0.0  # electrical angle at encoder zero
    # --- integration ----------------------------------------------------------
    fast_rate_hz: float = 10_000.0
    phase_rate_hz: float = 20_000.0

    @property
    def j_total(self) -> float:
        """Inertia at the motor shaft (kg m^2)."""
        return self.j_motor + self.j_rack / self.gear**2

    @property
    def ke_line(self) -> float:
        """Line-to-line back-EMF constant on the flat top (V s/rad) = torque constant (N m/A)."""
        return 2.0 * self.ke_phase

    @property
    def deg_per_count(self) -> float:
        """Steering angle of one encoder count (deg)."""
        return 360.0 / (self.encoder_cpr * self.gear)

    @classmethod
    def from_board(cls, board, **overrides) -> "EpsRackParams":
        """The defaults with what a board file (``annfw.models.board.Board``) fixes: poles, encoder, gear, supply, stops.

        The mechanical stop is the board's steering limit plus its
        ``home_stop_offset_deg``; the electrical zero is the board's
        alignment offset (``theta_e = pp * 2 pi (count - offset) / cpr``).
        """
        stop = max(-board.steer_min_deg, board.steer_max_deg) + board.home_stop_offset_deg
        kw = dict(
            pole_pairs=board.pole_pairs,
            encoder_cpr=board.counts_per_rev,
            counter_modulus=board.counter_modulus,
            gear=board.gear_ratio,
            v_bus=board.supply_v,
            v_limit=board.supply_v,
            stop_deg=stop,
            theta_e_offset_deg=-360.0 * board.pole_pairs * board.align_offset_counts / board.counts_per_rev,
        )
        kw.update(overrides)
        return replace(cls(), **kw)

    def scaled(self, friction: float = 1.0, inertia: float = 1.0) -> "EpsRackParams":
        """A copy with every friction torque and both inertias multiplied (robustness studies)."""
        return replace(
            self,
            coulomb_pos_nm=self.coulomb_pos_nm * friction,
            coulomb_neg_nm=self.coulomb_neg_nm * friction,
            static_nm=self.static_nm * friction,
            viscous_nms=self.viscous_nms * friction,
            j_motor=self.j_motor * inertia,
            j_rack=self.j_rack * inertia,
        )


def trapezoid(theta_e: float) -> float:
    """Unit trapezoidal back-EMF shape of phase A: +1 on [30, 150] deg, -1 on [210, 330] deg."""
    x = (theta_e % TWO_PI) * (6.0 / math.pi)  # in units of 30 deg, [0, 12)
    if x < 1.0:
        return x
    if x < 5.0:
        return 1.0
    if x < 7.0:
        return 6.0 - x
    if x < 11.0:
        return -1.0
    return x - 12.0


# Six-step table matching :func:`trapezoid`.  Sector k covers theta_e in
# [30 + 60 k, 90 + 60 k) deg; entry = (phase driven high, phase driven low) for
# positive torque; negative torque swaps them.
SIX_STEP_TABLE: tuple[tuple[int, int], ...] = ((0, 1), (0, 2), (1, 2), (1, 0), (2, 0), (2, 1))


def sector_of(theta_e: float) -> int:
    """Six-step sector 0..5 of an electrical angle (rad)."""
    return int(((theta_e - math.pi / 6.0) % TWO_PI) // (math.pi / 3.0)) % 6


def six_step_outputs(theta_e: float, v_cmd: float, v_bus: float) -> tuple[tuple[Phase, Phase, Phase], tuple[float, float, float]]:
    """Ideal six-step commutation: phase states and duties for a signed line voltage.

    The float reference the firmware's commutation step is checked against.
    """
    hi, lo = SIX_STEP_TABLE[sector_of(theta_e)]
    if v_cmd < 0:
        hi, lo = lo, hi
    d = min(abs(v_cmd) / v_bus, 1.0)
    states = [Phase.FLOAT, Phase.FLOAT, Phase.FLOAT]
    duties = [0.0, 0.0, 0.0]
    states[hi], duties[hi] = Phase.PWM, d
    states[lo] = Phase.LOW
    return (states[0], states[1], states[2]), (duties[0], duties[1], duties[2])


@dataclass
class RackState:
    """Integrator state: motor angle and speed, line current (fast path), phase currents."""

    theta_m: float = 0.0
    omega_m: float = 0.0
    theta_s: float = 0.0  # rack (steering) angle, rad; theta_m / gear when rigid
    omega_s: float = 0.0
    stuck: bool = True  # rack side (or the single mass when rigid)
    motor_stuck: bool = True  # motor side, compliant model only
    i_line: float = 0.0
    i_abc: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])


class EpsRack:
    """The simulated rack.  Call :meth:`reset`, then advance with one of the two drive methods."""

    def __init__(self, params: EpsRackParams | None = None, theta_s0_deg: float = 0.0):
        self.p = params or EpsRackParams()
        self._theta_s0_deg = theta_s0_deg
        self.reset(theta_s0_deg)

    # ----------------------------------------------------------------- state
    def reset(self, theta_s_deg: float | None = None) -> None:
        """Rest at ``theta_s_deg`` (default: the construction angle), no current."""
        if theta_s_deg is None:
            theta_s_deg = self._theta_s0_deg
        self.state = RackState(theta_m=theta_s_deg * DEG * self.p.gear, theta_s=theta_s_deg * DEG)
        self._consts = self._mech_consts()
        self.t = 0.0
        self.torque_m = 0.0

    @property
    def motor_angle_rad(self) -> float:
        """True motor shaft angle (rad)."""
        return self.state.theta_m

    @property
    def steering_angle_deg(self) -> float:
        """True steering (rack) angle (deg)."""
        return self.state.theta_s / DEG

    @property
    def electrical_angle_rad(self) -> float:
        """Electrical angle in [0, 2 pi)."""
        return (self.p.pole_pairs * self.state.theta_m + self.p.theta_e_offset_deg * DEG) % TWO_PI

    @property
    def encoder_count(self) -> int:
        """Hardware quadrature counter position (counts, unbounded, 0 at theta_m = 0)."""
        return math.floor(self.state.theta_m / TWO_PI * self.p.encoder_cpr)

    @property
    def encoder_counter(self) -> int:
        """The hardware counter register: :attr:`encoder_count` modulo ``counter_modulus``."""
        return self.encoder_count % self.p.counter_modulus

    @property
    def encoder_abi(self) -> tuple[int, int, int]:
        """Levels of A, B and the index I (high on the first count of each revolution)."""
        c = self.encoder_count
        a, b = ((0, 0), (1, 0), (1, 1), (0, 1))[c & 3]
        return a, b, int(c % self.p.encoder_cpr == 0)

    @property
    def measured_angle_deg(self) -> float:
        """Steering angle as the encoder resolves it (deg)."""
        return self.encoder_count * self.p.deg_per_count

    # ------------------------------------------------------------- mechanics
    def _mech_consts(self) -> tuple:
        """Constants of :func:`_mech_advance`: motor side, rack side, compliance."""
        p = self.p
        g = p.gear
        ts = p.static_nm if p.stribeck else max(p.coulomb_pos_nm, p.coulomb_neg_nm)
        lim = p.stop_deg * DEG if p.end_stops else math.inf
        if p.belt_nm_per_rad > 0.0:
            # two masses at the steering axis: friction on the rack side only
            fr = (1.0 / p.j_rack, p.coulomb_pos_nm, p.coulomb_neg_nm, ts, p.stribeck_rad_s, p.viscous_nms, lim,
                  p.stribeck, math.exp)
            tsm = p.motor_static_nm if p.stribeck else p.motor_coulomb_nm
            fm = (1.0 / p.j_motor, p.motor_coulomb_nm, p.motor_coulomb_nm, max(tsm, p.motor_coulomb_nm),
                  p.stribeck_rad_s * g, 0.0, math.inf, p.stribeck, math.exp)
            return (True, g, fm, p.belt_nm_per_rad, p.belt_damping_nms, p.centring_nm_per_rad, p.centring_max_nm,
                    fr) + self._peak(1.0)
        # rigid: one mass at the motor shaft
        fr = (1.0 / p.j_total, p.coulomb_pos_nm / g, p.coulomb_neg_nm / g, ts / g, p.stribeck_rad_s * g,
              p.viscous_nms / (g * g), lim * g, p.stribeck, math.exp)
        return (False, g, 0.0, 0.0, 0.0, p.centring_nm_per_rad / (g * g), p.centring_max_nm / g, fr) + self._peak(g)

    def _peak(self, scale: float) -> tuple:
        """(peak,): the centring peak in the mechanics' angle units (``scale`` = gear on the rigid motor
        side), or ((),) without one."""
        p = self.p
        if p.centring_peak_deg <= 0.0:
            return ((),)
        return ((p.centring_peak_deg * DEG * scale, p.centring_fall, p.centring_fall_deg * DEG * scale),)

    # ------------------------------------------------------------ fast path
    def step_voltage(self, v_cmd: float, dt: float) -> None:
        """Advance ``dt`` seconds under a signed average line voltage, ideal commutation."""
        p = self.p
        n = max(1, int(round(dt * p.fast_rate_hz)))
        h = dt / n
        v = max(-p.v_limit, min(p.v_limit, v_cmd))
        v = max(-p.v_bus, min(p.v_bus, v))
        r_ll, l_ll, k = 2.0 * p.r_phase, 2.0 * p.l_phase, p.ke_line
        decay = math.exp(-h * r_ll / l_ll)
        c = self._consts
        s = self.state
        th, w, ths, ws, i, stuck = s.theta_m, s.omega_m, s.theta_s, s.omega_s, s.i_line, (s.stuck, s.motor_stuck)
        for _ in range(n):
            i_ss = (v - k * w) / r_ll
            i = i_ss + (i - i_ss) * decay
            th, w, ths, ws, stuck = _mech_advance(th, w, ths, ws, stuck, k * i, h, c)
        s.theta_m, s.omega_m, s.theta_s, s.omega_s, s.i_line = th, w, ths, ws, i
        s.stuck, s.motor_stuck = stuck
        self.torque_m = k * i
        self.t += dt

    # ----------------------------------------------------------- phase path
    def step_phases(self, states: Sequence[int], duties: Sequence[float], dt: float) -> None:
        """Advance ``dt`` seconds with the half-bridges held in ``states`` (:class:`Phase`).

        ``duties[x]`` is used for PWM phases only and is clipped to [0, 1].
        For commutation faster than the caller's step, call this once per
        PWM period (``1 / phase_rate_hz``) or use :meth:`run_commutated`.
        """
        n = max(1, int(round(dt * self.p.phase_rate_hz)))
        fixed = (states, duties)
        self._phase_loop(lambda: fixed, n, dt / n)

    def run_commutated(self, commutate: Callable[["EpsRack"], tuple[Sequence[int], Sequence[float]]], dt: float) -> None:
        """Advance ``dt``, asking ``commutate(self)`` for phase outputs every PWM period."""
        n = max(1, int(round(dt * self.p.phase_rate_hz)))
        self._phase_loop(lambda: commutate(self), n, dt / n)

    def _phase_loop(self, outputs: Callable[[], tuple[Sequence[int], Sequence[float]]], n: int, h: float) -> None:
        p = self.p
        vb = p.v_bus
        r, l, ke = p.r_phase, p.l_phase, p.ke_phase
        den = 1.0 + h * r / l
        hl = h / l
        c = self._consts
        pp = p.pole_pairs
        off = p.theta_e_offset_deg * DEG
        s = self.state
        th, w, ths, ws, stuck = s.theta_m, s.omega_m, s.theta_s, s.omega_s, (s.stuck, s.motor_stuck)
        ia, ib, ic = s.i_abc
        tm = 0.0
        last = None
        for _ in range(n):
            out = outputs()
            if out is not last:
                states, duties = out
                st = [int(x) for x in states]
                v_pwm = [min(max(float(d), 0.0), 1.0) * vb for d in duties]
                last = out
            te = pp * th + off
            fa = trapezoid(te)
            fb = trapezoid(te - 2.0943951023931953)
            fc = trapezoid(te - 4.1887902047863905)
            kw = ke * w
            ia, ib, ic = _phase_currents(st, v_pwm, vb, (ia, ib, ic), (kw * fa, kw * fb, kw * fc), den, hl)
            tm = ke * (fa * ia + fb * ib + fc * ic)
            th, w, ths, ws, stuck = _mech_advance(th, w, ths, ws, stuck, tm, h, c)
            # keep the state current for a commutation callback that reads the encoder
            s.theta_m, s.omega_m = th, w
        s.theta_m, s.omega_m, s.theta_s, s.omega_s = th, w, ths, ws
        s.stuck, s.motor_stuck = stuck
        s.i_abc = [ia, ib, ic]
        self.torque_m = tm
        self.t += n * h


def _mech_advance(th, w, ths, ws, stuck, tm, h, c):
    """One mechanical sub-step under motor torque ``tm``: rigid, or motor and rack coupled by the belt."""
    compliant, g, fm, kb, cb, kc, kmax, fr, peak = c
    if not compliant:
        if peak:
            tc = _centring(kc, kmax, th, peak)
        else:
            tc = kc * th if kmax == math.inf else kmax * math.tanh(kc * th / kmax)
        th, w, rs = _mech_substep(th, w, stuck[0], tm - tc, h, *fr)
        return th, w, th / g, w / g, (rs, False)
    rack_stuck, motor_stuck = stuck
    tb = kb * (th / g - ths) + cb * (w / g - ws)  # belt torque at the steering axis
    th, w, motor_stuck = _mech_substep(th, w, motor_stuck, tm - tb / g, h, *fm)
    tc = _centring(kc, kmax, ths, peak)
    ths, ws, rack_stuck = _mech_substep(ths, ws, rack_stuck, tb - tc, h, *fr)
    return th, w, ths, ws, (rack_stuck, motor_stuck)


def _centring(kc: float, kmax: float, th: float, peak: tuple) -> float:
    """Centring torque at angle ``th``: ``K th``, saturating as ``T_max tanh(K th / T_max)``, and past an
    optional peak angle falling towards ``fall`` of its peak value (``peak = (angle, fall, width)``)."""
    if not peak or abs(th) <= peak[0]:
        return kc * th if kmax == math.inf else kmax * math.tanh(kc * th / kmax)
    at, fall, width = peak
    top = kc * at if kmax == math.inf else kmax * math.tanh(kc * at / kmax)
    return math.copysign(top * (fall + (1.0 - fall) * math.exp(-(abs(th) - at) / width)), th)


def _mech_substep(th, w, stuck, tm, h, inv_j, tc_pos, tc_neg, ts, ws, b, lim, stribeck, exp):
    """One semi-implicit Euler step of the motor-side mechanics with Karnopp friction."""
    if stuck or w == 0.0:
        if abs(tm) <= ts:
            w = 0.0
            stuck = True
        else:
            # break away: accelerate against the breakaway torque
            w = h * inv_j * (tm - math.copysign(ts, tm))
            stuck = False
    else:
        if w > 0.0:
            tc = tc_pos
        else:
            tc = tc_neg
        if stribeck:
            x = w / ws
            tf = tc + (ts - tc) * exp(-x * x)
        else:
            tf = tc
        tf = math.copysign(tf, w) + b * w
        w_new = w + h * inv_j * (tm - tf)
        if w_new * w <= 0.0:  # velocity reversal within the step: stop, re-check stiction
            w_new = 0.0
            stuck = abs(tm) <= ts
        w = w_new
    th = th + h * w
    if th > lim:
        th, w, stuck = lim, 0.0, tm >= 0.0 or abs(tm) <= ts
    elif th < -lim:
        th, w, stuck = -lim, 0.0, tm <= 0.0 or abs(tm) <= ts
    return th, w, stuck


def _phase_currents(st, v_pwm, vb, i, e, den, hl):
    """Backward-Euler step of the three phase currents for the given half-bridge states.

    A FLOAT phase with current is clamped by a body diode (to 0 V for current
    into the motor, to ``vb`` for current out of it) until the current reaches
    zero; with zero current it is open unless its terminal would leave the
    rails, in which case a diode starts to conduct.
    """
    v = [0.0, 0.0, 0.0]
    open_ = []
    for x in range(3):
        sx = st[x]
        if sx == 2:
            v[x] = v_pwm[x]
        elif sx == 1:
            v[x] = 0.0
        elif i[x] > 0.0:  # freewheels through the low-side diode
            v[x] = 0.0
        elif i[x] < 0.0:  # through the high-side diode into the supply
            v[x] = vb
        else:
            open_.append(x)
    if len(open_) == 1:
        x = open_[0]
        p, q = [y for y in range(3) if y != x]
        vx = 0.5 * (v[p] + v[q] - e[p] - e[q]) + e[x]  # neutral + own back-EMF
        if vx > vb:  # the open terminal would rise above the rail: high diode conducts
            v[x] = vb
            open_ = []
        elif vx < 0.0:
            v[x] = 0.0
            open_ = []
        else:
            ip = (i[p] + hl * 0.5 * ((v[p] - e[p]) - (v[q] - e[q]))) / den
            if (st[p] == 0 and ip * i[p] < 0.0) or (st[q] == 0 and -ip * i[q] < 0.0):
                ip = 0.0  # a conducting diode blocks at zero current
            out = [0.0, 0.0, 0.0]
            out[p], out[q] = ip, -ip
            return out[0], out[1], out[2]
    if len(open_) >= 2:
        return 0.0, 0.0, 0.0
    vn = (v[0] + v[1] + v[2] - e[0] - e[1] - e[2]) / 3.0
    new = [(i[x] + hl * (v[x] - vn - e[x])) / den for x in range(3)]
    blocked = [st[x] == 0 and new[x] * i[x] <= 0.0 for x in range(3)]
    if any(blocked):
        for x in range(3):
            if blocked[x]:
                new[x] = 0.0
        free = [x for x in range(3) if not blocked[x]]
        if len(free) < 2:
            return 0.0, 0.0, 0.0
        res = (new[0] + new[1] + new[2]) / len(free)
        for x in free:
            new[x] -= res
    return new[0], new[1], new[2]
