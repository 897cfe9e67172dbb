"""The ``six_step`` block: parameters, rendering, vectors, the trapezoidal motor model and the check.

Reference: :class:`annfw.codegen.reference.six_step.SixStepReference`; C:
firmware_templates/six_step.{h,c}.j2; runner: firmware_templates/runners/six_step_runner.c.j2.
docs/six-step.md has the table, the sector origin and the duty rounding.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from annfw.errors import InputError
from ..reference.six_step import LOW, OUT_FIELDS, PWM, SixStepReference
from . import build_and_run, check_size, compare_sets, fixed_header, render_block

NAME = "six_step"
U, V, W = 0, 1, 2
PHASES = "UVW"
# Positive torque, sector s (electrical angle in [60s - 30, 60s + 30) degrees from the alignment
# position, where the rotor flux lies on phase U): (phase driven high by PWM, phase driven low).
POSITIVE_TABLE = ((V, W), (V, U), (W, U), (W, V), (U, V), (U, W))
MODES = ("high_side", "complementary")


def sector_of(elec, cpr: int):
    """Sector 0..5 of electrical angles 0..CPR-1 from the thresholds (the specification)."""
    e = np.asarray(elec, dtype=np.int64)
    th = sector_thresholds(cpr)
    s = sum((e >= t).astype(np.int64) for t in th[:5])
    return np.where(e >= th[5], 0, s)


def sector_buckets(cpr: int) -> tuple[int, list[int], list[int]]:
    """The C's lookup for the sector: (k, thr, lohi) with bucket b = elec >> k holding at most one
    threshold, sector = lohi[b] >> 4 if elec >= thr[b] else lohi[b] & 15.  Exact for every elec
    (tests check it exhaustively); 2**k is the largest power of two not above the narrowest sector."""
    th = sector_thresholds(cpr)
    gaps = [th[j + 1] - th[j] for j in range(5)] + [th[0] + cpr - th[5]]
    k = max(0, min(gaps).bit_length() - 1) if min(gaps) > 0 else 0
    while True:
        nb = -(-cpr // (1 << k))
        ok = True
        thr, lohi = [], []
        for b in range(nb):
            a, z = b << k, min(cpr, (b + 1) << k) - 1
            inside = [t for t in th if a < t <= z]
            if len(set(inside)) > 1:
                ok = False
                break
            lo, hi = int(sector_of(a, cpr)), int(sector_of(z, cpr))
            thr.append(inside[0] if inside else a)
            lohi.append(lo | (hi if inside else lo) << 4)
        if ok:
            return k, thr, lohi
        k -= 1


def _err(field: str, msg: str) -> InputError:
    return InputError("six_step parameters", field, msg)


def pack(hi: int, lo: int) -> int:
    return (PWM << (2 * hi)) | (LOW << (2 * lo))


def sector_thresholds(cpr: int) -> list[int]:
    """T_j = ceil((2j - 1) * CPR / 12), j = 1..6: sector s holds elec in [T_s, T_{s+1}), sector 0 wraps."""
    return [-((-(2 * j - 1) * cpr) // 12) for j in range(1, 7)]


@dataclass(frozen=True)
class SixStepParams:
    """Six-step commutation parameters, from the board file.

    counts_per_rev    electrical angle range of the input (the encoder's elec output is 0..CPR-1)
    pwm_period        timer ticks per PWM period; compare values run 0..pwm_period
    dead_time         dead time in timer ticks
    mode              "high_side" (high-side chopping, low side of the low phase on)
                      or "complementary" (the PWM phase's low side switches in antiphase)
    high_active_high  gate polarity of the high-side outputs (False: active low)
    low_active_high   gate polarity of the low-side outputs
    duty_min          shortest high-side pulse for a non-zero command (default dead_time + 1)
    duty_max          longest high-side pulse (default pwm_period - dead_time - 1)
    """

    counts_per_rev: int
    pwm_period: int
    dead_time: int = 0
    mode: str = "complementary"
    high_active_high: bool = True
    low_active_high: bool = True
    duty_min: int | None = None
    duty_max: int | None = None

    def __post_init__(self):
        if not isinstance(self.counts_per_rev, int) or not 4 <= self.counts_per_rev <= 65536:
            raise _err("counts_per_rev", f"expected an integer in 4..65536, got {self.counts_per_rev!r}")
        if not isinstance(self.pwm_period, int) or not 4 <= self.pwm_period <= 65535:
            raise _err("pwm_period", f"expected 4..65535 timer ticks, got {self.pwm_period!r}")
        if not isinstance(self.dead_time, int) or not 0 <= self.dead_time < self.pwm_period // 2 - 1:
            raise _err("dead_time", f"expected 0..{self.pwm_period // 2 - 2} ticks, got {self.dead_time!r}")
        if self.mode not in MODES:
            raise _err("mode", f"expected one of {', '.join(MODES)}, got {self.mode!r}")
        k = self.constants()
        if not self.dead_time < k.duty_min <= k.duty_max < self.pwm_period - self.dead_time:
            raise _err("duty_min", f"expected dead_time < duty_min <= duty_max < pwm_period - dead_time, got "
                                   f"{k.duty_min}..{k.duty_max} with period {self.pwm_period}, dead time {self.dead_time}")

    def constants(self) -> SimpleNamespace:
        table = np.array([[pack(h, l) for h, l in POSITIVE_TABLE],
                          [pack(l, h) for h, l in POSITIVE_TABLE]], dtype=np.int64)
        pol = (0 if self.high_active_high else 0x15) | (0 if self.low_active_high else 0x2A)
        return SimpleNamespace(
            cpr=self.counts_per_rev, period=self.pwm_period, dead_time=self.dead_time, mode=self.mode,
            duty_min=self.dead_time + 1 if self.duty_min is None else self.duty_min,
            duty_max=self.pwm_period - self.dead_time - 1 if self.duty_max is None else self.duty_max,
            high_active_high=bool(self.high_active_high), low_active_high=bool(self.low_active_high),
            pol_mask=pol, thresholds=sector_thresholds(self.counts_per_rev), table=table,
            buckets=sector_buckets(self.counts_per_rev),
        )


def context(params: SixStepParams) -> dict:
    k = params.constants()
    d = dict(vars(k))
    d["table"] = [[int(v) for v in row] for row in k.table]
    d["bucket_shift"], d["bucket_thr"], d["bucket_lohi"] = k.buckets
    d["rows"] = [[f"{PHASES[h]}+ {PHASES[l]}-" for h, l in POSITIVE_TABLE],
                 [f"{PHASES[l]}+ {PHASES[h]}-" for h, l in POSITIVE_TABLE]]
    d["counts_per_sector"] = f"{k.cpr / 6:.4f}"
    return d


def render(params: SixStepParams) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)}: six_step.h, six_step.c and the shared annfw_fixed.h."""
    ctx = context(params)
    files = render_block("six_step", ctx)
    files.update(fixed_header())
    return files


# --- ideal trapezoidal back-EMF motor ---------------------------------------------------------

def backemf_shape(theta_deg):
    """Torque constant shape k_U(theta) of an ideal trapezoidal machine, per unit, theta in electrical
    degrees from the alignment position (rotor flux on phase U): +1 on [-150, -30], -1 on [30, 150],
    linear ramps between (dlambda_U/dtheta, so torque = sum_x k_x * i_x)."""
    t = (np.asarray(theta_deg, dtype=float) + 180.0) % 360.0 - 180.0   # (-180, 180]
    a = np.abs(t)
    k = np.where(a <= 30, -t / 30.0, np.where(a <= 150, -np.sign(t), np.sign(t) * (a - 180.0) / 30.0))
    return k


def phase_k(theta_deg):
    """(k_U, k_V, k_W) at electrical angle theta: k_V = k_U(theta - 120), k_W = k_U(theta - 240)."""
    th = np.asarray(theta_deg, dtype=float)
    return np.stack([backemf_shape(th), backemf_shape(th - 120.0), backemf_shape(th - 240.0)], axis=-1)


def model_torque(out: dict, theta_deg, period: int, omega_pu: float = 0.0) -> np.ndarray:
    """Torque (per unit) of the ideal motor driven by six-step outputs ``out`` at angle theta.

    Every phase has resistance 1; a PWM phase's average terminal voltage is duty/period, a LOW
    phase 0 and a FLOAT phase carries no current; back-EMF e_x = omega_pu * k_x.  With two phases
    conducting, i = (v_hi - v_lo - (e_hi - e_lo)) / 2 flows in at the PWM phase and out at the LOW one.
    """
    k = phase_k(theta_deg)
    states = np.asarray(out["states"])
    ph = np.stack([(states >> (2 * x)) & 3 for x in range(3)], axis=-1)
    hi = ph == PWM
    lo = ph == LOW
    conducting = (hi.sum(-1) == 1) & (lo.sum(-1) == 1)
    k_hi = np.where(conducting, (k * hi).sum(-1), 0.0)
    k_lo = np.where(conducting, (k * lo).sum(-1), 0.0)
    v = np.asarray(out["duty"], dtype=float) / period
    i = np.where(conducting, (v - omega_pu * (k_hi - k_lo)) / 2.0, 0.0)
    return i * (k_hi - k_lo)


# --- vectors -------------------------------------------------------------------------------

@dataclass
class SixStepVectors:
    kind: str
    elec: np.ndarray    # (n_seq, steps) uint16
    cmd: np.ndarray     # int16
    flags: np.ndarray   # uint16: bits 0-2 input flags, bit 15 reset first

    @property
    def shape(self):
        return self.elec.shape

    @property
    def steps(self):
        return int(np.prod(self.elec.shape))


CMD_EDGES = np.array([-32768, -32767, -32766, -16384, -2, -1, 0, 1, 2, 16384, 32766, 32767], dtype=np.int64)


def _cmd_edges(k) -> np.ndarray:
    """Commands at the duty limits: the largest |cmd| that still rounds below duty_min, and so on."""
    out = set(int(v) for v in CMD_EDGES)
    for d in (k.duty_min, k.duty_max):
        c = ((2 * d - 1) << 14) // k.period   # |cmd| where rshift_round(|cmd|*period, 15) crosses d
        for x in range(c - 1, c + 3):
            if 0 <= x <= 32767:
                out.update((x, -x))
    return np.array(sorted(out), dtype=np.int64)


def _boundary_angles(k) -> np.ndarray:
    v = {0, 1, k.cpr - 1, k.cpr - 2, k.cpr, k.cpr + 1, 65535}
    for t in k.thresholds:
        v.update((t - 1, t, t + 1))
    return np.array(sorted(x for x in v if 0 <= x <= 65535), dtype=np.int64)


def six_step_vectors(params: SixStepParams, n_steps: int, seed: int, seq_len: int = 256) -> list[SixStepVectors]:
    """Boundary grid (every threshold +/-1 x command edges x flags), sweeps of every angle in both
    directions, rotations with sign changes, brake and faults, and random records."""
    rng = np.random.default_rng(seed)
    k = params.constants()
    C = k.cpr
    sets: list[SixStepVectors] = []
    used = 0
    # 1. the boundary grid, complete (it is small): angle x command x flags, state reset each record
    ang, cmds = _boundary_angles(k), _cmd_edges(k)
    fl = np.array([0, 1, 2, 4, 5, 6, 7], dtype=np.int64)
    g = np.stack(np.meshgrid(ang, cmds, fl, indexing="ij"), -1).reshape(-1, 3)
    first = g[:, 2] == 0          # every angle x every command edge without flags comes first
    g = np.concatenate([g[first], g[~first][rng.permutation(int((~first).sum()))]])
    g = g[: max(n_steps // 4, int(first.sum()))][:n_steps]
    while used < len(g):
        steps = min(seq_len, len(g) - used)
        n_seq = (len(g) - used) // steps
        gg = g[used: used + n_seq * steps].reshape(n_seq, steps, 3)
        sets.append(SixStepVectors("boundary", gg[..., 0], gg[..., 1], gg[..., 2] | 0x8000))
        used += n_seq * steps
    # 2. the same grid as running sequences (dead-time guard between neighbours)
    rest = n_steps - used
    plan = [("sweep", 0.35), ("rotate", 0.35), ("random", 0.30)]
    for i, (kind, share) in enumerate(plan):
        want = n_steps - sum(v.steps for v in sets) if i == len(plan) - 1 else int(round(rest * share))
        if want <= 0:
            continue
        st = min(seq_len, want)
        n = max(1, want // st)
        extra = want - n * st
        if extra:
            # one short sequence makes the total exact
            sets.extend(six_step_vectors_kind(rng, k, kind, 1, extra))
        sets.extend(six_step_vectors_kind(rng, k, kind, n, st))
    return sets


def six_step_vectors_kind(rng, k, kind: str, n: int, st: int) -> list[SixStepVectors]:
    C = k.cpr
    if kind == "sweep":
        # every angle in order, up or down, from a random start, one command per sequence
        start = rng.integers(0, C, (n, 1))
        stride = rng.choice(np.array([1, 1, 1, -1, -1, -1, 3, -7]), (n, 1))
        elec = (start + stride * np.arange(st)[None, :]) % C
        cmd = np.repeat(rng.choice(_cmd_edges(k), (n, 1)), st, axis=1)
        cmd = np.where(cmd == 0, 1, cmd)
        flags = np.zeros((n, st), dtype=np.int64)
        flags[:, 0] = 0x8000
    elif kind == "rotate":
        speed = rng.choice(np.array([0.02, 0.3, 2.0, 25.0, -0.02, -0.3, -2.0, -25.0]), (n, 1)) * max(1, C / 4096)
        ph = rng.uniform(0, C, (n, 1))
        elec = np.floor(ph + speed * np.arange(st)[None, :]).astype(np.int64) % C
        base = rng.integers(-32768, 32768, (n, 1))
        flip = np.cumsum(rng.random((n, st)) < 0.02, axis=1) % 2
        cmd = np.clip(np.where(flip == 1, -base, base) + rng.integers(-300, 301, (n, st)), -32768, 32767)
        ev = rng.random((n, st))
        flags = np.where(ev < 0.01, 4, np.where(ev < 0.015, 1, np.where(ev < 0.02, 2, 0)))
        flags[:, 0] |= 0x8000
    else:
        elec = np.where(rng.random((n, st)) < 0.9, rng.integers(0, C, (n, st)), rng.integers(0, 65536, (n, st)))
        cmd = np.where(rng.random((n, st)) < 0.2, rng.choice(_cmd_edges(k), (n, st)),
                       rng.integers(-32768, 32768, (n, st)))
        flags = rng.integers(0, 8, (n, st)) | np.where(rng.random((n, st)) < 0.02, 0x8000, 0)
    return [SixStepVectors(kind, elec, cmd, flags)]


def encode(sets: list[SixStepVectors], magic: bytes = b"AF61") -> bytes:
    """Runner stdin: magic, int32 n_seq; per sequence int32 steps; per step uint16 elec (or Hall code),
    int16 cmd, uint16 flags."""
    parts = [magic, np.array([sum(v.shape[0] for v in sets)], dtype="<i4").tobytes()]
    for v in sets:
        n, steps = v.shape
        hdr = np.full((n, 1), steps, dtype="<i4").view(np.uint8).reshape(n, 4)
        body = np.empty((n, steps, 3), dtype="<u2")
        body[..., 0] = v.elec
        body[..., 1] = v.cmd & 0xFFFF
        body[..., 2] = v.flags
        parts.append(np.concatenate([hdr, body.view(np.uint8).reshape(n, -1)], axis=1).tobytes())
    return b"".join(parts)


OUT_DTYPE = np.dtype([("cmp0", "<u2"), ("cmp1", "<u2"), ("cmp2", "<u2"), ("states", "u1"), ("pins", "u1"),
                      ("sector", "u1"), ("flags", "u1"), ("duty", "<u2")])


def decode(raw: bytes, dtype=OUT_DTYPE) -> np.ndarray:
    return np.frombuffer(raw, dtype=dtype)


def compare(ref_run, sets, got_all, fields, res, input_names=("elec", "cmd", "flags")):
    """:func:`annfw.codegen.checks.compare_sets` with the six-step vectors' inputs (elec, cmd, flags)."""
    compare_sets(ref_run, sets, got_all, fields, res, dict(zip(input_names, ("elec", "cmd", "flags"))))
    return res


class SixStepCheck:
    """Bit-exact check of the six_step block against annfw.codegen.reference.six_step."""

    name = NAME

    def __init__(self, params: SixStepParams):
        self.params = params
        self.ref = SixStepReference(params)

    def check(self, target, manifest, work: Path, n: int, seed: int, progress=None):
        from ..verify import BlockResult
        t0 = time.perf_counter()
        res = BlockResult(self.name)
        sets = six_step_vectors(self.params, n, seed)
        raw = build_and_run(target, manifest, work, "runners/six_step_runner.c.j2", context(self.params),
                            "six_step_runner", encode(sets))
        check_size(raw, sum(v.steps for v in sets) * OUT_DTYPE.itemsize, "six_step")
        compare(lambda v: self.ref.run(v.elec, v.cmd, v.flags), sets, decode(raw), OUT_FIELDS, res)
        res.seconds = time.perf_counter() - t0
        return res
