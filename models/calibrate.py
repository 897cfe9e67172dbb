"""The lag variant of the EPS rack: Table 3 *and* the 0.5 Hz sine lag of 000, with a PID command limit.

The shipped rack (``EpsRackParams()``) reproduces the four Table 3 figures but
lags the 0.5 Hz +-10 deg sine by about 0.14 s, not the paper's 0.0425 s
(docs/plants.md).  A linear loop cannot have both: a rise time of 0.155 s
with a few percent of overshoot means a slow loop, and a slow loop lags.
The one mechanism found that reconciles them is a command limit on the
PID: a +-10 deg step is then rate-limited by the limit (and the conditional
integration keeps the overshoot small), while the sine, whose command stays
inside it, is tracked by a fast loop.  :data:`LAG_VARIANT` is such a rack
and limit; it reproduces all five figures within +-25 % on the six-step
phase path.  Its price, and why it is not the shipped rack: at +-1.05 V the
PID holds the rack only up to about +-11 deg against its centring torque,
so larger steps stall (a saturating centring torque and a command slew-rate
limit instead of the amplitude limit were searched as well, without a point
inside the band).

A second variant, :data:`RATE_VARIANT`, keeps the PID's full +-12 V and
rate-limits the reference instead (the board key ``reference_rate_dps``):
all five figures within +-25 % on the averaged drive, the range held at
12 V, but only with a small motor constant, so the board's 60 A holds about
+-29 deg, and the end of a step is a stick-slip knife edge (+-2 % inertia,
or the six-step path, move its overshoot and steady-state error out of the
band).  ``scripts/lag_rate_limit_search.py`` is its search.

``python -m annfw.models.calibrate`` prints the variants' figures;
``python -m annfw.models.calibrate --search [--maxiter N] [--seed S]`` repeats a
differential-evolution search for such a point (about 20 minutes per 30
generations on one core; the shipped point was then refined by Nelder-Mead on
the six-step path).

Why a design parametrisation.  The step figures and the sine lag depend on
the rack only through a few loop quantities, so the search runs over those
and derives the physical parameters from them (``params_from_design``):

* ``a``  deg/s^2 per volt: the acceleration of the steering axis per volt of
  command at stall, ``26 K_t / (R_ll J_w)`` (``J_w`` the inertia at the axis);
* ``c``  1/s: the velocity damping, ``26^2 K_t K_e / (R_ll J_w)`` (back-EMF;
  the small viscous term is added on top);
* ``d``  1/s^2: the centring stiffness over the inertia;
* ``fc``, ``fst`` deg/s^2: Coulomb and breakaway friction over the inertia;
* ``vs`` rad/s: the Stribeck velocity;
* ``u_pid`` V: the PID's own command limit (the paper gives none).

``R_ll`` is fixed (``R_LINE``, from the 600 W / 2000 rpm rating), so ``K_t``
follows from ``a`` and ``c`` and ``J_w`` from ``K_t``.  The objective is the
worst relative deviation of the four Table 3 averages and the sine lag from
the paper's, plus a small RMS term that breaks ties.
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass, replace

import numpy as np

from .closed_loop import PAPER_SINE_LAG_S, PAPER_TABLE3, STEP_KEYS, calibration_figures
from .eps_rack import EpsRackParams
from .pid_float import PidFloat

DEG = 180.0 / math.pi
R_LINE = 0.058  # ohm line to line
VISCOUS_NMS = 0.01  # N m s/rad at the steering axis (bearings); the damping is mostly back-EMF

PAPER_AVERAGE = {k: (PAPER_TABLE3["step:+10"][k] + PAPER_TABLE3["step:-10"][k]) / 2 for k in STEP_KEYS}
TARGETS = dict(PAPER_AVERAGE, lag_s=PAPER_SINE_LAG_S)
DESIGN_KEYS = ("a", "c", "d", "fc", "fst", "vs", "u_pid")
# search box (differential evolution works on the logarithms)
BOUNDS = {"a": (2500, 6000), "c": (20, 60), "d": (200, 450), "fc": (30, 300), "fst": (100, 2500),
          "vs": (0.03, 0.3), "u_pid": (0.6, 1.5)}


@dataclass(frozen=True)
class Design:
    a: float
    c: float
    d: float
    fc: float
    fst: float
    vs: float
    u_pid: float


def params_from_design(x: Design, base: EpsRackParams | None = None) -> EpsRackParams:
    """The physical rack parameters of a design point (see the module docstring)."""
    base = base or EpsRackParams()
    g = base.gear
    ktr = x.a / (g * DEG)  # K_t / (R_ll J_w), 1/(V s^2) per N m/A
    kt = x.c / (g * g * ktr)
    jw = kt / (R_LINE * ktr)
    j_rack = jw - base.j_motor * g * g
    if j_rack <= 0:
        raise ValueError(f"design point needs a negative rack inertia ({j_rack:g} kg m^2)")
    return replace(base, ke_phase=kt / 2, r_phase=R_LINE / 2, j_rack=j_rack, centring_nm_per_rad=x.d * jw,
                   viscous_nms=VISCOUS_NMS, coulomb_pos_nm=x.fc / DEG * jw, coulomb_neg_nm=x.fc / DEG * jw,
                   static_nm=max(x.fst, x.fc) / DEG * jw, stribeck_rad_s=x.vs)


def figures(params: EpsRackParams, u_pid: float, six_step: bool = True) -> dict[str, float]:
    """The four Table 3 averages and the 0.5 Hz sine lag of the float PID limited to +-u_pid.

    On the six-step phase path by default: the drive the firmware has.
    """
    f = calibration_figures(params, lambda: PidFloat(u_max=u_pid, u_min=-u_pid), six_step=six_step)
    return dict(f["average"], lag_s=f["sine:0.5:10"]["lag_s"])


def score(fig: dict[str, float]) -> float:
    dev = np.array([abs(fig[k] / t - 1.0) for k, t in TARGETS.items()])
    if not np.all(np.isfinite(dev)):
        return 50.0
    return float(dev.max() + 0.3 * math.sqrt(float(np.mean(dev**2))))


# Nelder-Mead optimum on the six-step path, rounded to three digits in the physical parameters
LAG_VARIANT = Design(a=2163.33, c=19.2695, d=211.966, fc=39.6961, fst=184.357, vs=0.26185, u_pid=1.04851)
LAG_VARIANT_PARAMS = dict(ke_phase=0.00981, r_phase=0.029, j_rack=0.132, centring_nm_per_rad=49.4, viscous_nms=0.01,
                          coulomb_pos_nm=0.161, coulomb_neg_nm=0.161, static_nm=0.75, stribeck_rad_s=0.262)
LAG_VARIANT_U_PID = 1.05  # V


def lag_variant() -> tuple[EpsRackParams, PidFloat]:
    """The lag-variant rack and its limited float PID (see the module docstring)."""
    return (replace(EpsRackParams(), **LAG_VARIANT_PARAMS),
            PidFloat(u_max=LAG_VARIANT_U_PID, u_min=-LAG_VARIANT_U_PID))


# Nelder-Mead optimum on the averaged drive (scripts/lag_rate_limit_search.py, then a band-excess objective)
RATE_VARIANT = Design(a=2265.36586, c=9.80654, d=256.99948, fc=192.07717, fst=532.50238, vs=0.4344, u_pid=12.0)
RATE_VARIANT_RATE_DPS = 39.67892


def rate_variant() -> tuple[EpsRackParams, PidFloat]:
    """The rate-variant rack and the paper's float PID with its reference rate limit (full +-12 V)."""
    return params_from_design(RATE_VARIANT), PidFloat(r_rate_dps=RATE_VARIANT_RATE_DPS)


def rate_figures(params: EpsRackParams, rate_dps: float, six_step: bool = False) -> dict[str, float]:
    """The four Table 3 averages and the 0.5 Hz lag of the +-12 V float PID with a reference rate limit."""
    f = calibration_figures(params, lambda: PidFloat(r_rate_dps=rate_dps), six_step=six_step)
    return dict(f["average"], lag_s=f["sine:0.5:10"]["lag_s"])


def search(maxiter: int = 30, seed: int = 2) -> Design:  # pragma: no cover - a long run
    from scipy.optimize import differential_evolution

    def obj(z: np.ndarray) -> float:
        x = Design(*np.exp(z))
        try:
            return score(figures(params_from_design(x), x.u_pid))
        except (ValueError, FloatingPointError):
            return 50.0

    lo = np.log([BOUNDS[k][0] for k in DESIGN_KEYS])
    hi = np.log([BOUNDS[k][1] for k in DESIGN_KEYS])
    r = differential_evolution(obj, list(zip(lo, hi)), seed=seed, maxiter=maxiter, popsize=12, tol=1e-6,
                               polish=False, init="sobol")
    return Design(*np.exp(r.x))


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - a report
    ap = argparse.ArgumentParser(prog="python -m annfw.models.calibrate", description=__doc__.split("\n\n")[0])
    ap.add_argument("--search", action="store_true", help="run the differential-evolution search")
    ap.add_argument("--maxiter", type=int, default=30)
    ap.add_argument("--seed", type=int, default=2)
    a = ap.parse_args(argv)
    if a.search:
        x = search(a.maxiter, a.seed)
        print(json.dumps(x.__dict__))
        figs = {"searched point, six-step path": figures(params_from_design(x), x.u_pid)}
    else:
        figs = {"lag variant (PID limited to +-1.05 V), six-step path": figures(lag_variant()[0], LAG_VARIANT_U_PID),
                "rate variant (reference rate limit), averaged drive":
                    rate_figures(rate_variant()[0], RATE_VARIANT_RATE_DPS)}
    for name, fig in figs.items():
        print(name)
        for k, t in TARGETS.items():
            print(f"  {k:24} {fig[k]:10.4g}  paper {t:8.4g}  {100 * (fig[k] / t - 1):+6.1f} %")
        print(f"  score {score(fig):.4f}")
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
