"""Fit metric and NARX prediction helpers.

The fit is MATLAB ``compare``'s normalised root-mean-square fit (the NRMSE
definition of ``compare``, not ``goodnessOfFit``'s, whose convention changed
between releases)::

    fit = 100 * (1 - ||y - yhat|| / ||y - mean(y)||)      in (-inf, 100]

A NARX model is described by its regressors, a list of ``(signal, lag)``
pairs exactly as in the ``inputs`` of an ``annfw-mlp/1`` model file.  The
model predicts ``output`` at time t from ``signal[t - lag]`` for each pair.

* one step ahead: every past output in the regressor is the measured one;
* free run (simulation): past outputs are the model's own earlier outputs,
  started from the measured values of the first ``max_lag`` samples.
"""

from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np

Regressors = Sequence[tuple[str, int]]
Predictor = Callable[[np.ndarray], np.ndarray]


def fit_percent(y: np.ndarray, yhat: np.ndarray) -> float:
    """MATLAB ``compare`` fit in percent; ``-inf`` if ``y`` is constant and ``yhat`` differs."""
    y = np.asarray(y, dtype=float).ravel()
    yhat = np.asarray(yhat, dtype=float).ravel()
    if y.shape != yhat.shape:
        raise ValueError(f"fit_percent: shapes differ {y.shape} vs {yhat.shape}")
    num = float(np.linalg.norm(y - yhat))
    den = float(np.linalg.norm(y - y.mean()))
    if den == 0.0:
        return 100.0 if num == 0.0 else float("-inf")
    return 100.0 * (1.0 - num / den)


def max_lag(regressors: Regressors) -> int:
    """Largest lag among the regressors (the number of start-up samples)."""
    return max(int(lag) for _, lag in regressors)


def regressor_matrix(signals: Mapping[str, np.ndarray], regressors: Regressors,
                     start: int | None = None) -> np.ndarray:
    """Rows ``[signal[t - lag] for (signal, lag) in regressors]`` for t = start..N-1."""
    n = min(len(v) for v in signals.values())
    k = max_lag(regressors) if start is None else start
    cols = [np.asarray(signals[s], dtype=float)[k - lag:n - lag] for s, lag in regressors]
    return np.column_stack(cols)


def one_step_ahead(predict: Predictor, signals: Mapping[str, np.ndarray],
                   regressors: Regressors, output: str) -> np.ndarray:
    """One-step-ahead prediction of ``output`` over the whole record.

    The first ``max_lag`` samples are copied from the measurement, so the result
    has the record's length and can be passed to :func:`fit_percent` directly.
    """
    y = np.asarray(signals[output], dtype=float)
    k = max_lag(regressors)
    yhat = y.copy()
    yhat[k:] = np.asarray(predict(regressor_matrix(signals, regressors)), dtype=float).ravel()
    return yhat


def free_run(predict: Predictor, signals: Mapping[str, np.ndarray],
             regressors: Regressors, output: str) -> np.ndarray:
    """Simulate ``output`` by feeding the model its own past outputs.

    ``predict`` maps an (M, n_inputs) array to M outputs; here it is called
    with one row per step.  Exogenous regressors use the measured signals.
    The first ``max_lag`` samples of the output are the measured ones.
    """
    y = np.asarray(signals[output], dtype=float)
    n = min(len(v) for v in signals.values())
    k = max_lag(regressors)
    yhat = y[:n].copy()
    sig = {s: np.asarray(v, dtype=float) for s, v in signals.items()}
    src = [(yhat if s == output else sig[s], lag) for s, lag in regressors]
    row = np.empty((1, len(regressors)))
    for t in range(k, n):
        for i, (arr, lag) in enumerate(src):
            row[0, i] = arr[t - lag]
        yhat[t] = float(np.asarray(predict(row)).ravel()[0])
    return yhat


def fits(predict: Predictor, signals: Mapping[str, np.ndarray], regressors: Regressors,
         output: str) -> dict[str, float]:
    """``{"free_run": fit, "one_step": fit}`` in percent for one record."""
    y = np.asarray(signals[output], dtype=float)
    sim = free_run(predict, signals, regressors, output)
    osa = one_step_ahead(predict, signals, regressors, output)
    return {"free_run": fit_percent(y[:len(sim)], sim), "one_step": fit_percent(y[:len(osa)], osa)}
