"""Gantry identification after 002: NARX and NOE networks by LM, least squares as baseline.

Outputs (the paper's two models, Ts = 0.06 s):

* position model: pendulum tip position ``x_tip = x_c + 2 l_p sin(alpha)`` (the
  tip of a uniform pendulum with its centre of gravity at ``l_p``), regressors
  ``[x_tip(t-1..4), U_m(t-1..4)]`` (8, as eq. (5)'s 4th order), 3 hidden;
* velocity model: tip velocity, regressors ``[v(t-1..3), U_m(t-1..3)]`` (6), 6 hidden.

Networks: tansig hidden, purelin output, with biases (MATLAB's defaults).
``NARX``: LM on the one-step error (series-parallel); ``NOE``: then LM on the
free-run error (:mod:`.noe`).  Both with optional weight-decay regularisation
``alpha`` (002's modified LM).  ``LS``: least-squares ARX on the same
regressors (the paper's LS estimator).  Signals: symmetric voltage pulse
pairs of random amplitude and width (seeded) so the cart stays on its rail;
one record to train, another to validate.  Fits are MATLAB ``compare``'s.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..fit import fit_percent, fits, regressor_matrix
from ..gantry import Gantry, GantryParams
from .linear import fit_arx
from .lm import train_mlp_lm
from .mlp import init_nguyen_widrow
from .model_io import NarxModel, Range
from .noe import train_noe

TS = 0.06
SEED = 2007


def pulse_signal(n: int, rng: np.random.Generator, amp: float = 1.0) -> np.ndarray:
    """Pairs of opposite voltage pulses (width 2-8 samples) separated by rests."""
    u = np.zeros(n)
    k = 5
    while k < n:
        w = int(rng.integers(2, 9))
        a = rng.uniform(0.3, 1.0) * amp * rng.choice([-1.0, 1.0])
        u[k:k + w] = a
        u[k + w:k + 2 * w] = -a
        k += 2 * w + int(rng.integers(5, 25))
    return u


def record(n: int, seed: int, params: GantryParams | None = None) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    u = pulse_signal(n, rng)
    g = Gantry(params)
    x = g.simulate(u, Ts=TS)[:-1]                        # state at the start of each hold
    lp = g.p.l_p
    tip = x[:, 0] + 2 * lp * np.sin(x[:, 1])
    vtip = x[:, 2] + 2 * lp * np.cos(x[:, 1]) * x[:, 3]
    return {"u": u, "pos": tip, "vel": vtip}


MODELS = {
    "position": ("pos", 4, 3),
    "velocity": ("vel", 3, 6),
}


def identify(train: dict, val: dict, which: str, *, alpha: float = 1e-4, seed: int = SEED,
             noe_iter: int = 60, lm_iter: int = 200) -> dict:
    out_sig, order, hidden = MODELS[which]
    regs = [(out_sig, i) for i in range(1, order + 1)] + [("u", i) for i in range(1, order + 1)]
    ranges = {s: Range.of(train[s]) for s in ("u", out_sig)}
    sc_tr = {s: ranges[s].scale(train[s]) for s in ranges}
    sc_va = {s: ranges[s].scale(val[s]) for s in ranges}
    x = regressor_matrix(sc_tr, regs)
    y = sc_tr[out_sig][order:]
    xv = regressor_matrix(sc_va, regs)
    yv = sc_va[out_sig][order:]
    net = init_nguyen_widrow(len(regs), hidden, bias=True, rng=np.random.default_rng([seed, order]))
    narx, r1 = train_mlp_lm(net, x, y, x_val=xv, y_val=yv, max_iter=lm_iter, alpha=alpha, max_fail=10)
    noe, r2 = train_noe(narx, [sc_tr], regs, out_sig, val_records=[sc_va], max_iter=noe_iter,
                        alpha=alpha, max_fail=10)
    ls = fit_arx(train, regs, out_sig)
    res = {}
    for name, m in (("NARX", narx), ("NOE", noe)):
        model = NarxModel(f"gantry_{which}_{name.lower()}", m, ranges, regs, out_sig, TS)
        res[name] = fits(model, val, regs, out_sig)
    res["LS"] = fits(ls, val, regs, out_sig)
    res["_info"] = {"regressors": regs, "hidden": hidden, "alpha": alpha,
                    "narx_lm": [r1.iterations, r1.stop], "noe_lm": [r2.iterations, r2.stop]}
    return res


def run(report_dir: Path, *, alpha: float = 1e-4, progress: bool = True, n: int = 600) -> dict:
    """Identify both models on the nonlinear simulator; write gantry_fits.json."""
    train = record(n, SEED)
    val = record(n, SEED + 1)
    out = {w: identify(train, val, w, alpha=alpha) for w in MODELS}
    report_dir.mkdir(parents=True, exist_ok=True)
    (report_dir / "gantry_fits.json").write_text(json.dumps(out, indent=2) + "\n")
    for w, r in out.items():
        print(f"gantry {w} model (validation record, fit %):")
        for k in ("NARX", "NOE", "LS"):
            print(f"  {k:5s} free run {r[k]['free_run']:8.3f}   one step {r[k]['one_step']:8.3f}")
    return out
