"""The encoder block: semantics of the reference, bit-exact C, mutation catching, strict builds."""

from __future__ import annotations

import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from annfw.codegen import fixed
from annfw.codegen.checks import encoder as enc
from annfw.errors import InputError
from annfw.codegen.reference.encoder import OP_COUNTER, EncoderReference

from .motor_util import FLOAT_SYMS, m0_undefined, patch, strict_compile, strip_comments, verify, write

RACK = enc.EncoderParams(counts_per_rev=4096, pole_pairs=4)
ODD = enc.EncoderParams(counts_per_rev=4000, pole_pairs=7, counter_modulus=4000, index_count=1234,
                        align_offset=321, direction=-1, steer_sign=-1)


# --- shared primitives ---------------------------------------------------------------------

@pytest.mark.parametrize("c", [4, 5, 6, 7, 12, 1000, 1001, 4000, 4095, 4096, 65535, 65536])
@pytest.mark.parametrize("a", [1, 4, 7, 50])
def test_mulmod_exhaustive(a, c):
    m_max = 32768 if a == 1 else c - 1
    r, s = fixed.mulmod_params(a, c, m_max)
    assert m_max * r < 2**32 and a * m_max < 2**32
    m = np.arange(m_max + 1)
    assert np.array_equal(fixed.mulmod(m, a, c, r, s), (a * m) % c)


@settings(max_examples=300, deadline=None)
@given(c=st.integers(1, 65536), a=st.integers(1, 4096), data=st.data())
def test_mulmod_property(c, a, data):
    m_max = data.draw(st.integers(1, min(2**16, (2**32 - 1) // a)))
    try:
        r, s = fixed.mulmod_params(a, c, m_max)
    except ValueError:
        return                       # no shift fits: the plan rejects such parameters
    m = np.array(data.draw(st.lists(st.integers(0, m_max), min_size=1, max_size=50)) + [0, m_max])
    assert np.array_equal(fixed.mulmod(m, a, c, r, s), (a * m) % c)


def test_wrap32():
    x = np.array([0, 1, 2**31 - 1, 2**31, 2**32 - 1, 2**32, -1, -(2**31), -(2**31) - 1])
    want = np.array([0, 1, 2**31 - 1, -(2**31), -1, 0, -1, -(2**31), 2**31 - 1])
    assert np.array_equal(fixed.wrap32(x), want)


def test_c_twins_present(tmp_path):
    hdr = enc.render(RACK)["annfw_fixed.h"][1]
    assert "annfw_mulmod_u32" in hdr and "annfw_wrap32" in hdr


# --- decoding semantics ----------------------------------------------------------------------

def test_qdec_table():
    t = enc.qdec_table()
    assert len(t) == 16
    for prev in range(4):
        for cur in range(4):
            v = t[(prev << 2) | cur]
            if prev == cur:
                assert v == 0
            elif prev ^ cur == 3:
                assert v == enc.QDEC_ILLEGAL
            else:
                assert v in (1, -1)
    up = enc.GRAY_UP
    assert all(t[(up[i] << 2) | up[(i + 1) % 4]] == 1 for i in range(4))
    assert all(t[(up[(i + 1) % 4] << 2) | up[i]] == -1 for i in range(4))


def _levels(p):
    return np.array(enc.GRAY_UP)[np.asarray(p) & 3]


def test_levels_walk_tracks_true_position_and_counts_illegal():
    ref = EncoderReference(enc.EncoderParams(counts_per_rev=1001, pole_pairs=3, index_present=False))
    rng = np.random.default_rng(0)
    d = rng.choice([-1, 0, 1], size=(8, 3000))
    p = np.cumsum(d, axis=1)
    st = ref.init_state(8)
    ref.update_levels(st, np.zeros(8, dtype=np.int64))
    for j in range(p.shape[1]):
        ref.update_levels(st, _levels(p[:, j]))
    assert np.array_equal(ref.position(st), p[:, -1])
    assert np.array_equal(ref.mech_angle(st), p[:, -1] % 1001)
    assert not st["errors"].any()
    # an illegal transition (both channels) is an error, not a step
    before = ref.position(st).copy()
    ref.update_levels(st, _levels(p[:, -1] + 2))
    assert np.array_equal(st["errors"], np.ones(8))
    assert np.array_equal(ref.position(st), before)


@pytest.mark.parametrize("modulus", [65536, 4000])
def test_counter_extension_wraps_both_ways(modulus):
    ref = EncoderReference(enc.EncoderParams(counts_per_rev=4000, pole_pairs=4, counter_modulus=modulus,
                                             index_present=False))
    st = ref.init_state(1)
    p = 0
    for raw_move in [0, modulus - 3, 7, -20, 1500, -1500, -1999, 1999] + [37] * 300 + [-41] * 600:
        p += raw_move if raw_move != modulus - 3 else 0
        ref.update_counter(st, np.array([p % modulus]))
    assert ref.position(st)[0] == p
    assert ref.mech_angle(st)[0] == p % 4000
    ref.update_counter(st, np.array([(p % modulus) + (65536 - modulus) + 1 if modulus < 65536 else 0]))
    if modulus < 65536:
        assert st["errors"][0] == 1 and ref.position(st)[0] == p


def test_position_wraps_at_2_31_without_ub():
    ref = EncoderReference(enc.EncoderParams(counts_per_rev=4096, pole_pairs=4, index_present=False))
    st = ref.init_state(2)
    ref.set_position(st, np.array([2**31 - 3, -(2**31) + 3]))
    ref.update_counter(st, np.array([100, 100]))
    ref.update_counter(st, np.array([106, 94]))
    assert list(ref.position(st)) == [-(2**31) + 3, 2**31 - 3]
    # the angle within the revolution is not affected by presetting the position
    assert list(ref.mech_angle(st)) == [6, 4096 - 6]


def _index_params(**kw):
    return enc.EncoderParams(counts_per_rev=4000, pole_pairs=4, counter_modulus=65536, index_count=100,
                             index_window=10, index_bad_limit=3, **kw)


def test_index_homes_then_corrects_in_window_and_rejects_outside():
    ref = EncoderReference(_index_params())
    st = ref.init_state(1)
    ref.update_counter(st, np.array([0]))
    ref.update_counter(st, np.array([500]))           # theta = 500, not homed
    ref.index_capture(st, np.array([450]))            # index seen at 450 -> homes: 450 becomes 100
    assert st["flags"][0] & 4 and ref.mech_angle(st)[0] == 150 and ref.position(st)[0] == 150
    # the next revolution: index 7 counts late (inside the window) -> corrected
    ref.update_counter(st, np.array([4500 + 7]))
    ref.index_capture(st, np.array([4450 + 7]))
    assert ref.mech_angle(st)[0] == 150 and st["index_good"][0] == 2
    # 40 counts early (outside) -> counted bad, ignored
    before = ref.position(st).copy()
    ref.index_capture(st, np.array([4450 + 7 - 40]))
    assert st["index_bad"][0] == 1 and ref.position(st)[0] == before[0] and st["flags"][0] & 4
    # two more bad in a row (limit 3) clear homed; the next pulse homes again
    ref.index_capture(st, np.array([4450 + 7 - 40]))
    ref.index_capture(st, np.array([4450 + 7 + 300]))
    assert not st["flags"][0] & 4
    ref.index_capture(st, np.array([4450 + 7 + 300]))
    # the pulse sits 250 counts past the last reading (theta 150 -> 400): re-homed, 400 becomes 100
    assert st["flags"][0] & 4 and ref.mech_angle(st)[0] == (150 - 300) % 4000


def test_index_rising_edge_in_levels_mode():
    ref = EncoderReference(_index_params())
    st = ref.init_state(1)
    ref.update_levels(st, _levels([0]))
    for p in range(1, 40):
        i = 4 if p in (30, 31) else 0
        ref.update_levels(st, _levels([p]) | i)
    # one rising edge at p = 30: homed, 30 -> 100
    assert st["index_good"][0] == 1 and ref.mech_angle(st)[0] == 39 - 30 + 100


def test_angles_formats_non_divisible_counts():
    p = enc.EncoderParams(counts_per_rev=1001, pole_pairs=7, align_offset=77, direction=-1, index_present=False,
                          gear_ratio=26.0, steer_frac=9)
    ref = EncoderReference(p)
    st = ref.init_state(2002)
    pos = np.arange(-1001, 1001)
    st["count"] = (-pos) & 0xFFFFFFFF            # direction -1: encoder counts down
    st["theta"] = (-pos) % 1001
    mech = ref.mech_angle(st)
    assert np.array_equal(mech, pos % 1001)
    assert np.array_equal(ref.elec_angle(st), (7 * ((mech - 77) % 1001)) % 1001)
    steer = ref.steer_angle(st)
    exact = pos * 360.0 / (1001 * 26.0) * 2**9
    assert np.max(np.abs(steer - exact)) <= 0.5 + 1e-6


def test_steering_saturates_and_matches_float():
    ref = EncoderReference(RACK)
    st = ref.init_state(5)
    ref.set_position(st, np.array([0, 2**31 - 1, -(2**31), 4096 * 26 // 4, -4096 * 26 // 4]))
    s = ref.steer_angle(st)
    assert list(s[:3]) == [0, 32767, -32767]
    assert list(s[3:]) == [90 * 512 if 90 * 512 <= 32767 else 32767, -32767]   # 90 deg = 46080 LSB saturates


def test_speed_mt_constant_and_low_speed():
    p = enc.EncoderParams(counts_per_rev=4096, pole_pairs=4, index_present=False, capture_hz=1_000_000)
    k = p.constants()
    ref = EncoderReference(p)
    for rpm in (2000.0, 60.0, 1.0, -3.0):
        st = ref.init_state(1)
        counts_per_s = rpm * 4096 / 60.0
        ref.update_counter(st, np.array([0]))
        t_loop = 2500                         # 400 Hz in 1 MHz ticks
        est = []
        for j in range(1, 400):
            t_now = j * t_loop
            n = int(np.floor(counts_per_s * t_now / 1e6)) if rpm > 0 else -int(np.floor(-counts_per_s * t_now / 1e6))
            # time of the latest edge: when |position| reached |n|
            t_edge = int(np.ceil(abs(n) / abs(counts_per_s) * 1e6)) if n else 0
            ref.update_counter(st, np.array([n % 65536]))
            ref.speed_update(st, np.array([t_edge]), np.array([t_now]))
            est.append(st["speed"][0] / 2**k.speed_frac)
        tail = np.array(est[200:])
        assert np.all(np.abs(tail - rpm) <= 0.02 * abs(rpm) + 2**-k.speed_frac * 2), (rpm, tail[:5])
    # standing still after motion: the T bound decays the estimate, the timeout zeroes it
    st = ref.init_state(1)
    ref.speed_update(st, np.array([0]), np.array([0]))
    ref.update_counter(st, np.array([0]))
    ref.update_counter(st, np.array([10]))
    ref.speed_update(st, np.array([1000]), np.array([2500]))
    v0 = st["speed"][0]
    ref.speed_update(st, np.array([1000]), np.array([100000]))
    assert 0 < st["speed"][0] < v0
    ref.speed_update(st, np.array([1000]), np.array([1000 + k.spd_timeout]))
    assert st["speed"][0] == 0


def test_params_rejected():
    for kw in [dict(counts_per_rev=3), dict(counts_per_rev=65537), dict(counter_modulus=1000),
               dict(direction=0), dict(index_count=5000), dict(align_offset=-1), dict(pole_pairs=0)]:
        args = dict(counts_per_rev=4096, pole_pairs=4)
        args.update(kw)
        with pytest.raises(InputError):
            enc.EncoderParams(**args)


def test_vectors_cover_required_cases():
    ref = EncoderReference(RACK)
    sets = enc.encoder_vectors(RACK, 10000, 5)
    assert sum(v.steps for v in sets) == 10000
    kinds = {v.kind for v in sets}
    assert {"walk_levels", "counter", "wrap_levels", "wrap_counter", "fuzz"} <= kinds
    seen = dict(errors=0, good=0, bad=0, unhomed=0, wrap31=0, wrap16=0, reversals=0, speed=0)
    for v in sets:
        out = ref.run(v.op, v.a, v.b, v.c, v.init_pos)
        seen["errors"] += int(out["errors"][:, -1].sum())
        seen["good"] += int(out["index_good"][:, -1].sum())
        seen["bad"] += int(out["index_bad"][:, -1].sum())
        h = out["homed"]
        seen["unhomed"] += int(((h[:, :-1] == 1) & (h[:, 1:] == 0)).sum())
        pos = out["pos"]
        seen["wrap31"] += int((np.abs(np.diff(pos, axis=1)) > 2**31).sum())
        raw = np.where(v.op == OP_COUNTER, v.a, -1)
        for r in raw:
            r = r[r >= 0]
            seen["wrap16"] += int((np.abs(np.diff(r)) > 32768).sum())
        dp = np.sign(np.diff(pos, axis=1))
        seen["reversals"] += int(((dp[:, 1:] * dp[:, :-1]) < 0).sum())
        seen["speed"] += int((out["speed"] != 0).sum())
    assert all(v > 0 for v in seen.values()), seen


# --- the C ----------------------------------------------------------------------------------

@pytest.mark.parametrize("params", [RACK, ODD, enc.EncoderParams(counts_per_rev=4, pole_pairs=1, counter_modulus=4)],
                         ids=["rack", "odd", "tiny"])
def test_c_bit_exact(tmp_path, params):
    src = write(tmp_path / "src", enc.render(params))
    s = verify(src, [enc.EncoderCheck(params)], 10000)
    b = s["blocks"]["encoder"]
    assert b["vectors"] == 10000 and b["mismatches"] == 0, b["first_mismatch"]
    assert b["max_lsb_error_vs_float"] <= 0.5 + 1e-3


def _mutated(tmp_path, params, old, new):
    src = write(tmp_path / "src", enc.render(params))
    patch(src, "encoder.c", old, new)
    return verify(src, [enc.EncoderCheck(params)], 10000)["blocks"]["encoder"]["mismatches"]


def test_verify_catches_swapped_table_entry(tmp_path):
    t = enc.qdec_table()
    old = "{ " + ", ".join(map(str, t)) + " }"
    t[1], t[2] = t[2], t[1]                    # swap the 0->1 and 0->2 transitions
    assert _mutated(tmp_path, RACK, old, "{ " + ", ".join(map(str, t)) + " }") > 0


def test_verify_catches_one_lsb_steering_scale(tmp_path):
    # K carries ~30 significant bits, so K + 1 is invisible by design; nudge it by one output LSB
    # at full scale instead (the smallest change of the steering format that matters)
    k = RACK.constants()
    assert _mutated(tmp_path, RACK, f"INT64_C({k.steer_k})", f"INT64_C({k.steer_k + -(-k.steer_k // 32767)})") > 0


def test_verify_catches_alignment_off_by_one(tmp_path):
    src = write(tmp_path / "src", enc.render(ODD))
    patch(src, "encoder.h", f"#define ENCODER_ALIGN_OFFSET        ((int32_t){ODD.align_offset})",
          f"#define ENCODER_ALIGN_OFFSET        ((int32_t){ODD.align_offset + 1})")
    assert verify(src, [enc.EncoderCheck(ODD)], 10000)["blocks"]["encoder"]["mismatches"] > 0


def test_verify_catches_index_window_off_by_one(tmp_path):
    k = ODD.constants()
    src = write(tmp_path / "src", enc.render(ODD))
    patch(src, "encoder.h", f"#define ENCODER_INDEX_WINDOW        ((int32_t){k.index_window})",
          f"#define ENCODER_INDEX_WINDOW        ((int32_t){k.index_window + 1})")
    assert verify(src, [enc.EncoderCheck(ODD)], 10000)["blocks"]["encoder"]["mismatches"] > 0


def test_strict_builds_and_no_float(tmp_path):
    for i, params in enumerate([RACK, ODD]):
        src = write(tmp_path / f"src{i}", enc.render(params))
        strict_compile(src, ["encoder.c"], tmp_path)
        und = m0_undefined(src, ["encoder.c"], tmp_path)
        assert not {s for s in und if FLOAT_SYMS.search(s)}, und
        # integer libcalls only: the speed division and the 64-bit steering multiply
        assert und <= {"__aeabi_uidiv", "__aeabi_idiv", "__aeabi_lmul"}, und
        code = strip_comments((src / "encoder.c").read_text())
        assert not re.search(r"\b(float|double|malloc|free)\b", code)


def test_no_undefined_behaviour_under_ubsan(tmp_path):
    """The wrap-heavy vectors (counter wraps, +/-2^31, fuzz) under UBSan: no overflow, no bad shift."""
    from .motor_util import SanitizedHostTarget, ubsan_available, verify_on
    if not ubsan_available(tmp_path):
        pytest.skip("no UBSan on the host compiler")
    for i, params in enumerate([RACK, ODD]):
        src = write(tmp_path / f"src{i}", enc.render(params))
        b = verify_on(src, [enc.EncoderCheck(params)], 10000, SanitizedHostTarget())["blocks"]["encoder"]
        assert b["mismatches"] == 0
