"""Tables and plots for the identification grid, the baselines and the controllers."""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..datasets import TEST_RECORDS, Record, scaled
from ..fit import fit_percent, fits
from .grid import PAPER_TABLE2, GridRow
from .linear import arx_regressors, fit_arx, fit_tfe

GRID_FIELDS = ["no", "iterations", "order", "hidden", "lr"] + [
    f"{rec}_{kind}" for rec in TEST_RECORDS for kind in ("free_run", "one_step")] + [
    f"paper_{rec}" for rec in TEST_RECORDS]


def baselines(records: Mapping[str, Record]) -> dict[str, dict]:
    """TFE (eq. (24)) and least-squares ARX(2,3) fitted on the training record; test fits."""
    train = records["train"]
    tf = fit_tfe(train.r, train.y, train.sample_time_s)
    reg = arx_regressors(2, 3, 0)
    arx = fit_arx(train.signals(), reg)
    out: dict[str, dict] = {"TFE": {"params": {"wn_rad_s": tf.wn, "zeta": tf.zeta}, "_model": tf},
                            "ARX": {"params": {"theta": arx.theta.tolist(), "regressors": reg}}}
    for name in TEST_RECORDS:
        rec = records[name]
        sim = tf.simulate(rec.r, rec.y[0])
        # the TFE has no one-step predictor of its own in compare; its ARX form has.
        out["TFE"][name] = {"free_run": fit_percent(rec.y, sim), "one_step": math.nan}
        out["ARX"][name] = fits(arx, rec.signals(), reg, "y")
    return out


def write_grid_csv(path: Path, rows: Sequence[GridRow], base: Mapping[str, dict],
                   best: Mapping[str, dict] | None = None) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(GRID_FIELDS)
        for r in rows:
            paper = PAPER_TABLE2[r.no]
            j = 0 if r.lr == 0.1 else 1
            w.writerow([r.no, r.iterations, r.order, r.hidden, r.lr]
                       + [f"{r.fits[t][k]:.2f}" for t in TEST_RECORDS for k in ("free_run", "one_step")]
                       + [paper[2 * i + j] for i in range(3)])
        extra = dict(base)
        if best:
            extra["annfw_best"] = best
        for name, b in extra.items():
            w.writerow([name, "", "", "", ""]
                       + [("" if math.isnan(b[t][k]) else f"{b[t][k]:.2f}") for t in TEST_RECORDS
                          for k in ("free_run", "one_step")]
                       + ({"TFE": ["87.6", "92.1", "87.3"]}.get(name, ["", "", ""])))


def best_of_grid(rows: Sequence[GridRow]) -> dict[str, dict[str, tuple[float, GridRow]]]:
    """Best free-run and one-step fit over the grid for each test record."""
    out: dict[str, dict[str, tuple[float, GridRow]]] = {}
    for t in TEST_RECORDS:
        out[t] = {}
        for k in ("free_run", "one_step"):
            r = max(rows, key=lambda g: g.fits[t][k])
            out[t][k] = (r.fits[t][k], r)
    return out


def plot_grid(path: Path, rows: Sequence[GridRow], base: Mapping[str, dict],
              best: Mapping[str, dict] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(14, 5), gridspec_kw={"width_ratios": [2.2, 1]})
    ax = axes[0]
    labels = [f"{r.no}/{r.lr:g}" for r in rows]
    x = np.arange(len(rows))
    for i, t in enumerate(TEST_RECORDS):
        fr = [max(r.fits[t]["free_run"], -50) for r in rows]
        pp = [max(PAPER_TABLE2[r.no][2 * i + (0 if r.lr == 0.1 else 1)], -50) for r in rows]
        ax.plot(x, fr, "o-", ms=3, label=f"{t} free run (annfw BP)")
        ax.plot(x, pp, "x:", ms=4, color=ax.lines[-1].get_color(), label=f"{t} paper Table 2")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, rotation=90, fontsize=6)
    ax.set_xlabel("Table 2 row / learning rate")
    ax.set_ylabel("best fit % (clipped at -50)")
    ax.set_ylim(-55, 102)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, ncol=3, loc="lower left")
    ax.set_title("Table 2 grid, paper's BP: free-run fit on the test records")
    ax = axes[1]
    bg = best_of_grid(rows)
    groups = [("grid best\nfree run", {t: bg[t]["free_run"][0] for t in TEST_RECORDS}),
              ("grid best\none step", {t: bg[t]["one_step"][0] for t in TEST_RECORDS}),
              ("TFE\nfree run", {t: base["TFE"][t]["free_run"] for t in TEST_RECORDS}),
              ("ARX\nfree run", {t: base["ARX"][t]["free_run"] for t in TEST_RECORDS}),
              ("ARX\none step", {t: base["ARX"][t]["one_step"] for t in TEST_RECORDS})]
    if best:
        groups.insert(0, ("annfw LM+NOE\nfree run", {t: best[t]["free_run"] for t in TEST_RECORDS}))
    w = 0.25
    for i, t in enumerate(TEST_RECORDS):
        vals = [g[1][t] for g in groups]
        bars = ax.bar(np.arange(len(groups)) + (i - 1) * w, vals, w, label=t)
        for b, v in zip(bars, vals):
            ax.text(b.get_x() + b.get_width() / 2, min(v, 100), f"{v:.1f}", ha="center",
                    va="bottom", fontsize=5, rotation=90)
    ax.set_xticks(np.arange(len(groups)))
    ax.set_xticklabels([g[0] for g in groups], fontsize=6, rotation=35, ha="right")
    lo = min(min(g[1].values()) for g in groups)
    ax.set_ylim(max(min(lo - 2, 95), 0), 101)
    ax.set_ylabel("best fit %")
    ax.legend(fontsize=7)
    ax.set_title("best fits vs baselines")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_controller(path: Path, records: Mapping[str, Mapping[str, dict]]) -> None:
    """``records[controller][scenario] = {"t","r","y"}``: one panel per scenario."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scen = list(next(iter(records.values())).keys())
    fig, axes = plt.subplots(1, len(scen), figsize=(4 * len(scen), 3.5))
    for ax, sc in zip(np.atleast_1d(axes), scen):
        first = next(iter(records.values()))[sc]
        ax.plot(first["t"], first["r"], "k--", lw=1, label="reference")
        for name, recs in records.items():
            ax.plot(recs[sc]["t"], recs[sc]["y"], lw=1, label=name)
        ax.set_title(sc)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("angle [deg]")
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_identifier(path: Path, model, records: Mapping[str, Record], base_tfe=None) -> None:
    """Measured vs free-run angle of the identifier (and the TFE) on the test records."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .noe import simulate

    fig, axes = plt.subplots(len(TEST_RECORDS), 1, figsize=(12, 8))
    for ax, name in zip(axes, TEST_RECORDS):
        rec = records[name]
        s = model.scaled_signals(rec.signals())
        sim = model.ranges[model.output].unscale(simulate(model.net, s, model.regressors, model.output)[0])
        ax.plot(rec.t, rec.r, "k:", lw=0.8, label="r")
        ax.plot(rec.t, rec.y, lw=1.2, label="y measured")
        ax.plot(rec.t, sim, "--", lw=1, label=f"identifier free run ({fit_percent(rec.y, sim):.2f} %)")
        if base_tfe is not None:
            ts = base_tfe.simulate(rec.r, rec.y[0])
            ax.plot(rec.t, ts, lw=0.8, alpha=0.7, label=f"TFE ({fit_percent(rec.y, ts):.2f} %)")
        ax.set_title(name)
        ax.set_ylabel("deg")
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
