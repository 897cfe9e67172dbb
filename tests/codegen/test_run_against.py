"""``annfw run`` and ``annfw verify --against SRC --data IN.csv`` on the committed importer fixtures
(codegen/run_data.py, codegen/cli_run.py), and SRC in place of MODEL for generate / verify."""

from __future__ import annotations

import csv
import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from annfw.cli import main

FIX = Path(__file__).resolve().parents[1] / "fixtures" / "importers"
ONNX = FIX / "onnx" / "onnx_torch_sequential.onnx"
ONNX_CAL = FIX / "onnx" / "onnx_torch_sequential.calibration.csv"
ONNX_EXP = FIX / "onnx" / "onnx_torch_sequential.expected.csv"

needs_ort = pytest.mark.skipif(importlib.util.find_spec("onnxruntime") is None, reason="onnxruntime not installed")


def _rows(path):
    with open(path) as fh:
        r = list(csv.reader(fh))
    return r[0], np.array([[float(c) for c in row] for row in r[1:]])


def _last_json(capsys):
    return json.loads(capsys.readouterr().out.strip().splitlines()[-1])


def _perturbed_onnx(src: Path, dst: Path) -> None:
    """The first layer's largest weight moved by 2 % of that layer's largest weight."""
    import onnx
    from onnx import numpy_helper
    m = onnx.load(str(src))
    inits = {i.name: i for i in m.graph.initializer}
    node = next(n for n in m.graph.node if n.op_type in ("Gemm", "MatMul"))
    name = next(x for x in node.input if x in inits)
    a = numpy_helper.to_array(inits[name]).copy()
    idx = np.unravel_index(np.argmax(np.abs(a)), a.shape)
    a[idx] += np.sign(a[idx]) * 0.02 * np.abs(a).max()
    inits[name].CopyFrom(numpy_helper.from_array(a, name))
    onnx.save(m, str(dst))


@pytest.fixture(scope="module")
def onnx_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("onnx") / "out"
    assert main(["generate", str(ONNX), "--calibration", str(ONNX_CAL), "-o", str(d)]) == 0
    return d


def test_generate_takes_src_with_the_import_options(onnx_dir):
    man = json.loads((onnx_dir / "annfw-manifest.json").read_text())
    assert [b["name"] for b in man["blocks"]] == ["onnx_torch_sequential"]
    assert man["inputs"]["model"]["path"] == "onnx_torch_sequential.onnx.json"


def test_generate_src_names(tmp_path):
    out = tmp_path / "n"
    rng = [a for s in ("a=-3:3", "b=-3:3", "c=0:60", "u=-2:2", "v=-3:3") for a in ("--range", s)]
    assert main(["generate", str(ONNX), "--name", "net", *rng,
                 "--input-names", "a,b,c", "--output-names", "u,v", "-o", str(out)]) == 0
    man = json.loads((out / "annfw-manifest.json").read_text())
    assert man["blocks"][0]["name"] == "net" and man["blocks"][0]["outputs"] == ["u", "v"]
    assert (out / "net.h").is_file()


def test_import_options_without_src_exit_2(tmp_path, capsys):
    model = tmp_path / "m.json"
    assert main(["import", str(ONNX), "--calibration", str(ONNX_CAL), "-o", str(model)]) == 0
    assert main(["generate", str(model), "--calibration", str(ONNX_CAL), "-o", str(tmp_path / "x")]) == 2
    assert "--calibration" in capsys.readouterr().err


def test_run_writes_outputs_in_physical_units(onnx_dir, tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert main(["run", str(ONNX), "--calibration", str(ONNX_CAL), "--source", str(onnx_dir),
                 "--data", str(ONNX_CAL), "-o", str(out), "--json"]) == 0
    s = _last_json(capsys)
    header, y = _rows(out)
    _, exp = _rows(ONNX_EXP)
    assert header == ["y0", "y1"] and y.shape == exp.shape == (160, 2)
    assert s["mismatches_vs_reference"] == 0 and s["rows"] == 160
    assert set(s["outputs"]) == {"y0", "y1"} and "clamped_share" in s["outputs"]["y0"]
    span = exp.max(axis=0) - exp.min(axis=0)
    assert np.all(np.abs(y - exp).max(axis=0) / span < 5e-4)     # within 0.05 % of the span


def test_run_from_a_model_file_and_extra_columns(onnx_dir, tmp_path):
    model = tmp_path / "m.json"
    assert main(["import", str(ONNX), "--calibration", str(ONNX_CAL), "-o", str(model)]) == 0
    data = tmp_path / "in.csv"
    data.write_text("junk,x2,x0,x1\nabc,1.0,0.5,-0.25\nz,100,-3,7\n")   # reordered, extra text column
    out = tmp_path / "o.csv"
    assert main(["run", str(model), "--source", str(onnx_dir), "--data", str(data), "-o", str(out)]) == 0
    header, y = _rows(out)
    assert header == ["y0", "y1"] and y.shape == (2, 2)


def test_run_bad_data_exit_2(onnx_dir, tmp_path, capsys):
    out = tmp_path / "o.csv"
    miss = tmp_path / "miss.csv"
    miss.write_text("x0,x1\n1,2\n")
    assert main(["run", str(ONNX), "--calibration", str(ONNX_CAL), "--source", str(onnx_dir),
                 "--data", str(miss), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "miss.csv" in err and "x2" in err and not out.exists()
    bad = tmp_path / "bad.csv"
    bad.write_text("x0,x1,x2\n1,2,3\n1,oops,3\n")
    assert main(["run", str(ONNX), "--calibration", str(ONNX_CAL), "--source", str(onnx_dir),
                 "--data", str(bad), "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "row 2, column x1" in err and "'oops'" in err and not out.exists()


def test_run_c_does_not_build_exit_3(onnx_dir, tmp_path, capsys):
    d = tmp_path / "broken"
    shutil.copytree(onnx_dir, d)
    (d / "onnx_torch_sequential.c").write_text("this is not C\n")
    assert main(["run", str(ONNX), "--calibration", str(ONNX_CAL), "--source", str(d),
                 "--data", str(ONNX_CAL), "-o", str(tmp_path / "o.csv")]) == 3
    assert not (tmp_path / "o.csv").exists()


@needs_ort
def test_verify_against_onnx_passes_and_perturbed_fails(onnx_dir, tmp_path, capsys):
    args = ["verify", str(ONNX), "--calibration", str(ONNX_CAL), "--source", str(onnx_dir), "--vectors", "1000",
            "--data", str(ONNX_CAL), "--json"]
    assert main(args + ["--against", str(ONNX)]) == 0
    a = _last_json(capsys)["against"]
    assert a["passed"] and a["framework"].startswith("onnxruntime")
    for o, r in a["outputs"].items():
        assert set(r) >= {"max_abs_error", "share_of_span", "bound", "clamped_share"}
        assert r["max_abs_error"] < 0.5 * r["bound"] and r["share_of_span"] < 5e-4
        assert r["network_difference"] < 1e-12 and r["same_network"]
    bad = tmp_path / "perturbed.onnx"
    _perturbed_onnx(ONNX, bad)
    assert main(args + ["--against", str(bad)]) == 1
    a = _last_json(capsys)["against"]
    assert not a["passed"]


def test_verify_against_skops(tmp_path, capsys):
    pytest.importorskip("skops")
    src = FIX / "sklearn" / "skl_reg_tanh1.skops"
    cal = FIX / "sklearn" / "skl_reg_tanh1.calibration.csv"
    d = tmp_path / "o"
    assert main(["generate", str(src), "--calibration", str(cal), "-o", str(d)]) == 0
    capsys.readouterr()
    assert main(["verify", str(src), "--calibration", str(cal), "--source", str(d), "--vectors", "1000",
                 "--against", str(src), "--data", str(cal), "--json"]) == 0
    a = _last_json(capsys)["against"]
    assert a["framework"].startswith("scikit-learn")
    assert all(r["max_abs_error"] < r["bound"] and r["share_of_span"] < 5e-4 for r in a["outputs"].values())


def _keras_importable() -> bool:
    import subprocess
    if importlib.util.find_spec("keras") is None:
        return False
    env = {"KERAS_BACKEND": "jax", **__import__("os").environ}
    return subprocess.run([sys.executable, "-c", "import keras"], env=env, capture_output=True).returncode == 0


def test_verify_against_keras(tmp_path, capsys):
    if not _keras_importable():
        pytest.skip("keras (with a backend) not installed")
    src = FIX / "keras" / "keras_seq_relu_tanh.keras"
    cal = FIX / "keras" / "keras_seq_relu_tanh_keras.calibration.csv"
    d = tmp_path / "o"
    assert main(["generate", str(src), "--calibration", str(cal), "-o", str(d)]) == 0
    capsys.readouterr()
    assert main(["verify", str(src), "--calibration", str(cal), "--source", str(d), "--vectors", "1000",
                 "--against", str(src), "--data", str(cal), "--json"]) == 0
    a = _last_json(capsys)["against"]
    assert a["framework"].startswith("keras") and a["passed"]


def test_verify_against_keras_missing_exit_2(tmp_path, capsys, monkeypatch):
    src = FIX / "keras" / "keras_seq_relu_tanh.keras"
    cal = FIX / "keras" / "keras_seq_relu_tanh_keras.calibration.csv"
    d = tmp_path / "o"
    assert main(["generate", str(src), "--calibration", str(cal), "-o", str(d)]) == 0
    capsys.readouterr()
    monkeypatch.setitem(sys.modules, "keras", None)      # `import keras` raises ImportError
    assert main(["verify", str(src), "--calibration", str(cal), "--source", str(d), "--vectors", "500",
                 "--against", str(src), "--data", str(cal)]) == 2
    err = capsys.readouterr().err
    assert "keras" in err and "--against" in err


def test_run_dynamic_matlab_narx(tmp_path, capsys):
    src = FIX / "matlab" / "matlab_narx_closed.json"
    cal = FIX / "matlab" / "matlab_narx_closed.calibration.csv"
    d = tmp_path / "o"
    assert main(["generate", str(src), "--calibration", str(cal), "-o", str(d)]) == 0
    capsys.readouterr()
    out = tmp_path / "y.csv"
    assert main(["run", str(src), "--calibration", str(cal), "--source", str(d), "--data", str(cal),
                 "-o", str(out), "--json"]) == 0
    s = _last_json(capsys)
    assert s["dynamic"] and s["mismatches_vs_reference"] == 0
    header, y = _rows(out)
    assert y.shape[0] == s["rows"] and header == list(s["outputs"])


def test_verify_against_matlab_exit_2(tmp_path, capsys):
    src = FIX / "matlab" / "matlab_fitnet.json"
    cal = FIX / "matlab" / "matlab_fitnet.calibration.csv"
    d = tmp_path / "o"
    assert main(["generate", str(src), "-o", str(d)]) == 0
    capsys.readouterr()
    assert main(["verify", str(src), "--source", str(d), "--vectors", "500", "--against", str(src),
                 "--data", str(cal)]) == 2
    assert "MATLAB" in capsys.readouterr().err


@needs_ort
@pytest.mark.parametrize("case, head, classes", [("onnx_skl_clf_softmax", "softmax", 3),
                                                  ("onnx_skl_clf_binary", "logistic", 2)])
def test_verify_against_onnx_classifier_probabilities(case, head, classes, tmp_path, capsys):
    """The stripped head (softmax, logistic) applied to the C's logits against the framework's
    probabilities (a ZipMap list of dicts, a tensor); a perturbed SRC fails on the network difference."""
    src = FIX / "onnx" / f"{case}.onnx"
    cal = FIX / "onnx" / f"{case}.calibration.csv"
    d = tmp_path / "o"
    assert main(["generate", str(src), "--calibration", str(cal), "-o", str(d)]) == 0
    capsys.readouterr()
    args = ["verify", str(src), "--calibration", str(cal), "--source", str(d), "--vectors", "500",
            "--data", str(cal), "--json"]
    assert main(args + ["--against", str(src)]) == 0
    a = _last_json(capsys)["against"]
    assert a["passed"] and a["head"]["type"] == head and len(a["outputs"]) == classes
    assert list(a["outputs"]) == [f"p{i}" for i in range(classes)]
    for r in a["outputs"].values():
        assert r["span"] == 1.0 and r["max_abs_error"] < 0.5 * r["bound"] < 0.01 and r["same_network"]
    bad = tmp_path / "perturbed.onnx"
    _perturbed_onnx(src, bad)
    assert main(args + ["--against", str(bad)]) == 1
    a = _last_json(capsys)["against"]
    assert not a["passed"] and not all(r["same_network"] for r in a["outputs"].values())


def test_head_bound_and_apply_head():
    from annfw.codegen.run_data import apply_head, head_bound
    rng = np.random.default_rng(0)
    b = np.array([0.02, 0.05, 0.01])
    hb = head_bound("softmax", b, 3)
    assert np.allclose(hb, [(0.02 + 0.05) / 4, (0.05 + 0.02) / 4, (0.01 + 0.05) / 4])
    z = rng.normal(0, 3, (20000, 3))
    dz = rng.uniform(-1, 1, z.shape) * b
    dp = np.abs(apply_head("softmax", z + dz, 3) - apply_head("softmax", z, 3)).max(axis=0)
    assert np.all(dp <= hb) and np.allclose(apply_head("softmax", z, 3).sum(axis=1), 1)
    p = apply_head("logistic", np.array([[0.0], [2.0]]), 2)
    assert p.shape == (2, 2) and p[0, 1] == 0.5 and np.allclose(p.sum(axis=1), 1)
    assert np.allclose(head_bound("logistic", np.array([0.04]), 2), [0.01, 0.01])


MODELS = Path(__file__).resolve().parents[2] / "models"


def _validation_rows(path: Path, n: int) -> tuple[list[str], np.ndarray]:
    """models/data/eps_validation.csv: '#' comment lines, then time_s, r_deg, y_deg."""
    rows = [r for r in csv.reader(path.read_text().splitlines()) if r and not r[0].startswith("#")]
    return rows[0], np.array([[float(c) for c in r] for r in rows[1:1 + n]])


@pytest.mark.parametrize("model, cols", [("eps_identifier_5-5-1.json", {"r": "r_deg"}),
                                         ("eps_controller_6-10-1.json", {"r": "r_deg", "y": "y_deg"})])
def test_run_annfw_mlp1_free_run_bit_exact(model, cols, tmp_path, capsys):
    """An annfw-mlp/1 model in the /1 C API (NAME_step(&s, ...) -> y): the rows are consecutive samples
    from NAME_init in free run; the outputs equal the Python reference's bit for bit."""
    from annfw.codegen.plan import plan_model
    from annfw.codegen.reference.mlp import MlpReference
    from annfw.models.model_file import load_model
    header, rows = _validation_rows(MODELS / "data" / "eps_validation.csv", 300)
    assert header == ["time_s", "r_deg", "y_deg"]
    data = tmp_path / "in.csv"
    names = list(cols)
    data.write_text(",".join(["t"] + names) + "\n" + "".join(
        ",".join(repr(float(v)) for v in [r[0]] + [r[header.index(cols[s])] for s in names]) + "\n" for r in rows))
    path = MODELS / model
    d = tmp_path / "o"
    assert main(["generate", str(path), "-o", str(d)]) == 0
    capsys.readouterr()
    out = tmp_path / "y.csv"
    assert main(["run", str(path), "--source", str(d), "--data", str(data), "-o", str(out), "--json"]) == 0
    s = _last_json(capsys)
    plan = plan_model(load_model(path))
    o = plan.model.output
    assert s["dynamic"] and s["rows"] == 300 and s["mismatches_vs_reference"] == 0 and list(s["outputs"]) == [o]
    got_header, y = _rows(out)
    assert got_header == [o] and y.shape == (300, 1)
    # the Python reference, free run from NAME_init, on the inputs rounded to their formats
    q = {f.name: np.clip(np.rint(rows[:, header.index(cols[f.name])] * 2.0**f.frac), -32768, 32767).astype(np.int64)
         for f in plan.step_signals}
    ref = MlpReference(plan).run({k: v[None, :] for k, v in q.items()})[0]
    assert np.array_equal(y[:, 0], ref * plan.output.lsb)
    assert len(np.unique(ref)) > 5       # not a constant (the identifier latches at its range, documented)


def test_verify_against_refuses_annfw_mlp1(tmp_path, capsys):
    path = MODELS / "eps_identifier_5-5-1.json"
    d = tmp_path / "o"
    assert main(["generate", str(path), "-o", str(d)]) == 0
    capsys.readouterr()
    assert main(["verify", str(path), "--source", str(d), "--vectors", "200", "--against", str(ONNX),
                 "--data", str(ONNX_CAL)]) == 2
    assert "annfw-mlp/1" in capsys.readouterr().err


NARX = FIX / "sklearn" / "skl_narx_lags.skops"
NARX_ONNX = FIX / "onnx" / "onnx_skl_narx_lags.onnx"
NARX_CAL = FIX / "sklearn" / "skl_narx_lags.calibration.csv"
NARX_OPTS = ["--lags", "u:0,u:1,y:1,y:2", "--output-names", "y", "--sample-time", "0.01", "--calibration", str(NARX_CAL)]


@pytest.fixture(scope="module")
def narx_dir(tmp_path_factory):
    pytest.importorskip("skops")
    d = tmp_path_factory.mktemp("narx") / "out"
    assert main(["generate", str(NARX), *NARX_OPTS, "-o", str(d)]) == 0
    return d


def _perturbed_skops(src: Path, dst: Path) -> None:
    import skops.io as sio
    est = sio.load(src, trusted=sio.get_untrusted_types(file=src))
    w = est.steps[-1][1].coefs_[0]
    idx = np.unravel_index(np.argmax(np.abs(w)), w.shape)
    w[idx] += np.sign(w[idx]) * 0.02 * np.abs(w).max()
    sio.dump(est, dst)


def test_import_lags_maps_a_static_network_onto_lagged_inputs(tmp_path):
    pytest.importorskip("skops")
    from annfw.codegen.importers import evaluate, import_file, read_csv
    from annfw.codegen.run_data import framework_outputs, lagged_rows
    doc = import_file(NARX, calibration=NARX_CAL, lags="u:0,u:1,y:1,y:2", output_names="y", sample_time_s=0.01)
    assert [(i["signal"], i["lag"]) for i in doc["inputs"]] == [("u", 0), ("u", 1), ("y", 1), ("y", 2)]
    assert doc["outputs"] == ["y"] and doc["sample_time_s"] == 0.01 and list(doc["signals"]) == ["u", "y"]
    cal = read_csv(NARX_CAL)
    y_fw = framework_outputs(NARX, doc, lagged_rows(doc, cal))[0]
    y = evaluate(doc, cal, feedback="measured")      # per-column StandardScaler folded into the first layer
    assert np.abs(y - y_fw).max() < 1e-12 * (y_fw.max() - y_fw.min())
    for bad, msg in [(dict(lags="u:0,u:1,y:1"), "one SIGNAL:LAG per network input"),
                     (dict(lags="u:0,u:1,y:0,y:2", output_names="y"), "lags >= 1"),
                     (dict(lags="u:0,u:1,y:1,y:2", input_names="a,b,c,d"), "--input-names"),
                     (dict(lags="u:0,u-1"), "SIGNAL:LAG")]:
        with pytest.raises(Exception, match=msg):
            import_file(NARX, calibration=NARX_CAL, sample_time_s=0.01, **bad)


@pytest.mark.parametrize("src", [NARX, NARX_ONNX], ids=["skops", "onnx"])
def test_verify_against_narx_teacher_forced(src, narx_dir, tmp_path, capsys):
    """A static network imported with --lags: the framework on the CSV's lagged features, the C teacher-forced.
    With y in the CSV the fed-back values are the measured ones (one step ahead); without it, the
    framework's own previous outputs (closed loop).  A perturbed SRC fails (exit 1)."""
    if src.suffix == ".onnx" and importlib.util.find_spec("onnxruntime") is None:
        pytest.skip("onnxruntime not installed")
    args = ["verify", str(NARX), *NARX_OPTS, "--source", str(narx_dir), "--vectors", "500", "--json"]
    u_only = tmp_path / "u.csv"
    u_only.write_text("".join(line.split(",")[0] + "\n" for line in NARX_CAL.read_text().splitlines()))
    for data, mode in [(NARX_CAL, "measured"), (u_only, "framework")]:
        assert main(args + ["--against", str(src), "--data", str(data)]) == 0
        a = _last_json(capsys)["against"]
        assert a["passed"] and a["mismatches"] == 0 and a["teacher_forcing"] == {"outputs": ["y"], "from": mode}
        r = a["outputs"]["y"]
        print(f"{src.name} ({mode}): max |C - framework| {r['share_of_span']:.3g} of span, "
              f"bound {r['bound_share_of_span']:.3g}")
        assert r["max_abs_error"] < 0.5 * r["bound"] and r["share_of_span"] < 5e-4 and r["same_network"]
    bad = tmp_path / "perturbed.skops"
    _perturbed_skops(NARX, bad)
    assert main(args + ["--against", str(bad), "--data", str(NARX_CAL)]) == 1
    a = _last_json(capsys)["against"]
    assert not a["passed"] and not a["outputs"]["y"]["same_network"]


def test_run_narx_free_run(narx_dir, tmp_path, capsys):
    out = tmp_path / "y.csv"
    assert main(["run", str(NARX), *NARX_OPTS, "--source", str(narx_dir), "--data", str(NARX_CAL),
                 "-o", str(out), "--json"]) == 0
    s = _last_json(capsys)
    assert s["dynamic"] and s["mismatches_vs_reference"] == 0 and s["rows"] == 160


def test_bench_takes_src(tmp_path, capsys):
    """annfw bench SRC --source DIR: the import options, then the unicorn count of an annfw-mlp/2 block."""
    from annfw.codegen.targets import icount, qemu_m4
    if not qemu_m4.toolchain_available():
        pytest.skip("needs arm-none-eabi-gcc (Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    if not icount.unicorn_available():
        pytest.skip("needs the unicorn package")
    d = tmp_path / "gen"
    assert main(["generate", str(ONNX), "--calibration", str(ONNX_CAL), "-o", str(d)]) == 0
    capsys.readouterr()
    assert main(["bench", str(ONNX), "--calibration", str(ONNX_CAL), "--source", str(d), "--calls", "200",
                 "--json"]) == 0
    doc = _last_json(capsys)
    (name, b), = doc["blocks"].items()
    assert name == "onnx_torch_sequential" and b["calls"] == 200 and b["mismatches"] == 0
    assert 0 < b["instructions_mean"] <= b["instructions_max"] and b["flash_bytes"] > 0
