"""The model loader's error cases: each names the file, the field and what was expected; exit 2, nothing written."""

from __future__ import annotations

import copy
import json

import pytest

from annfw.errors import InputError
from annfw.models.model_file import load_model, model_to_json, parse_model
from tests.conftest import SHIPPED_IDENTIFIER, annfw

BASE = json.loads(SHIPPED_IDENTIFIER.read_text())


def mutate(fn):
    doc = copy.deepcopy(BASE)
    fn(doc)
    return doc


CASES = {
    "missing field": (lambda d: d.pop("layers"), "layers", "missing"),
    "unknown top field": (lambda d: d.update(extra=1), "extra", "unknown field"),
    "unknown signal field": (lambda d: d["signals"]["r"].update(scale=2), "signals.r.scale", "unknown field"),
    "unknown layer field": (lambda d: d["layers"][0].update(dropout=0.1), "layers[0].dropout", "unknown field"),
    "shapes do not chain": (lambda d: d["layers"][1]["weights"][0].pop(), "layers[1].weights[0]", "expected 5 numbers"),
    "first layer width": (lambda d: d["layers"][0]["weights"][2].append(0.1), "layers[0].weights[2]", "expected 5 numbers"),
    "bias length": (lambda d: d["layers"][0].update(bias=[0.0, 1.0]), "layers[0].bias", "5 numbers"),
    "output layer not 1": (lambda d: d["layers"][1]["weights"].append([0.0] * 5), "layers[1].weights", "expected 1 row"),
    "non-finite number": (lambda d: d["layers"][0]["weights"][0].__setitem__(1, float("nan")), None, "finite"),
    "string as number": (lambda d: d["layers"][0]["weights"][0].__setitem__(1, "0.5"), "layers[0].weights[0][1]", "expected a number"),
    "unknown activation": (lambda d: d["layers"][0].update(activation="relu"), "layers[0].activation", "expected one of tanh, linear"),
    "negative lag": (lambda d: d["inputs"][1].update(lag=-1), "inputs[1].lag", "lag >= 0"),
    "output at lag 0": (lambda d: d["inputs"][3].update(lag=0), "inputs[3].lag", "cannot be its own input at lag 0"),
    "undeclared signal": (lambda d: d["inputs"][0].update(signal="q"), "inputs[0].signal", "expected a declared signal"),
    "output undeclared": (lambda d: d.update(output="z"), "output", "declared signal"),
    "min >= max": (lambda d: d["signals"]["r"].update(min=46.0), "signals.r", "min < max"),
    "name not a C identifier": (lambda d: d.update(name="eps-identifier"), "name", "C identifier"),
    "C keyword name": (lambda d: d.update(name="int"), "name", "C identifier"),
    "signal not a C identifier": (lambda d: d["signals"].update({"1x": {"min": 0, "max": 1}}), "signals.1x", "C identifier"),
    "wrong format": (lambda d: d.update(format="annfw-mlp/9"), "format", "annfw-mlp/1"),
    "lag not integer": (lambda d: d["inputs"][1].update(lag=1.5), "inputs[1].lag", "integer"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_loader_rejects(case, tmp_path):
    fn, field, text = CASES[case]
    doc = mutate(fn)
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(doc, allow_nan=True))
    with pytest.raises(InputError) as ei:
        load_model(p)
    msg = str(ei.value)
    assert str(p) in msg
    if field:
        assert ei.value.field == field, msg
    assert text in msg


def test_invalid_json_and_missing_file(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text("{ not json")
    with pytest.raises(InputError, match="valid JSON"):
        load_model(p)
    with pytest.raises(InputError, match="cannot read"):
        load_model(tmp_path / "nope.json")


def test_cli_exit_2_and_nothing_written(tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps(mutate(lambda d: d["layers"][0].update(activation="relu"))))
    out = tmp_path / "out"
    res = annfw("generate", p, "-o", out)
    assert res.returncode == 2
    assert "layers[0].activation" in res.stderr and str(p) in res.stderr
    assert not out.exists()
    res = annfw("verify", p, "--source", tmp_path)
    assert res.returncode == 2


def test_roundtrip_and_optional_fields():
    m = load_model(SHIPPED_IDENTIFIER)
    doc = model_to_json(m)
    m2 = parse_model(doc)
    assert m2.layers == m.layers and m2.signals == m.signals and m2.inputs == m.inputs
    assert "latch" in m.description  # the shipped file says what its weights are
    assert m.step_signals == ["r"] and m.history == {"r": 2, "y": 2}


def test_shipped_weights_are_the_papers():
    """Eq. (21)-(23) of 001: rows printed there are inputs, columns the hidden neurons."""
    m = load_model(SHIPPED_IDENTIFIER)
    w = m.layers[0].weights
    assert w[0] == (-0.3765, 0.1864, -0.0581, 0.5453, 0.5756)   # neuron 1: W11 of r(z), r(z-1), r(z-2), y(z-1), y(z-2)
    assert w[3][3] == 0.7813 and w[4][4] == 0.2997
    assert m.layers[1].weights[0] == (0.7149, 0.7032, -0.7104, 0.1242, -0.4050)
    assert m.layers[0].bias is None and m.layers[1].bias is None
