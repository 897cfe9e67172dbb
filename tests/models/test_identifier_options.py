"""``annfw train identifier --regressors`` parsing and the summary's repository-relative paths."""

import pytest

from annfw.models.cli_train import REPO, _rel
from annfw.models.training.identifier import REGRESSORS, parse_regressors

def test_parse_regressors():
    assert parse_regressors("r0,r1,r2,y1,y2") == REGRESSORS
    assert parse_regressors(" r1, r2,y1,y2,y3") == [("r", 1), ("r", 2), ("y", 1), ("y", 2), ("y", 3)]
    for bad in ("r0,y0", "r0,x1", "r0,r0", "r0,,y1"):
        with pytest.raises(ValueError):
            parse_regressors(bad)

def test_summary_paths_are_relative(tmp_path):
    assert _rel(REPO / "models" / "eps_identifier_sim.json") == "models/eps_identifier_sim.json"
    assert _rel(tmp_path / "x.json") == str(tmp_path / "x.json")
    summary = (REPO / "docs" / "training" / "identifier_summary.json").read_text()
    assert str(REPO) not in summary
