"""Every committed fixture, made by its framework: the imported document evaluated in the source's
precision matches the framework's own inference on the calibration rows (1e-9 of the output span
for float64 sources, 1e-6 for float32 ones).  These always run: they need no framework."""

from __future__ import annotations

import pytest

from annfw.codegen.importers import FORMAT, import_file, read_csv

from .conftest import FIXTURES, TOL, cases, expected_of, framework_outputs, share_of_span

CASES = cases()


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
def test_fixture_matches_the_framework(case):
    cal = FIXTURES / case["calibration"]
    doc = import_file(FIXTURES / case["model"], calibration=cal, **case.get("options", {}))
    assert doc["format"] == FORMAT
    assert doc["metadata"]["source_dtype"] == case["dtype"]
    exp = expected_of(case)
    got = framework_outputs(doc, read_csv(cal), case["kind"], case["dtype"], **case.get("evaluate", {}))
    share = share_of_span(got, exp)
    print(f"{case['id']}: max share of span {share:.3g}")
    assert share <= TOL[case["dtype"]], f"{case['id']}: {share:.3g} of the span"
    # the layers the framework trained, one per hidden layer and the output
    assert len(doc["layers"]) == len(case["hidden"]) + 1
    assert [len(l["weights"]) for l in doc["layers"][:-1]] == case["hidden"]
    if case["kind"] != "regressor":
        assert doc["metadata"]["classifier_output"] == case["kind"]
        assert doc["layers"][-1]["activation"] == "linear"


def test_every_framework_has_fixtures():
    frameworks = {c["framework"] for c in CASES}
    assert {"sklearn", "onnx", "keras", "matlab"} <= frameworks
    # multi-output networks with relu, sigmoid and tanh and one to three hidden layers
    for fw in frameworks:
        mine = [c for c in CASES if c["framework"] == fw]
        acts = " ".join(" ".join(c["activations"]) for c in mine)
        depths = {len(c["hidden"]) for c in mine}
        assert any(len(expected_of(c)[0]) > 1 for c in mine), fw
        for a in (("relu", "poslin"), ("sigmoid", "logsig"), ("tanh", "tansig")):
            assert any(x in acts for x in a), (fw, a)
        assert max(depths) >= 2, fw
