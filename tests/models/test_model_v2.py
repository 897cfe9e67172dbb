"""The annfw-mlp/2 loader: outputs, activations, scalings, optional sample time, output ranges
from calibration rows, clamp_outputs; every error names the file, the field and what was expected."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from annfw.errors import InputError
from annfw.models.model_file import DEFAULT_SCALING, Scaling, load_model, model_to_json, parse_model
from annfw.models.model_v2 import forward
from tests.conftest import SHIPPED_IDENTIFIER, annfw

RNG = np.random.default_rng(7)
CAL = RNG.uniform(-1.0, 1.0, (40, 3)).tolist()


def base() -> dict:
    rng = np.random.default_rng(1)
    return {
        "format": "annfw-mlp/2", "name": "m2",
        "signals": {"a": {"min": -1.0, "max": 1.0, "unit": "V"},
                    "b": {"min": -2.0, "max": 2.0, "scaling": {"kind": "std", "mean": 0.1, "std": 0.7}},
                    "y0": {"scaling": {"kind": "none"}},
                    "y1": {"min": -4000.0, "max": 7000.0, "scaling": {"kind": "minmax", "a": 0.0, "b": 1.0}}},
        "inputs": [{"signal": "a", "lag": 0}, {"signal": "b", "lag": 0}, {"signal": "a", "lag": 1}],
        "sample_time_s": 0.01,
        "outputs": ["y0", "y1"],
        "layers": [{"activation": {"type": "leaky_relu", "alpha": 0.1}, "weights": rng.standard_normal((4, 3)).tolist(),
                    "bias": [0.1, -0.2, 0.0, 0.3]},
                   {"activation": "sigmoid", "weights": rng.standard_normal((3, 4)).tolist()},
                   {"activation": {"type": "clip", "min": 0.0, "max": 1.0}, "weights": [[1.5, -1.2, 0.9], [0.8, -0.6, 0.5]],
                    "bias": [0.2, 0.3]}],
        "calibration": {"inputs": CAL},
    }


def mutate(fn):
    d = base()
    fn(d)
    return d


def test_parses_every_new_key():
    m = parse_model(base(), "m.json")
    assert m.version == 2 and m.format == "annfw-mlp/2" and m.output_signals == ("y0", "y1")
    assert [l.activation for l in m.layers] == ["leaky_relu", "sigmoid", "clip"]
    assert m.layers[0].alpha == 0.1 and m.layers[2].clip == (0.0, 1.0)
    assert m.signals["b"].scaling == Scaling("std", mean=0.1, std=0.7)
    assert m.signals["a"].scaling == DEFAULT_SCALING
    assert m.input_signals == ["a", "b"] and not m.is_static
    # y0 has no declared range: the float outputs on the calibration rows, widened 5 % of the span
    y = forward(m, np.array(CAL))
    lo, hi = y[:, 0].min(), y[:, 0].max()
    s = m.signals["y0"]
    assert not s.declared and s.min == pytest.approx(lo - 0.05 * (hi - lo)) and s.max == pytest.approx(hi + 0.05 * (hi - lo))
    assert m.signals["y1"].declared and (m.signals["y1"].min, m.signals["y1"].max) == (-4000.0, 7000.0)
    np.testing.assert_array_equal(m.calibration.float_outputs, y)


def test_scalings_are_the_frameworks():
    m = parse_model(base())
    a, b, y1 = m.signals["a"], m.signals["b"], m.signals["y1"]
    assert a.normalise(1.0) == 1.0 and a.normalise(-1.0) == -1.0        # eq. (20), a = -1, b = 1
    assert b.normalise(0.8) == pytest.approx((0.8 - 0.1) / 0.7)          # StandardScaler
    assert y1.normalise(-4000.0) == pytest.approx(0.0) and y1.normalise(7000.0) == pytest.approx(1.0)  # mapminmax 0..1
    assert y1.denormalise(0.25) == pytest.approx(-1250.0)
    # the default is bit for bit the /1 formula
    for lo, hi in [(-46.0, 46.0), (1000.0, 1000.5), (-3.0, -1.0), (-0.001, 0.002)]:
        from annfw.models.model_file import Signal
        s = Signal("s", lo, hi)
        assert s.norm_centre == (hi + lo) / 2.0 and s.norm_scale == (hi - lo) / 2.0


def test_static_model_needs_no_sample_time():
    d = base()
    d["inputs"] = d["inputs"][:2]
    d["layers"][0]["weights"] = [r[:2] for r in d["layers"][0]["weights"]]
    d["calibration"]["inputs"] = [r[:2] for r in CAL]
    del d["sample_time_s"]
    m = parse_model(d)
    assert m.is_static and m.sample_time_s is None


def test_roundtrip():
    m = parse_model(base())
    m2 = parse_model(json.loads(json.dumps(model_to_json(m))))
    assert m2 == m and m2.signals == m.signals


def test_calibration_outputs_checked_against_the_network():
    d = base()
    m = parse_model(d)
    d["calibration"]["outputs"] = (m.calibration.float_outputs * (1 + 1e-6)).tolist()   # float32-level noise: fine
    parse_model(d)
    d["calibration"]["outputs"][3][1] += 5.0
    with pytest.raises(InputError) as ei:
        parse_model(d, "m.json")
    assert ei.value.field == "calibration.outputs[3][1]" and "float output" in str(ei.value)


def test_declared_range_left_by_the_data():
    d = mutate(lambda d: d["signals"]["y1"].update(min=-0.01, max=0.01, scaling={"kind": "none"}))
    with pytest.raises(InputError) as ei:
        parse_model(d, "m.json")
    assert ei.value.field == "signals.y1" and "clamp_outputs" in str(ei.value)
    d["clamp_outputs"] = True
    m = parse_model(d)
    assert m.clamp_outputs and (m.signals["y1"].min, m.signals["y1"].max) == (-0.01, 0.01)


def test_held_out_rows_checked_too():
    d = mutate(lambda d: d["signals"]["y1"].update(scaling={"kind": "none"}))
    y1 = parse_model(d).calibration.float_outputs[:, 1]
    d["signals"]["y1"].update(min=float(y1.min()) - 1e-9, max=float(y1.max()) + 1e-9)
    parse_model(d)
    d["calibration"]["held_out"] = {"inputs": RNG.uniform(-2, 2, (30, 3)).tolist()}
    with pytest.raises(InputError, match="held-out"):
        parse_model(d)


def test_no_range_and_no_calibration():
    with pytest.raises(InputError) as ei:
        parse_model(mutate(lambda d: d.pop("calibration")), "m.json")
    assert ei.value.field == "signals.y0" and "calibration" in str(ei.value)


CASES = {
    "outputs missing": (lambda d: d.pop("outputs"), "outputs", "missing"),
    "output (/1 key)": (lambda d: d.update(output="y0"), "output", "unknown field"),
    "outputs undeclared": (lambda d: d.update(outputs=["y0", "zz"]), "outputs[1]", "declared signal"),
    "outputs duplicate": (lambda d: d.update(outputs=["y0", "y0"]), "outputs[1]", "duplicate"),
    "last layer rows": (lambda d: (d["layers"][2]["weights"].pop(), d["layers"][2]["bias"].pop()), "layers[2].weights", "expected 2 rows"),
    "activation unknown": (lambda d: d["layers"][0].update(activation="swish"), "layers[0].activation", "expected one of"),
    "leaky as string": (lambda d: d["layers"][0].update(activation="leaky_relu"), "layers[0].activation", "as an object"),
    "activation type": (lambda d: d["layers"][0].update(activation={"type": "elu"}), "layers[0].activation.type", "expected one of"),
    "alpha missing": (lambda d: d["layers"][0].update(activation={"type": "leaky_relu"}), "layers[0].activation.alpha", "missing"),
    "alpha range": (lambda d: d["layers"][0]["activation"].update(alpha=1.5), "layers[0].activation.alpha", "0 <= alpha <= 1"),
    "clip order": (lambda d: d["layers"][2]["activation"].update(min=7.0), "layers[2].activation", "min < max"),
    "clip extra key": (lambda d: d["layers"][2]["activation"].update(alpha=1), "layers[2].activation.alpha", "unknown field"),
    "relu with params": (lambda d: d["layers"][1].update(activation={"type": "relu", "alpha": 0}), "layers[1].activation.alpha", "unknown"),
    "scaling kind": (lambda d: d["signals"]["b"].update(scaling={"kind": "zscore"}), "signals.b.scaling.kind", "minmax, std, none"),
    "scaling std zero": (lambda d: d["signals"]["b"]["scaling"].update(std=0.0), "signals.b.scaling.std", "positive"),
    "scaling std key": (lambda d: d["signals"]["b"]["scaling"].pop("mean"), "signals.b.scaling.mean", "missing"),
    "minmax a >= b": (lambda d: d["signals"]["y1"]["scaling"].update(a=1.0), "signals.y1.scaling", "a < b"),
    "minmax without range": (lambda d: d["signals"]["y0"].update(scaling={"kind": "minmax"}), "signals.y0", "min and max"),
    "only min": (lambda d: d["signals"]["a"].pop("max"), "signals.a", "both min and max"),
    "input without range": (lambda d: d["signals"]["b"].pop("min") and d["signals"]["b"].pop("max"), "signals.b",
                            "saturation range"),
    "unused signal": (lambda d: d["signals"].update(c={"min": 0, "max": 1}), "signals.c", "neither an input"),
    "lag without sample time": (lambda d: d.pop("sample_time_s"), "sample_time_s", "lag above 0"),
    "output at lag 0": (lambda d: d["inputs"].append({"signal": "y0", "lag": 0}), "inputs[3].lag", "lag >= 1"),
    "clamp_outputs type": (lambda d: d.update(clamp_outputs="yes"), "clamp_outputs", "true or false"),
    "calibration row width": (lambda d: d["calibration"]["inputs"][2].pop(), "calibration.inputs[2]", "row of 3 numbers"),
    "calibration empty": (lambda d: d["calibration"].update(inputs=[]), "calibration.inputs", "non-empty"),
    "calibration key": (lambda d: d["calibration"].update(rows=[]), "calibration.rows", "unknown field"),
    "calibration outputs rows": (lambda d: d["calibration"].update(outputs=[[0.0, 0.0]]), "calibration.outputs", "40 rows"),
    "calibration value": (lambda d: d["calibration"]["inputs"][0].__setitem__(1, "x"), "calibration.inputs[0][1]", "finite"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_loader_rejects(case, tmp_path):
    fn, field, text = CASES[case]
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(mutate(fn)))
    with pytest.raises(InputError) as ei:
        load_model(p)
    msg = str(ei.value)
    assert str(p) in msg
    assert ei.value.field == field, msg
    assert text in msg, msg


def test_v1_unchanged_and_still_strict():
    m = load_model(SHIPPED_IDENTIFIER)
    assert m.version == 1 and m.output_signals == ("y",) and m.format == "annfw-mlp/1"
    d = json.loads(SHIPPED_IDENTIFIER.read_text())
    d2 = copy.deepcopy(d)
    d2["outputs"] = ["y"]
    with pytest.raises(InputError, match="unknown field"):
        parse_model(d2)
    d["layers"][0]["activation"] = "sigmoid"                 # /2 activations are not /1's
    with pytest.raises(InputError, match="expected one of tanh, linear"):
        parse_model(d)


def test_cli_names_file_and_field(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(mutate(lambda d: d["layers"][0]["activation"].update(alpha=-1))))
    res = annfw("generate", p, "-o", tmp_path / "out")
    assert res.returncode == 2 and str(p) in res.stderr and "layers[0].activation.alpha" in res.stderr
    assert not (tmp_path / "out").exists()
