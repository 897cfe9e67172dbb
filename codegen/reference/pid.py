"""Bit-exact Python reference of the ``pid`` block (firmware_templates/pid.*.j2).

Eq. (1) of 000_3e97e16e7bdeaa94.txt, ``u = K1 e + K2 int(e) dt + K3 de/dt``,
sampled at the board's loop rate, with the algorithm of models/pid_float.py:

* the integral by backward Euler, ``I += K2 Ts e``; anti-windup by
  *clamping* (conditional integration: when the step would drive the output
  past a limit, ``I`` only grows to where ``P + I + D`` meets the limit and is
  never pulled back by it; ``I`` is clamped to the limits) or by *back-calculation* (``I += K2 Ts e + Kb Ts (u_sat - u_try)``,
  then clamped);
* the derivative on the measurement through a first-order low-pass,
  ``D += b (-K3 fs (y - y_prev) - D)``, ``b = Ts / (tau_d + Ts)``;
* ``u = clamp(K1 e + I + D)`` to limits that the caller may tighten per step
  (soft end stops), always inside the static output limits.

Fixed point (docs/pid.md):

* ``r`` and ``y``: int32, steering angle ``q * 2^-angle_frac`` deg, clamped to
  +-2^20 on entry; ``e = r - y`` and ``dy = y - y_prev`` clamped to +-2^20.
* ``u``: int16 volts ``q * 2^-u_frac``.
* Every internal term lives in the accumulator scale ``2^-ACC_FRAC`` V below
  the output LSB: sub-LSB contributions are kept, which is what lets
  K3 = 2.5e-6 V s/deg act at all (one angle LSB of motion in one sample gives
  K3 fs 2^-9 = 1.95e-6 V = 0.004 output LSB).  Two forms, chosen by the plan:
  the *32-bit form*, ``ACC_FRAC = u_frac + ACC_EXTRA32`` (11; 8.2 accumulator
  LSB for that motion), used when ``int32_bounds`` proves every intermediate of
  the step and of the bumpless transfer below 2^31 for the board's gains and
  limits (the C then uses int32 state and sums and 32x32->64 products); else
  the *64-bit form*, ``ACC_FRAC = u_frac + ACC_EXTRA`` (20; 4194 accumulator
  LSB), int64 throughout.  This reference computes in int64 either way: with
  the bounds proven, the two agree bit for bit.
* Each gain is an int32 mantissa with its own exponent, the mantissa in
  [2^29, 2^30) where the gain allows: ``K = m 2^-E``, relative error below
  2^-29, whatever the gain's size (K3 fs = 1e-3 gets E = 39).  The term is
  ``rshift_round(m * x, E + angle_frac - ACC_FRAC)``.
* ``rshift_round`` is annfw.codegen.fixed's (round half up); clamps saturate.
* Optional reference rate limit (``reference_rate_dps``, plan ``r_step`` angle LSB per
  sample, 0: off): the error is ``r_lim - y``; ``r_lim = y`` on the first step and on a
  bumpless transfer, else ``r_lim += clamp(r - r_lim, -r_step, r_step)``.  ``r_lim`` stays
  within +-2^20 (it moves toward the clamped r without passing it), so the bounds above hold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import fixed
from annfw.errors import InputError

ACC_EXTRA = 20          # accumulator bits below the output LSB, 64-bit form
ACC_EXTRA32 = 11        # the same, 32-bit form (used when the plan proves int32 bounds)
INT32_MARGIN = 1 << 16  # the proven bounds stay this far below 2^31 (rounding offsets, slack)
Y_LIM = 1 << 20         # |r|, |y|, |e|, |dy| clamp (angle LSB)
MANT_BITS = 30          # gain mantissas below 2^30
FILT_BITS = 24          # derivative filter / back-calculation coefficient scale


@dataclass(frozen=True)
class Gain:
    name: str
    real: float          # the real coefficient it represents
    mant: int            # int32 mantissa (calibration build: the initial value of the page's field)
    shift: int           # rshift_round of mant * x by this many bits lands in the accumulator scale (>= 0)
    cal: bool = False    # calibration build: the mantissa is read at run time from pid_cal_t (C_FIELD[name])


# the pid_cal_t field (pid.h) of each calibratable gain, and the calibration key of the board file
C_FIELD = {"kp": "k1", "ki": "k2", "kd": "k3", "r_step": "r_step"}
CAL_KEY = {"kp": "pid_k1", "ki": "pid_k2", "kd": "pid_k3", "r_step": "reference_rate_dps"}


@dataclass(frozen=True)
class PidCalField:
    """One run-time field of pid_cal_t (calibration build): the raw integer range the plan is proven over."""

    name: str            # "kp", "ki", "kd" (a gain's mantissa at its fixed exponent) or "r_step"
    raw_min: int
    raw_max: int
    init: int            # the board's value, quantised (clamped into [raw_min, raw_max])

    @property
    def c_field(self) -> str:
        return C_FIELD[self.name]


@dataclass(frozen=True)
class PidPlan:
    """Every integer of the fixed-point PID."""

    angle_frac: int
    u_frac: int
    acc_frac: int
    fs: float
    kp: Gain             # K1                [V/deg]
    ki: Gain             # K2 / fs           [V/(deg sample)]
    kd: Gain             # K3 fs             [V sample/deg]
    filt_b: int          # b = Ts/(tau_d + Ts) in Q(FILT_BITS)
    kb: int              # Kb Ts in Q(FILT_BITS) (back-calculation), 0 for clamping
    anti_windup: str     # "clamping" | "back_calculation"
    u_lo: int            # static output limits, output LSB
    u_hi: int
    k: tuple[float, float, float]   # the real K1, K2, K3
    tau_d_s: float
    kb_real: float
    acc_bits: int = 64   # 32: every state, sum and clamp is int32 (bounds proven); 64: int64
    dt_clamp: bool = True  # False when |K3 fs dy| <= acc_abs is proven: the clamp of dt never acts
    bounds: tuple = ()   # ((name, proven max |value| in accumulator LSB), ...) of the 32-bit proof
    r_step: int = 0      # reference rate limit, angle LSB per sample (0: off)
    r_rate_dps: float | None = None  # the board's reference_rate_dps it was planned from
    cal: tuple = ()      # calibration build: the PidCalField of each run-time field of pid_cal_t, in its order

    def cal_field(self, name: str) -> PidCalField | None:
        return next((f for f in self.cal if f.name == name), None)

    def gain_exponent(self, g: Gain) -> int:
        """E with the coefficient = mantissa * 2^-E (units of eq. (1) per sample)."""
        return g.shift + self.acc_frac - self.angle_frac

    @property
    def acc_shift(self) -> int:
        return self.acc_frac - self.u_frac

    @property
    def acc_lo(self) -> int:
        return self.u_lo << self.acc_shift

    @property
    def acc_hi(self) -> int:
        return self.u_hi << self.acc_shift

    @property
    def acc_abs(self) -> int:
        return max(-self.acc_lo, self.acc_hi)

    def gain_value(self, g: Gain) -> float:
        """Real coefficient implemented by a gain, in the units of ``g.real``."""
        return g.mant * 2.0 ** -(g.shift + self.acc_frac - self.angle_frac)


def _gain(name: str, real: float, angle_frac: int, acc_frac: int, path, field: str) -> Gain:
    if real < 0 or not math.isfinite(real):
        raise InputError(path, field, f"expected a finite gain >= 0, got {real}")
    base = acc_frac - angle_frac          # exponent at which the shift is 0
    if real == 0.0:
        return Gain(name, real, 0, 0)
    e = math.floor(math.log2((2**MANT_BITS - 1) / real))
    while round(real * 2.0**e) >= 2**MANT_BITS:
        e -= 1
    if e < base:
        raise InputError(path, field, f"expected a gain below {2**MANT_BITS * 2.0**-base:g} "
                                      f"(in the units of eq. (1) per sample), got {real:g}")
    e = min(e, base + 62)
    m = int(round(real * 2.0**e))
    return Gain(name, real, m, e - base)


def signal_frac(maxabs: float, limit: int = 32767) -> int:
    """Largest frac with maxabs * 2^frac <= limit (the int16 rule of annfw.codegen.plan)."""
    f = math.floor(math.log2(limit / maxabs))
    while math.floor(maxabs * 2.0**f) > limit:
        f -= 1
    return f


def _tmax(g: Gain, xmax: int) -> int:
    """max |rshift_round(mant * x, shift)| over |x| <= xmax (the negative side rounds up to 1 more)."""
    return ((g.mant * xmax) >> g.shift) + 1 if g.mant else 0


def _cal_gain(name: str, real: float, rng: tuple[float, float], angle_frac: int, acc_frac: int, path,
              field: str) -> tuple[Gain, Gain, PidCalField]:
    """A calibratable gain: the exponent fixed by the range's top (its mantissa in [2^29, 2^30)), the raw
    range the physical one quantised inward, the board's value rounded and clamped into it.  Returns (the
    gain with the initial mantissa, the gain at the raw maximum (for the bounds), the field)."""
    lo, hi = rng
    top = _gain(name, hi, angle_frac, acc_frac, path, field)
    e = top.shift + acc_frac - angle_frac
    raw_max = math.floor(hi * 2.0**e)
    raw_min = math.ceil(lo * 2.0**e)
    if raw_min > raw_max:
        raise InputError(path, field, f"expected a range at least one step wide (2^-{e} in the units of eq. (1) "
                                      f"per sample), got [{lo:g}, {hi:g}]")
    init = min(max(int(round(real * 2.0**e)), raw_min), raw_max)
    return (Gain(name, real, init, top.shift, True), Gain(name, hi, raw_max, top.shift, True),
            PidCalField(name, raw_min, raw_max, init))


def int32_bounds(kp: Gain, ki: Gain, kd: Gain, acc_abs: int, anti_windup: str) -> dict[str, int]:
    """Interval analysis of every intermediate of pid_step / pid_bumpless (accumulator LSB).

    I is clamped to +-acc_abs (and set clamped by pid_bumpless), the per-step limits a_lo/a_hi
    lie inside +-acc_abs, D is a convex combination of 0 and the dt values (the filter adds
    rshift_round((dt - D) b, 24) with 0 <= b < 2^24), so |D| <= min(|dt|max, acc_abs)."""
    pm, im, dm = _tmax(kp, Y_LIM), _tmax(ki, Y_LIM), _tmax(kd, Y_LIM)
    d = min(dm, acc_abs)
    b = {"P": pm, "K2Ts e": im, "dt": dm, "D": d, "dt - D": 2 * d, "I": acc_abs,
         "I + K2Ts e": acc_abs + im, "u_try = P + I_new + D": pm + acc_abs + im + d,
         "limit - P - D": acc_abs + pm + d, "P + I + D": pm + acc_abs + d,
         "bumpless u_now - P": acc_abs + pm}
    if anti_windup == "back_calculation":
        b["u_sat - u_try"] = acc_abs + b["u_try = P + I_new + D"]
        b["I_new + Kb Ts (u_sat - u_try)"] = acc_abs + im + 2 * acc_abs
    return b


def plan_pid(k1: float, k2: float, k3: float, fs: float, u_min: float, u_max: float, angle_frac: int,
             tau_d_s: float = 0.005, anti_windup: str = "clamping", kb: float = 0.0,
             u_frac: int | None = None, path: str | None = None, table: str = "controller",
             r_rate_dps: float | None = None, ranges: dict | None = None) -> PidPlan:
    """The fixed-point plan of eq. (1) with these gains at fs Hz.

    ``table`` is the board table errors name (``controller`` or ``controller.fallback_pid``).
    ``r_rate_dps``: the reference slew-rate limit (deg/s), None for none.
    ``ranges``: the calibration build, {"k1" | "k2" | "k3" | "rate": (min, max)} in the units of eq. (1)
    (deg/s for the rate): those gains are read at run time from pid_cal_t, and the form and every bound
    are proven for every value of the range (the bounds take each gain's raw maximum).
    """
    ranges = ranges or {}
    if u_frac is None:
        u_frac = signal_frac(max(abs(u_min), abs(u_max)))
    ts = 1.0 / fs
    u_lo, u_hi = math.ceil(u_min * 2.0**u_frac), math.floor(u_max * 2.0**u_frac)
    # the 32-bit form when every intermediate provably fits int32, else the 64-bit one
    for acc_bits, extra in ((32, ACC_EXTRA32), (64, ACC_EXTRA)):
        acc_frac = u_frac + extra
        gains, tops, cal = [], [], []
        try:
            for name, key, real, scale in (("kp", "k1", k1, 1.0), ("ki", "k2", k2, ts), ("kd", "k3", k3, fs)):
                field = f"{table}.{key}"
                if key in ranges:
                    lo, hi = ranges[key]
                    g, top, f = _cal_gain(name, real * scale, (lo * scale, hi * scale), angle_frac, acc_frac,
                                          path, f"calibration.pid_{key}")
                    cal.append(f)
                else:
                    g = top = _gain(name, real * scale, angle_frac, acc_frac, path, field)
                gains.append(g)
                tops.append(top)
        except InputError:
            if acc_bits == 64:
                raise
            continue
        kp, ki, kd = gains
        acc_abs = max(-u_lo, u_hi, 0) << extra
        bounds = int32_bounds(*tops, acc_abs, anti_windup)
        if acc_bits == 64 or max(bounds.values()) < 2**31 - INT32_MARGIN:
            break
    dt_clamp = _tmax(tops[2], Y_LIM) > acc_abs
    r_step = plan_r_step(r_rate_dps, fs, angle_frac, path, table)
    if "rate" in ranges:
        if r_rate_dps is None:
            raise InputError(path, "calibration.reference_rate_dps",
                             f"expected {table}.reference_rate_dps on the board (this PID has no rate limit)")
        lo, hi = ranges["rate"]
        scale = 2.0**angle_frac / fs                # deg/s -> angle LSB per sample
        one = fs * 2.0**-angle_frac
        if lo < one:
            raise InputError(path, "calibration.reference_rate_dps.min",
                             f"expected at least {one:g} deg/s, one angle LSB per sample, got {lo:g}")
        raw_min, raw_max = math.ceil(lo * scale), min(math.floor(hi * scale), 2 * Y_LIM)
        if raw_min > raw_max:
            raise InputError(path, "calibration.reference_rate_dps",
                             f"expected a range at least one step ({one:g} deg/s) wide, got [{lo:g}, {hi:g}]")
        r_step = min(max(r_step, raw_min), raw_max)
        cal.append(PidCalField("r_step", raw_min, raw_max, r_step))
    b = ts / (tau_d_s + ts)
    filt_b = int(round(b * 2**FILT_BITS))
    kbq = int(round(min(kb * ts, 1.0) * 2**FILT_BITS)) if anti_windup == "back_calculation" else 0
    if not (-32768 <= u_lo <= 0 <= u_hi <= 32767):
        raise InputError(path, table, f"expected output limits around 0 that fit int16 at 2^-{u_frac}")
    return PidPlan(angle_frac, u_frac, acc_frac, fs, kp, ki, kd, filt_b, kbq, anti_windup, u_lo, u_hi,
                   (k1, k2, k3), tau_d_s, kb, acc_bits, dt_clamp,
                   tuple(bounds.items()) if acc_bits == 32 else (), r_step, r_rate_dps, tuple(cal))


def plan_r_step(rate: float | None, fs: float, angle_frac: int, path=None, table: str = "controller") -> int:
    """The reference rate limit in angle LSB per sample, round(rate / fs * 2^angle_frac); 0 when off.

    At least one LSB per sample (an InputError naming ``<table>.reference_rate_dps`` otherwise); capped
    at 2^21, the largest |r - r_lim| (a larger step acts the same)."""
    if rate is None:
        return 0
    field = f"{table}.reference_rate_dps"
    one = fs * 2.0**-angle_frac
    if not (math.isfinite(rate) and rate > 0):
        raise InputError(path, field, f"expected a reference slew rate in deg/s, > 0 and finite, got {rate:g}")
    if rate < one:
        raise InputError(path, field, f"expected at least {one:g} deg/s, one angle LSB per sample "
                                      f"(2^-{angle_frac} deg at {fs:g} Hz), got {rate:g}")
    return min(int(round(rate / fs * 2.0**angle_frac)), 2 * Y_LIM)


def plan_pid_for_board(board, angle_frac: int) -> PidPlan:
    """The board's PID (its ``output_limit_v`` where set), the command format sized by the controller's range
    as in annfw.codegen.firmware.plan_firmware."""
    g = board.controller.pid
    c = board.controller
    lo, hi = c.pid_limits
    cal = dict((k, (a, b)) for k, a, b in getattr(board, "calibration", ()))
    ranges = {k[4:]: cal[k] for k in ("pid_k1", "pid_k2", "pid_k3") if k in cal}
    if "reference_rate_dps" in cal:
        ranges["rate"] = cal["reference_rate_dps"]
    return plan_pid(g.k1, g.k2, g.k3, board.loop_hz, lo, hi, angle_frac, g.tau_d_s,
                    g.anti_windup, g.kb, u_frac=signal_frac(max(-c.output_min, c.output_max)), path=board.path,
                    table="controller" if c.kind == "pid" else "controller.fallback_pid",
                    r_rate_dps=g.reference_rate_dps, ranges=ranges)


def _term(g: Gain, x, mant=None):
    """rshift_round(mant * x, shift) (exact when shift is 0).  ``mant``: the run-time mantissa (per batch
    element) of a calibratable gain, else the plan's."""
    m = np.int64(g.mant) if mant is None else np.asarray(mant, dtype=np.int64)
    p = m * np.asarray(x, dtype=np.int64)
    return fixed.rshift_round(p, g.shift) if g.shift > 0 else p


def default_gains(plan: PidPlan, batch: int) -> dict | None:
    """The run-time fields of pid_cal_t at their initial values ({"k1": array, ...}), None without."""
    if not plan.cal:
        return None
    return {f.c_field: np.full(batch, f.init, dtype=np.int64) for f in plan.cal}


class PidReference:
    """Vectorised integer PID: every state array has the batch on axis 0."""

    def __init__(self, plan: PidPlan):
        self.plan = plan

    def init_state(self, batch: int) -> dict[str, np.ndarray]:
        z = np.zeros(batch, dtype=np.int64)
        st = {"i": z.copy(), "d": z.copy(), "y_prev": z.copy(), "primed": z.copy(), "u_acc": z.copy()}
        if self.plan.r_step > 0:
            st["r_lim"] = z.copy()
        return st

    @staticmethod
    def _g(gains, key):
        return None if gains is None else gains.get(key)

    def ramp(self, r_lim, r, gains=None):
        """r_lim moved toward the clamped r by at most r_step."""
        s = self._g(gains, "r_step")
        s = self.plan.r_step if s is None else s
        return r_lim + fixed.clamp(fixed.clamp(r, -Y_LIM, Y_LIM) - r_lim, -s, s)

    def p_term(self, r, y, gains=None):
        e = fixed.clamp(fixed.clamp(r, -Y_LIM, Y_LIM) - fixed.clamp(y, -Y_LIM, Y_LIM), -Y_LIM, Y_LIM)
        return e, _term(self.plan.kp, e, self._g(gains, "k1"))

    def bumpless(self, st, r, y, u_now, mask=None, gains=None):
        """pid_bumpless: D = 0, y_prev = y, I = u_now - P(r - y), clamped to the limits (with the rate limit
        r_lim = y, so P = 0).  ``gains``: the run-time fields of pid_cal_t (calibration build)."""
        p = self.plan
        y = fixed.clamp(y, -Y_LIM, Y_LIM)
        if p.r_step > 0:   # the ramp restarts at y: e = r_lim - y = 0
            r = y
        _, pt = self.p_term(r, y, gains)
        u_acc = fixed.clamp(u_now, p.u_lo, p.u_hi) << p.acc_shift
        i_new = fixed.clamp(u_acc - pt, p.acc_lo, p.acc_hi)
        m = np.ones(np.shape(i_new), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if p.r_step > 0:
            st["r_lim"] = np.where(m, y, st["r_lim"])
        st["i"] = np.where(m, i_new, st["i"])
        st["d"] = np.where(m, 0, st["d"])
        st["y_prev"] = np.where(m, y, st["y_prev"])
        st["primed"] = np.where(m, 1, st["primed"])

    def step(self, st, r, y, lo, hi, gains=None):
        """One sample.  ``lo``/``hi``: this step's output limits (output LSB), clamped into the static ones.
        ``gains``: the run-time fields of pid_cal_t (calibration build), per batch element."""
        p = self.plan
        lo = fixed.clamp(lo, p.u_lo, 0)
        hi = fixed.clamp(hi, 0, p.u_hi)
        a_lo, a_hi = lo << p.acc_shift, hi << p.acc_shift
        y = fixed.clamp(y, -Y_LIM, Y_LIM)
        if p.r_step > 0:   # the rate-limited reference: from y on the first step
            r = np.where(st["primed"] != 0, self.ramp(st["r_lim"], r, gains), y)
            st["r_lim"] = r
        e, pt = self.p_term(r, y, gains)
        y_prev = np.where(st["primed"] != 0, st["y_prev"], y)
        dy = fixed.clamp(y - y_prev, -Y_LIM, Y_LIM)
        dt = fixed.clamp(-_term(p.kd, dy, self._g(gains, "k3")), -p.acc_abs, p.acc_abs)
        d = st["d"] + fixed.rshift_round((dt - st["d"]) * p.filt_b, FILT_BITS)
        # the integrator stores I = sum of K2 Ts e (K2-weighted, accumulator LSB of volts): a change of K2
        # changes only the later increments, the integral term's contribution is continuous (bumpless)
        i_new = st["i"] + _term(p.ki, e, self._g(gains, "k2"))
        u_try = pt + i_new + d
        if p.anti_windup == "clamping":
            up = (u_try > a_hi) & (e > 0)
            dn = ~up & (u_try < a_lo) & (e < 0)
            i_new = np.where(up, np.maximum(st["i"], a_hi - pt - d), np.where(dn, np.minimum(st["i"], a_lo - pt - d), i_new))
        else:
            over = fixed.clamp(fixed.clamp(u_try, a_lo, a_hi) - u_try, -2 * p.acc_abs, 2 * p.acc_abs)
            i_new = i_new + fixed.rshift_round(over * p.kb, FILT_BITS)
        i = fixed.clamp(i_new, p.acc_lo, p.acc_hi)
        u_acc = fixed.clamp(pt + i + d, a_lo, a_hi)
        u = fixed.rshift_round(u_acc, p.acc_shift)
        st["i"], st["d"], st["y_prev"], st["primed"], st["u_acc"] = i, d, y, np.ones_like(st["primed"]), u_acc
        return u


class PidFloat64:
    """The same algorithm in float64 on the same (quantised) inputs: the error reference.

    With ``anti_windup = "clamping"`` and fixed limits it is annfw.models.pid_float.PidFloat
    (tests/codegen/test_pid.py checks that)."""

    def __init__(self, plan: PidPlan, batch: int, gains: dict | None = None):
        self.p = plan
        # the real gains (per batch element with run-time gains: raw * 2^-E, as the fixed point uses them)
        k = [np.full(batch, v, dtype=np.float64) for v in plan.k]
        self.r_step = np.full(batch, plan.r_step, dtype=np.float64)
        if gains is not None:
            for j, (g, scale) in enumerate(((plan.kp, 1.0), (plan.ki, plan.fs), (plan.kd, 1.0 / plan.fs))):
                if g.cal:
                    k[j] = np.asarray(gains[C_FIELD[g.name]], dtype=np.float64) * 2.0**-plan.gain_exponent(g) * scale
            if "r_step" in gains:
                self.r_step = np.asarray(gains["r_step"], dtype=np.float64)
        self.k = k
        self.i = np.zeros(batch)
        self.d = np.zeros(batch)
        self.y_prev = np.zeros(batch)
        self.primed = np.zeros(batch, dtype=bool)
        self.r_lim = np.zeros(batch)   # deg, with plan.r_step > 0

    def _ry(self, r, y, ramp=None):
        """(e, y) in deg.  ``ramp``: None (no rate limit), "reset" (r_lim = y) or "step" (r_lim moves)."""
        af = 2.0 ** -self.p.angle_frac
        r = np.clip(np.asarray(r, dtype=np.float64), -Y_LIM, Y_LIM) * af
        y = np.clip(np.asarray(y, dtype=np.float64), -Y_LIM, Y_LIM) * af
        if ramp == "reset":
            r = y
        elif ramp == "step":
            s = self.r_step * af
            r = np.where(self.primed, self.r_lim + np.clip(r - self.r_lim, -s, s), y)
            self.r_lim = r
        e = np.clip(r - y, -Y_LIM * af, Y_LIM * af)
        return e, y

    def bumpless(self, r, y, u_now, mask=None):
        p = self.p
        uf = 2.0 ** -p.u_frac
        e, yv = self._ry(r, y, "reset" if p.r_step > 0 else None)
        i_new = np.clip(np.clip(u_now, p.u_lo, p.u_hi) * uf - self.k[0] * e, p.u_lo * uf, p.u_hi * uf)
        m = np.ones(np.shape(i_new), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if p.r_step > 0:
            self.r_lim = np.where(m, yv, self.r_lim)
        self.i = np.where(m, i_new, self.i)
        self.d = np.where(m, 0.0, self.d)
        self.y_prev = np.where(m, yv, self.y_prev)
        self.primed = self.primed | m

    def step(self, r, y, lo, hi):
        p = self.p
        uf = 2.0 ** -p.u_frac
        lo = np.clip(lo, p.u_lo, 0) * uf
        hi = np.clip(hi, 0, p.u_hi) * uf
        e, y = self._ry(r, y, "step" if p.r_step > 0 else None)
        ts = 1.0 / p.fs
        y_prev = np.where(self.primed, self.y_prev, y)
        a = p.tau_d_s / (p.tau_d_s + ts)
        dmax = max(-p.u_lo, p.u_hi) * uf
        self.d = a * self.d + (1.0 - a) * np.clip(-self.k[2] * (y - y_prev) / ts, -dmax, dmax)
        pt = self.k[0] * e
        i_new = self.i + self.k[1] * ts * e
        u_try = pt + i_new + self.d
        if p.anti_windup == "clamping":
            up = (u_try > hi) & (e > 0)
            dn = ~up & (u_try < lo) & (e < 0)
            i_new = np.where(up, np.maximum(self.i, hi - pt - self.d),
                             np.where(dn, np.minimum(self.i, lo - pt - self.d), i_new))
        else:
            i_new = i_new + min(p.kb_real * ts, 1.0) * (np.clip(u_try, lo, hi) - u_try)
        self.i = np.clip(i_new, p.u_lo * uf, p.u_hi * uf)
        self.y_prev = y
        self.primed = np.ones_like(self.primed)
        return np.clip(pt + self.i + self.d, lo, hi)


def run_pid(plan: PidPlan, r, y, lo, hi, reset_mask=None, reset_u=None, want_float=False, trace=None,
            gains: dict | None = None, gain_change=None):
    """Run (batch, steps) sequences; a reset before step k where reset_mask[:, k] (bumpless to reset_u).

    ``trace``: a dict that receives (batch, steps) arrays of the state after each step
    ("i", "d", "u_acc", what the runner reports besides u; and "r_lim" with a reference rate limit).
    ``gains``: the run-time fields of pid_cal_t per sequence (calibration build; default: their initial
    values); ``gain_change``: (step, gains) -- those take effect from that step on (a calibration write)."""
    ref = PidReference(plan)
    batch, steps = r.shape
    st = ref.init_state(batch)
    if gains is None:
        gains = default_gains(plan, batch)
    fl = PidFloat64(plan, batch, gains) if want_float else None
    us = np.empty((batch, steps), dtype=np.int64)
    uf = np.empty((batch, steps)) if want_float else None
    keys = ("i", "d", "u_acc") + (("r_lim",) if plan.r_step > 0 else ())
    if trace is not None:
        for key in keys:
            trace[key] = np.empty((batch, steps), dtype=np.int64)
    for k in range(steps):
        if gain_change is not None and k == gain_change[0]:
            gains = gain_change[1]
            if fl is not None:
                new = PidFloat64(plan, batch, gains)
                fl.k, fl.r_step = new.k, new.r_step
        if reset_mask is not None and reset_mask[:, k].any():
            ref.bumpless(st, r[:, k], y[:, k], reset_u[:, k], reset_mask[:, k], gains)
            if fl is not None:
                fl.bumpless(r[:, k], y[:, k], reset_u[:, k], reset_mask[:, k])
        us[:, k] = ref.step(st, r[:, k], y[:, k], lo[:, k], hi[:, k], gains)
        if trace is not None:
            for key in keys:
                trace[key][:, k] = st[key]
        if fl is not None:
            uf[:, k] = fl.step(r[:, k], y[:, k], lo[:, k], hi[:, k])
    return (us, uf) if want_float else us
