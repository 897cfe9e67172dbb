"""The importers' documents load through the model loader (annfw.models), where it reads annfw-mlp/2,
and its float64 network agrees with the importers' evaluator."""

from __future__ import annotations

import json

import numpy as np
import pytest

from annfw.codegen.importers import evaluate, import_file, read_csv, write_document

from .conftest import FIXTURES, cases

model_file = pytest.importorskip("annfw.models.model_file")
if getattr(model_file, "FORMAT2", None) != "annfw-mlp/2":
    pytest.skip("the loader does not read annfw-mlp/2 yet", allow_module_level=True)
from annfw.models import model_v2  # noqa: E402

CASES = cases()


@pytest.mark.parametrize("case", CASES, ids=[c["id"] for c in CASES])
def test_loader_reads_the_document(case, tmp_path):
    cal = FIXTURES / case["calibration"]
    doc = import_file(FIXTURES / case["model"], calibration=cal, **case.get("options", {}))
    path = write_document(doc, tmp_path / f"{doc['name']}.json")
    model = model_file.load_model(path)
    assert model.version == 2 and list(model.outputs) == doc["outputs"]
    data = read_csv(cal)
    n = len(next(iter(data.values())))
    # the network's inputs row by row (a lagged input reads row k - lag; the measured outputs where fed back)
    rows = []
    for i in doc["inputs"]:
        col = data[i["signal"]]
        rows.append(np.concatenate([np.full(i["lag"], np.nan), col[:n - i["lag"]]]))
    X = np.stack(rows, axis=1)
    start = max(i["lag"] for i in doc["inputs"])
    y_loader = model_v2.forward(model, X[start:])
    y_ours = evaluate(doc, data, saturate=False, feedback="measured")[start:]
    np.testing.assert_allclose(y_loader, y_ours, rtol=0, atol=1e-12 * max(1.0, np.abs(y_ours).max()))
    assert json.loads(path.read_text()) == doc
