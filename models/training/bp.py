"""Backpropagation as in 001 (Algorithm 1 of 000, eq. (14)-(19) of 001).

Network: eq. (12)-(13), tanh hidden layer, linear output, no biases.  With
``e = y_hat - y`` and the squared error of eq. (7), ``E = e^2``:

    dE/dW2_j  = 2 e h_j                                  (14)
    dE/dW1_ji = 2 e W2_j (1 - h_j^2) x_i                 (15), (16)
    W <- W - eta dE/dW                                    (17)-(19)

Two schedules, both called "iterations" in the paper:

* ``online`` -- Algorithm 1 literally: inside each iteration, for each z, the
  forward pass, the error and the weight update (pattern-by-pattern);
* ``batch`` -- one update per iteration with the gradient of the mean squared
  error of eq. (8) over the whole record.

Everything is vectorised over a stack of C networks of padded shape
(H_max, I_max) with 0/1 masks, so the whole Table 2 grid trains in one loop.
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from .mlp import Mlp


def train_bp_stacked(x: np.ndarray, y: np.ndarray, w1: np.ndarray, w2: np.ndarray,
                     m1: np.ndarray, m2: np.ndarray, lr: np.ndarray, epochs: int, *,
                     mode: str = "online", snapshots: Iterable[int] = (),
                     progress=None) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Train C stacked networks on the same (x, y); return weights at ``snapshots`` and the end.

    ``x`` (N, I), ``y`` (N,), ``w1``/``m1`` (C, H, I), ``w2``/``m2`` (C, H), ``lr`` (C,).
    Masked (zero) entries stay zero.  ``progress.update()`` is called once per epoch.
    """
    if mode not in ("online", "batch"):
        raise ValueError(f"mode must be 'online' or 'batch', not {mode!r}")
    x = np.ascontiguousarray(x, dtype=float)
    y = np.ascontiguousarray(y, dtype=float).ravel()
    w1 = (np.array(w1, dtype=float) * m1)
    w2 = (np.array(w2, dtype=float) * m2)
    lr = np.asarray(lr, dtype=float)
    lr1 = lr[:, None, None] * m1 * 2.0
    lr2 = lr[:, None] * m2 * 2.0
    snaps = set(int(s) for s in snapshots)
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    n = x.shape[0]
    for ep in range(1, epochs + 1):
        if mode == "online":
            for t in range(n):
                xt = x[t]
                h = np.tanh(w1 @ xt)                         # (C, H)
                e = np.einsum("ch,ch->c", w2, h) - y[t]      # (C,)
                d = (e[:, None] * w2) * (1.0 - h * h)        # (C, H)
                w2 -= lr2 * (e[:, None] * h)
                w1 -= lr1 * (d[:, :, None] * xt[None, None, :])
        else:
            h = np.tanh(np.einsum("chi,ni->cnh", w1, x))     # (C, N, H)
            e = np.einsum("ch,cnh->cn", w2, h) - y           # (C, N)
            d = (e[:, :, None] * w2[:, None, :]) * (1.0 - h * h)
            g2 = np.einsum("cn,cnh->ch", e, h) / n
            g1 = np.einsum("cnh,ni->chi", d, x) / n
            w2 -= lr2 * g2
            w1 -= lr1 * g1
        if not (np.all(np.isfinite(w1)) and np.all(np.isfinite(w2))):
            w1 = np.nan_to_num(w1, nan=0.0, posinf=1e6, neginf=-1e6)
            w2 = np.nan_to_num(w2, nan=0.0, posinf=1e6, neginf=-1e6)
        if ep in snaps:
            out[ep] = (w1.copy(), w2.copy())
        if progress is not None:
            progress.update()
    out[epochs] = (w1.copy(), w2.copy())
    return out


def train_bp(net: Mlp, x: np.ndarray, y: np.ndarray, *, lr: float, epochs: int,
             mode: str = "online") -> Mlp:
    """Train one bias-free network by :func:`train_bp_stacked`; returns the trained copy."""
    if net.b1 is not None or net.b2 is not None:
        raise ValueError("the paper's BP network has no biases")
    w1 = net.w1[None]
    w2 = net.w2[None]
    res = train_bp_stacked(x, y, w1, w2, np.ones_like(w1), np.ones_like(w2),
                           np.array([lr]), epochs, mode=mode)[epochs]
    return Mlp(res[0][0], res[1][0])
