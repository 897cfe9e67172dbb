"""``annfw inspect MODEL [--json]`` and ``annfw generate ... --report``: the per-layer table (codegen/inspect.py)."""

from __future__ import annotations

import json

import pytest

from annfw.codegen.bound import error_bounds
from annfw.codegen.inspect import layer_rows, report
from annfw.codegen.plan import plan_model
from annfw.models.model_file import load_model
from tests.conftest import ROOT, annfw

CTRL = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"
IDENT = ROOT / "models" / "eps_identifier_5-5-1.json"


@pytest.mark.parametrize("path", [CTRL, IDENT])
def test_rows_cover_every_layer_and_shares_add_up(path):
    plan = plan_model(load_model(path))
    rep = report(plan)
    rows = rep["layers"]
    assert len(rows) == len(plan.layers)
    for r, lp in zip(rows, plan.layers):
        assert r["macs"] == len(lp.neurons) * len(lp.neurons[0].weights)
        assert r["weight_bytes"] > 0 and r["code_bytes_est"] > 0
        assert r["accumulator"] in ("int32", "int64") or r["accumulator"].startswith("int32/int64")
        assert r["accumulator_why"] and all(w.startswith(("int32", "int64")) for w in r["accumulator_why"])
    for k, f in enumerate(plan.outputs):
        total = sum(r["bound_share_lsb"][f.name] for r in rows) + rep["interaction_lsb"][f.name]
        assert total == pytest.approx(error_bounds(plan)[k], rel=1e-3, abs=1e-3)
    assert rep["macs"] == sum(r["macs"] for r in rows)


def test_controller_figures():
    rows = layer_rows(plan_model(load_model(CTRL)))
    assert rows[0]["pre_format"] == ["Q16"] and rows[0]["out_format"] == ["Q15"]
    assert rows[1]["out_format"] == ["Q11 (u)"]
    assert rows[0]["bound_share"]["u"] > 0.8       # the hidden tanh layer carries most of the bound
    assert rows[0]["weight_bytes"] == 200           # 10 rows of {bias, 3 weight pairs, shift}


def test_inspect_cli_text_json_and_generate_report(tmp_path):
    r = annfw("inspect", CTRL)
    assert r.returncode == 0, r.stderr
    assert "share u" in r.stdout and "proven |C - float64| of u: 24.65 LSB" in r.stdout
    doc = json.loads(annfw("inspect", CTRL, "--json").stdout)
    assert doc["model"] == "eps_controller_refmodel" and len(doc["layers"]) == 2
    r2 = annfw("inspect", CTRL, "--json", "--max-error", "u=0.0024")
    d2 = json.loads(r2.stdout)
    assert d2["widened_layers"] == [0] and d2["layers"][0]["widened"]
    assert d2["bound"]["u"] <= 0.0024 < doc["bound"]["u"]
    g = annfw("generate", CTRL, "-o", tmp_path / "o", "--report")
    assert g.returncode == 0, g.stderr
    # the same table as inspect's
    assert r.stdout.strip() in g.stdout
    assert annfw("inspect", tmp_path / "missing.json").returncode == 2
