"""``annfw sim eps --float`` with a controller model: the float64 network, checked like the firmware would be."""

from __future__ import annotations

import json

import pytest

from annfw.cli import main
from tests.conftest import ROOT

REFMODEL = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"


def test_float_ann_equals_the_report(capsys):
    assert main(["sim", "eps", "--float", "--controller", str(REFMODEL), "--scenario", "step:+10", "--json"]) == 0
    got = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    stated = json.loads((ROOT / "docs" / "training" / "controller_figures.json").read_text())
    want = stated["ANN refmodel"]["nominal"]["scenarios"]["step:+10"]
    for k in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_pct"):
        assert got[k] == pytest.approx(want[k], rel=1e-6, abs=1e-9), k


def test_identifier_is_not_a_controller(capsys):
    rc = main(["sim", "eps", "--float", "--controller", str(ROOT / "models" / "eps_identifier_5-5-1.json"),
               "--scenario", "step:+10"])
    assert rc == 2
    assert "not a controller" in capsys.readouterr().err
