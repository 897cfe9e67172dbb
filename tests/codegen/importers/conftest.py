"""Helpers of the importer tests: the fixture cases and the share-of-span comparison."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from annfw.codegen.importers import evaluate, read_csv

FIXTURES = Path(__file__).resolve().parents[2] / "fixtures" / "importers"
TOL = {"float64": 1e-9, "float32": 1e-6}


def cases() -> list[dict]:
    return json.loads((FIXTURES / "manifest.json").read_text())["cases"]


def framework_outputs(doc: dict, data, kind: str, dtype: str, **evaluate_options) -> np.ndarray:
    """The document's outputs as the framework reports them: regressors as they are, classifiers'
    logits through softmax or logistic (predict_proba)."""
    y = evaluate(doc, data, dtype=dtype, **evaluate_options)            # the head in the same precision as the framework's
    one = y.dtype.type(1)
    if kind == "softmax":
        z = np.exp(y - y.max(axis=1, keepdims=True))
        y = z / z.sum(axis=1, keepdims=True)
    elif kind == "logistic":
        p = one / (one + np.exp(-y))
        y = np.concatenate([one - p, p], axis=1) if y.shape[1] == 1 else p
    return y.astype(np.float64)


def share_of_span(got: np.ndarray, expected: np.ndarray) -> float:
    """max |got - expected| over the output's span, worst column."""
    got = np.asarray(got, dtype=np.float64).reshape(expected.shape)
    span = expected.max(axis=0) - expected.min(axis=0)
    span = np.where(span > 0, span, 1.0)
    return float((np.abs(got - expected).max(axis=0) / span).max())


def expected_of(case: dict) -> np.ndarray:
    cols = read_csv(FIXTURES / case["expected"])
    return np.stack([cols[k] for k in cols], axis=1)
