"""The six_step block: exact sectors, the table against an ideal trapezoidal motor, duty, coast,
brake, dead-time guard, bit-exact C, mutation catching, strict builds."""

from __future__ import annotations

import re

import numpy as np
import pytest

from annfw.codegen.checks import six_step as six
from annfw.errors import InputError
from annfw.codegen.reference.six_step import (FLOAT, LOW, OUT_BRAKE, OUT_COAST, OUT_DT_GUARD, OUT_FAULT, OUT_LIMIT,
                                        PWM, SixStepReference)

from .motor_util import m0_undefined, patch, strict_compile, strip_comments, verify, verify_on, write

RACK = six.SixStepParams(counts_per_rev=4096, pwm_period=4200, dead_time=84)
INV = six.SixStepParams(counts_per_rev=4000, pwm_period=1800, dead_time=20, mode="high_side",
                        high_active_high=False, low_active_high=False)


def phases(states):
    s = np.asarray(states)
    return np.stack([(s >> (2 * x)) & 3 for x in range(3)], axis=-1)


@pytest.mark.parametrize("cpr", [4, 5, 12, 13, 1000, 1001, 4000, 4096, 4097, 65535, 65536])
def test_sector_thresholds_exact(cpr):
    ref = SixStepReference(six.SixStepParams(counts_per_rev=cpr, pwm_period=1000))
    e = np.arange(cpr, dtype=np.int64)
    # sector = floor((theta_deg + 30) / 60) mod 6 with theta_deg = 360 e / cpr, in exact integers
    want = ((12 * e + cpr) // (2 * cpr)) % 6
    assert np.array_equal(ref.sector(e), want)


@pytest.mark.parametrize("cpr", list(range(4, 140)) + [1000, 1001, 4000, 4095, 4096, 4097, 40000, 65535, 65536])
def test_sector_buckets_exact(cpr):
    # the C looks the sector up in <= 16 buckets of 2**k counts, one compare; same as the thresholds
    k, thr, lohi = six.sector_buckets(cpr)
    e = np.arange(cpr)
    b = e >> k
    s = np.where(e >= np.array(thr)[b], np.array(lohi)[b] >> 4, np.array(lohi)[b] & 15)
    assert np.array_equal(s, six.sector_of(e, cpr)) and len(thr) <= 16


def test_rack_sector_zero_origin():
    # 4096 counts, 4 pole pairs: the electrical input is 0..4095 per electrical turn, 682.67 per sector;
    # sector 0 = [-30, 30) degrees = elec in [3755, 4096) and [0, 342)
    ref = SixStepReference(RACK)
    assert six.sector_thresholds(4096) == [342, 1024, 1707, 2390, 3072, 3755]
    assert list(ref.sector(np.array([3754, 3755, 0, 341, 342]))) == [5, 0, 0, 0, 1]


def test_alignment_equilibrium_is_electrical_zero():
    # driving U high, V and W low pulls the rotor to theta = 0 (stable): the origin of the table
    th = np.linspace(-179.5, 179.5, 719)
    k = six.phase_k(th)
    torque = k[:, 0] - 0.5 * k[:, 1] - 0.5 * k[:, 2]
    zero = th[np.argmin(np.abs(torque) + (np.abs(th) > 90) * 10)]
    assert abs(zero) < 0.5
    assert torque[np.searchsorted(th, -10)] > 0 and torque[np.searchsorted(th, 10)] < 0


@pytest.mark.parametrize("params", [RACK, INV, six.SixStepParams(counts_per_rev=1001, pwm_period=999, dead_time=9)],
                         ids=["rack", "inverted", "odd"])
@pytest.mark.parametrize("cmd", [1, 7, 1000, 32767, -1, -7, -1000, -32768])
def test_torque_sign_and_never_zero_at_every_angle(params, cmd):
    ref = SixStepReference(params)
    C = params.counts_per_rev
    e = np.arange(C)
    st = ref.init_state(C)
    out = ref.commutate(st, e, np.full(C, cmd), np.zeros(C, dtype=np.int64))
    theta = 360.0 * e / C
    for omega in (0.0, 0.3 * np.sign(cmd), -0.3 * np.sign(cmd)):
        tq = six.model_torque(out, theta, params.pwm_period, omega_pu=omega * out["duty"] / params.pwm_period)
        assert np.all(np.sign(tq) == np.sign(cmd)), (cmd, omega, theta[np.sign(tq) != np.sign(cmd)][:5])
        assert np.all(np.abs(tq) > 0)
    # the ideal machine gives flat torque: both conducting phases sit on their flat tops
    k = six.phase_k(theta)
    ph = phases(out["states"])
    khi = (k * (ph == PWM)).sum(-1)
    klo = (k * (ph == LOW)).sum(-1)
    assert np.allclose(np.abs(khi - klo), 2.0)


def test_torque_test_has_teeth():
    # one sector off: torque collapses towards zero at the sector edges; two off: wrong sign somewhere
    e = np.arange(4096)
    for shift in (1, 2, -1):
        ref = SixStepReference(six.SixStepParams(counts_per_rev=4096, pwm_period=4200))
        ref.k.table = np.roll(ref.k.table, shift, axis=1)
        out = ref.commutate(ref.init_state(4096), e, np.full(4096, 1000), np.zeros(4096, dtype=np.int64))
        tq = six.model_torque(out, 360.0 * e / 4096, 4200)
        nominal = 2 * (out["duty"][0] / 4200) / 2
        assert np.min(tq) < 0.05 * nominal, shift


def test_duty_rounding_limits_and_polarity():
    ref = SixStepReference(RACK)
    k = RACK.constants()
    cmd = np.array([1, 100, 16384, 32767, -32768, -16384])
    out = ref.commutate(ref.init_state(6), np.full(6, 100), cmd, np.zeros(6, dtype=np.int64))
    raw = (np.abs(cmd) * 4200 + 16384) >> 15
    assert np.array_equal(out["duty"], np.clip(raw, k.duty_min, k.duty_max))
    assert k.duty_min == 85 and k.duty_max == 4200 - 85
    assert np.array_equal(out["flags"] & OUT_LIMIT != 0, (raw < k.duty_min) | (raw > k.duty_max))
    # active-low high side: compare inverted; active-low low side: pins inverted
    r2 = SixStepReference(INV)
    o2 = r2.commutate(r2.init_state(1), np.array([100]), np.array([16384]), np.array([0]))
    ph = phases(o2["states"])[0]
    x_pwm, x_low = int(np.flatnonzero(ph == PWM)[0]), int(np.flatnonzero(ph == LOW)[0])
    assert o2[f"cmp{x_pwm}"][0] == 1800 - o2["duty"][0] and o2[f"cmp{x_low}"][0] == 1800
    assert o2["pins"][0] == (1 << (2 * x_low + 1)) ^ 0x3F


def test_coast_brake_zero_and_dead_time_guard():
    ref = SixStepReference(RACK)
    st = ref.init_state(1)
    z = np.array([0])
    o = ref.commutate(st, np.array([100]), np.array([5000]), z)          # sector 0: V+ W-
    assert list(phases(o["states"])[0]) == [FLOAT, PWM, LOW]
    o = ref.commutate(st, np.array([100]), np.array([-5000]), z)         # reversal: V, W float first
    assert list(phases(o["states"])[0]) == [FLOAT, FLOAT, FLOAT] and o["flags"][0] & OUT_DT_GUARD
    o = ref.commutate(st, np.array([100]), np.array([-5000]), z)         # then W+ V-
    assert list(phases(o["states"])[0]) == [FLOAT, LOW, PWM]
    o = ref.commutate(st, np.array([100]), np.array([-5000]), np.array([4]))   # brake: W floats first
    assert list(phases(o["states"])[0]) == [LOW, LOW, FLOAT]
    o = ref.commutate(st, np.array([100]), np.array([-5000]), np.array([4]))
    assert list(phases(o["states"])[0]) == [LOW, LOW, LOW] and o["flags"][0] == OUT_BRAKE
    for fl in (1, 2, 5, 7):                                              # fault / invalid beat brake
        o = ref.commutate(st, np.array([100]), np.array([-5000]), np.array([fl]))
        assert o["states"][0] == 0 and o["flags"][0] == OUT_COAST | OUT_FAULT
        assert o["cmp0"][0] == o["cmp1"][0] == o["cmp2"][0] == 0 and o["duty"][0] == 0
    o = ref.commutate(st, np.array([4096]), np.array([5000]), z)        # angle out of range: invalid
    assert o["states"][0] == 0 and o["flags"][0] & OUT_FAULT and o["sector"][0] == 0xFF
    o = ref.commutate(st, np.array([100]), np.array([0]), z)            # zero command: coast
    assert o["states"][0] == 0 and o["flags"][0] == OUT_COAST


def test_params_rejected():
    for kw in [dict(pwm_period=3), dict(dead_time=3000), dict(mode="foc"), dict(duty_min=10),
               dict(duty_max=4200), dict(counts_per_rev=2)]:
        args = dict(counts_per_rev=4096, pwm_period=4200, dead_time=84)
        args.update(kw)
        with pytest.raises(InputError):
            six.SixStepParams(**args)


def test_vectors_cover_required_cases():
    sets = six.six_step_vectors(RACK, 10000, 3)
    assert sum(v.steps for v in sets) == 10000
    elec = np.concatenate([v.elec.ravel() for v in sets])
    cmd = np.concatenate([v.cmd.ravel() for v in sets])
    flags = np.concatenate([v.flags.ravel() for v in sets])
    for t in six.sector_thresholds(4096):
        for e in (t - 1, t, t + 1):
            for c in (-32768, -1, 0, 1, 32767):
                assert np.any((elec == e) & (cmd == c) & ((flags & 0xFF) == 0)), (e, c)
    assert set(SixStepReference(RACK).sector(np.minimum(elec, 4095))) == set(range(6))
    assert np.any(elec >= 4096) and np.any(flags & 1) and np.any(flags & 2) and np.any(flags & 4)


# --- the C ----------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [RACK, INV, six.SixStepParams(counts_per_rev=65536, pwm_period=65535,
                                                                  dead_time=300)], ids=["rack", "inverted", "max"])
def test_c_bit_exact(tmp_path, params):
    src = write(tmp_path / "src", six.render(params))
    b = verify(src, [six.SixStepCheck(params)], 10000)["blocks"]["six_step"]
    assert b["vectors"] == 10000 and b["mismatches"] == 0, b["first_mismatch"]


def test_verify_catches_swapped_table_entry(tmp_path):
    k = RACK.constants()
    row = [int(v) for v in k.table[0]]
    old = ", ".join(map(str, row)) + ",   /* positive"
    row[2], row[3] = row[3], row[2]
    src = write(tmp_path / "src", six.render(RACK))
    patch(src, "six_step.c", old, ", ".join(map(str, row)) + ",   /* positive")
    assert verify(src, [six.SixStepCheck(RACK)], 10000)["blocks"]["six_step"]["mismatches"] > 0


@pytest.mark.parametrize("j", [0, 5])
@pytest.mark.parametrize("delta", [1, -1])
def test_verify_catches_wrong_threshold(tmp_path, j, delta):
    t = six.sector_thresholds(4096)[j]
    _, thr, _ = six.sector_buckets(4096)
    bad = [v + delta if v == t else v for v in thr]
    src = write(tmp_path / "src", six.render(RACK))
    patch(src, "six_step.c", "{ " + ", ".join(map(str, thr)) + " }", "{ " + ", ".join(map(str, bad)) + " }")
    assert verify(src, [six.SixStepCheck(RACK)], 10000)["blocks"]["six_step"]["mismatches"] > 0


def test_strict_builds_and_no_float(tmp_path):
    for i, params in enumerate([RACK, INV]):
        src = write(tmp_path / f"src{i}", six.render(params))
        strict_compile(src, ["six_step.c"], tmp_path)
        und = m0_undefined(src, ["six_step.c"], tmp_path)
        assert not und, und                       # no libcalls at all: no division, no float
        code = strip_comments((src / "six_step.c").read_text())
        assert not re.search(r"\b(float|double|malloc|free)\b|/", code)


def test_blocks_bit_exact_under_qemu_m4(tmp_path):
    """The same runners, unchanged, on the Cortex-M4 under QEMU semihosting (encoder, six_step, hall)."""
    from annfw.codegen.checks import encoder, hall
    from annfw.codegen.targets import QemuM4Target
    from annfw.codegen.targets.qemu_m4 import missing_tools
    if missing_tools():
        pytest.skip(f"missing {', '.join(missing_tools())}")
    ep, hp = encoder.EncoderParams(counts_per_rev=4096, pole_pairs=4), hall.HallParams()
    files = dict(encoder.render(ep))
    files.update(hall.render(hp, INV))
    src = write(tmp_path / "src", files)
    s = verify_on(src, [encoder.EncoderCheck(ep), six.SixStepCheck(INV), hall.HallCheck(hp, INV)], 3000,
                  QemuM4Target(timeout=120))
    for name, b in s["blocks"].items():
        assert b["vectors"] == 3000 and b["mismatches"] == 0, (name, b["first_mismatch"])


def test_no_undefined_behaviour_under_ubsan(tmp_path):
    from annfw.codegen.checks import hall
    from .motor_util import SanitizedHostTarget, ubsan_available
    if not ubsan_available(tmp_path):
        pytest.skip("no UBSan on the host compiler")
    files = dict(hall.render(hall.HallParams(), RACK))
    src = write(tmp_path / "src", files)
    s = verify_on(src, [six.SixStepCheck(RACK), hall.HallCheck(hall.HallParams(), RACK)], 10000,
                  SanitizedHostTarget())
    assert all(b["mismatches"] == 0 for b in s["blocks"].values())
