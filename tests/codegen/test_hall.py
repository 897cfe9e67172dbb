"""The hall block: code map against the encoder sectors, invalid codes, bit-exact C, mutation, builds."""

from __future__ import annotations

import numpy as np
import pytest

from annfw.codegen.checks import hall
from annfw.codegen.checks import six_step as six
from annfw.errors import InputError
from annfw.codegen.reference.six_step import OUT_COAST, OUT_FAULT, HallReference, SixStepReference

from .motor_util import FLOAT_SYMS, m0_undefined, patch, strict_compile, verify, write

SIX = six.SixStepParams(counts_per_rev=4096, pwm_period=4200, dead_time=84)
HP = hall.HallParams()


def test_default_map_matches_encoder_sectors():
    # off the boundaries, the Hall sector equals the encoder sector at every electrical angle
    th = np.arange(0, 360, 0.25) + 0.125
    code = hall.hall_code_at(th)
    assert set(code) == {1, 2, 3, 4, 5, 6}
    ref = HallReference(HP, SIX)
    want = SixStepReference(SIX).sector(np.floor(th / 360 * 4096).astype(np.int64))
    assert np.array_equal(ref.sector(code), want)
    # a rotation steps through adjacent sectors only, one Hall edge at a time
    seq = code[:: 240]
    assert all(bin(int(a) ^ int(b)).count("1") == 1 for a, b in zip(seq, np.roll(seq, 1)))


def test_invalid_codes_coast_and_fault_sticky():
    ref = HallReference(HP, SIX)
    st = ref.init_state(1)
    z = np.array([0])
    o = ref.commutate(st, np.array([3]), np.array([5000]), z)
    assert o["states"][0] != 0 and o["fault"][0] == 0
    for bad in (0, 7, 8, 255):
        o = ref.commutate(st, np.array([bad]), np.array([5000]), z)
        assert o["states"][0] == 0 and o["flags"][0] == OUT_COAST | OUT_FAULT and o["sector"][0] == 0xFF
        assert o["duty"][0] == 0
    assert st["invalid_count"][0] == 4
    o = ref.commutate(st, np.array([3]), np.array([5000]), z)
    assert o["states"][0] != 0 and o["fault"][0] == 1          # drives again, fault stays latched
    ref.clear_fault(st, np.array([True]))
    assert st["fault"][0] == 0


def test_params_rejected():
    for m in [(0, 5, 1, 0, 3, 4, 2, None), (None, 5, 1, 0, 3, 4, 4, None), (None, 5, 1, 0, 3, 4, 2)]:
        with pytest.raises(InputError):
            hall.HallParams(m)


def test_c_bit_exact(tmp_path):
    for i, sp in enumerate([SIX, six.SixStepParams(counts_per_rev=1001, pwm_period=999, mode="high_side",
                                                   high_active_high=False)]):
        src = write(tmp_path / f"src{i}", hall.render(HP, sp))
        b = verify(src, [hall.HallCheck(HP, sp)], 10000)["blocks"]["hall"]
        assert b["vectors"] == 10000 and b["mismatches"] == 0, b["first_mismatch"]


def test_vectors_cover_invalid_codes():
    sets = hall.hall_vectors(HP, SIX, 10000, 2)
    assert sum(v.steps for v in sets) == 10000
    codes = np.concatenate([v.elec.ravel() for v in sets])
    assert {0, 1, 2, 3, 4, 5, 6, 7} <= set(codes.tolist())


def test_verify_catches_swapped_map_entry(tmp_path):
    src = write(tmp_path / "src", hall.render(HP, SIX))
    patch(src, "hall.c", "{ 255, 5, 1, 0, 3, 4, 2, 255 }", "{ 255, 5, 0, 1, 3, 4, 2, 255 }")
    assert verify(src, [hall.HallCheck(HP, SIX)], 10000)["blocks"]["hall"]["mismatches"] > 0


def test_strict_builds_and_no_float(tmp_path):
    src = write(tmp_path / "src", hall.render(HP, SIX))
    strict_compile(src, ["hall.c", "six_step.c"], tmp_path)
    und = m0_undefined(src, ["hall.c", "six_step.c"], tmp_path)
    assert not {s for s in und if FLOAT_SYMS.search(s)}
    assert und == {"six_step_drive", "six_step_init"}, und       # hall.o calls into six_step.o only
