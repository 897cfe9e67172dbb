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
    mant: int            # int32 mantissa
    shift: int           # rshift_round of mant * x by this many bits lands in the accumulator scale (>= 0)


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
             r_rate_dps: float | None = None) -> PidPlan:
    """The fixed-point plan of eq. (1) with these gains at fs Hz.

    ``table`` is the board table errors name (``controller`` or ``controller.fallback_pid``).
    ``r_rate_dps``: the reference slew-rate limit (deg/s), None for none.
    """
    if u_frac is None:
        u_frac = signal_frac(max(abs(u_min), abs(u_max)))
    ts = 1.0 / fs
    u_lo, u_hi = math.ceil(u_min * 2.0**u_frac), math.floor(u_max * 2.0**u_frac)
    # the 32-bit form when every intermediate provably fits int32, else the 64-bit one
    for acc_bits, extra in ((32, ACC_EXTRA32), (64, ACC_EXTRA)):
        acc_frac = u_frac + extra
        try:
            kp = _gain("kp", k1, angle_frac, acc_frac, path, f"{table}.k1")
            ki = _gain("ki", k2 * ts, angle_frac, acc_frac, path, f"{table}.k2")
            kd = _gain("kd", k3 * fs, angle_frac, acc_frac, path, f"{table}.k3")
        except InputError:
            if acc_bits == 64:
                raise
            continue
        acc_abs = max(-u_lo, u_hi, 0) << extra
        bounds = int32_bounds(kp, ki, kd, acc_abs, anti_windup)
        if acc_bits == 64 or max(bounds.values()) < 2**31 - INT32_MARGIN:
            break
    dt_clamp = _tmax(kd, Y_LIM) > acc_abs
    b = ts / (tau_d_s + ts)
    filt_b = int(round(b * 2**FILT_BITS))
    kbq = int(round(min(kb * ts, 1.0) * 2**FILT_BITS)) if anti_windup == "back_calculation" else 0
    if not (-32768 <= u_lo <= 0 <= u_hi <= 32767):
        raise InputError(path, table, f"expected output limits around 0 that fit int16 at 2^-{u_frac}")
    return PidPlan(angle_frac, u_frac, acc_frac, fs, kp, ki, kd, filt_b, kbq, anti_windup, u_lo, u_hi,
                   (k1, k2, k3), tau_d_s, kb, acc_bits, dt_clamp,
                   tuple(bounds.items()) if acc_bits == 32 else (),
                   plan_r_step(r_rate_dps, fs, angle_frac, path, table), r_rate_dps)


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
    return plan_pid(g.k1, g.k2, g.k3, board.loop_hz, lo, hi, angle_frac, g.tau_d_s,
                    g.anti_windup, g.kb, u_frac=signal_frac(max(-c.output_min, c.output_max)), path=board.path,
                    table="controller" if c.kind == "pid" else "controller.fallback_pid",
                    r_rate_dps=g.reference_rate_dps)


def _term(g: Gain, x):
    """rshift_round(mant * x, shift) (exact when shift is 0)."""
    p = np.int64(g.mant) * np.asarray(x, dtype=np.int64)
    return fixed.rshift_round(p, g.shift) if g.shift > 0 else p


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

    def ramp(self, r_lim, r):
        """r_lim moved toward the clamped r by at most r_step."""
        s = self.plan.r_step
        return r_lim + fixed.clamp(fixed.clamp(r, -Y_LIM, Y_LIM) - r_lim, -s, s)

    def p_term(self, r, y):
        e = fixed.clamp(fixed.clamp(r, -Y_LIM, Y_LIM) - fixed.clamp(y, -Y_LIM, Y_LIM), -Y_LIM, Y_LIM)
        return e, _term(self.plan.kp, e)

    def bumpless(self, st, r, y, u_now, mask=None):
        """pid_bumpless: D = 0, y_prev = y, I = u_now - P(r - y), clamped to the limits (with the rate limit
        r_lim = y, so P = 0)."""
        p = self.plan
        y = fixed.clamp(y, -Y_LIM, Y_LIM)
        if p.r_step > 0:   # the ramp restarts at y: e = r_lim - y = 0
            r = y
        _, pt = self.p_term(r, y)
        u_acc = fixed.clamp(u_now, p.u_lo, p.u_hi) << p.acc_shift
        i_new = fixed.clamp(u_acc - pt, p.acc_lo, p.acc_hi)
        m = np.ones(np.shape(i_new), dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
        if p.r_step > 0:
            st["r_lim"] = np.where(m, y, st["r_lim"])
        st["i"] = np.where(m, i_new, st["i"])
        st["d"] = np.where(m, 0, st["d"])
        st["y_prev"] = np.where(m, y, st["y_prev"])
        st["primed"] = np.where(m, 1, st["primed"])

    def step(self, st, r, y, lo, hi):
        """One sample.  ``lo``/``hi``: this step's output limits (output LSB), clamped into the static ones."""
        p = self.plan
        lo = fixed.clamp(lo, p.u_lo, 0)
        hi = fixed.clamp(hi, 0, p.u_hi)
        a_lo, a_hi = lo << p.acc_shift, hi << p.acc_shift
        y = fixed.clamp(y, -Y_LIM, Y_LIM)
        if p.r_step > 0:   # the rate-limited reference: from y on the first step
            r = np.where(st["primed"] != 0, self.ramp(st["r_lim"], r), y)
            st["r_lim"] = r
        e, pt = self.p_term(r, y)
        y_prev = np.where(st["primed"] != 0, st["y_prev"], y)
        dy = fixed.clamp(y - y_prev, -Y_LIM, Y_LIM)
        dt = fixed.clamp(-_term(p.kd, dy), -p.acc_abs, p.acc_abs)
        d = st["d"] + fixed.rshift_round((dt - st["d"]) * p.filt_b, FILT_BITS)
        i_new = st["i"] + _term(p.ki, e)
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

    def __init__(self, plan: PidPlan, batch: int):
        self.p = plan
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
            s = self.p.r_step * af
            r = np.where(self.primed, self.r_lim + np.clip(r - self.r_lim, -s, s), y)
            self.r_lim = r
        e = np.clip(r - y, -Y_LIM * af, Y_LIM * af)
        return e, y

    def bumpless(self, r, y, u_now, mask=None):
        p = self.p
        uf = 2.0 ** -p.u_frac
        e, yv = self._ry(r, y, "reset" if p.r_step > 0 else None)
        i_new = np.clip(np.clip(u_now, p.u_lo, p.u_hi) * uf - p.k[0] * e, p.u_lo * uf, p.u_hi * uf)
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
        self.d = a * self.d + (1.0 - a) * np.clip(-p.k[2] * (y - y_prev) / ts, -dmax, dmax)
        pt = p.k[0] * e
        i_new = self.i + p.k[1] * ts * e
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


def run_pid(plan: PidPlan, r, y, lo, hi, reset_mask=None, reset_u=None, want_float=False, trace=None):
    """Run (batch, steps) sequences; a reset before step k where reset_mask[:, k] (bumpless to reset_u).

    ``trace``: a dict that receives (batch, steps) arrays of the state after each step
    ("i", "d", "u_acc", what the runner reports besides u; and "r_lim" with a reference rate limit)."""
    ref = PidReference(plan)
    batch, steps = r.shape
    st = ref.init_state(batch)
    fl = PidFloat64(plan, batch) if want_float else None
    us = np.empty((batch, steps), dtype=np.int64)
    uf = np.empty((batch, steps)) if want_float else None
    keys = ("i", "d", "u_acc") + (("r_lim",) if plan.r_step > 0 else ())
    if trace is not None:
        for key in keys:
            trace[key] = np.empty((batch, steps), dtype=np.int64)
    for k in range(steps):
        if reset_mask is not None and reset_mask[:, k].any():
            ref.bumpless(st, r[:, k], y[:, k], reset_u[:, k], reset_mask[:, k])
            if fl is not None:
                fl.bumpless(r[:, k], y[:, k], reset_u[:, k], reset_mask[:, k])
        us[:, k] = ref.step(st, r[:, k], y[:, k], lo[:, k], hi[:, k])
        if trace is not None:
            for key in keys:
                trace[key][:, k] = st[key]
        if fl is not None:
            uf[:, k] = fl.step(r[:, k], y[:, k], lo[:, k], hi[:, k])
    return (us, uf) if want_float else us
