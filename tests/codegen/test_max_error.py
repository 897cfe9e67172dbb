"""``annfw generate --max-error``: widen formats only where the proven bound needs it (codegen/max_error.py),
and the Q30 tanh of widened layers (codegen/tanh_q30.py, firmware_templates/annfw_tanh_q30.*.j2)."""

from __future__ import annotations

import json
import subprocess

import numpy as np
import pytest

from annfw.codegen import build, fixed
from annfw.codegen.bound import error_bounds, layer_shares
from annfw.codegen.max_error import plan_for_budget
from annfw.codegen.plan import plan_model
from annfw.codegen.reference.mlp import MlpReference
from annfw.codegen.tanh_q30 import files as tanh_q30_files, max_error_lsb
from annfw.models.model_file import load_model
from tests.conftest import ROOT, annfw, random_model_doc, write_json

CTRL = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"
IDENT = ROOT / "models" / "eps_identifier_5-5-1.json"
SPAN_1E4 = 24.0 * 1e-4    # 1e-4 of the controller's output span (-12 .. 12 V), in V


def test_q30_tanh_exhaustive_error():
    # every input count of [0, 10) in Q20 (odd symmetry: the negative side is the mirror, checked below)
    assert max_error_lsb("tanh") < 16.0            # 1.5e-8 (docs/fixed-point.md: 15.7 LSB of Q30)
    assert max_error_lsb("sigmoid") < 9.0
    z = np.array([0, 1, -1, 5 << 20, -(5 << 20), fixed.TANHW_Z_LIM, -fixed.TANHW_Z_LIM], dtype=np.int64)
    y = fixed.tanh_q20_q30(z)
    assert y[0] == 0 and np.array_equal(fixed.tanh_q20_q30(-z), -y)
    assert np.all(np.abs(y) <= fixed.TANHW_ONE)


TANHW_C = r"""
#include <stdio.h>
#include <stdint.h>
#include "annfw_tanh_q30.h"
int main(void) {
    int32_t z, buf[4096];
    size_t n = 0;
    for (z = -ANNFW_TANH_Q30_A_MAX - 9; z <= ANNFW_TANH_Q30_A_MAX + 9; z += 7) {
        buf[n++] = annfw_tanh_q20_q30(z);
        buf[n++] = annfw_sigmoid_q19_q30(z);
        if (n == 4096) { fwrite(buf, 4, n, stdout); n = 0; }
    }
    {
        const int32_t extra[4] = {-(1 << 30), -(1 << 29), 1 << 29, 1 << 30};
        int i;
        for (i = 0; i < 4; i++) { buf[n++] = annfw_tanh_q20_q30(extra[i]); buf[n++] = annfw_sigmoid_q19_q30(extra[i]); }
    }
    fwrite(buf, 4, n, stdout);
    return 0;
}
"""


def test_q30_tanh_c_matches_python(tmp_path):
    plan = plan_model(load_model(CTRL), [0])
    for name, (_, text) in tanh_q30_files(plan).items():
        (tmp_path / name).write_text(text)
    from annfw.codegen.render import environment, tanh_context
    (tmp_path / "annfw_fixed.h").write_text(environment().get_template("annfw_fixed.h.j2").render(
        {"version": "test", "tanh": tanh_context()}))
    (tmp_path / "main.c").write_text(TANHW_C)
    exe = build.compile_exe([tmp_path / "main.c", tmp_path / "annfw_tanh_q30.c"], [tmp_path], tmp_path / "t",
                            werror=True)
    out = np.frombuffer(subprocess.run([str(exe)], capture_output=True, check=True).stdout, dtype="<i4")
    z = np.concatenate([np.arange(-fixed.TANHW_A_MAX - 9, fixed.TANHW_A_MAX + 10, 7),
                        [-(1 << 30), -(1 << 29), 1 << 29, 1 << 30]]).astype(np.int64)
    ref = np.stack([fixed.tanh_q20_q30(z), fixed.sigmoid_q19_q30(z)], axis=1).ravel()
    assert np.array_equal(out.astype(np.int64), ref)


def test_default_plan_unchanged_and_no_budget_no_widening():
    m = load_model(CTRL)
    p0 = plan_model(m)
    p1, steps = plan_for_budget(m, {})
    assert steps == [] and p1.widened == () and not any(lp.widened or lp.widened_in for lp in p0.layers)
    # a budget the default already meets widens nothing
    p2, steps = plan_for_budget(m, {"u": 1.0})
    assert steps == [] and p2.widened == ()
    assert [n.weights for lp in p2.layers for n in lp.neurons] == [n.weights for lp in p0.layers for n in lp.neurons]


def test_controller_widens_only_the_hidden_layer_and_meets_1e4_of_span():
    m = load_model(CTRL)
    b0 = error_bounds(plan_model(m))[0]
    shares = layer_shares(plan_model(m))
    assert shares[0][0] > shares[1][0]            # tanh's error amplified by the output weight dominates
    plan, steps = plan_for_budget(m, {"u": SPAN_1E4})
    assert plan.widened == (0,) and [s["layer"] for s in steps] == [0]
    b = error_bounds(plan)[0]
    assert b * plan.output.lsb <= SPAN_1E4 < b0 * plan.output.lsb
    assert plan.layers[0].widened and plan.layers[1].widened_in and not plan.layers[1].widened
    # the reference's widened integers against float64 on random inputs: within the bound
    ref = MlpReference(plan)
    rng = np.random.default_rng(3)
    st = ref.init_state(4000)
    for _ in range(20):
        ins = {s.name: rng.integers(-32768, 32768, 4000) for s in plan.step_signals}
        ref.set_last_output(st, rng.integers(-32768, 32768, 4000))
        y, yf = ref.step(st, ins, want_float=True)
        assert np.max(np.abs(y * plan.output.lsb - yf)) <= b * plan.output.lsb


def test_generate_max_error_verify_bit_exact(tmp_path):
    out = tmp_path / "w"
    r = annfw("generate", CTRL, "-o", out, "--max-error", f"u={SPAN_1E4}")
    assert r.returncode == 0, r.stderr
    assert "widened layer 0" in r.stdout and "annfw_tanh_q30.c" in r.stdout
    man = json.loads((out / "annfw-manifest.json").read_text())
    blk = man["blocks"][0]
    assert blk["widened_layers"] == [0] and blk["max_error"] == {"u": SPAN_1E4}
    assert blk["error_bound_lsb"]["u"] * 2.0**-11 <= SPAN_1E4
    assert {"annfw_tanh_q30.c", "annfw_tanh_q30.h"} <= {f["path"] for f in man["files"]}
    r = annfw("verify", CTRL, "--source", out, "--vectors", "20000", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["mismatches"] == 0 and s["max_abs_error_vs_float"] <= SPAN_1E4


def test_default_generate_unchanged_by_a_met_budget(tmp_path):
    a, b = tmp_path / "a", tmp_path / "b"
    assert annfw("generate", CTRL, "-o", a).returncode == 0
    r = annfw("generate", CTRL, "-o", b, "--max-error", "u=1.0")
    assert r.returncode == 0 and "nothing widened" in r.stdout
    for f in a.glob("*.[ch]"):
        assert f.read_bytes() == (b / f.name).read_bytes(), f.name


def test_unreachable_budget_exits_2(tmp_path):
    r = annfw("generate", CTRL, "-o", tmp_path / "x", "--max-error", "u=1e-7")
    assert r.returncode == 2
    assert "--max-error" in r.stderr and "every layer that can be widened" in r.stderr
    assert not (tmp_path / "x" / "annfw-manifest.json").exists()
    r = annfw("generate", CTRL, "-o", tmp_path / "x", "--max-error", "v=0.1")
    assert r.returncode == 2 and "expected an output" in r.stderr
    r = annfw("generate", CTRL, "-o", tmp_path / "x", "--max-error", "u=-1")
    assert r.returncode == 2 and "positive number" in r.stderr


def test_widened_beside_default_model_links_in_one_directory(tmp_path):
    out = tmp_path / "set"
    r = annfw("generate", CTRL, IDENT, "-o", out, "--max-error", f"u={SPAN_1E4}")
    assert r.returncode == 0, r.stderr
    names = {f["path"] for f in json.loads((out / "annfw-manifest.json").read_text())["files"]}
    assert {"annfw_tanh.c", "annfw_tanh_q30.c", "annfw_tanh_q30.h"} <= names
    # both blocks built from every listed source at once (one link) and bit-exact
    r = annfw("verify", CTRL, IDENT, "--source", out, "--vectors", "5000")
    assert r.returncode == 0, r.stdout + r.stderr


def test_random_models_widened_bit_exact_within_bound(tmp_path):
    rng = np.random.default_rng(11)
    doc = random_model_doc(rng, "rw", hidden=[7, 5], scale=2.0)
    mp = write_json(tmp_path / "rw.json", doc)
    m = load_model(mp)
    b0 = error_bounds(plan_model(m))[0]
    budget = 0.2 * b0 * 2.0 ** -plan_model(m).output.frac
    plan, steps = plan_for_budget(m, {"y": budget})
    assert plan.widened and error_bounds(plan)[0] * plan.output.lsb <= budget
    out = tmp_path / "o"
    assert annfw("generate", mp, "-o", out, "--max-error", f"y={budget}").returncode == 0
    r = annfw("verify", mp, "--source", out, "--vectors", "20000")
    assert r.returncode == 0, r.stdout + r.stderr
