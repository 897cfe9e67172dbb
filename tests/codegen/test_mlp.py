"""Generate + verify for the shipped model and random models; the one-LSB catch tests; build rules."""

from __future__ import annotations

import json
import os
import re
import subprocess

import numpy as np
import pytest

from annfw.codegen import build
from annfw.codegen.cli_codegen import generate_model
from annfw.codegen.plan import plan_model
from annfw.codegen.reference.mlp import MlpReference
from annfw.codegen.verify import MlpCheck, run_checks
from annfw.models.model_file import load_model
from tests.conftest import ROOT, SHIPPED_IDENTIFIER, annfw, random_model_doc, write_json


def verify_dir(model_path, src, n=20000, seed=3):
    plan = plan_model(load_model(model_path))
    return run_checks([MlpCheck(plan)], src, n, seed)


def test_shipped_model_bit_exact_and_accurate(tmp_path):
    generate_model(SHIPPED_IDENTIFIER, tmp_path)
    s = verify_dir(SHIPPED_IDENTIFIER, tmp_path, n=50000)
    b = s["blocks"]["eps_identifier"]
    assert b["vectors"] == 50000 and b["mismatches"] == 0 and b["first_mismatch"] is None
    assert b["max_lsb_error_vs_float"] <= 4.0
    assert s["target"] == "host" and s["mismatches"] == 0


def test_cli_verify_json(tmp_path):
    assert annfw("generate", SHIPPED_IDENTIFIER, "-o", tmp_path).returncode == 0
    res = annfw("verify", SHIPPED_IDENTIFIER, "--source", tmp_path, "--vectors", "5000", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(doc) >= {"blocks", "vectors", "mismatches", "first_mismatch", "max_abs_error_vs_float",
                        "max_lsb_error_vs_float", "target"}
    assert doc["blocks"]["eps_identifier"]["vectors"] == 5000


RANDOM_CASES = [
    dict(hidden=[5], acts=["tanh", "linear"]),
    dict(hidden=[10], acts=["tanh", "linear"], bias=False),
    dict(hidden=[32], acts=["tanh", "linear"], scale=4.0),
    dict(hidden=[1], acts=["linear", "linear"]),
    dict(hidden=[7, 4], acts=["tanh", "tanh", "linear"]),
    dict(hidden=[3, 6], acts=["tanh", "linear", "tanh"]),
    dict(hidden=[12, 8, 5], acts=["tanh", "tanh", "tanh", "linear"]),
    dict(hidden=[4, 4, 4], acts=["linear", "tanh", "linear", "linear"], scale=0.01),
    dict(hidden=[9], acts=["tanh", "linear"], scale=30.0),
    dict(hidden=[6], ranges={"u": (1000.0, 1000.5), "y": (-0.001, 0.002)}),
    dict(hidden=[6], ranges={"u": (-1e6, 3e6), "y": (0.0, 60000.0)}, scale=2.0),
    dict(hidden=[8], acts=["linear", "tanh"], ranges={"u": (-3.0, -1.0), "y": (5.0, 7.0)}),
    dict(hidden=[5], lags=(0,), out_lags=()),  # no delay lines at all: a static map
    dict(hidden=[4], scale=1e-5),  # shift counts beyond 30 bits: int64 path, no undefined C shifts
    dict(hidden=[10], lags=(1, 2), ranges={"u": (-12.0, 12.0), "y": (-46.0, 46.0)}),  # the controller's shape
]


@pytest.mark.parametrize("i", range(len(RANDOM_CASES)))
def test_random_models_bit_exact(i, tmp_path):
    rng = np.random.default_rng(100 + i)
    doc = random_model_doc(rng, name=f"m{i}", **RANDOM_CASES[i])
    p = write_json(tmp_path / "m.json", doc)
    generate_model(p, tmp_path / "src")
    s = verify_dir(p, tmp_path / "src", n=6000, seed=i)
    assert s["mismatches"] == 0, s["first_mismatch"]


@pytest.mark.parametrize("i", range(len(RANDOM_CASES)))
def test_intermediates_stay_in_planned_ranges(i):
    """Every accumulator and activation stays inside the plan, at the corners of the input box too."""
    rng = np.random.default_rng(100 + i)
    plan = plan_model(load_model_doc(random_model_doc(rng, name=f"m{i}", **RANDOM_CASES[i])))
    ref = MlpReference(plan)
    n_in = len(plan.model.inputs)
    corners = np.array(np.meshgrid(*[[0, 1]] * n_in)).reshape(n_in, -1).T
    batch = corners.shape[0] + 4000
    state = ref.init_state(batch)
    # put corners into the delay lines and the current inputs directly
    fmt = [plan.signals[inp.signal] for inp in plan.model.inputs]
    lo = np.array([f.lo for f in fmt]); hi = np.array([f.hi for f in fmt])
    x = np.vstack([np.where(corners == 1, hi, lo), rng.integers(lo, hi + 1, (4000, n_in))])
    cur = {}
    for j, inp in enumerate(plan.model.inputs):
        f = plan.signals[inp.signal]
        if inp.lag == 0:
            cur[inp.signal] = x[:, j]
        else:
            state[inp.signal][:, inp.lag - 1] = x[:, j] - f.centre
    for s in plan.model.step_signals:
        cur.setdefault(s, np.zeros(batch, dtype=np.int64))
    trace = []
    ref.step(state, cur, trace=trace)
    for lp, (acc, pre, post) in zip(plan.layers, trace):
        for k, n in enumerate(lp.neurons):
            assert n.acc_lo <= acc[:, k].min() and acc[:, k].max() <= n.acc_hi
            bound = 2**63 - 1 if n.acc64 else 2**31 - 1
            assert max(abs(n.acc_lo), abs(n.acc_hi)) <= bound
            assert n.pre_lo <= pre[:, k].min() and pre[:, k].max() <= n.pre_hi
            assert n.post_lo <= post[:, k].min() and post[:, k].max() <= n.post_hi
            assert -32768 <= n.post_lo and n.post_hi <= 32767


def controller_doc(rng) -> dict:
    """A random 6-10-1 with the controller's inputs r(k-1..2), u(k-1..2), y(k-1..2) and output u."""
    doc = random_model_doc(rng, "ctl", hidden=[10], lags=(1, 2), ranges={"u": (-12.0, 12.0), "y": (-46.0, 46.0)})
    doc["signals"] = {"r": {"min": -46.0, "max": 46.0, "unit": "deg"}, **doc["signals"]}
    doc["inputs"] = [{"signal": "r", "lag": 1}, {"signal": "r", "lag": 2}, *doc["inputs"]]
    doc["layers"][0]["weights"] = (rng.standard_normal((10, 6)) / np.sqrt(6)).tolist()
    doc["output"] = "u"
    return doc


def load_model_doc(doc):
    from annfw.models.model_file import parse_model
    return parse_model(doc)


def test_catches_nudged_weight(tmp_path):
    """Generate from a copy with one weight nudged until its integer changes: verify against the original fails."""
    doc = json.loads(SHIPPED_IDENTIFIER.read_text())
    base = plan_model(load_model(SHIPPED_IDENTIFIER)).layers[0].neurons[2].weights[1]
    step = 1e-6
    while True:
        doc["layers"][0]["weights"][2][1] += step
        p = write_json(tmp_path / "nudged.json", doc)
        if plan_model(load_model(p)).layers[0].neurons[2].weights[1] != base:
            break
        step *= 1.5
    assert plan_model(load_model(p)).layers[0].neurons[2].weights[1] - base == 1  # exactly one LSB
    generate_model(p, tmp_path / "src")
    res = annfw("verify", SHIPPED_IDENTIFIER, "--source", tmp_path / "src", "--vectors", "20000", "--json")
    assert res.returncode == 1, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert doc["mismatches"] > 0 and doc["first_mismatch"] is not None
    assert "warning" in res.stderr  # the sources' model hash differs from MODEL


@pytest.mark.parametrize("which", ["weight", "tanh_table"])
def test_catches_patched_constant(tmp_path, which):
    generate_model(SHIPPED_IDENTIFIER, tmp_path)
    if which == "weight":
        f = tmp_path / "eps_identifier.c"
        src = f.read_text()
        # first row of the packed layer table: {bias + round, w01, ...}; +1 on the word is +1 LSB on w0
        m = re.search(r"(eps_identifier_layer0\[\d+\]\[\d+\] = \{\n    \{ -?\d+, )(-?\d+)", src)
        new = src[:m.start(2)] + str(int(m.group(2)) + 1) + src[m.end(2):]
    else:
        f = tmp_path / "annfw_tanh.c"
        src = f.read_text()
        m = re.search(r"\{ (\d+), ", src.split("\n", 5)[-1])
        new = src.replace(m.group(0), "{ %d, " % (int(m.group(1)) + 1), 1)
    assert new != src
    f.write_text(new)
    s = verify_dir(SHIPPED_IDENTIFIER, tmp_path, n=20000)
    assert s["mismatches"] > 0


def test_verify_exit_codes(tmp_path):
    res = annfw("verify", SHIPPED_IDENTIFIER, "--source", tmp_path)
    assert res.returncode == 2 and "manifest" in res.stderr
    generate_model(SHIPPED_IDENTIFIER, tmp_path)
    (tmp_path / "stray.c").write_text("this is not C")  # stray files are ignored
    assert verify_dir(SHIPPED_IDENTIFIER, tmp_path, n=2000)["mismatches"] == 0
    (tmp_path / "eps_identifier.c").write_text("int broken(;\n")
    res = annfw("verify", SHIPPED_IDENTIFIER, "--source", tmp_path, "--vectors", "100")
    assert res.returncode == 3
    (tmp_path / "eps_identifier.c").unlink()
    res = annfw("verify", SHIPPED_IDENTIFIER, "--source", tmp_path)
    assert res.returncode == 2 and "missing" in res.stderr
    assert annfw("verify", SHIPPED_IDENTIFIER, "--source", tmp_path, "--vectors", "0").returncode == 2


def test_output_is_deterministic(tmp_path):
    outs = []
    for i, (seed, cwd) in enumerate([("0", ROOT), ("12345", tmp_path)]):
        env = dict(os.environ, PYTHONHASHSEED=seed, LC_ALL="C" if i == 0 else "C.UTF-8")
        d = tmp_path / f"o{i}"
        res = annfw("generate", SHIPPED_IDENTIFIER.resolve(), "-o", d, cwd=cwd, env=env)
        assert res.returncode == 0, res.stderr
        outs.append({p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()})
    assert outs[0] == outs[1]
    sha = load_model(SHIPPED_IDENTIFIER).sha256
    assert all(sha in outs[0][n].decode() for n in ("eps_identifier.c", "eps_identifier.h"))
    assert "0.1.0" in outs[0]["eps_identifier.h"].decode()


STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_strict_warning_free(tmp_path, cc):
    import shutil
    if not shutil.which(cc):
        pytest.skip(f"{cc} not installed")
    rng = np.random.default_rng(7)
    for i, p in enumerate([SHIPPED_IDENTIFIER,
                           write_json(tmp_path / "r.json", random_model_doc(rng, "deep", hidden=[6, 5], scale=40.0))]):
        d = tmp_path / f"s{i}"
        generate_model(p, d)
        for c in d.glob("*.c"):
            subprocess.run([cc, *STRICT, "-O2", "-c", str(c), "-o", str(tmp_path / "x.o"), f"-I{d}"], check=True)


def test_cortex_m0_soft_float_integer_only(tmp_path, have_arm_gcc):
    rng = np.random.default_rng(8)
    models = [SHIPPED_IDENTIFIER, write_json(tmp_path / "r.json", random_model_doc(rng, "wide", hidden=[9], scale=60.0))]
    for i, p in enumerate(models):
        d = tmp_path / f"s{i}"
        generate_model(p, d)
        for c in d.glob("*.c"):
            o = tmp_path / f"{c.stem}.o"
            subprocess.run([have_arm_gcc, "-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", *STRICT, "-O2", "-c",
                            str(c), "-o", str(o), f"-I{d}"], check=True)
            undef = subprocess.run(["arm-none-eabi-nm", "-u", str(o)], capture_output=True, text=True, check=True).stdout
            syms = [ln.split()[-1] for ln in undef.splitlines() if ln.strip()]
            bad = [s for s in syms if re.match(r"__aeabi_[fd]|__aeabi_.*div|^(tanh|exp|sqrt|malloc|free)", s)]
            assert not bad, (c.name, bad)
            assert set(syms) <= {"annfw_tanh_table"}, syms
        text = re.sub(r"/\*.*?\*/", "", (d / f"{load_model(p).name}.c").read_text(), flags=re.S)
        assert not re.search(r"\b(float|double|malloc|static\s+int)", text)


def test_no_mutable_globals_and_two_instances(tmp_path):
    """Two instances side by side give independent results (state only in the struct)."""
    generate_model(SHIPPED_IDENTIFIER, tmp_path)
    main = tmp_path / "two.c"
    main.write_text(r"""
#include <stdio.h>
#include "eps_identifier.h"
int main(void) {
    eps_identifier_state_t a, b; int k; long sa = 0, sb = 0;
    eps_identifier_init(&a); eps_identifier_init(&b);
    for (k = 0; k < 50; k++) { sa += eps_identifier_step(&a, 5120); }
    for (k = 0; k < 50; k++) { sb += eps_identifier_step(&b, 5120); }
    printf("%ld %ld\n", sa, sb);
    return 0;
}
""")
    exe = build.compile_exe([main, tmp_path / "eps_identifier.c", tmp_path / "annfw_tanh.c"], [tmp_path],
                            tmp_path / "two", werror=True)
    a, b = subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()
    assert a == b
    plan = plan_model(load_model(SHIPPED_IDENTIFIER))
    ref = MlpReference(plan)
    ys = ref.run({"r": np.full((1, 50), 5120)})
    assert int(ys.sum()) == int(a)
    nm = subprocess.run(["nm", str(tmp_path / "two")], capture_output=True, text=True).stdout
    assert not re.search(r" [bBdD] eps_identifier", nm)


def test_signal_names_that_look_like_locals(tmp_path):
    """Signal names are user text: they must never collide with the generated code's own identifiers."""
    rng = np.random.default_rng(11)
    doc = random_model_doc(rng, name="s", hidden=[3], ranges={"u": (-1.0, 1.0), "y": (-2.0, 2.0)})
    ren = {"u": "i", "y": "p"}
    doc["signals"] = {ren[k]: v for k, v in doc["signals"].items()}
    doc["signals"]["out"] = {"min": -5.0, "max": 5.0}
    doc["signals"]["acc1"] = {"min": 0.0, "max": 3.0}
    for inp in doc["inputs"]:
        inp["signal"] = ren[inp["signal"]]
    doc["inputs"] += [{"signal": "out", "lag": 0}, {"signal": "acc1", "lag": 3}]
    doc["layers"][0]["weights"] = [row + [0.5, -0.25] for row in doc["layers"][0]["weights"]]
    doc["output"] = "p"
    p = write_json(tmp_path / "m.json", doc)
    generate_model(p, tmp_path / "src")
    assert verify_dir(p, tmp_path / "src", n=4000)["mismatches"] == 0


@pytest.mark.parametrize("float_abi", ["soft", "hard"])
def test_bit_exact_on_cortex_m4_including_the_asm_kernel(tmp_path, float_abi):
    """The controller's shape takes the hand-scheduled SMLAD/SMLAWB kernel on the M4: same integers."""
    from annfw.codegen.targets import QemuM4Target
    from annfw.codegen.targets.qemu_m4 import missing_tools
    if missing_tools():
        pytest.skip(f"missing {missing_tools()} (scripts/bootstrap.sh installs them)")
    p = write_json(tmp_path / "c.json", controller_doc(np.random.default_rng(2026)))
    generate_model(p, tmp_path / "src")
    assert "annfw_m4_tanh_pairs3" in (tmp_path / "src" / "ctl.c").read_text()
    plan = plan_model(load_model(p))
    s = run_checks([MlpCheck(plan)], tmp_path / "src", 3000, 5, target=QemuM4Target(float_abi=float_abi))
    assert s["target"].startswith("qemu-m4") and s["vectors"] == 3000 and s["mismatches"] == 0
