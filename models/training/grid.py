"""The Table 2 grid of 001: BP-trained NARX identifiers of order 2/3/5, 3/5/9 hidden.

Order ``n`` means inputs ``r(z) .. r(z-n), y(z-1) .. y(z-n)`` (2n+1 inputs;
order 2 is the 5-5-1 network).  All 18 networks of one iteration count are
stacked in one padded layout (columns ``r`` lags 0..5, ``y`` lags 1..5; 9
hidden) with masks and trained together by :func:`.bp.train_bp_stacked`; the
10-iteration rows are the 100-iteration runs' weights after iteration 10
(identical to separate 10-iteration runs from the same initial weights).

Initial weights: U(-0.5, 0.5), seeded per (order, hidden) from ``seed``, the
same for both learning rates.  The paper does not state its initialisation.
All samples start at z = 5 so the stacked networks see the same rows.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from ..fit import fit_percent
from .bp import train_bp_stacked
from .threads import single_blas_thread

ITERATIONS = (10, 100)
ORDERS = (2, 3, 5)
HIDDEN = (3, 5, 9)
RATES = (0.1, 0.01)
MAX_ORDER = max(ORDERS)
N_COLS = 2 * MAX_ORDER + 1


def layout_matrix(r: np.ndarray, y: np.ndarray, start: int = MAX_ORDER) -> np.ndarray:
    """Rows [r(z), ..., r(z-5), y(z-1), ..., y(z-5)] for z = start..N-1 (scaled signals)."""
    n = min(len(r), len(y))
    cols = [r[start - i:n - i] for i in range(MAX_ORDER + 1)]
    cols += [y[start - i:n - i] for i in range(1, MAX_ORDER + 1)]
    return np.column_stack(cols)


def column_mask(order: int) -> np.ndarray:
    m = np.zeros(N_COLS)
    m[:order + 1] = 1.0
    m[MAX_ORDER + 1:MAX_ORDER + 1 + order] = 1.0
    return m


def free_run_stacked(w1: np.ndarray, w2: np.ndarray, r: np.ndarray, y: np.ndarray,
                     start: int = MAX_ORDER) -> np.ndarray:
    """Free-run outputs (C, N) of stacked networks; the first ``start`` samples are measured."""
    c = w1.shape[0]
    n = min(len(r), len(y))
    out = np.tile(np.asarray(y[:n], dtype=float), (c, 1))
    x = np.zeros((c, N_COLS))
    for t in range(start, n):
        x[:, :MAX_ORDER + 1] = r[t - MAX_ORDER:t + 1][::-1] if t >= MAX_ORDER else 0.0
        x[:, MAX_ORDER + 1:] = out[:, t - MAX_ORDER:t][:, ::-1]
        h = np.tanh(np.einsum("chi,ci->ch", w1, x))
        out[:, t] = np.einsum("ch,ch->c", w2, h)
    return out


def one_step_stacked(w1: np.ndarray, w2: np.ndarray, r: np.ndarray, y: np.ndarray,
                     start: int = MAX_ORDER) -> np.ndarray:
    out = np.tile(np.asarray(y, dtype=float), (w1.shape[0], 1))
    x = layout_matrix(r, y, start)
    h = np.tanh(np.einsum("chi,ni->cnh", w1, x))
    out[:, start:] = np.einsum("ch,cnh->cn", w2, h)
    return out


@dataclass
class GridRow:
    no: int
    iterations: int
    order: int
    hidden: int
    lr: float
    fits: dict[str, dict[str, float]]   # record -> {"free_run", "one_step"}


def run_grid(train: dict[str, np.ndarray], tests: dict[str, dict[str, np.ndarray]], *,
             iterations=ITERATIONS, orders=ORDERS, hidden=HIDDEN, rates=RATES,
             mode: str = "online", seed: int = 1, init_scale: float = 0.5,
             progress=None) -> tuple[list[GridRow], dict]:
    """Train the grid on scaled ``train`` {"r","y"} and evaluate on scaled ``tests``.

    Returns the rows (numbered as Table 2: iterations, order, hidden) and the
    trained weights ``{(iterations, order, hidden, lr): (W1, W2)}``.
    """
    hmax = max(hidden)
    configs = list(itertools.product(orders, hidden, rates))
    c = len(configs)
    w1 = np.zeros((c, hmax, N_COLS))
    w2 = np.zeros((c, hmax))
    m1 = np.zeros_like(w1)
    m2 = np.zeros_like(w2)
    lr = np.zeros(c)
    for i, (o, h, a) in enumerate(configs):
        rng = np.random.default_rng([seed, o, h])
        cm = column_mask(o)
        m1[i, :h, :] = cm
        m2[i, :h] = 1.0
        w1[i, :h, :] = rng.uniform(-init_scale, init_scale, (h, N_COLS)) * cm
        w2[i, :h] = rng.uniform(-init_scale, init_scale, h)
        lr[i] = a
    x = layout_matrix(train["r"], train["y"])
    yt = np.asarray(train["y"], dtype=float)[MAX_ORDER:]
    with single_blas_thread():
        snaps = train_bp_stacked(x, yt, w1, w2, m1, m2, lr, max(iterations), mode=mode,
                                 snapshots=iterations, progress=progress)
    rows: list[GridRow] = []
    weights = {}
    no = 0
    for it in iterations:
        sw1, sw2 = snaps[it]
        sims = {k: (free_run_stacked(sw1, sw2, v["r"], v["y"]), one_step_stacked(sw1, sw2, v["r"], v["y"]))
                for k, v in tests.items()}
        for o in orders:
            for h in hidden:
                no += 1
                for a in rates:
                    i = configs.index((o, h, a))
                    f = {k: {"free_run": fit_percent(tests[k]["y"], s[0][i]),
                             "one_step": fit_percent(tests[k]["y"], s[1][i])} for k, s in sims.items()}
                    rows.append(GridRow(no, it, o, h, a, f))
                    weights[(it, o, h, a)] = (sw1[i, :h].copy(), sw2[i, :h].copy())
    return rows, weights


# Table 2 of 001 (best fit %, free run is what MATLAB compare reports by default)
PAPER_TABLE2 = {  # no: (sine .1, sine .01, square .1, square .01, tri .1, tri .01)
    1: (94.9, 97.8, 96.0, 98.1, 95.4, 98.0), 2: (98.7, 97.4, 99.7, 97.7, 98.9, 97.8),
    3: (64.1, 97.9, 74.4, 99.1, 65.9, 98.1), 4: (95.5, 94.7, 96.3, 95.4, 15.3, 77.1),
    5: (86.0, 98.4, 89.6, 99.1, 67.5, -615.4), 6: (98.4, 98.9, 98.8, 98.5, 14.5, -233.6),
    7: (58.3, 90.5, 68.0, 89.7, 67.4, -63.6), 8: (96.5, 92.3, 96.2, 93.0, 84.3, 55.4),
    9: (83.6, 96.1, 96.2, 95.3, 31.0, -219.1), 10: (99.4, 99.3, 99.6, 99.8, 99.5, 99.4),
    11: (99.7, 99.7, 99.9, 99.9, 99.8, 99.8), 12: (99.3, 99.5, 99.4, 99.9, 99.4, 99.7),
    13: (99.2, 99.3, 99.5, 99.8, 78.1, -164.8), 14: (99.6, 99.5, 99.9, 99.8, 78.1, -107.3),
    15: (99.6, 99.5, 99.7, 99.9, -135.9, 45.5), 16: (98.9, 97.9, 99.3, 98.2, 57.3, 46.2),
    17: (98.3, 99.0, 99.3, 99.3, -8.6, 0.8), 18: (96.9, 99.6, 96.8, 99.6, 7.7, -666.6),
}
