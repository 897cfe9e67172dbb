"""annfw import: the command line over the committed fixtures; exit 2 and nothing written on bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from annfw.cli import main
from annfw.codegen.importers import evaluate, read_csv

from .conftest import FIXTURES, cases, expected_of, share_of_span
from ...conftest import annfw

ONNX = FIXTURES / "onnx" / "onnx_torch_sequential.onnx"
ONNX_CAL = FIXTURES / "onnx" / "onnx_torch_sequential.calibration.csv"


def test_import_writes_the_model(tmp_path, capsys):
    out = tmp_path / "m.json"
    rc = main(["import", str(ONNX), "-o", str(out), "--calibration", str(ONNX_CAL), "--name", "torch_net",
               "--range", "x2=-60:60", "--input-names", "x0,x1,x2", "--output-names", "speed,torque"])
    assert rc == 0
    doc = json.loads(out.read_text())
    assert doc["name"] == "torch_net" and doc["outputs"] == ["speed", "torque"]
    assert (doc["signals"]["x2"]["min"], doc["signals"]["x2"]["max"]) == (-60.0, 60.0)
    assert doc["metadata"]["ranges"]["x2"] == "--range" and doc["metadata"]["ranges"]["x0"] == "calibration"
    said = capsys.readouterr().out
    assert "torch_net" in said and "3-10-8-6-2" in said
    case = next(c for c in cases() if c["id"] == "onnx_torch_sequential")
    assert share_of_span(evaluate(doc, read_csv(ONNX_CAL), dtype="float32"), expected_of(case)) <= 1e-6


def test_classifier_head_note_and_narx_sample_time(tmp_path, capsys):
    clf = FIXTURES / "onnx" / "onnx_skl_clf_softmax.onnx"
    assert main(["import", str(clf), "-o", str(tmp_path / "c.json"), "--calibration",
                 str(FIXTURES / "onnx" / "onnx_skl_clf_softmax.calibration.csv")]) == 0
    err = capsys.readouterr().err
    assert "note: stripped the classifier head: Softmax" in err and "ZipMap" in err
    src = json.loads((FIXTURES / "matlab" / "matlab_narx_closed.json").read_text())
    del src["sample_time_s"]
    p = tmp_path / "narx.json"
    p.write_text(json.dumps(src))
    assert main(["import", str(p), "-o", str(tmp_path / "n.json")]) == 2
    assert "--sample-time" in capsys.readouterr().err
    assert not (tmp_path / "n.json").exists()
    assert main(["import", str(p), "-o", str(tmp_path / "n.json"), "--sample-time", "0.0025"]) == 0
    assert json.loads((tmp_path / "n.json").read_text())["sample_time_s"] == 0.0025


@pytest.mark.parametrize("args,msg", [
    (["--range", "x0=1"], "SIGNAL=LO:HI"),
    (["--range", "q=0:1"], "no signal q"),
    (["--input-names", "a,b"], "expected 3 names"),
    (["--output-names", "a,int"], "C identifier"),
    (["--name", "2bad"], "C identifier"),
    ([], "no range for input(s) x0, x1, x2"),
])
def test_bad_input_exits_2_and_keeps_the_old_file(tmp_path, capsys, args, msg):
    out = tmp_path / "m.json"
    out.write_text("old")
    base = ["import", str(ONNX), "-o", str(out)]
    if args:
        base += ["--calibration", str(ONNX_CAL)]
    assert main(base + args) == 2
    assert msg in capsys.readouterr().err
    assert out.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json"]


def test_unsupported_file_and_node(tmp_path, capsys):
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper, numpy_helper
    g = helper.make_graph([helper.make_node("MatMul", ["x", "W"], ["m"]), helper.make_node("Softplus", ["m"], ["y"],
                                                                                            name="sp")],
                          "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 2])],
                          [numpy_helper.from_array(np.eye(2, dtype=np.float32), "W")])
    p = tmp_path / "sp.onnx"
    onnx.save(helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]), p)
    assert main(["import", str(p), "-o", str(tmp_path / "o.json"), "--range", "x0=0:1", "--range", "x1=0:1"]) == 2
    err = capsys.readouterr().err
    assert "node sp (Softplus)" in err and "supported:" in err
    (tmp_path / "m.txt").write_text("x")
    assert main(["import", str(tmp_path / "m.txt"), "-o", str(tmp_path / "o.json")]) == 2
    assert main(["import", str(tmp_path / "none.onnx"), "-o", str(tmp_path / "o.json")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert main(["import", str(ONNX), "-o", str(tmp_path / "nodir" / "o.json")]) == 2
    assert not list(tmp_path.glob("o.json"))


def test_import_then_generate_and_verify(tmp_path):
    """From a Keras file to the C, bit-exact against the reference (the end-to-end path of docs/importing.md)."""
    if not shutil.which("gcc"):
        pytest.skip("no gcc")
    m = tmp_path / "k.json"
    r = annfw("import", FIXTURES / "keras" / "keras_seq_relu_tanh.keras", "-o", m, "--calibration",
              FIXTURES / "keras" / "keras_seq_relu_tanh_keras.calibration.csv", "--name", "keras_net")
    assert r.returncode == 0, r.stderr
    r = annfw("generate", m, "-o", tmp_path / "c")
    assert r.returncode == 0, r.stderr
    r = annfw("verify", m, "--source", tmp_path / "c", "--vectors", "5000")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "bit-exact" in r.stdout
