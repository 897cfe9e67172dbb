"""The pid block: bit-exact C, its error against float64, anti-windup, bumpless reset, K3, the one-LSB catch."""

from __future__ import annotations

import math
import re
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from annfw.codegen import __version__
from annfw.codegen.checks.pid import PidCheck, pid_vectors, render
from annfw.codegen.reference.pid import PidFloat64, PidReference, plan_pid, plan_pid_for_board, run_pid
from annfw.codegen.render import environment, tanh_context, write_sources
from annfw.codegen.verify import run_checks
from annfw.models.board import load_board
from annfw.models.pid_float import PidFloat
from tests.conftest import ROOT

BOARD = ROOT / "models" / "eps_rack.toml"


def shipped_plan(**kw):
    """The shipped board's PID in the literal build (its [calibration] table left out; the calibration build
    is tests/codegen/test_calibration.py's)."""
    b = replace(load_board(BOARD), calibration=())
    if not kw:
        return plan_pid_for_board(b, 9)
    g = b.controller.pid
    args = dict(k1=g.k1, k2=g.k2, k3=g.k3, fs=400.0, u_min=-12.0, u_max=12.0, angle_frac=9, tau_d_s=g.tau_d_s)
    args.update(kw)
    return plan_pid(**args)


def write_pid(plan, d: Path) -> Path:
    files = render(plan, "test")
    files["annfw_fixed.h"] = ("header", environment().get_template("annfw_fixed.h.j2").render(
        {"version": __version__, "tanh": tanh_context()}))
    write_sources(d, files, {}, [])
    return d


def check(plan, src, n=40000, seed=5):
    c = PidCheck(plan)
    return run_checks([c], src, n, seed)["blocks"]["pid"], c


def test_k3_is_represented():
    p = shipped_plan()
    for g in (p.kp, p.ki, p.kd):
        assert 2**29 <= g.mant < 2**30
        assert abs(p.gain_value(g) / g.real - 1) < 2.0**-29
    assert p.kd.real == pytest.approx(0.0000025 * 400)
    # one angle LSB per sample is 0.004 output LSB but 8 accumulator LSB (32-bit form, 11 bits below the LSB)
    one = p.gain_value(p.kd) * 2.0**-p.angle_frac
    assert p.acc_bits == 32 and p.acc_shift == 11
    assert one * 2**p.u_frac < 0.01 and one * 2**p.acc_frac > 8


def test_int32_proof_and_fallback():
    """The shipped board gets the 32-bit form (every proven bound below 2^31, the dt clamp proven idle);
    a board whose P term can pass 2^31 falls back to the 64-bit form with 20 bits below the LSB."""
    p = shipped_plan()
    b = dict(p.bounds)
    assert p.acc_bits == 32 and max(b.values()) < 2**31 and not p.dt_clamp
    assert 0.9e9 < b["P"] < 1.0e9 and b["u_try = P + I_new + D"] < 1.1e9 and b["dt"] <= p.acc_abs
    for aw in ("clamping", "back_calculation"):
        assert shipped_plan(anti_windup=aw, kb=150.0).acc_bits == 32
    q = shipped_plan(k1=0.3)
    assert q.acc_bits == 64 and q.acc_shift == 20 and q.bounds == ()
    # the bounds hold on the extremes: int64 reference never leaves int32 on the random vectors
    tr: dict = {}
    for v in pid_vectors(p, 20000, 3):
        run_pid(p, v.r, v.y, v.lo, v.hi, v.reset, v.u_now, trace=tr)
        for key in ("i", "d", "u_acc"):
            assert np.abs(tr[key]).max() <= p.acc_abs


def test_derivative_acts_on_the_measurement():
    """A ramp of the measurement at 400 deg/s: K3 fs dy = 1 mV = 2 LSB of output; a reference ramp gives no D."""
    p, p0 = shipped_plan(), shipped_plan(k3=0.0)
    n = 200
    ramp = np.round(np.arange(n) * 1.0 * 2**9)[None, :].astype(np.int64)
    zero = np.zeros_like(ramp)
    lo, hi = np.full_like(ramp, p.u_lo), np.full_like(ramp, p.u_hi)
    # measurement ramps with the reference: e = 0, only D acts
    u = run_pid(p, ramp, ramp, lo, hi)
    u0 = run_pid(p0, ramp, ramp, lo, hi)
    assert np.all(u0 == 0)
    assert u[0, -1] == round(-0.001 * 2**11)        # -2 LSB, sign opposes the motion
    # reference ramp alone: no derivative kick (same output with and without K3)
    assert np.array_equal(run_pid(p, ramp, zero, lo, hi), run_pid(p0, ramp, zero, lo, hi))


def test_float_twin_is_models_pid_float():
    p = shipped_plan()
    rng = np.random.default_rng(1)
    r = np.round(np.cumsum(rng.normal(0, 2, 600)) * 2**9).astype(np.int64)
    y = np.round(np.cumsum(rng.normal(0, 2, 600)) * 2**9).astype(np.int64)
    f64 = PidFloat64(p, 1)
    ref = PidFloat(u_min=-12.0, u_max=12.0)  # shipped_plan() limits
    for k in range(600):
        a = f64.step(r[k:k + 1], y[k:k + 1], np.array([p.u_lo]), np.array([p.u_hi]))[0]
        b = ref.step(r[k] / 512, y[k] / 512)
        assert a == pytest.approx(b, abs=1e-9)


@pytest.mark.parametrize("aw", ["clamping", "back_calculation"])
def test_bit_exact_and_error_vs_float(tmp_path, aw):
    p = shipped_plan(anti_windup=aw, kb=150.0) if aw != "clamping" else shipped_plan()
    res, c = check(p, write_pid(p, tmp_path), n=60000)
    assert res["mismatches"] == 0, res["first_mismatch"]
    assert res["vectors"] == 60000
    # the final rounding of the output plus the accumulated 2^-12-LSB roundings of the 32-bit
    # accumulator (docs/pid.md)
    assert res["max_lsb_error_vs_float"] <= 0.65
    kinds = {k for k, _ in c.error_lsb}
    assert {"saturation", "windup", "sign", "reset", "closed_loop"} <= kinds


@pytest.mark.parametrize("i", range(3))
def test_random_gains_bit_exact(tmp_path, i):
    rng = np.random.default_rng(100 + i)
    p = plan_pid(k1=10 ** rng.uniform(-4, 1.5), k2=10 ** rng.uniform(-3, 2), k3=10 ** rng.uniform(-8, -1), fs=400.0,
                 u_min=-rng.uniform(0.5, 24), u_max=rng.uniform(0.5, 24), angle_frac=int(rng.integers(3, 12)),
                 tau_d_s=rng.uniform(0, 0.05), anti_windup=["clamping", "back_calculation"][i % 2], kb=50.0)
    res, _ = check(p, write_pid(p, tmp_path), n=20000, seed=i)
    assert res["mismatches"] == 0, res["first_mismatch"]


def test_anti_windup_recovers():
    """A long saturating error, then reversal: the output leaves the limit within a few steps."""
    p = shipped_plan()
    n, t_sw = 1, 800
    steps = 900
    r = np.where(np.arange(steps) < t_sw, 40 * 512, -20 * 512)[None, :].astype(np.int64)
    y = np.zeros_like(r)
    lo, hi = np.full_like(r, p.u_lo), np.full_like(r, p.u_hi)
    u = run_pid(p, r, y, lo, hi)[0]
    # conditional integration fills the integrator exactly to the limit, no further
    assert np.all(u[40:t_sw] == p.u_hi)
    # the integrator stopped at hi - K1 e (12 - 4.52 = 7.48 V), not at the limit (12 V): after the sign
    # change the output leaves saturation at once and crosses zero after (7.48 - 2.26) / 0.1 = 52 steps, not 97
    assert u[t_sw] < p.u_hi - 0.113 * 55 * 2**11
    k_neg = int(np.argmax(u[t_sw:] < 0))
    assert u[t_sw + k_neg] < 0 and 45 < k_neg < 60, k_neg
    # dynamic limits (soft stops) are respected and the integrator does not wind against them
    hi2 = np.full_like(r, 1000)
    u2 = run_pid(p, r, y, lo, hi2)[0]
    assert u2.max() <= 1000
    assert int(np.argmax(u2[t_sw:] < 0)) <= k_neg


def test_bumpless_reset_continues_the_command():
    p = shipped_plan()
    ref = PidReference(p)
    rng = np.random.default_rng(3)
    n = 500
    st = ref.init_state(n)
    r = np.round(rng.uniform(-40, 40, n) * 512).astype(np.int64)
    y = np.round(rng.uniform(-40, 40, n) * 512).astype(np.int64)
    u_now = rng.integers(p.u_lo, p.u_hi + 1, n)
    ref.bumpless(st, r, y, u_now)
    u = ref.step(st, r, y, np.full(n, p.u_lo), np.full(n, p.u_hi))
    ki_e = np.abs(np.clip(r - y, -2**20, 2**20)) * p.gain_value(p.ki) * 2.0**(p.u_frac - p.angle_frac)
    ok = np.abs(u - u_now) <= ki_e + 1
    # where u_now - K1 e lies beyond the limits the integrator clamps: no continuation possible
    pe = np.abs(u_now / 2048 - (r - y) * 0.113 / 512) < 11.9
    assert np.all(ok[pe]) and pe.sum() > 50


def test_vectors_cover_the_issue_list():
    kinds = {v.kind for v in pid_vectors(shipped_plan(), 20000, 1)}
    assert {"saturation", "windup", "sign", "reset", "random", "closed_loop"} == kinds


def test_catches_one_lsb_gain_and_patched_constant(tmp_path):
    p = shipped_plan()
    # nudge K1 until its mantissa changes by exactly one
    k1, step = 0.113, 1e-12
    while True:
        k1 += step
        q = shipped_plan(k1=k1)
        if q.kp.mant != p.kp.mant:
            break
        step *= 1.5
    assert q.kp.mant - p.kp.mant == 1
    res, _ = check(p, write_pid(q, tmp_path / "nudged"), n=20000)
    assert res["mismatches"] > 0
    # a patched constant in the generated C: the derivative filter coefficient
    src = write_pid(p, tmp_path / "patched")
    text = (src / "pid.c").read_text()
    new = text.replace(f"pid_smull({p.filt_b}, ", f"pid_smull({p.filt_b + 1}, ", 1)
    assert new != text
    (src / "pid.c").write_text(new)
    res, _ = check(p, src, n=20000)
    assert res["mismatches"] > 0
