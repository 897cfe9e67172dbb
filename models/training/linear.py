"""Linear baselines: least-squares ARX and the 2nd-order transfer-function estimate.

* ARX: ``y(t) = sum_i a_i y(t-i) + sum_j b_j r(t-j)`` by linear least squares on
  the one-step-ahead error (Ljung's ``arx``); the same regressors as the NARX
  network by default (r lags 0..2, y lags 1..2).
* TFE, eq. (24) of 001: ``H(s) = wn^2 / (s^2 + 2 zeta wn s + wn^2)`` (2 poles,
  no zero, unit DC gain), discretised with a zero-order hold on the input and
  fitted by minimising the *simulation* (free-run) error on the training
  record, as MATLAB ``tfest`` does with its default focus.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from scipy.linalg import expm
from scipy.optimize import least_squares

from ..fit import Regressors, regressor_matrix


@dataclass
class LinearNarx:
    """A linear model over NARX regressors: ``y = X theta``."""

    regressors: list[tuple[str, int]]
    output: str
    theta: np.ndarray

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return np.asarray(x, dtype=float) @ self.theta


def arx_regressors(na: int = 2, nb: int = 3, nk: int = 0, *, input_name: str = "r",
                   output: str = "y") -> list[tuple[str, int]]:
    """``[(input, nk..nk+nb-1), (output, 1..na)]``."""
    return [(input_name, nk + j) for j in range(nb)] + [(output, i + 1) for i in range(na)]


def fit_arx(signals: Mapping[str, np.ndarray], regressors: Regressors, output: str = "y") -> LinearNarx:
    """Least-squares ARX over the given regressors."""
    x = regressor_matrix(signals, regressors)
    k = len(np.asarray(signals[output])) - x.shape[0]
    y = np.asarray(signals[output], dtype=float)[k:]
    theta, *_ = np.linalg.lstsq(x, y, rcond=None)
    return LinearNarx(list(regressors), output, theta)


@dataclass
class SecondOrderTf:
    """``wn^2 / (s^2 + 2 zeta wn s + wn^2)`` sampled with a ZOH at ``ts``."""

    wn: float
    zeta: float
    ts: float

    def discrete(self) -> tuple[np.ndarray, np.ndarray]:
        a = np.array([[0.0, 1.0], [-self.wn ** 2, -2.0 * self.zeta * self.wn]])
        b = np.array([0.0, self.wn ** 2])
        m = np.zeros((3, 3))
        m[:2, :2] = a
        m[:2, 2] = b
        e = expm(m * self.ts)
        return e[:2, :2], e[:2, 2]

    def simulate(self, r: np.ndarray, y0: float | None = None) -> np.ndarray:
        """Output for the sampled input ``r``; starts at rest at ``y0`` (default r[0])."""
        ad, bd = self.discrete()
        r = np.asarray(r, dtype=float)
        s = np.array([r[0] if y0 is None else y0, 0.0])
        y = np.empty_like(r)
        for t in range(r.size):
            y[t] = s[0]
            s = ad @ s + bd * r[t]
        return y


def fit_tfe(r: np.ndarray, y: np.ndarray, ts: float, *, wn0: float = 10.0,
            zeta0: float = 0.7) -> SecondOrderTf:
    """Fit (wn, zeta) by nonlinear least squares on the simulation error."""
    r = np.asarray(r, dtype=float)
    y = np.asarray(y, dtype=float)

    def res(p: np.ndarray) -> np.ndarray:
        return SecondOrderTf(float(np.exp(p[0])), float(np.exp(p[1])), ts).simulate(r, y[0]) - y

    best = None
    for w in (wn0, 3.0, 30.0):
        sol = least_squares(res, np.log([w, zeta0]), method="lm", max_nfev=400)
        if best is None or sol.cost < best.cost:
            best = sol
    return SecondOrderTf(float(np.exp(best.x[0])), float(np.exp(best.x[1])), ts)
