"""The identifier annfw ships: 5-5-1 tanh NARX, no biases, trained for free run.

Method (``method="lm+noe"``, the default):

1. starts: one "linear" start that makes the network the least-squares ARX
   model with the same regressors (neuron 1 in its linear region:
   ``W1[0] = eps theta``, ``W2[0] = 1/eps``; the other neurons small), and
   ``starts - 1`` Nguyen-Widrow random starts (seeded);
2. random starts: Levenberg-Marquardt on the one-step-ahead (series-parallel)
   error of the training record, early-stopped on the validation record;
3. every start: Levenberg-Marquardt on the free-run (output-error, NOE) error
   of the training record (:mod:`.noe`), early-stopped on the validation
   record's free-run error;
4. the start with the best validation free-run fit is kept.

The structure is the paper's (eq. (12)-(13) of 001: inputs r(z), r(z-1),
r(z-2), y(z-1), y(z-2), 5 tanh hidden, linear output, no biases); only the
training differs from its BP.  Scaling ranges come from the training record.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from ..datasets import Record, TEST_RECORDS, scaled, scaling_ranges
from ..fit import Regressors, fit_percent, regressor_matrix
from .linear import fit_arx
from .lm import train_mlp_lm
from .mlp import Mlp, init_nguyen_widrow
from .model_io import NarxModel
from .noe import simulate, train_noe

REGRESSORS = [("r", 0), ("r", 1), ("r", 2), ("y", 1), ("y", 2)]


@dataclass
class IdentifierResult:
    model: NarxModel
    fits: dict[str, dict[str, float]]
    log: list[str] = field(default_factory=list)


def evaluate(model: NarxModel, records: Mapping[str, Record]) -> dict[str, dict[str, float]]:
    """Free-run and one-step-ahead fits (percent) of ``model`` on each record."""
    out = {}
    for name, rec in records.items():
        s = model.scaled_signals(rec.signals())
        sim, _ = simulate(model.net, s, model.regressors, model.output)
        x = regressor_matrix(s, model.regressors)
        osa = s["y"].copy()
        osa[len(osa) - x.shape[0]:] = model.net(x)
        out[name] = {"free_run": fit_percent(s["y"], sim), "one_step": fit_percent(s["y"], osa)}
    return out


def parse_regressors(text: str) -> list[tuple[str, int]]:
    """``"r0,r1,r2,y1,y2"`` -> ``[("r", 0), ("r", 1), ("r", 2), ("y", 1), ("y", 2)]``."""
    out = []
    for tok in text.split(","):
        m = re.fullmatch(r"\s*([ry])(\d+)\s*", tok)
        if m is None:
            raise ValueError(f"expected regressors like r0,r1,r2,y1,y2 (signal r or y, then the lag), got {tok!r}")
        sig, lag = m.group(1), int(m.group(2))
        if sig == "y" and lag < 1:
            raise ValueError(f"the fed-back output needs lag >= 1, got {tok.strip()!r}")
        out.append((sig, lag))
    if len(set(out)) != len(out):
        raise ValueError(f"repeated regressor in {text!r}")
    return out


def linear_start(train: Mapping[str, np.ndarray], hidden: int, *, bias: bool,
                 rng: np.random.Generator, eps: float = 0.1,
                 regressors: Regressors = REGRESSORS) -> Mlp:
    """A network equal (to O(eps^2)) to the least-squares ARX model on the scaled record."""
    theta = fit_arx(train, regressors, "y").theta
    w1 = rng.uniform(-0.1, 0.1, (hidden, len(regressors)))
    w2 = rng.uniform(-0.01, 0.01, hidden)
    w1[0] = eps * theta
    w2[0] = 1.0 / eps
    if bias:
        return Mlp(w1, w2, np.zeros(hidden), 0.0)
    return Mlp(w1, w2)


def train_identifier(records: Mapping[str, Record], *, hidden: int = 5, starts: int = 4,
                     seed: int = 7, lm_iter: int = 200, noe_iter: int = 150,
                     bias: bool = False, regressors: Regressors = REGRESSORS,
                     progress=None) -> IdentifierResult:
    """Train on ``records['train']``, select on ``records['validation']``.

    ``regressors`` other than :data:`REGRESSORS` (the paper's) are an option
    for comparisons (``annfw train identifier --regressors``).
    """
    regressors = [(str(s), int(lag)) for s, lag in regressors]
    paper = regressors == REGRESSORS
    ranges = scaling_ranges(records["train"])
    tr = scaled(records["train"], ranges)
    va = scaled(records["validation"], ranges)
    x_tr = regressor_matrix(tr, regressors)
    y_tr = tr["y"][len(tr["y"]) - x_tr.shape[0]:]
    x_va = regressor_matrix(va, regressors)
    y_va = va["y"][len(va["y"]) - x_va.shape[0]:]
    best: tuple[float, Mlp] | None = None
    log = []
    for k in range(starts):
        rng = np.random.default_rng([seed, k])
        if k == 0:
            net = linear_start(tr, hidden, bias=bias, rng=rng, regressors=regressors)
            r1 = None
        else:
            net = init_nguyen_widrow(len(regressors), hidden, bias=bias, rng=rng)
            net, r1 = train_mlp_lm(net, x_tr, y_tr, x_val=x_va, y_val=y_va, max_iter=lm_iter)
        net, r2 = train_noe(net, [tr], regressors, "y", val_records=[va], max_iter=noe_iter,
                            max_fail=10)
        sim, _ = simulate(net, va, regressors, "y")
        f = fit_percent(va["y"], sim)
        first = "ARX start" if r1 is None else f"random start, LM one-step {r1.iterations} it ({r1.stop})"
        log.append(f"start {k}: {first}, NOE {r2.iterations} it ({r2.stop}), "
                   f"validation free-run fit {f:.3f} %")
        if best is None or f > best[0]:
            best = (f, net)
        if progress is not None:
            progress.update()
    assert best is not None
    model = NarxModel(
        "eps_identifier", best[1], ranges, list(regressors), "y", records["train"].sample_time_s,
        description=(f"{len(regressors)}-{hidden}-1 tanh NARX identifier of the simulated EPS rack under its "
                     "PID loop (reference r -> angle y), "
                     + ("structure of 001 eq. (12)-(13)" if paper else
                        "inputs " + ", ".join(f"{s}(z-{lag})" if lag else f"{s}(z)" for s, lag in regressors))
                     +
                     f"{' with biases' if bias else ', no biases'}. "
                     "Trained by annfw: Levenberg-Marquardt on the one-step error, then LM on the "
                     "free-run (output-error) error; scaling ranges from the training record."),
        metadata={"training": "annfw train identifier --best: " + "; ".join(log),
                  "method": "lm+noe", "seed": seed, "starts": starts,
                  "regressors": ",".join(f"{s}{lag}" for s, lag in regressors), "bias": bias,
                  "data": "models/data/eps_*.csv (models/datasets.py)"},
    )
    names = ("train", "validation") + tuple(n for n in TEST_RECORDS if n in records)
    fits = evaluate(model, {n: records[n] for n in names})
    model.metadata["fits_pct"] = {n: {k: round(v, 3) for k, v in f.items()} for n, f in fits.items()}
    return IdentifierResult(model, fits, log)
