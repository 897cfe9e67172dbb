"""The annfw-mlp/2 activations, exhaustively over their whole input domain, in Python and in the C
(like the tanh test of tests/codegen/test_fixed.py): sigmoid, leaky_relu, and the clamps of relu and clip.

Stated worst cases (docs/fixed-point.md):
* sigmoid (tanh identity, Q15 in, Q15 out): <= 1.25 LSB of Q15 (half tanh's 1.5 plus the 0.5 of the halving);
* leaky_relu: 0.5 LSB of rounding plus 2^15 |alpha - alpha_q / 2^15| <= 0.5, so <= 1 LSB for any alpha in [0, 1];
* relu: exact; clip: its bounds rounded to the format, <= 0.5 LSB.
"""

from __future__ import annotations

import subprocess

import numpy as np
import pytest

from annfw.codegen import build, fixed
from annfw.codegen.render import environment, tanh_context
from annfw.codegen.render_mlp2 import act_header, activation_domain, leaky_max_error_lsb, sigmoid_max_error_lsb

ALPHA_Q = sorted({0, 1, 2, 327, 328, 3277, 9830, 16383, 16384, 16385, 32767, 32768, *range(0, 32769, 127)})


def test_sigmoid_exhaustive_error_bound():
    z = activation_domain()
    y = fixed.sigmoid_q15_q15(z)
    ref = 0.5 * (1.0 + np.tanh(z / 65536.0))           # z is Q15 of x: x/2 = z / 2^16
    err = np.abs(y / 32768.0 - ref)
    assert err.max() <= 1.25 / 32768
    assert sigmoid_max_error_lsb() <= 1.25
    assert 0 <= y.min() and y.max() <= 32767
    assert int(fixed.sigmoid_q15_q15(0)) == 16384
    assert int(fixed.sigmoid_q15_q15(2**29)) == 32767 and int(fixed.sigmoid_q15_q15(-(2**29))) == 1
    # monotone up to the table's 1-LSB joins
    assert np.all(np.diff(y[(z > -(2**20)) & (z < 2**20)]) >= -1)


def test_leaky_exhaustive_error_bound():
    for aq in ALPHA_Q:
        assert leaky_max_error_lsb(aq) <= 0.5, aq      # the rounding alone
    for alpha in [0.0, 0.001, 0.01, 0.0123456, 0.1, 0.2, 0.3, 1 / 3, 0.5, 0.99999, 1.0]:
        aq = fixed.leaky_alpha_q(alpha)
        bound = 0.5 + 2**15 * abs(alpha - aq / 2**15)
        e = leaky_max_error_lsb(aq, alpha)
        assert e <= bound + 1e-9 and e <= 1.0, (alpha, e, bound)
    x = np.arange(-32768, 32768)
    assert np.array_equal(fixed.leaky_q15(x, 32768), x) and np.array_equal(fixed.leaky_q15(x, 0), np.maximum(x, 0))


@pytest.mark.parametrize("lo,hi,q", [(0.0, 6.0, 12), (-1.0, 1.0, 14), (-0.3, 0.7, 15), (0.0, 1e3, 5), (-2.5e-3, 1e-3, 23)])
def test_clip_and_relu_are_clamps(lo, hi, q):
    a, b = int(round(lo * 2**q)), int(round(hi * 2**q))
    v = np.arange(-70000, 70000, dtype=np.int64)
    got = fixed.clamp(v, a, b) / 2.0**q
    err = np.abs(got - np.clip(v / 2.0**q, lo, hi)) * 2**q
    assert err.max() <= 0.5 + 1e-9
    assert np.array_equal(fixed.clamp(v, 0, 32767), np.minimum(np.maximum(v, 0), 32767))   # relu: exact


ACT_C = r"""
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include "annfw_act.h"
static int16_t buf[65536];
static void flush(size_t *n) { fwrite(buf, 2, *n, stdout); *n = 0; }
int main(int argc, char **argv) {
    size_t n = 0;
    if (argc > 1 && argv[1][0] == 's') {
        int32_t z;
        const int32_t extra[6] = {-(1 << 29), -(1 << 24), -ANNFW_TANH_A_MAX * 3, ANNFW_TANH_A_MAX * 3, 1 << 24, 1 << 29};
        int i;
        for (z = -ANNFW_TANH_A_MAX - 2; z <= ANNFW_TANH_A_MAX + 2; z++) {
            buf[n++] = annfw_sigmoid_q15_q15(z);
            if (n == 65536) flush(&n);
        }
        for (i = 0; i < 6; i++) buf[n++] = annfw_sigmoid_q15_q15(extra[i]);
    } else {
        int32_t aq, x;
        while (scanf("%d", &aq) == 1) {
            for (x = -32768; x <= 32767; x++) {
                buf[n++] = annfw_leaky_q15((int16_t)x, aq);
                if (n == 65536) flush(&n);
            }
        }
    }
    flush(&n);
    return 0;
}
"""


def test_activations_exhaustive_c_matches_python(tmp_path):
    env = environment()
    ctx = {"version": "test", "tanh": tanh_context()}
    (tmp_path / "annfw_fixed.h").write_text(env.get_template("annfw_fixed.h.j2").render(ctx))
    (tmp_path / "annfw_tanh.c").write_text(env.get_template("annfw_tanh.c.j2").render(ctx))
    (tmp_path / "annfw_act.h").write_text(act_header()["annfw_act.h"][1])
    (tmp_path / "main.c").write_text(ACT_C)
    exe = build.compile_exe([tmp_path / "main.c", tmp_path / "annfw_tanh.c"], [tmp_path], tmp_path / "t", werror=True)
    out = np.frombuffer(subprocess.run([str(exe), "s"], capture_output=True, check=True).stdout, dtype="<i2")
    assert np.array_equal(out.astype(np.int64), fixed.sigmoid_q15_q15(activation_domain()))
    res = subprocess.run([str(exe), "l"], input=" ".join(map(str, ALPHA_Q)).encode(), capture_output=True, check=True)
    out = np.frombuffer(res.stdout, dtype="<i2").astype(np.int64).reshape(len(ALPHA_Q), 65536)
    x = np.arange(-32768, 32768, dtype=np.int64)
    for k, aq in enumerate(ALPHA_Q):
        assert np.array_equal(out[k], fixed.leaky_q15(x, aq)), aq
