"""The ``pid`` block: rendering, vectors and the bit-exact check (docs/pid.md)."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from annfw import __version__
from annfw.errors import BuildError
from ..reference.pid import C_FIELD, FILT_BITS, Y_LIM, PidPlan, run_pid
from ..render import environment
from ..verify import BlockResult

NAME = "pid"


def context(plan: PidPlan, board_name: str = "", board_sha256: str = "") -> dict:
    return {"version": __version__, "p": plan, "filt_bits": FILT_BITS, "y_lim": Y_LIM, "cf": C_FIELD,
            "board_name": board_name or "-", "board_sha256": board_sha256}


def render(plan: PidPlan, board_name: str = "", board_sha256: str = "") -> dict[str, tuple[str, str]]:
    """{file name: (role, text)} of the pid block."""
    env = environment()
    ctx = context(plan, board_name, board_sha256)
    return {"pid.h": ("header", env.get_template("pid.h.j2").render(ctx)),
            "pid.c": ("source", env.get_template("pid.c.j2").render(ctx))}


@dataclass
class PidVectors:
    kind: str
    r: np.ndarray          # (n_seq, steps) int32 angle LSB
    y: np.ndarray
    lo: np.ndarray         # per-step output limits (output LSB)
    hi: np.ndarray
    reset: np.ndarray      # bool: pid_bumpless(r, y, u_now) before the step
    u_now: np.ndarray
    gains: dict | None = None   # calibration build: the run-time fields of pid_cal_t per sequence (n_seq,)

    @property
    def shape(self):
        return self.r.shape

    @property
    def steps(self) -> int:
        return int(np.prod(self.r.shape))


def draw_gains(plan: PidPlan, n: int, rng) -> dict | None:
    """Run-time gains for n sequences (calibration build): every field at its raw maximum in a quarter of
    them (the bounds' worst case), at its minimum in a tenth, at the board's value in a tenth, else uniform in
    its range."""
    if not plan.cal:
        return None
    u = rng.random(n)
    out = {}
    for f in plan.cal:
        v = rng.integers(f.raw_min, f.raw_max + 1, n)
        v = np.where(u < 0.25, f.raw_max, np.where(u < 0.35, f.raw_min, np.where(u < 0.45, f.init, v)))
        out[f.c_field] = v.astype(np.int64)
    return out


def _plant_closed_loop(plan: PidPlan, r: np.ndarray, rng, lo, hi, reset, u_now, gains=None) -> np.ndarray:
    """Close the loop through a simple DC-motor rack (first-order speed, integrating angle),
    quantised to the angle LSB: returns the y the PID saw."""
    n, steps = r.shape
    from ..reference.pid import PidReference
    ref = PidReference(plan)
    st = ref.init_state(n)
    ts = 1.0 / plan.fs
    tau = rng.uniform(0.02, 0.2, n)              # s
    gain = rng.uniform(5.0, 60.0, n)             # deg/s per V at steady state
    fric = rng.uniform(0.0, 2.0, n)              # V of Coulomb friction
    a = np.exp(-ts / tau)
    w = np.zeros(n)
    th = rng.uniform(-20, 20, n)
    uf = 2.0 ** -plan.u_frac
    af = 2.0 ** plan.angle_frac
    y = np.empty((n, steps), dtype=np.int64)
    for k in range(steps):
        y[:, k] = np.floor(th * af)
        if reset[:, k].any():
            ref.bumpless(st, r[:, k], y[:, k], u_now[:, k], reset[:, k], gains)
        u = ref.step(st, r[:, k], y[:, k], lo[:, k], hi[:, k], gains) * uf
        drive = np.sign(u) * np.maximum(np.abs(u) - fric, 0.0)
        w = a * w + (1 - a) * gain * drive
        th = th + ts * w
    return y


def pid_vectors(plan: PidPlan, n_steps: int, seed: int) -> list[PidVectors]:
    """Saturation, windup and recovery, sign changes, bumpless resets mid-run, random extremes, closed loop."""
    rng = np.random.default_rng(seed)
    af = 2 ** plan.angle_frac
    kinds = [("saturation", 0.15, 200), ("windup", 0.15, 800), ("sign", 0.15, 400), ("reset", 0.15, 400),
             ("random", 0.15, 64), ("closed_loop", 0.25, 1600)]
    sets, remaining = [], n_steps
    for j, (kind, share, steps) in enumerate(kinds):
        want = remaining if j == len(kinds) - 1 else int(round(n_steps * share))
        remaining -= want
        if want <= 0:
            continue
        steps = min(steps, want)
        n_seq = max(1, want // steps)
        extra = want - n_seq * steps
        for n, st in ((n_seq, steps), (1 if extra else 0, extra)):
            if n:
                sets.append(_one_set(plan, kind, n, st, rng, af))
    return sets


def _one_set(plan: PidPlan, kind: str, n: int, st: int, rng, af: int) -> PidVectors:
    k = np.arange(st)[None, :]
    lo = np.full((n, st), plan.u_lo, dtype=np.int64)
    hi = np.full((n, st), plan.u_hi, dtype=np.int64)
    reset = np.zeros((n, st), dtype=bool)
    u_now = np.zeros((n, st), dtype=np.int64)
    y = None
    gains = draw_gains(plan, n, rng)
    if kind == "saturation":
        # steps of +-(5..90) deg held; measurement fixed or slowly moving
        amp = rng.uniform(5, 90, (n, 1)) * rng.choice([-1, 1], (n, 1))
        r = np.round(np.where((k // rng.integers(20, 100, (n, 1))) % 2 == 0, amp, -amp) * af)
        y = np.round(rng.uniform(-46, 46, (n, 1)) * af + rng.normal(0, 3, (n, st)).cumsum(axis=1))
    elif kind == "windup":
        # a long saturating error, then the error reverses: recovery time is what anti-windup buys
        t_sw = rng.integers(st // 4, 3 * st // 4, (n, 1))
        e0 = rng.uniform(10, 60, (n, 1)) * rng.choice([-1, 1], (n, 1))
        r = np.round(np.where(k < t_sw, e0, -0.2 * e0) * af)
        y = np.zeros((n, st))
        lim = rng.integers(plan.u_hi // 8, plan.u_hi + 1, (n, 1))
        hi = np.broadcast_to(lim, (n, st)).copy()
        lo = -hi
    elif kind == "sign":
        # error crossing zero: square and sine references, small measurement noise
        f = rng.uniform(0.5, 8.0, (n, 1))
        amp = rng.uniform(0.01, 20, (n, 1))
        sq = np.sign(np.sin(2 * np.pi * f * k / plan.fs + rng.uniform(0, 6, (n, 1))))
        sn = np.sin(2 * np.pi * f * k / plan.fs)
        r = np.round(np.where(rng.random((n, 1)) < 0.5, sq, sn) * amp * af)
        y = np.round(rng.normal(0, 0.05, (n, st)) * af)
    elif kind == "reset":
        amp = rng.uniform(1, 46, (n, 1))
        r = np.round(amp * np.sin(2 * np.pi * rng.uniform(0.2, 3, (n, 1)) * k / plan.fs) * af)
        y = np.round(0.8 * np.roll(r, 5, axis=1) + rng.normal(0, 0.5, (n, st)) * af)
        reset = rng.random((n, st)) < 0.02
        reset[:, 0] = rng.random(n) < 0.5
        u_now = rng.integers(plan.u_lo - 100, plan.u_hi + 101, (n, st))
        band = rng.uniform(0.2, 1.0, (n, st)) < 0.3
        hi = np.where(band, rng.integers(0, plan.u_hi + 1, (n, st)), hi)
        lo = np.where(band, rng.integers(plan.u_lo, 1, (n, st)), lo)
    elif kind == "random":
        big = 2 * Y_LIM + 1000
        r = rng.integers(-big, big + 1, (n, st))
        y = np.where(rng.random((n, st)) < 0.5, rng.integers(-big, big + 1, (n, st)),
                     rng.integers(-2**31, 2**31, (n, st)))
        r = np.where(rng.random((n, st)) < 0.1, rng.integers(-2**31, 2**31, (n, st)), r)
        lo = rng.integers(-32768, 32768, (n, st))
        hi = rng.integers(-32768, 32768, (n, st))
        reset = rng.random((n, st)) < 0.05
        u_now = rng.integers(-32768, 32768, (n, st))
    else:  # closed_loop
        t = k / plan.fs
        amp = rng.uniform(1, 40, (n, 1))
        f = rng.uniform(0.1, 2, (n, 1))
        shape = rng.integers(0, 3, (n, 1))
        base = np.where(shape == 0, np.sin(2 * np.pi * f * t), np.where(shape == 1, np.sign(np.sin(2 * np.pi * f * t)),
                        2 / np.pi * np.arcsin(np.sin(2 * np.pi * f * t))))
        r = np.round(amp * base * af).astype(np.int64)
        reset = rng.random((n, st)) < 0.002
        u_now = rng.integers(plan.u_lo, plan.u_hi + 1, (n, st))
        y = _plant_closed_loop(plan, r, rng, lo, hi, reset, u_now, gains)
    return PidVectors(kind, np.asarray(r, dtype=np.int64), np.asarray(y, dtype=np.int64), lo, hi, reset, u_now, gains)


def encode_pid(sets: list[PidVectors], plan: PidPlan | None = None) -> bytes:
    """PID1; PID2 (calibration build): each sequence's step count is followed by its pid_cal_t (int32 fields)."""
    cal = plan is not None and bool(plan.cal)
    parts = [b"PID2" if cal else b"PID1", np.array([sum(v.shape[0] for v in sets)], dtype="<i4").tobytes()]
    for v in sets:
        n, steps = v.shape
        rec = np.zeros((n, steps), dtype=[("f", "<i2"), ("u", "<i2"), ("r", "<i4"), ("y", "<i4"),
                                          ("lo", "<i2"), ("hi", "<i2")])
        rec["f"], rec["u"], rec["r"], rec["y"], rec["lo"], rec["hi"] = v.reset, v.u_now, v.r, v.y, v.lo, v.hi
        head = [np.full((n, 1), steps, dtype="<i4")]
        if cal:
            head.append(np.stack([v.gains[f.c_field] for f in plan.cal], axis=1).astype("<i4"))
        head = np.concatenate(head, axis=1).view(np.uint8).reshape(n, -1)
        parts.append(np.concatenate([head, rec.view(np.uint8).reshape(n, -1)], axis=1).tobytes())
    return b"".join(parts)


class PidCheck:
    """Bit-exact check of the pid block against annfw.codegen.reference.pid, plus its error vs float64."""

    name = NAME

    def __init__(self, plan: PidPlan):
        self.plan = plan
        self.error_lsb: np.ndarray | None = None   # |fixed - float64| per step (LSB), of the last check

    def runner_source(self, work: Path) -> Path:
        text = environment().get_template("runners/pid_runner.c.j2").render({"version": __version__,
                                                                              "p": self.plan})
        p = work / "pid_runner.c"
        p.write_text(text)
        return p

    def check(self, target, manifest, work: Path, n: int, seed: int, progress=None) -> BlockResult:
        t0 = time.perf_counter()
        res = BlockResult(self.name)
        exe = target.build_runner([self.runner_source(work), *manifest.sources()], [manifest.dir, work], work,
                                  "pid_runner")
        sets = pid_vectors(self.plan, n, seed)
        raw = target.run(exe, encode_pid(sets, self.plan))
        total = sum(v.steps for v in sets)
        if len(raw) != 26 * total:
            raise BuildError(f"pid runner returned {len(raw)} bytes, expected {26 * total}")
        rec = np.frombuffer(raw, dtype=[("u", "<i2"), ("i", "<i8"), ("d", "<i8"), ("a", "<i8")])
        lsb = 2.0 ** -self.plan.u_frac
        pos = seq_base = 0
        errs = []
        for v in sets:
            tr: dict = {}
            us, uf = run_pid(self.plan, v.r, v.y, v.lo, v.hi, v.reset, v.u_now, want_float=True, trace=tr,
                             gains=v.gains)
            n_seq, steps = v.shape
            g = rec[pos:pos + v.steps].reshape(n_seq, steps)
            got = g["u"].astype(np.int64)
            pos += v.steps
            res.vectors += v.steps
            # the output and the whole state after each step must agree
            bad = (got != us) | (g["i"] != tr["i"]) | (g["d"] != tr["d"]) | (g["a"] != tr["u_acc"])
            if bad.any() and res.first_mismatch is None:
                q, kk = map(int, np.argwhere(bad)[0])
                res.first_mismatch = {
                    "sequence": seq_base + q, "kind": v.kind, "step": kk,
                    "inputs": {"r": int(v.r[q, kk]), "y": int(v.y[q, kk]), "u_lo": int(v.lo[q, kk]),
                               "u_hi": int(v.hi[q, kk]), "bumpless": bool(v.reset[q, kk]), "u_now": int(v.u_now[q, kk])},
                    "expected": int(us[q, kk]), "got": int(got[q, kk]),
                    "gains": {k: int(a[q]) for k, a in (v.gains or {}).items()},
                    "expected_state": {"i_acc": int(tr["i"][q, kk]), "d_acc": int(tr["d"][q, kk]),
                                       "u_acc": int(tr["u_acc"][q, kk])},
                    "got_state": {"i_acc": int(g["i"][q, kk]), "d_acc": int(g["d"][q, kk]), "u_acc": int(g["a"][q, kk])},
                }
            res.mismatches += int(bad.sum())
            if v.kind != "random":   # the float comparison is about the algorithm, not clamped garbage
                e = np.abs(us * lsb - uf) / lsb
                errs.append((v.kind, e))
                res.max_abs_error_vs_float = max(res.max_abs_error_vs_float, float(e.max()) * lsb)
            seq_base += n_seq
        res.max_lsb_error_vs_float = res.max_abs_error_vs_float / lsb
        self.error_lsb = errs
        res.seconds = time.perf_counter() - t0
        return res
