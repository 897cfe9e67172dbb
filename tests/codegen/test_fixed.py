"""Fixed-point primitives against exact integer maths, and the exhaustive tanh test (Python and C)."""

from __future__ import annotations

import subprocess

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from annfw.codegen import build, fixed
from annfw.codegen.render import environment, tanh_context

i64 = st.integers(-(2**40), 2**40)


@given(i64, st.integers(1, 30))
def test_rshift_round_is_round_half_up(x, n):
    q, r = divmod(x, 2**n)  # floor division
    expect = q + (1 if 2 * r >= 2**n else 0)
    assert int(fixed.rshift_round(x, n)) == expect


@given(i64, st.integers(-20, 30))
def test_shift_both_directions(x, n):
    got = int(fixed.shift(x, n))
    if n <= 0:
        assert got == x * 2 ** (-n)
    else:
        assert got == int(fixed.rshift_round(x, n))


@given(st.integers(-(2**31), 2**31), st.integers(-(2**20), 0), st.integers(0, 2**20))
def test_clamp_and_sat16(x, lo, hi):
    assert int(fixed.clamp(x, lo, hi)) == min(max(x, lo), hi)
    assert int(fixed.sat16(x)) == min(max(x, -32768), 32767)


@given(st.integers(-(2**29), 2**29))
def test_tanh_odd_and_bounded(z):
    y = int(fixed.tanh_q16_q15(z))
    assert -32767 <= y <= 32767
    assert int(fixed.tanh_q16_q15(-z)) == -y


def _tanh_domain() -> np.ndarray:
    lim = fixed.TANH_A_MAX
    return np.concatenate([np.arange(-lim - 2, lim + 3), [-(2**29), -(2**24), -lim * 3, lim * 3, 2**24, 2**29]])


def test_tanh_exhaustive_error_bound():
    z = _tanh_domain()
    err = np.abs(fixed.tanh_q16_q15(z) / 32768.0 - np.tanh(z / 65536.0))
    # the documented figure (docs/fixed-point.md): <= 1.5 LSB of Q15 = 4.6e-5
    assert err.max() <= 1.5 / 32768
    assert int(fixed.tanh_q16_q15(0)) == 0
    # saturation: beyond the table tanh is 32767
    assert int(fixed.tanh_q16_q15(2**29)) == 32767 and int(fixed.tanh_q16_q15(-(2**29))) == -32767
    # negative inputs are not zero (CMSIS_5 #985)
    neg = fixed.tanh_q16_q15(np.arange(-fixed.TANH_A_MAX, 0))
    assert np.all(neg <= 0) and np.all(neg[:-4] < 0)


TANH_C = r"""
#include <stdio.h>
#include <stdint.h>
#include "annfw_fixed.h"
int main(void) {
    int32_t z;
    static int16_t out[4096];
    size_t n = 0;
    int32_t z0 = -ANNFW_TANH_A_MAX - 2, z1 = ANNFW_TANH_A_MAX + 2;
    for (z = z0; z <= z1; z++) {
        out[n++] = annfw_tanh_q16_q15(z);
        if (n == 4096) { fwrite(out, 2, n, stdout); n = 0; }
    }
    {
        const int32_t extra[6] = {-(1 << 29), -(1 << 24), -ANNFW_TANH_A_MAX * 3, ANNFW_TANH_A_MAX * 3, 1 << 24, 1 << 29};
        int i;
        for (i = 0; i < 6; i++) out[n++] = annfw_tanh_q16_q15(extra[i]);
    }
    fwrite(out, 2, n, stdout);
    return 0;
}
"""


def test_tanh_exhaustive_c_matches_python(tmp_path):
    env = environment()
    ctx = {"version": "test", "tanh": tanh_context()}
    (tmp_path / "annfw_fixed.h").write_text(env.get_template("annfw_fixed.h.j2").render(ctx))
    (tmp_path / "annfw_tanh.c").write_text(env.get_template("annfw_tanh.c.j2").render(ctx))
    (tmp_path / "main.c").write_text(TANH_C)
    exe = build.compile_exe([tmp_path / "main.c", tmp_path / "annfw_tanh.c"], [tmp_path], tmp_path / "t", werror=True)
    out = np.frombuffer(subprocess.run([str(exe)], capture_output=True, check=True).stdout, dtype="<i2")
    ref = fixed.tanh_q16_q15(_tanh_domain())
    assert out.size == ref.size
    assert np.array_equal(out.astype(np.int64), ref)
