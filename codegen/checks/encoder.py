"""The ``encoder`` block: parameters, rendering, vectors and the bit-exact check.

See docs/encoder.md for the formats and the algorithms; the Python reference is
:class:`annfw.codegen.reference.encoder.EncoderReference`, the C is
firmware_templates/encoder.{h,c}.j2 and the test runner
firmware_templates/runners/encoder_runner.c.j2.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from .. import fixed
from annfw.errors import InputError
from ..reference.encoder import (OP_COUNTER, OP_INDEX, OP_LEVELS, OP_SETPOS, OP_SPEED, OUT_FIELDS,
                                 EncoderReference)
from . import build_and_run, check_size, compare_sets, fixed_header, render_block

NAME = "encoder"
QDEC_ILLEGAL = 2
# A/B state s = (A << 1) | B.  Counting up (+1, encoder sense) is A leading B: 0 -> 2 -> 3 -> 1 -> 0.
GRAY_UP = (0, 2, 3, 1)


def qdec_table() -> list[int]:
    """16-entry transition table indexed by (prev << 2) | cur: +1, -1, 0, or QDEC_ILLEGAL (both changed)."""
    t = []
    for prev in range(4):
        for cur in range(4):
            if prev == cur:
                t.append(0)
            elif prev ^ cur == 3:
                t.append(QDEC_ILLEGAL)
            else:
                i = GRAY_UP.index(prev)
                t.append(1 if GRAY_UP[(i + 1) % 4] == cur else -1)
    return t


def _err(field: str, msg: str) -> InputError:
    return InputError("encoder parameters", field, msg)


@dataclass(frozen=True)
class EncoderParams:
    """Encoder block parameters, from the board file.

    counts_per_rev   quadrature counts per mechanical revolution (4 x ppr), 4 .. 65536
    pole_pairs       motor pole pairs (electrical angle = pole_pairs x mechanical)
    counter_modulus  hardware counter period: 65536 (free 16-bit timer) or counts_per_rev (ARR = counts - 1)
    index_present    whether an index pulse is wired
    index_count      where the index is expected, in raw counts within the revolution (encoder sense)
    index_window     later index pulses correct the count only when within +/- this many counts
                     (default counts/20, at least 1)
    index_bad_limit  this many consecutive bad pulses clear "homed" (default 5)
    align_offset     mechanical angle (motor sense, counts) at electrical zero (rotor on phase U)
    direction        +1 when the encoder counts up for positive motor rotation, else -1
    gear_ratio       motor turns per steering turn (26)
    steer_sign       +1 when positive motor rotation turns the steering clockwise (positive), else -1
    steer_frac       steering angle format: int16 degrees * 2**steer_frac (the controller's signal format)
    capture_hz       frequency of the timer that timestamps encoder edges
    speed_frac       speed format: int32 mechanical rpm * 2**speed_frac (None: derived, see docs)
    speed_timeout_s  no edge for this long reads speed 0
    """

    counts_per_rev: int
    pole_pairs: int
    counter_modulus: int = 65536
    index_present: bool = True
    index_count: int = 0
    index_window: int | None = None
    index_bad_limit: int = 5
    align_offset: int = 0
    direction: int = 1
    gear_ratio: float = 26.0
    steer_sign: int = 1
    steer_frac: int = 9
    capture_hz: int = 1_000_000
    speed_frac: int | None = None
    speed_timeout_s: float = 0.25

    def __post_init__(self):
        C = self.counts_per_rev
        if not isinstance(C, int) or not 4 <= C <= 65536:
            raise _err("counts_per_rev", f"expected an integer in 4..65536, got {C!r}")
        if not isinstance(self.pole_pairs, int) or not 1 <= self.pole_pairs <= 4096 or self.pole_pairs > C:
            raise _err("pole_pairs", f"expected an integer in 1..min(4096, counts_per_rev), got {self.pole_pairs!r}")
        if self.counter_modulus not in (65536, C):
            raise _err("counter_modulus", f"expected 65536 or counts_per_rev ({C}), got {self.counter_modulus!r}")
        if not 0 <= self.index_count < C:
            raise _err("index_count", f"expected 0..{C - 1}, got {self.index_count!r}")
        if self.index_window is not None and not 0 <= self.index_window <= C // 2:
            raise _err("index_window", f"expected 0..{C // 2}, got {self.index_window!r}")
        if not 1 <= self.index_bad_limit <= 255:
            raise _err("index_bad_limit", f"expected 1..255, got {self.index_bad_limit!r}")
        if not 0 <= self.align_offset < C:
            raise _err("align_offset", f"expected 0..{C - 1}, got {self.align_offset!r}")
        if self.direction not in (1, -1):
            raise _err("direction", f"expected +1 or -1, got {self.direction!r}")
        if self.steer_sign not in (1, -1):
            raise _err("steer_sign", f"expected +1 or -1, got {self.steer_sign!r}")
        if not self.gear_ratio > 0:
            raise _err("gear_ratio", f"expected a positive ratio, got {self.gear_ratio!r}")
        if not 0 <= self.steer_frac <= 14:
            raise _err("steer_frac", f"expected 0..14, got {self.steer_frac!r}")
        if not 1000 <= self.capture_hz <= 1_000_000_000:
            raise _err("capture_hz", f"expected 1000..1e9 Hz, got {self.capture_hz!r}")
        if self.speed_frac is not None and not 0 <= self.speed_frac <= 16:
            raise _err("speed_frac", f"expected 0..16, got {self.speed_frac!r}")
        if not 0 < self.speed_timeout_s * self.capture_hz < 2**32:
            raise _err("speed_timeout_s", "expected a timeout of 1 .. 2**32-1 capture ticks")
        self.constants()

    def constants(self) -> SimpleNamespace:
        """Every integer the C and the reference share (the block's plan)."""
        C, P = self.counts_per_rev, self.pole_pairs
        th_r, th_s = fixed.mulmod_params(1, C, 32768)
        el_r, el_s = fixed.mulmod_params(P, C, C - 1)
        win = self.index_window if self.index_window is not None else max(1, C // 20)
        # steering: deg * 2**f = pos * 360 * 2**f * sign / (C * G); K = round(that * 2**s), |K| < 2**31
        exact = Fraction(360 * 2**self.steer_frac * self.steer_sign) / (C * Fraction(self.gear_ratio))
        steer_s = None
        for s in range(62, 0, -1):
            k = round(exact * 2**s)
            if abs(k) < 2**31 - 1:
                steer_s, steer_k = s, k
                break
        if steer_s is None or steer_k == 0:
            raise _err("gear_ratio", "steering scale out of range")
        # speed: rpm * 2**f = dN * capture_hz * 60 * 2**f / (C * dt);  K < 2**20 when possible
        if self.speed_frac is None:
            f = 0
            while f < 16 and round(Fraction(self.capture_hz * 60 * 2 ** (f + 1), C)) < 2**20:
                f += 1
        else:
            f = self.speed_frac
        spd_k = round(Fraction(self.capture_hz * 60 * 2**f, C))
        if not 1 <= spd_k < 2**32:
            raise _err("speed_frac", f"speed scale {spd_k} does not fit 32 bits")
        return SimpleNamespace(
            cpr=C, pole_pairs=P, modulus=self.counter_modulus, index_present=bool(self.index_present),
            index_count=self.index_count, index_window=win, index_bad_limit=self.index_bad_limit,
            align=self.align_offset, direction=self.direction,
            qdec=np.array(qdec_table(), dtype=np.int64), qdec_illegal=QDEC_ILLEGAL,
            th_r=th_r, th_s=th_s, el_r=el_r, el_s=el_s,
            steer_frac=self.steer_frac, steer_k=steer_k, steer_s=steer_s, steer_exact=float(exact),
            speed_frac=f, spd_k=spd_k, spd_nclamp=(2**32 - 1) // spd_k,
            spd_timeout=max(1, int(round(self.speed_timeout_s * self.capture_hz))),
            capture_hz=self.capture_hz, gear_ratio=self.gear_ratio,
        )


def context(params: EncoderParams) -> dict:
    k = params.constants()
    d = dict(vars(k))
    d["qdec"] = [int(v) for v in k.qdec]
    d["name"] = NAME
    d["NAME"] = NAME.upper()
    d["steer_lsb_deg"] = 2.0 ** -k.steer_frac
    d["speed_lsb_rpm"] = 2.0 ** -k.speed_frac
    d["pow2"] = (k.cpr & (k.cpr - 1)) == 0
    return d


def render(params: EncoderParams) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)}: encoder.h, encoder.c and the shared annfw_fixed.h."""
    ctx = context(params)
    files = render_block("encoder", ctx)
    files.update(fixed_header())
    return files


# --- vectors ------------------------------------------------------------------------------

@dataclass
class EncoderVectors:
    kind: str
    op: np.ndarray        # (n_seq, steps) OP_*
    a: np.ndarray         # uint16 argument
    b: np.ndarray         # uint32
    c: np.ndarray         # uint32
    init_pos: np.ndarray  # (n_seq,) int32, motor sense

    @property
    def shape(self):
        return self.op.shape

    @property
    def steps(self):
        return int(np.prod(self.op.shape))


def _times(rng, n, steps):
    """Sample times (uint32, wrapping) with per-sequence mean step."""
    tmax = rng.choice(np.array([3, 60, 2500, 400000]), size=(n, 1))
    dt = rng.integers(1, tmax + 1, size=(n, steps))
    t0 = rng.integers(0, 2**32, size=(n, 1))
    return (t0 + np.cumsum(dt, axis=1)) & 0xFFFFFFFF, dt


def _edge_times(rng, moved, t, dt):
    """Timestamp of the latest edge: inside the step where the position moved, else held."""
    n, steps = moved.shape
    te = (t - rng.integers(0, np.maximum(dt, 1))) & 0xFFFFFFFF
    k = np.arange(steps)
    idx = np.maximum.accumulate(np.where(moved, k[None, :], -1), axis=1)
    held = np.take_along_axis(te, np.maximum(idx, 0), axis=1)
    return np.where(idx >= 0, held, (t[:, :1] - dt[:, :1]) & 0xFFFFFFFF)


def _walk_levels(rng, k, n, steps, init_pos):
    """Level-mode random walks with direction changes, illegal jumps, wide/glitchy index pulses."""
    C = k.cpr
    pm = rng.uniform(0.05, 0.95, (n, 1))
    pr = rng.choice(np.array([0.0, 0.005, 0.05, 0.3]), (n, 1))
    pj = rng.choice(np.array([0.0, 0.0, 0.002, 0.02]), (n, 1))
    pg = rng.choice(np.array([0.0, 0.0, 0.003, 0.03]), (n, 1))
    width = rng.integers(1, 4, (n, 1))
    idx_off = rng.choice(np.array([0, 0, 1, -1, k.index_window, -k.index_window, k.index_window + 1,
                                   -k.index_window - 1, C // 3]), (n, 1))
    is_speed = rng.random((n, steps)) < 0.08
    is_setpos = rng.random((n, steps)) < 0.002
    sign0 = np.where(rng.random((n, 1)) < 0.5, -1, 1)
    flips = np.where(rng.random((n, steps)) < pr, -1, 1)
    dirn = sign0 * np.cumprod(flips, axis=1)
    move = (rng.random((n, steps)) < pm) & ~is_speed & ~is_setpos
    d = np.where(move, dirn, 0)
    d = np.where(move & (rng.random((n, steps)) < pj), 2 * dirn, d)
    p0 = rng.integers(0, C, (n, 1))
    p = p0 + np.cumsum(d, axis=1)
    ab = np.array(GRAY_UP)[p & 3]
    rel = (p - (k.index_count + idx_off)) % C
    ind = (rel < width) & bool(k.index_present)
    ind = ind | (rng.random((n, steps)) < pg)
    t, dt = _times(rng, n, steps)
    te = _edge_times(rng, d != 0, t, dt)
    op = np.where(is_speed, OP_SPEED, np.where(is_setpos, OP_SETPOS, OP_LEVELS))
    a = np.where(op == OP_LEVELS, ab | (ind.astype(np.int64) << 2), 0)
    b = np.where(op == OP_SPEED, te, np.where(op == OP_SETPOS, rng.integers(0, 2**32, (n, steps)), 0))
    c = np.where(op == OP_SPEED, t, 0)
    return EncoderVectors("walk_levels", op, a, b, c, init_pos)


def _counter(rng, k, n, steps, init_pos, kind="counter"):
    """Hardware-counter readings: slow and fast motion, reversals, 16-bit wraps, index captures."""
    C, M = k.cpr, k.modulus
    vmax = rng.choice(np.array([1, 2, 5, 60, max(1, M // 8), max(1, M // 2 - 1), M // 2 + 7]), (n, 1))
    hold = rng.random((n, steps)) < rng.choice(np.array([0.01, 0.1, 0.5]), (n, 1))
    hold[:, 0] = True
    lev = rng.uniform(-1, 1, (n, steps))
    kk = np.arange(steps)
    idx = np.maximum.accumulate(np.where(hold, kk[None, :], 0), axis=1)
    v = np.round(np.take_along_axis(lev, idx, axis=1) * vmax).astype(np.int64)
    p0 = np.where(rng.random((n, 1)) < 0.3, M - rng.integers(1, 20, (n, 1)), rng.integers(0, M, (n, 1)))
    p = p0 + np.cumsum(v, axis=1)
    prev = np.concatenate([p0, p[:, :-1]], axis=1)
    ii = k.index_count + rng.choice(np.array([0, 0, 1, -2, k.index_window, -k.index_window - 1, C // 2]), (n, 1))
    k1 = np.floor_divide(prev - ii, C)
    k2 = np.floor_divide(p - ii, C)
    cross = (k1 != k2) & bool(k.index_present)
    x = ii + np.maximum(k1, k2) * C
    # early / late pulses: on time, just inside and just outside the window, anywhere
    w = k.index_window
    edges = np.array([0, 1, -1, w - 1, -(w - 1), w, -w, w + 1, -(w + 1), w + 2, -(w + 2)])
    jitter = np.where(rng.random((n, steps)) < 0.3, rng.choice(edges, (n, steps)),
                      np.where(rng.random((n, steps)) < 0.05, rng.integers(-2 * w - 2, 2 * w + 3, (n, steps)), 0))
    # the capture replaces the next reading: shift the crossing flag one step later
    cap_now = np.zeros_like(cross)
    cap_now[:, 1:] = cross[:, :-1]
    cap_val = np.zeros_like(x)
    cap_val[:, 1:] = (x[:, :-1] + jitter[:, :-1]) % M
    glitch = rng.random((n, steps)) < 0.002
    is_speed = (rng.random((n, steps)) < 0.1) & ~cap_now
    is_setpos = (rng.random((n, steps)) < 0.001) & ~cap_now & ~is_speed
    op = np.where(cap_now | glitch & bool(k.index_present), OP_INDEX,
                  np.where(is_speed, OP_SPEED, np.where(is_setpos, OP_SETPOS, OP_COUNTER)))
    raw = p % M
    if M < 65536:
        bad = rng.random((n, steps)) < 0.003
        raw = np.where(bad, rng.integers(M, 65536, (n, steps)), raw)
    a = np.where(op == OP_COUNTER, raw,
                 np.where(op == OP_INDEX, np.where(cap_now, cap_val, rng.integers(0, 65536, (n, steps))), 0))
    t, dt = _times(rng, n, steps)
    te = _edge_times(rng, v != 0, t, dt)
    b = np.where(op == OP_SPEED, te, np.where(op == OP_SETPOS, rng.integers(0, 2**32, (n, steps)), 0))
    c = np.where(op == OP_SPEED, t, 0)
    return EncoderVectors(kind, op, a, b, c, init_pos)


def _fuzz(rng, k, n, steps, init_pos):
    op = rng.choice(np.array([OP_LEVELS, OP_COUNTER, OP_INDEX, OP_SPEED, OP_SETPOS]), (n, steps),
                    p=[0.35, 0.35, 0.1, 0.17, 0.03])
    a = np.where(op == OP_LEVELS, rng.integers(0, 8, (n, steps)), rng.integers(0, 65536, (n, steps)))
    b = rng.integers(0, 2**32, (n, steps))
    c = np.where(rng.random((n, steps)) < 0.5, (b + rng.integers(0, 1000, (n, steps))) & 0xFFFFFFFF,
                 rng.integers(0, 2**32, (n, steps)))
    return EncoderVectors("fuzz", op, a, b, c, init_pos)


def encoder_vectors(params: EncoderParams, n_steps: int, seed: int, seq_len: int = 500) -> list[EncoderVectors]:
    """Level walks, counter readings, +/-2**31 wraps and fuzz, about n_steps steps in all."""
    rng = np.random.default_rng(seed)
    k = params.constants()
    plan = [("walk_levels", 0.3), ("counter", 0.3), ("wrap_levels", 0.1), ("wrap_counter", 0.1), ("fuzz", 0.2)]
    sets = []
    remaining = n_steps
    for i, (kind, share) in enumerate(plan):
        want = remaining if i == len(plan) - 1 else int(round(n_steps * share))
        remaining -= want
        if want <= 0:
            continue
        steps = min(seq_len, want)
        n_seq = max(1, want // steps)
        extra = want - n_seq * steps
        for n, st in ((n_seq, steps), (1 if extra else 0, extra)):
            if n == 0:
                continue
            if kind.startswith("wrap"):
                # start a few hundred counts (or one fast move) from +/-2**31, either side
                off = rng.integers(-3000, 3000, n)
                init = fixed.wrap32(np.where(rng.random(n) < 0.5, 2**31, -(2**31)) + off)
            else:
                init = np.where(rng.random(n) < 0.2, rng.integers(-(2**31), 2**31, n), 0)
            if kind.endswith("levels"):
                v = _walk_levels(rng, k, n, st, init)
            elif kind.endswith("counter"):
                v = _counter(rng, k, n, st, init)
            else:
                v = _fuzz(rng, k, n, st, init)
            v.kind = kind
            sets.append(v)
    return sets


def encode(sets: list[EncoderVectors]) -> bytes:
    """Runner stdin: "AFE1", int32 n_seq; per sequence int32 steps, int32 init_pos;
    per step uint16 op, uint16 a, uint32 b, uint32 c (little-endian)."""
    parts = [b"AFE1", np.array([sum(v.shape[0] for v in sets)], dtype="<i4").tobytes()]
    rec = np.dtype([("op", "<u2"), ("a", "<u2"), ("b", "<u4"), ("c", "<u4")])
    for v in sets:
        n, steps = v.shape
        hdr = np.empty((n, 2), dtype="<i4")
        hdr[:, 0] = steps
        hdr[:, 1] = v.init_pos
        body = np.empty((n, steps), dtype=rec)
        body["op"], body["a"], body["b"], body["c"] = v.op, v.a, v.b & 0xFFFFFFFF, v.c & 0xFFFFFFFF
        rows = np.concatenate([hdr.view(np.uint8).reshape(n, 8), body.view(np.uint8).reshape(n, -1)], axis=1)
        parts.append(rows.tobytes())
    return b"".join(parts)


OUT_DTYPE = np.dtype([("pos", "<i4"), ("speed", "<i4"), ("mech", "<u2"), ("elec", "<u2"), ("steer", "<i2"),
                      ("homed", "<u2"), ("errors", "<u2"), ("index_good", "<u2"), ("index_bad", "<u2"),
                      ("pad", "<u2")])


class EncoderCheck:
    """Bit-exact check of the encoder block against annfw.codegen.reference.encoder."""

    name = NAME
    # annfw bench: the per-reading cost (the 400 Hz control step extends the hardware counter with it)
    bench_function = "encoder_update_counter"

    def __init__(self, params: EncoderParams):
        self.params = params
        self.ref = EncoderReference(params)

    def check(self, target, manifest, work: Path, n: int, seed: int, progress=None):
        from ..verify import BlockResult
        t0 = time.perf_counter()
        res = BlockResult(self.name)
        sets = encoder_vectors(self.params, n, seed)
        raw = build_and_run(target, manifest, work, "runners/encoder_runner.c.j2", context(self.params),
                            "encoder_runner", encode(sets))
        total = sum(v.steps for v in sets)
        check_size(raw, total * OUT_DTYPE.itemsize, "encoder")
        lsb_err = [0.0]

        def ref_run(v):
            want = self.ref.run(v.op, v.a, v.b, v.c, v.init_pos)
            lsb_err[0] = max(lsb_err[0], float(np.max(np.abs(want["steer"] - want["steer_float"]))))
            return want

        compare_sets(ref_run, sets, np.frombuffer(raw, dtype=OUT_DTYPE), OUT_FIELDS, res,
                     {"op": "op", "a": "a", "b": "b", "c": "c"})
        k = self.params.constants()
        res.max_lsb_error_vs_float = lsb_err[0]
        res.max_abs_error_vs_float = lsb_err[0] * 2.0 ** -k.steer_frac
        res.seconds = time.perf_counter() - t0
        return res
