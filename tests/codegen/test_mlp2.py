"""annfw-mlp/2 models end to end: plan, reference, C (NAME_step with arrays, NAME_eval for static
networks), ``annfw verify`` bit-exact on every output bit, the one-LSB catch, the proven bound,
the clamped share, warning-free strict builds, several models in one link, the Cortex-M4."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from annfw.codegen import build
from annfw.codegen.bound import error_bounds
from annfw.codegen.check_mlp2 import Mlp2Check
from annfw.codegen.cli_codegen import generate_model
from annfw.codegen.plan import plan_model
from annfw.codegen.reference.mlp import MlpReference
from annfw.codegen.verify import run_checks
from annfw.models.model_file import load_model, parse_model
from tests.conftest import annfw, write_json

STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]


def v2_doc(rng, name="n2", hidden=(6,), acts=None, n_out=2, lags=(0,), out_lags=(), scale=1.0, bias=True,
           out_scalings=("none", "std", "minmax"), n_u=2, declared=False, clamp=False, n_cal=200) -> dict:
    """A random annfw-mlp/2 document: inputs u0..u{n_u-1} (u0 minmax, others std) at ``lags``, outputs
    y0.. with the given scalings (cycled), y0 fed back at ``out_lags``; a calibration of ``n_cal`` rows."""
    acts = list(acts or ["tanh"] * len(hidden)) + ["linear"] * (len(hidden) + 1 - len(acts or ["tanh"] * len(hidden)))
    sig = {}
    for k in range(n_u):
        sig[f"u{k}"] = ({"min": -10.0, "max": 10.0, "unit": "V"} if k == 0 else
                        {"min": -3.0 + k, "max": 5.0 + k, "scaling": {"kind": "std", "mean": 1.0, "std": 2.0 + k}})
    outs = [f"y{k}" for k in range(n_out)]
    for k, o in enumerate(outs):
        kind = out_scalings[k % len(out_scalings)]
        d = {"unit": "x"}
        if kind == "minmax" or declared or (o == "y0" and out_lags):
            d.update(min=-50.0 - 10 * k, max=40.0 + 5 * k)
        if kind == "std":
            d["scaling"] = {"kind": "std", "mean": 2.0 * k, "std": 10.0 + k}
        elif kind == "none":
            d["scaling"] = {"kind": "none"}
        elif kind == "minmax":
            d["scaling"] = {"kind": "minmax", "a": -1.0 + 0.5 * (k % 2), "b": 1.0}
        sig[o] = d
    inputs = [{"signal": f"u{k}", "lag": l} for k in range(n_u) for l in lags]
    inputs += [{"signal": "y0", "lag": l} for l in out_lags]
    sizes = [len(inputs), *hidden, n_out]
    layers = []
    for i in range(len(sizes) - 1):
        w = rng.standard_normal((sizes[i + 1], sizes[i])) * scale / np.sqrt(sizes[i])
        layer = {"activation": acts[i], "weights": w.tolist()}
        if bias:
            layer["bias"] = (rng.standard_normal(sizes[i + 1]) * 0.3 * scale).tolist()
        layers.append(layer)
    doc = {"format": "annfw-mlp/2", "name": name, "signals": sig, "inputs": inputs, "outputs": outs, "layers": layers}
    if any(l > 0 for l in list(lags) + list(out_lags)):
        doc["sample_time_s"] = 0.001
    if clamp or declared:
        doc["clamp_outputs"] = True
    if n_cal:
        cols = []
        for inp in inputs:
            s = sig[inp["signal"]]
            lo, hi = (s["min"], s["max"]) if "min" in s else (-1.0, 1.0)
            cols.append(rng.uniform(lo, hi, n_cal))
        doc["calibration"] = {"inputs": np.stack(cols, axis=1).tolist()}
        if declared or (out_lags and not clamp):
            doc["clamp_outputs"] = True
    return doc


CASES = [
    dict(hidden=[8], acts=["relu"]),                                           # static, 2 outputs
    dict(hidden=[6, 5], acts=["sigmoid", {"type": "leaky_relu", "alpha": 0.1}], n_out=3),
    dict(hidden=[7], acts=["tanh"], lags=(0, 1, 2), out_lags=(1, 2)),           # NARX, fed-back y0
    dict(hidden=[5, 4], acts=[{"type": "clip", "min": -1, "max": 1}, {"type": "clip", "min": 0, "max": 6}], n_out=1),
    dict(hidden=[9, 3], acts=[{"type": "leaky_relu", "alpha": 0.01}, "linear", "sigmoid"]),   # sigmoid last layer
    dict(hidden=[10], acts=["tanh"], n_out=1, n_u=3, lags=(1, 2)),             # 6 inputs, 1 output: the M4 kernel
    dict(hidden=[4], acts=["relu"], scale=1e-5, n_out=2, declared=True),       # shifts beyond 30 bits: int64
    dict(hidden=[6], acts=["sigmoid"], scale=30.0, n_out=2, declared=True),    # saturating, clamp_outputs
    dict(hidden=[5], acts=[{"type": "leaky_relu", "alpha": 0.3}], scale=40.0, lags=(0, 3), n_out=4, clamp=True),
    dict(hidden=[12, 8, 5], acts=["relu", "tanh", "sigmoid"], n_out=2, bias=False),
    dict(hidden=[3], acts=[{"type": "clip", "min": -0.25, "max": 0.75}], n_out=2, out_scalings=("std",)),
]


def _model(i, tmp_path=None):
    doc = v2_doc(np.random.default_rng(300 + i), name=f"n{i}", **CASES[i])
    if tmp_path is None:
        return parse_model(doc), doc
    return write_json(tmp_path / f"n{i}.json", doc), doc


@pytest.mark.parametrize("i", range(len(CASES)))
def test_random_v2_models_bit_exact_within_the_bound(i, tmp_path):
    p, _ = _model(i, tmp_path)
    generate_model(p, tmp_path / "src")
    plan = plan_model(load_model(p))
    s = run_checks([Mlp2Check(plan)], tmp_path / "src", 6000, i)
    b = s["blocks"][f"n{i}"]
    assert s["mismatches"] == 0, s["first_mismatch"]
    assert not b["bound_exceeded"], b["outputs"]
    assert set(b["outputs"]) == {o.name for o in plan.outputs}
    for o in b["outputs"].values():
        assert o["max_lsb_error_vs_float"] <= o["bound_lsb"] and 0.0 <= o["clamped_share"] <= 1.0


@pytest.mark.parametrize("i", range(len(CASES)))
def test_v2_intermediates_stay_in_planned_ranges(i):
    m, _ = _model(i)
    plan = plan_model(m)
    ref = MlpReference(plan)
    rng = np.random.default_rng(i)
    n_in = len(m.inputs)
    corners = np.array(np.meshgrid(*[[0, 1]] * n_in)).reshape(n_in, -1).T if n_in <= 10 else np.zeros((0, n_in))
    batch = corners.shape[0] + 4000
    state = ref.init_state(batch)
    fmt = [plan.signals[inp.signal] for inp in m.inputs]
    lo = np.array([f.lo for f in fmt]); hi = np.array([f.hi for f in fmt])
    x = np.vstack([np.where(corners == 1, hi, lo), rng.integers(lo, hi + 1, (4000, n_in))])
    cur = {}
    for j, inp in enumerate(m.inputs):
        f = plan.signals[inp.signal]
        if inp.lag == 0:
            cur[inp.signal] = x[:, j]
        else:
            state[inp.signal][:, inp.lag - 1] = x[:, j] - f.centre
    for s in m.input_signals:
        cur.setdefault(s, np.zeros(batch, dtype=np.int64))
    trace = []
    y = ref.step(state, cur, trace=trace)
    assert y.shape == (batch, len(m.outputs))
    for lp, (acc, pre, post) in zip(plan.layers, trace):
        for k, n in enumerate(lp.neurons):
            assert n.acc_lo <= acc[:, k].min() and acc[:, k].max() <= n.acc_hi
            assert max(abs(n.acc_lo), abs(n.acc_hi)) <= (2**63 - 1 if n.acc64 else 2**31 - 1)
            assert n.pre_lo <= pre[:, k].min() and pre[:, k].max() <= n.pre_hi
            assert n.post_lo <= post[:, k].min() and post[:, k].max() <= n.post_hi
            assert -32768 <= n.post_lo and n.post_hi <= 32767


def test_bound_holds_on_many_random_models():
    """The proven bound against the measured error, on the reference (bit-exact with the C)."""
    from annfw.codegen.check_mlp2 import mlp2_vectors
    ratios = []
    for seed in range(12):
        rng = np.random.default_rng(900 + seed)
        acts = [rng.choice(["tanh", "sigmoid", "relu", "linear"]), {"type": "leaky_relu", "alpha": float(rng.uniform(0, 1))}]
        m = parse_model(v2_doc(rng, name="b", hidden=[int(rng.integers(2, 12)), int(rng.integers(2, 8))], acts=acts,
                               n_out=int(rng.integers(1, 4)), scale=float(10 ** rng.uniform(-1, 1.3)), clamp=True))
        plan = plan_model(m)
        ref = MlpReference(plan)
        bounds = np.array(error_bounds(plan))
        lsb = np.array([o.lsb for o in plan.outputs])
        for v in mlp2_vectors(plan, 4000, seed):
            ys, yf = ref.run(v.inputs, v.init, v.set_value, v.set_mask, want_float=True)
            err = (np.abs(ys * lsb - yf) / lsb).reshape(-1, len(lsb)).max(axis=0)
            assert np.all(err <= bounds), (seed, err, bounds)
            ratios.append(float((bounds / np.maximum(err, 1e-9)).min()))
    assert min(ratios) >= 1.0


def test_static_api_is_a_pure_function(tmp_path):
    p, _ = _model(0, tmp_path)
    generate_model(p, tmp_path / "src")
    h = (tmp_path / "src" / "n0.h").read_text()
    c = (tmp_path / "src" / "n0.c").read_text()
    assert "void n0_eval(const int16_t in[N0_N_IN], int16_t out[N0_N_OUT]);" in h
    assert "#define N0_N_IN 2" in h and "#define N0_N_OUT 2" in h
    assert "state_t" not in h and "reset_to" not in h and "unused" not in h and "reset_to" not in c
    for s in ("U0", "U1", "Y0", "Y1"):
        assert all(f"#define N0_{s}_{k}" in h for k in ("FRAC", "MIN_Q", "MAX_Q"))
    main = tmp_path / "main.c"
    main.write_text(r"""
#include <stdio.h>
#include "n0.h"
int main(void) {
    const int16_t in[N0_N_IN] = {1234, -567};
    int16_t a[N0_N_OUT], b[N0_N_OUT];
    n0_eval(in, a); n0_eval(in, b);
    printf("%d %d %d %d\n", a[0], a[1], b[0], b[1]);
    return 0;
}
""")
    exe = build.compile_exe([main, tmp_path / "src" / "n0.c"], [tmp_path / "src"], tmp_path / "e", werror=True)
    got = [int(v) for v in subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()]
    plan = plan_model(load_model(p))
    ref = MlpReference(plan)
    y = ref.step({}, {"u0": np.array([1234]), "u1": np.array([-567])})
    assert got[:2] == got[2:] == [int(v) for v in y[0]]
    assert "annfw_tanh.c" not in {f.name for f in (tmp_path / "src").iterdir()}   # relu only: no table


def test_stateful_api(tmp_path):
    p, _ = _model(2, tmp_path)
    generate_model(p, tmp_path / "src")
    h = (tmp_path / "src" / "n2.h").read_text()
    assert "void n2_step(n2_state_t *s, const int16_t in[N2_N_IN], int16_t out[N2_N_OUT]);" in h
    assert "void n2_reset_to(n2_state_t *s, const int16_t in[N2_N_IN], const int16_t out[N2_N_OUT]);" in h
    assert "void n2_set_last_outputs(n2_state_t *s, const int16_t out[N2_N_OUT]);" in h
    assert "void n2_init(n2_state_t *s);" in h and "int16_t y0_hist[2];" in h and "unused" not in h


@pytest.mark.parametrize("how", ["weight", "output"])
def test_one_lsb_in_the_c_is_caught(tmp_path, how):
    p, _ = _model(1, tmp_path)
    assert annfw("generate", p, "-o", tmp_path / "src").returncode == 0
    f = tmp_path / "src" / "n1.c"
    src = f.read_text()
    if how == "weight":
        # the first row of layer 0's table: {bias + 2^(shift-1), w01, ...}; +65536 on the word is +1 LSB
        # of its second int16 weight
        m = re.search(r"(n1_layer0\[\d+\]\[\d+\] = \{\n    \{ )(-?\d+), (-?\d+)", src)
        new = src[:m.start(3)] + str(int(m.group(3)) + 65536) + src[m.end(3):]
    else:
        # the last output's centring offset: +1 LSB of that output
        m = list(re.finditer(r"out\[2\] = \(int16_t\)\((\w+) \+ \((-?\d+)\)\);", src))[-1]
        new = src[:m.start(2)] + str(int(m.group(2)) + 1) + src[m.end(2):]
    assert new != src
    f.write_text(new)
    res = annfw("verify", p, "--source", tmp_path / "src", "--vectors", "20000", "--json")
    assert res.returncode == 1, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert doc["mismatches"] > 0 and doc["first_mismatch"]["output"] in ("y0", "y1", "y2")


def test_cli_generate_prints_the_bound_and_verify_reports_it(tmp_path):
    p, _ = _model(4, tmp_path)
    res = annfw("generate", p, "-o", tmp_path / "src")
    assert res.returncode == 0, res.stderr
    assert "proven |C - float64| per step: y0" in res.stdout
    man = json.loads((tmp_path / "src" / "annfw-manifest.json").read_text())
    blk = man["blocks"][0]
    assert blk["format"] == "annfw-mlp/2" and blk["outputs"] == ["y0", "y1"] and set(blk["error_bound_lsb"]) == {"y0", "y1"}
    res = annfw("verify", p, "--source", tmp_path / "src", "--vectors", "5000", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    b = doc["blocks"]["n4"]
    assert b["vectors"] == 5000 and b["mismatches"] == 0 and "clamped" in res.stderr
    for o in ("y0", "y1"):
        assert b["outputs"][o]["bound_lsb"] == pytest.approx(blk["error_bound_lsb"][o], abs=1e-3)


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_strict_warning_free(tmp_path, cc):
    if not shutil.which(cc):
        pytest.skip(f"{cc} not installed")
    for i in range(len(CASES)):
        p, _ = _model(i, tmp_path)
        d = tmp_path / f"s{i}"
        generate_model(p, d)
        for c in d.glob("*.c"):
            subprocess.run([cc, *STRICT, "-O2", "-c", str(c), "-o", str(tmp_path / "x.o"), f"-I{d}"], check=True)


def test_cortex_m0_soft_float_integer_only(tmp_path, have_arm_gcc):
    for i in (1, 2, 8):
        p, _ = _model(i, tmp_path)
        d = tmp_path / f"s{i}"
        generate_model(p, d)
        for c in d.glob("*.c"):
            o = tmp_path / f"{c.stem}.o"
            subprocess.run([have_arm_gcc, "-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", *STRICT, "-O2", "-c",
                            str(c), "-o", str(o), f"-I{d}"], check=True)
            undef = subprocess.run(["arm-none-eabi-nm", "-u", str(o)], capture_output=True, text=True, check=True).stdout
            syms = [ln.split()[-1] for ln in undef.splitlines() if ln.strip()]
            assert set(syms) <= {"annfw_tanh_table", "memcpy"}, syms   # memcpy: annfw_load_pair on a core without unaligned loads
        text = re.sub(r"/\*.*?\*/", "", (d / f"n{i}.c").read_text(), flags=re.S)
        assert not re.search(r"\b(float|double|malloc|static\s+int)", text)


def test_bit_exact_on_cortex_m4(tmp_path):
    from annfw.codegen.targets import QemuM4Target
    from annfw.codegen.targets.qemu_m4 import missing_tools
    if missing_tools():
        pytest.skip(f"missing {missing_tools()} (scripts/bootstrap.sh installs them)")
    for i in (5, 1):
        p, _ = _model(i, tmp_path)
        generate_model(p, tmp_path / f"src{i}")
        if i == 5:
            assert "annfw_m4_tanh_pairs3" in (tmp_path / "src5" / "n5.c").read_text()
        plan = plan_model(load_model(p))
        s = run_checks([Mlp2Check(plan)], tmp_path / f"src{i}", 2000, 5, target=QemuM4Target())
        assert s["target"].startswith("qemu-m4") and s["mismatches"] == 0, s["first_mismatch"]


def test_generate_warns_where_only_the_interval_bound_leaves_the_range(tmp_path):
    p, doc = _model(1, tmp_path)
    res = annfw("generate", p, "-o", tmp_path / "a")
    assert res.returncode == 0 and "the interval bound of output y0" in res.stderr and "over-approximation" in res.stderr
    doc["clamp_outputs"] = True          # the clamp is intended: no warning
    q = write_json(tmp_path / "c.json", doc)
    res = annfw("generate", q, "-o", tmp_path / "b")
    assert res.returncode == 0 and "interval bound" not in res.stderr
