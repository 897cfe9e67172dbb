"""Training speed: one LM training of the 6-10-1 controller on 800 samples, and the Table 2 grid.

    .venv/bin/python benchmarks/lm_speed.py [--repeats 7] [--grid-repeats 3]

Prints medians (targets of issue 4: LM <= 1 s, grid <= 2 min on 2 cores), and
the per-iteration time of the hand-written LM against
``scipy.optimize.least_squares(method='lm')`` on the same problem.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from annfw.models import datasets as ds  # noqa: E402
from annfw.models.fit import regressor_matrix  # noqa: E402
from annfw.models.training import controller as ct  # noqa: E402
from annfw.models.training import grid as gr  # noqa: E402
from annfw.models.training.lm import train_mlp_lm  # noqa: E402
from annfw.models.training.mlp import init_nguyen_widrow  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--grid-repeats", type=int, default=3)
    args = ap.parse_args()

    rec = ct.pid_record()
    times, iters = [], []
    for k in range(args.repeats):
        t0 = time.perf_counter()
        res = ct.train_imitation(record=rec, seed=3 + k)
        times.append(time.perf_counter() - t0)
        iters.append(res.info["lm_iterations"])
    print(f"LM 6-10-1 on 800 samples (70/15/15, up to 300 iterations): median {statistics.median(times):.3f} s "
          f"over {args.repeats} runs (min {min(times):.3f}, max {max(times):.3f}; "
          f"median {statistics.median(iters):.0f} iterations)")

    # per-iteration cost, hand-written LM vs scipy (same Jacobian function)
    from scipy.optimize import least_squares

    sc = {s: ct.RANGES[s].scale(v) for s, v in rec.items()}
    x = regressor_matrix(sc, ct.REGRESSORS)[-560:]
    y = sc["u"][-560:]
    net = init_nguyen_widrow(6, 10, bias=False, rng=np.random.default_rng(0))
    t0 = time.perf_counter()
    _, r = train_mlp_lm(net, x, y, max_iter=100, tol_cost=-1.0)
    ours = (time.perf_counter() - t0) / max(r.iterations, 1)
    t0 = time.perf_counter()
    sol = least_squares(lambda p: net.with_params(p)(x) - y, net.params(),
                        jac=lambda p: net.with_params(p).jacobian(x), method="lm", max_nfev=100)
    theirs = (time.perf_counter() - t0) / max(sol.njev or sol.nfev, 1)
    print(f"per iteration: annfw LM {ours * 1e3:.3f} ms, scipy least_squares(lm) {theirs * 1e3:.3f} ms "
          f"per Jacobian evaluation (ratio {theirs / ours:.1f}x)")

    if args.grid_repeats > 0:
        recs = {n: ds.read_record(ds.DATA_DIR / f"eps_{n}.csv", n) for n in ds.TABLE1} \
            if (ds.DATA_DIR / "eps_train.csv").exists() else ds.generate()
        rng = ds.scaling_ranges(recs["train"])
        train = ds.scaled(recs["train"], rng)
        tests = {n: ds.scaled(recs[n], rng) for n in ds.TEST_RECORDS}
        gt = []
        for _ in range(args.grid_repeats):
            t0 = time.perf_counter()
            gr.run_grid(train, tests, mode="online")
            gt.append(time.perf_counter() - t0)
        print(f"Table 2 grid (36 networks, online BP, 100 iterations, with evaluation): "
              f"median {statistics.median(gt):.2f} s over {args.grid_repeats} runs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
