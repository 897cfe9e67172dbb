"""The imported models in the fixed-point C's arithmetic: annfw.codegen.reference.mlp, which annfw verify
proves bit-exact against the generated C, on each fixture's calibration rows.  A classifier's
predict_proba comes back through softmax or logistic of the C's outputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from annfw.codegen.importers import import_file, read_csv

from .conftest import FIXTURES, cases, expected_of, share_of_span

model_file = pytest.importorskip("annfw.models.model_file")
if getattr(model_file, "FORMAT2", None) != "annfw-mlp/2":
    pytest.skip("the loader does not read annfw-mlp/2 yet", allow_module_level=True)
from annfw.codegen.plan import plan_model  # noqa: E402
from annfw.codegen.reference.mlp import MlpReference  # noqa: E402

STATIC = [c for c in cases() if (not c["framework"] == "matlab" or "narx" not in c["id"])
          and not c.get("options", {}).get("lags")]     # a NARX runs as a time series (test_run_against.py)


def c_outputs(doc: dict, data: dict) -> np.ndarray:
    """The C's outputs (physical units) on the rows, one step from the initial state each (static nets)."""
    model = model_file.parse_model(json.loads(json.dumps(doc)), doc["name"])
    plan = plan_model(model)
    ref = MlpReference(plan)
    n = len(next(iter(data.values())))
    q = {}
    for s in plan.in_signals:
        q[s.name] = np.clip(np.round(np.asarray(data[s.name]) / s.lsb), -32768, 32767).astype(np.int64)
    y = ref.step(ref.init_state(n), q)
    y = y[0] if isinstance(y, tuple) else y
    lsb = np.array([o.lsb for o in plan.outputs])
    return np.asarray(y).reshape(n, -1) * lsb[None, :]


@pytest.mark.parametrize("case", STATIC, ids=[c["id"] for c in STATIC])
def test_the_c_matches_the_framework(case):
    cal = read_csv(FIXTURES / case["calibration"])
    doc = import_file(FIXTURES / case["model"], calibration=FIXTURES / case["calibration"])
    y = c_outputs(doc, cal)
    exp = expected_of(case)
    if case["kind"] == "softmax":
        z = np.exp(y - y.max(axis=1, keepdims=True))
        y = z / z.sum(axis=1, keepdims=True)
    elif case["kind"] == "logistic":
        p = 1 / (1 + np.exp(-y))
        y = np.concatenate([1 - p, p], axis=1)
    share = share_of_span(y, exp)
    print(f"{case['id']}: the C's outputs {'(predict_proba) ' if case['kind'] != 'regressor' else ''}"
          f"within {share:.3g} of the span")
    assert share <= 2e-3
