"""Output-error (NOE, parallel) training of a NARX-structured MLP by LM.

The model is ``yhat(t) = net(x(t))`` where ``x(t)`` holds exogenous regressors
(measured) and the model's *own* past outputs ``yhat(t - l)``.  The residual
is the free-run error, so minimising it maximises the free-run fit.  The
Jacobian comes from the forward-sensitivity (real-time recurrent learning)
recursion

    S(t) = d yhat(t)/dp = J_net(x(t)) + sum_l (d net / d yhat(t-l)) S(t-l)

which is exact for the simulated output.  Several records (each with its own
start-up samples) can be fitted together.
"""

from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..fit import Regressors, max_lag
from .lm import LmResult, levenberg_marquardt
from .mlp import Mlp


def _layout(regressors: Regressors, output: str):
    fb = [(i, lag) for i, (s, lag) in enumerate(regressors) if s == output]
    ex = [(i, s, lag) for i, (s, lag) in enumerate(regressors) if s != output]
    if any(lag < 1 for _, lag in fb):
        raise ValueError("fed-back output regressors need lag >= 1")
    return fb, ex


def simulate(net: Mlp, signals: Mapping[str, np.ndarray], regressors: Regressors, output: str,
             *, sensitivities: bool = False) -> tuple[np.ndarray, np.ndarray | None]:
    """Free-run output (record length, first ``max_lag`` measured) and optionally d yhat/dp."""
    fb, ex = _layout(regressors, output)
    y = np.asarray(signals[output], dtype=float)
    n = min(len(v) for v in signals.values())
    k = max_lag(regressors)
    x = np.zeros((n, len(regressors)))
    for i, s, lag in ex:
        x[k:, i] = np.asarray(signals[s], dtype=float)[k - lag:n - lag]
    yhat = y[:n].copy()
    p = net.n_params
    sens = np.zeros((n, p)) if sensitivities else None
    w1, w2 = net.w1, net.w2
    b1 = net.b1 if net.b1 is not None else 0.0
    b2 = net.b2 if net.b2 is not None else 0.0
    fb_idx = np.array([i for i, _ in fb], dtype=int)
    fb_lag = np.array([lag for _, lag in fb], dtype=int)
    for t in range(k, n):
        xt = x[t]
        xt[fb_idx] = yhat[t - fb_lag]
        h = np.tanh(w1 @ xt + b1)
        yhat[t] = w2 @ h + b2
        if sens is not None:
            d = (1.0 - h * h) * w2
            d[np.abs(d) < 1e-100] = 0.0
            row = net_jac_row(net, xt, h, d)
            if fb_idx.size:
                dx = d @ w1[:, fb_idx]                      # d yhat / d fed-back inputs
                row = row + dx @ sens[t - fb_lag]
            sens[t] = row
    return yhat, sens


def net_jac_row(net: Mlp, x: np.ndarray, h: np.ndarray, d: np.ndarray) -> np.ndarray:
    """One row of :meth:`Mlp.jacobian` from precomputed hidden values."""
    parts = [np.outer(d, x).ravel()]
    if net.b1 is not None:
        parts.append(d)
    parts.append(h)
    if net.b2 is not None:
        parts.append(np.ones(1))
    return np.concatenate(parts)


def train_noe(net: Mlp, records: Sequence[Mapping[str, np.ndarray]], regressors: Regressors,
              output: str, *, val_records: Sequence[Mapping[str, np.ndarray]] = (),
              **lm_kw) -> tuple[Mlp, LmResult]:
    """Minimise the summed squared free-run error over ``records`` by LM."""
    k = max_lag(regressors)

    def resjac(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        m = net.with_params(p)
        rs, js = [], []
        for rec in records:
            yh, s = simulate(m, rec, regressors, output, sensitivities=True)
            y = np.asarray(rec[output], dtype=float)[:len(yh)]
            rs.append((yh - y)[k:])
            js.append(s[k:])
        return np.concatenate(rs), np.vstack(js)

    def res(p: np.ndarray) -> np.ndarray:
        m = net.with_params(p)
        out = []
        for rec in records:
            yh, _ = simulate(m, rec, regressors, output)
            out.append((yh - np.asarray(rec[output], dtype=float)[:len(yh)])[k:])
        return np.concatenate(out)

    val = None
    if val_records:
        def val(p: np.ndarray) -> float:
            m = net.with_params(p)
            err = []
            for rec in val_records:
                yh, _ = simulate(m, rec, regressors, output)
                err.append((yh - np.asarray(rec[output], dtype=float)[:len(yh)])[k:])
            e = np.concatenate(err)
            return float(np.mean(e * e))
    out = levenberg_marquardt(resjac, net.params(), residual=res, val_cost=val, **lm_kw)
    return net.with_params(out.params), out
