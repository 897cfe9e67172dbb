"""The annfw-mlp/2 document, its ranges and names, and the float reference evaluator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from annfw.codegen.importers import (Dense, Network, Scaling, build_document, document_text, evaluate, read_csv,
                                     write_document)
from annfw.codegen.importers.document import compose_activations
from annfw.errors import InputError

RNG = np.random.default_rng(3)


def net(n_in=2, n_out=2, acts=("tanh", "linear"), scaling=None, inputs=None, hidden=4):
    sizes = [len(inputs) if inputs else n_in, hidden, n_out]
    layers = [Dense(RNG.normal(size=(sizes[i + 1], sizes[i])), RNG.normal(size=sizes[i + 1]), acts[i]) for i in range(2)]
    return Network("test", "t.json", layers, n_in, n_out, inputs=inputs, scaling=scaling or {})


def test_document_shape_and_key_order():
    X = RNG.uniform(-1, 3, size=(50, 2))
    doc = build_document(net(), calibration=X, name="demo")
    assert list(doc) == ["format", "name", "metadata", "signals", "inputs", "outputs", "layers", "clamp_outputs"]
    assert doc["format"] == "annfw-mlp/2" and doc["clamp_outputs"] is False and "sample_time_s" not in doc
    assert list(doc["signals"]) == ["x0", "x1", "y0", "y1"]
    s = doc["signals"]["x0"]
    assert set(s) == {"min", "max", "unit", "scaling"} and s["scaling"] == {"kind": "none"}
    lo, hi = X[:, 0].min(), X[:, 0].max()
    assert s["min"] == pytest.approx(lo - 0.05 * (hi - lo)) and s["max"] == pytest.approx(hi + 0.05 * (hi - lo))
    assert doc["inputs"] == [{"signal": "x0", "lag": 0}, {"signal": "x1", "lag": 0}]
    assert set(doc["layers"][0]) == {"activation", "weights", "bias"}
    y = evaluate(doc, X)
    for j in range(2):   # output ranges: the network's outputs on the calibration rows, widened by 5 %
        lo, hi = y[:, j].min(), y[:, j].max()
        assert doc["signals"][f"y{j}"]["min"] == pytest.approx(lo - 0.05 * (hi - lo))
    assert json.loads(document_text(doc)) == doc


def test_reference_by_hand():
    sc = {"x0": Scaling("minmax", 0.0, 10.0, -1.0, 1.0), "x1": Scaling("std", mean=2.0, std=4.0),
          "y0": Scaling("minmax", -5.0, 5.0, 0.0, 1.0)}
    layers = [Dense([[1.0, 2.0], [0.5, -1.0]], [0.1, -0.2], {"type": "leaky_relu", "alpha": 0.1}),
              Dense([[1.0, -1.0]], None, "sigmoid")]
    n = Network("test", "t", layers, 2, 1, scaling=sc)
    doc = build_document(n, ranges={"x0": (0, 10), "x1": (-10, 10)})
    x = np.array([[7.5, -3.0]])
    xn = np.array([0.5, -1.25])
    h = np.array([1.0 * 0.5 + 2.0 * -1.25 + 0.1, 0.5 * 0.5 + 1.25 - 0.2])
    h = np.where(h >= 0, h, 0.1 * h)
    yn = 1 / (1 + np.exp(-(h[0] - h[1])))
    assert evaluate(doc, x)[0, 0] == pytest.approx(-5 + yn * 10, rel=1e-15)
    assert doc["signals"]["y0"]["min"] == -5.0 and doc["metadata"]["ranges"]["y0"] == "model scaling"
    del xn


def test_minmax_keeps_its_map_on_another_range():
    """mapminmax fitted on [0, 10] -> [-1, 1]; declared on [-1, 12] the same map has other a, b."""
    sc = Scaling("minmax", 0.0, 10.0, -1.0, 1.0)
    j = sc.to_json(-1.0, 12.0)
    assert j["a"] == pytest.approx(-1.2) and j["b"] == pytest.approx(1.4)
    n = Network("test", "t", [Dense([[2.0]], [0.0], "linear")], 1, 1, scaling={"x0": sc})
    d1 = build_document(n, ranges={"x0": (0, 10), "y0": (-5, 5)})
    d2 = build_document(n, ranges={"x0": (-1, 12), "y0": (-5, 5)})
    x = np.linspace(0, 10, 11)[:, None]
    np.testing.assert_allclose(evaluate(d1, x), evaluate(d2, x), rtol=0, atol=1e-14)


def test_lagged_inputs_and_feedback():
    """NARX: x0 at lags 1, 2 and y0 at lags 1, 2; free run and one step ahead."""
    inputs = [("x0", 1), ("x0", 2), ("y0", 1), ("y0", 2)]
    n = net(n_in=1, n_out=1, inputs=inputs)
    u = RNG.uniform(-1, 1, 40)
    with pytest.raises(InputError, match="sample_time_s"):
        build_document(n, ranges={"x0": (-1, 1), "y0": (-3, 3)})
    doc = build_document(n, ranges={"x0": (-1, 1), "y0": (-3, 3)}, sample_time_s=0.01)
    assert doc["sample_time_s"] == 0.01
    free = evaluate(doc, {"x0": u}, saturate=False)
    # by hand: free run from zero state
    W1, b1 = np.array(doc["layers"][0]["weights"]), np.array(doc["layers"][0]["bias"])
    W2, b2 = np.array(doc["layers"][1]["weights"]), np.array(doc["layers"][1]["bias"])
    y = np.zeros(40)
    for k in range(40):
        v = [u[k - 1] if k >= 1 else 0, u[k - 2] if k >= 2 else 0, y[k - 1] if k >= 1 else 0, y[k - 2] if k >= 2 else 0]
        y[k] = (W2 @ np.tanh(W1 @ v + b1) + b2)[0]
    np.testing.assert_allclose(free[:, 0], y, rtol=0, atol=1e-12)
    meas = RNG.uniform(-1, 1, 40)
    osa = evaluate(doc, {"x0": u, "y0": meas}, saturate=False)
    v = np.array([u[9], u[8], meas[9], meas[8]])
    assert osa[10, 0] == pytest.approx((W2 @ np.tanh(W1 @ v + b1) + b2)[0], abs=1e-12)
    # calibration of a fed-back output needs its measured column
    with pytest.raises(InputError, match="missing column"):
        build_document(n, calibration={"x0": u}, sample_time_s=0.01)
    doc2 = build_document(n, calibration={"x0": u, "y0": meas}, sample_time_s=0.01)
    assert doc2["signals"]["y0"]["min"] <= meas.min()


def test_names_errors_and_csv(tmp_path):
    X = RNG.uniform(size=(20, 2))
    p = tmp_path / "cal.csv"
    p.write_text("time,speed,angle,comment\n" + "\n".join(f"{i},{a},{b},x" for i, (a, b) in enumerate(X)) + "\n")
    doc = build_document(net(), calibration=p, input_names="speed,angle", output_names=["u", "v"])
    assert list(doc["signals"]) == ["speed", "angle", "u", "v"]
    assert doc["signals"]["speed"]["min"] < X[:, 0].min()
    with pytest.raises(InputError, match="expected 2 names"):
        build_document(net(), calibration=p, input_names="a")
    with pytest.raises(InputError, match="C identifier"):
        build_document(net(), calibration=p, input_names="speed,int")
    with pytest.raises(InputError, match="missing column"):
        build_document(net(), calibration=p)
    with pytest.raises(InputError, match="must differ"):
        build_document(net(), calibration=p, input_names="speed,angle", output_names="speed,w")
    with pytest.raises(InputError, match="no signal zz"):
        build_document(net(), calibration=X, ranges=["zz=0:1"])
    with pytest.raises(InputError, match="SIGNAL=LO:HI"):
        build_document(net(), calibration=X, ranges=["x0=1"])
    with pytest.raises(InputError, match="LO < HI"):
        build_document(net(), calibration=X, ranges=["x0=1:0"])
    bad = tmp_path / "bad.csv"
    bad.write_text("x0,x1\n1,2\n3\n")
    with pytest.raises(InputError, match="line 3"):
        build_document(net(), calibration=bad)
    assert read_csv(p)["speed"].shape == (20,)


def test_write_is_atomic(tmp_path):
    doc = build_document(net(), calibration=RNG.uniform(size=(10, 2)))
    out = write_document(doc, tmp_path / "m.json")
    assert json.loads(out.read_text()) == doc
    assert [f.name for f in tmp_path.iterdir()] == ["m.json"]
    before = out.read_text()
    doc["layers"][0]["weights"][0][0] = float("nan")
    with pytest.raises(ValueError):
        write_document(doc, tmp_path / "m.json")
    assert out.read_text() == before                       # nothing half-written
    assert sorted(f.name for f in tmp_path.iterdir()) == ["m.json"]


def test_compose_activations():
    assert compose_activations("relu", {"type": "clip", "min": 0.0, "max": 6.0}) == {"type": "clip", "min": 0.0, "max": 6.0}
    assert compose_activations("linear", "tanh") == "tanh"
    assert compose_activations("relu", "relu") == "relu"
    assert compose_activations("tanh", "relu") is None


def test_float32_evaluation_is_float32():
    doc = build_document(net(), calibration=RNG.uniform(size=(10, 2)))
    assert evaluate(doc, RNG.uniform(size=(5, 2)), dtype="float32").dtype == np.float32


def test_negative_gain_folds_into_the_weights():
    sc = {"x0": Scaling.affine(-2.0, 1.0), "y0": Scaling.affine(-0.5, 0.0)}
    n = Network("test", "t", [Dense([[1.5]], [0.2], "tanh"), Dense([[2.0]], [0.1], "linear")], 1, 1, scaling=sc)
    doc = build_document(n, ranges={"x0": (-1, 1), "y0": (-10, 10)})
    assert doc["signals"]["x0"]["scaling"]["std"] > 0 and doc["signals"]["y0"]["scaling"]["std"] > 0
    x = np.linspace(-1, 1, 9)[:, None]
    want = (2.0 * np.tanh(1.5 * (-2.0 * x + 1.0) + 0.2) + 0.1) / -0.5
    np.testing.assert_allclose(evaluate(doc, x), want, rtol=1e-14, atol=1e-14)
    n2 = Network("test", "t", [Dense([[1.0]], None, {"type": "leaky_relu", "alpha": 1.5})], 1, 1)
    with pytest.raises(InputError, match="slope from 0 to 1"):
        build_document(n2, ranges={"x0": (-1, 1), "y0": (-1, 1)})
