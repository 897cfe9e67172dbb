"""What limits the identifier's free-run fit (docs/training.md, "Why 99.6 % free run is out of reach").

Re-runnable after the rack is recalibrated (``annfw train data`` first):

    .venv/bin/python scripts/identifier_diagnosis.py            # timing floor + linear OE (seconds)
    .venv/bin/python scripts/identifier_diagnosis.py --oracle   # + networks fitted on the tests (~8 min)

1. Timing floor: the recorder takes the latest 400 Hz angle at k * 0.032 s
   (12.8 loop periods, so 0..2.5 ms late, periodically).  Fit of the recorded
   angle against the loop's angle at the exact instants, and with the best
   constant delay removed: no time-invariant model in r can beat the latter
   (the command side has a similar 0..2.5 ms jitter on top).
2. Linear output-error models of growing order, trained on the training
   record and, as an upper bound, fitted on each test record itself.
3. ``--oracle``: NOE networks fitted on the three test records together
   (cheating on purpose: an upper bound of what each structure can represent).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout, not an installed copy

from annfw.models import datasets as ds  # noqa: E402
from annfw.models.fit import fit_percent, regressor_matrix
from annfw.models.training.identifier import parse_regressors
from annfw.models.training.linear import fit_arx
from annfw.models.training.lm import train_mlp_lm
from annfw.models.training.mlp import init_nguyen_widrow
from annfw.models.training.noe import simulate, train_noe

T = ds.TEST_RECORDS


def timing_floor(recs) -> None:
    loop = ds.default_loop()
    print("1. recorder timing (recorded angle vs the loop's angle at the exact instants):")
    for name, rec in recs.items():
        n = len(rec)
        y_loop = np.asarray(loop(ds.hold_to_loop(rec.r)))
        tl = np.arange(len(y_loop)) * ds.LOOP_TIME_S
        t = np.arange(n) * ds.SAMPLE_TIME_S
        raw = fit_percent(rec.y, np.interp(t, tl, y_loop))
        best = max(fit_percent(rec.y, np.interp(t - d, tl, y_loop)) for d in np.linspace(0, 2.5e-3, 26))
        print(f"   {name:10s} {raw:7.3f} %   best constant delay removed {best:7.3f} %")


def linear_oe(s, na: int, nb: int, fit_on) -> dict[str, float]:
    th = fit_arx(s[fit_on[0]], parse_regressors(",".join([f"r{i}" for i in range(nb)] +
                                                          [f"y{i}" for i in range(1, na + 1)]))).theta

    def sim(p, x):
        return lfilter(p[:nb], np.r_[1.0, p[nb:]], x["r"])

    p = least_squares(lambda p: np.concatenate([sim(p, s[n]) - s[n]["y"] for n in fit_on]),
                      np.r_[th[:nb], -th[nb:]], method="lm").x
    return {n: fit_percent(s[n]["y"], sim(p, s[n])) for n in T}


def fits(net, s, rg) -> str:
    out = []
    for n in T:
        x = regressor_matrix(s[n], rg)
        osa = s[n]["y"].copy()
        osa[len(osa) - x.shape[0]:] = net(x)
        out.append(f"{n} {fit_percent(s[n]['y'], simulate(net, s[n], rg, 'y')[0]):.2f}"
                   f"/{fit_percent(s[n]['y'], osa):.2f}")
    return "  ".join(out) + "  (free run/one step %)"


def oracle(s, rg, hidden: int, bias: bool, starts: int = 2, it: int = 300):
    best = None
    for k in range(starts):
        net = init_nguyen_widrow(len(rg), hidden, bias=bias, rng=np.random.default_rng([3, k]))
        xs = [regressor_matrix(s[n], rg) for n in T]
        y = np.concatenate([s[n]["y"][len(s[n]["y"]) - x.shape[0]:] for n, x in zip(T, xs)])
        net, _ = train_mlp_lm(net, np.vstack(xs), y, max_iter=200)
        net, _ = train_noe(net, [s[n] for n in T], rg, "y", max_iter=it)
        v = np.mean([fit_percent(s[n]["y"], simulate(net, s[n], rg, "y")[0]) for n in T])
        if best is None or v > best[0]:
            best = (v, net)
    return best[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--oracle", action="store_true", help="also fit networks on the test records (slow)")
    a = ap.parse_args()
    recs = ds.read_all()
    rng = ds.scaling_ranges(recs["train"])
    s = {n: ds.scaled(r, rng) for n, r in recs.items()}
    timing_floor(recs)
    print("2. linear OE (free run %, sine/square/triangle): trained on train | fitted on each test")
    for na, nb in [(2, 3), (3, 4), (4, 5), (6, 7), (8, 9)]:
        tr = linear_oe(s, na, nb, ["train"])
        orc = {n: linear_oe(s, na, nb, [n])[n] for n in T}
        print(f"   na={na} nb={nb}: " + " / ".join(f"{tr[n]:.2f}" for n in T) + "  |  "
              + " / ".join(f"{orc[n]:.2f}" for n in T))
    if a.oracle:
        print("3. NOE networks fitted on the three tests together (upper bound of the structure):")
        for text, hidden, bias in [("r0,r1,r2,y1,y2", 5, False), ("r0,r1,r2,y1,y2", 20, True),
                                   ("r0,r1,r2,r3,y1,y2,y3,y4", 20, True)]:
            rg = parse_regressors(text)
            print(f"   {text} {hidden} hidden{' + biases' if bias else ''}: {fits(oracle(s, rg, hidden, bias), s, rg)}",
                  flush=True)


if __name__ == "__main__":
    main()
