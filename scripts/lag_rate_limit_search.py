"""Can a reference slew-rate limit reconcile Table 3 with the 0.5 Hz sine lag?  (docs/plants.md)

The lag variant (models/calibrate.py) reconciles the four Table 3 figures with
the paper's 0.0425 s lag by a PID command limit, at the price of holding only
+-11 deg.  A reference rate limit (board key ``reference_rate_dps``) keeps the
full command for holding: a +-10 deg step is ramped, the 0.5 Hz +-10 deg sine
(31 deg/s at its steepest) is not.  This script searches the rack design
parametrisation of models/calibrate.py (a, c, d, fc, fst, vs; the PID at the
paper's gains and +-12 V) together with the rate, by differential evolution on
the averaged drive, scored as annfw.models.calibrate.score (worst relative deviation
of the five figures plus a small RMS term), and prints the best point's
figures on both drive paths.

    .venv/bin/python scripts/lag_rate_limit_search.py [--seed S] [--maxiter N] [--workers W]

About 10-15 minutes per run on two cores.  Its best points were then refined by Nelder-Mead
(first on the score, then on the squared excess over an 18 % band) to annfw.models.calibrate.RATE_VARIANT.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from annfw.models.calibrate import TARGETS, Design, params_from_design, rate_figures, score  # noqa: E402

KEYS = ("a", "c", "d", "fc", "fst", "vs", "rate")
BOUNDS = {"a": (800, 40000), "c": (5, 250), "d": (30, 3000), "fc": (10, 3000), "fst": (30, 10000),
          "vs": (0.03, 0.5), "rate": (30, 250)}


def figures(v: np.ndarray, six_step: bool = False) -> dict[str, float]:
    """The five figures of design point ``v`` (a, c, d, fc, fst, vs, rate)."""
    return rate_figures(params_from_design(Design(*v[:6], u_pid=12.0)), float(v[6]), six_step)


def objective(z: np.ndarray) -> float:
    try:
        return score(figures(np.exp(z)))
    except (ValueError, FloatingPointError):
        return 50.0


def main(argv: list[str] | None = None) -> int:
    from scipy.optimize import differential_evolution

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--maxiter", type=int, default=60)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    lo = np.log([BOUNDS[k][0] for k in KEYS])
    hi = np.log([BOUNDS[k][1] for k in KEYS])
    t0 = time.time()
    gen = [0]

    def progress(xk, convergence=None):
        gen[0] += 1
        print(f"generation {gen[0]:3d}/{a.maxiter}  {time.time() - t0:6.0f} s  best score {objective(xk):.4f}",
              file=sys.stderr, flush=True)

    r = differential_evolution(objective, list(zip(lo, hi)), seed=a.seed, maxiter=a.maxiter, popsize=12, tol=1e-6,
                               polish=False, init="sobol", workers=a.workers, updating="deferred", callback=progress)
    v = np.exp(r.x)
    print(json.dumps(dict(zip(KEYS, np.round(v, 4).tolist()))))
    for name, six in (("averaged drive", False), ("six-step path", True)):
        fig = figures(v, six)
        print(f"{name}: score {score(fig):.3f}")
        for k, t in TARGETS.items():
            print(f"  {k:24} {fig[k]:10.4g}  paper {t:8.4g}  {100 * (fig[k] / t - 1):+7.1f} %")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
