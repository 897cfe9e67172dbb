"""The 6-10-1 tanh controller of 000 (eq. (13)-(18)) and a closed-loop alternative.

Structure (both methods): inputs ``[r(z-1), r(z-2), u(z-1), u(z-2), y(z-1), y(z-2)]``,
10 tanh hidden neurons, linear output ``u(z)`` in volts, no biases (eq. (13)-(14)).
Scaling: r and y over the rack's +/-46 deg, u over the +/-12 V supply, so the
network never sees an input outside [-1, 1] and its output range is the drive's.

``imitation`` -- the paper's method: record the PID tracking the 0.5 Hz +/-10 deg
sine at 400 Hz, take one full period (800 samples) in periodic steady state,
split it 70/15/15 at random (MATLAB ``dividerand``), train by LM (:mod:`.lm`)
on the PID's command, early stopping on the validation part (6 fails).

``refmodel`` -- LM on a closed-loop objective through the plant simulator:
starting from the imitation network, minimise over the weights

    sum_scenarios sum_k (y(k) - y_ref(k))^2 + rho sum_k (u(k) - u(k-1))^2

where y is the simulated rack's (true) angle under the network and y_ref the
reference passed through a critically damped 2nd-order model (``wn``) plus
the controller's one-sample input delay.  Scenarios: 2 s steps of +10 and
-10 deg (errors after 0.3 s weighted ``late_weight``) and a 1 Hz +/-10 deg
sine, optionally on perturbed plants too (``variants``).  The Jacobian is by
forward differences through the simulator (one closed-loop run per weight).

With ``current_limit`` (:class:`.loop.CurrentLimit`, the board's: 60 A and the
firmware's foldback of 0.1 V per A of excess per step) the objective gets
``sqrt(current_weight) * max(0, |i(k)| - limit)`` per period (A, the plant's
current at the control instant), and with ``foldback`` the network also runs
behind the firmware's foldback in every closed-loop run of the objective.
LM through the foldback alone stalls (the command clipped to zero after a
spike, and the hold at 10 deg needs about the limit, so the rack sticks and
slips with the foldback's state): ``annfw train controller --current-limit``
trains on the penalty first, then fine-tunes behind the foldback.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from ..closed_loop import ROBUSTNESS_CASES, Perturbation, run_scenario
from ..fit import regressor_matrix
from .lm import levenberg_marquardt, train_mlp_lm
from .loop import (TS, U_MAX, AnnController, CurrentLimit, PidController, default_params, run_loop,
                   run_scenario_limited)
from .mlp import Mlp, init_nguyen_widrow
from .model_io import NarxModel, Range

REGRESSORS = [("r", 1), ("r", 2), ("u", 1), ("u", 2), ("y", 1), ("y", 2)]
RANGES = {"r": Range(-46.0, 46.0, "deg"), "y": Range(-46.0, 46.0, "deg"), "u": Range(-U_MAX, U_MAX, "V")}
HIDDEN = 10
N_SAMPLES = 800


def sine(freq: float, amp: float, duration: float) -> np.ndarray:
    t = np.arange(int(round(duration / TS))) * TS
    return amp * np.sin(2 * np.pi * freq * t)


def step(amp: float, duration: float = 2.0) -> np.ndarray:
    return np.full(int(round(duration / TS)), float(amp))


def pid_record(n: int = N_SAMPLES) -> dict[str, np.ndarray]:
    """Two periods of the PID on the 0.5 Hz +/-10 deg sine; the signals of the second."""
    rec = run_loop(PidController(), sine(0.5, 10.0, 2 * n * TS))
    return {"r": rec["r"], "y": rec["y_meas"], "u": rec["u"]}


def _model(net: Mlp, name: str, description: str, metadata: dict) -> NarxModel:
    return NarxModel(name, net, dict(RANGES), list(REGRESSORS), "u", TS, description, metadata)


@dataclass
class ControllerResult:
    model: NarxModel
    info: dict = field(default_factory=dict)


def train_imitation(*, seed: int = 3, max_iter: int = 300, record: dict | None = None) -> ControllerResult:
    """The paper's LM imitation of the PID (800 samples, 70/15/15)."""
    rec = record or pid_record()
    sc = {s: RANGES[s].scale(v) for s, v in rec.items()}
    x_all = regressor_matrix(sc, REGRESSORS)
    y_all = sc["u"][len(sc["u"]) - x_all.shape[0]:]
    x_all, y_all = x_all[-N_SAMPLES:], y_all[-N_SAMPLES:]
    rng = np.random.default_rng(seed)
    idx = rng.permutation(N_SAMPLES)
    n_tr, n_va = int(0.7 * N_SAMPLES), int(0.15 * N_SAMPLES)
    tr, va, te = idx[:n_tr], idx[n_tr:n_tr + n_va], idx[n_tr + n_va:]
    net = init_nguyen_widrow(len(REGRESSORS), HIDDEN, bias=False, rng=rng)
    net, res = train_mlp_lm(net, x_all[tr], y_all[tr], x_val=x_all[va], y_val=y_all[va],
                            max_iter=max_iter)
    mse = {k: float(np.mean((net(x_all[i]) - y_all[i]) ** 2) * RANGES["u"].max ** 2)
           for k, i in (("train", tr), ("validation", va), ("test", te))}
    info = {"lm_iterations": res.iterations, "lm_stop": res.stop, "mse_V2": mse, "seed": seed}
    model = _model(net, "eps_controller",
                   "6-10-1 tanh ANN controller of 000 eq. (13)-(14), no biases, trained by annfw "
                   "with Levenberg-Marquardt (eq. (18)) to imitate the paper's PID tracking the "
                   "0.5 Hz +/-10 deg sine at 400 Hz (800 samples, 70/15/15 random split).",
                   {"training": f"annfw train controller --method imitation (seed {seed})", **info})
    return ControllerResult(model, info)


# -- closed-loop reference-model training -------------------------------------------
def reference_model(r: np.ndarray, wn: float, delay: int = 1) -> np.ndarray:
    """Critically damped 2nd-order response to r (ZOH-exact), delayed ``delay`` samples."""
    a = np.exp(-wn * TS)
    # two cascaded first-order lags (exact for piecewise-constant r): critically damped
    y1 = np.zeros_like(r)
    y2 = np.zeros_like(r)
    s1 = s2 = 0.0
    for k in range(len(r)):
        y2[k] = s2
        s1_new = a * s1 + (1 - a) * r[k]
        s2 = a * s2 + (1 - a) * s1
        s1 = s1_new
    out = np.zeros_like(r)
    out[delay:] = y2[:len(r) - delay]
    return out


def training_scenarios(step_s: float = 2.0) -> list[np.ndarray]:
    """Steps of +/-10 deg as long as the evaluation's (the SSE window is its last 0.25 s), a 1 Hz sine."""
    return [step(10.0, step_s), step(-10.0, step_s), sine(1.0, 10.0, 1.0)]


LATE_FROM_S = 0.15   # step errors after this weighted by late_weight (Table 4's settling is 0.18 s)


def _objective(wn: float, rho: float, late_weight: float, step_s: float,
               variants: tuple[Perturbation, ...], late_from_s: float = LATE_FROM_S,
               current_limit: CurrentLimit | None = None, current_weight: float = 0.0,
               foldback: bool = True):
    """Residual builder: net -> closed-loop residual vector over scenarios and plants."""
    if current_limit is not None and not foldback:     # the current recorded, the command never folded back
        current_limit = dataclasses.replace(current_limit, v_per_a_step=0.0)
    scen = training_scenarios(step_s)
    refs = [reference_model(r, wn) for r in scen]
    weights = []
    for r in scen:
        w = np.ones(len(r))
        if np.all(r == r[0]):                      # a step: weigh the steady state
            w[int(late_from_s / TS):] = late_weight
        weights.append(w)
    plants = (None,) + tuple(variants)

    def residual_of(net: Mlp) -> np.ndarray:
        ctrl = AnnController(_model(net, "tmp", "", {}))
        out = []
        for cfg in plants:
            for r, yr, w in zip(scen, refs, weights):
                rec = run_loop(ctrl, r, cfg, current_limit=current_limit)
                out.append(w * (rec["y"] - yr))   # true angle: smooth in the weights
                out.append(np.sqrt(rho) * np.diff(rec["u"]))
                if current_limit is not None and current_weight > 0:
                    out.append(np.sqrt(current_weight) * np.maximum(rec["i"] - current_limit.limit_a, 0.0))
        return np.concatenate(out)

    return residual_of


def _fd_lm(residual, p0: np.ndarray, *, max_iter: int, fd_step: float, progress=None,
           fd_floor: float = 1.0):
    def resjac(p: np.ndarray):
        r0 = residual(p)
        jac = np.empty((r0.size, p.size))
        for i in range(p.size):
            q = p.copy()
            h = fd_step * max(fd_floor, abs(p[i]))
            q[i] += h
            jac[:, i] = (residual(q) - r0) / h
        if progress is not None:
            progress.update()
        return r0, jac

    return levenberg_marquardt(resjac, p0, residual=residual, max_iter=max_iter, lam0=1e-2)


def linear_net(theta: np.ndarray, *, rng: np.random.Generator, eps: float = 0.1) -> Mlp:
    """A 6-10-1 network equal (to O(eps^2)) to the linear controller ``u_n = theta . x_n``.

    Neuron 1 works in its linear region (``W1[0] = eps theta``, ``W2[0] = 1/eps``);
    the other nine have random input weights and zero output weights, so they
    change nothing yet (the loop integrates any offset) but LM can use them.
    """
    w1 = rng.uniform(-0.5, 0.5, (HIDDEN, len(REGRESSORS)))
    w2 = np.zeros(HIDDEN)
    w1[0] = eps * np.asarray(theta, dtype=float)
    w2[0] = 1.0 / eps
    return Mlp(w1, w2)


def pid_theta(k1: float = 0.113, k2: float = 2.016) -> np.ndarray:
    """Scaled coefficients of ``u(z) = u(z-1) + (K1 + K2 Ts) e(z-1) - K1 e(z-2)`` (incremental PI).

    Regressor order :data:`REGRESSORS`; ``e = r - y``; the derivative term
    (K3 = 2.5e-6 V s/deg) is negligible.
    """
    g = RANGES["r"].max / RANGES["u"].max        # deg and volt scales of eq. (20)
    a, b = g * (k1 + k2 * TS), g * k1
    return np.array([a, -b, 1.0, 0.0, -a, b])


def to_pid_coords(theta: np.ndarray) -> np.ndarray:
    """[r1, r2, u1, u2, y1, y2] -> [kp_r, ki_r, kp_y, ki_y, s_u, d_u] (better conditioned for LM).

    ``r1 = kp_r + ki_r, r2 = -kp_r; y1 = -(kp_y + ki_y), y2 = kp_y; u1 = s_u - d_u, u2 = d_u``:
    ki are the integral gains, ``s_u`` the integrator's pole (1 = exact integral action).
    """
    r1, r2, u1, u2, y1, y2 = theta
    return np.array([-r2, r1 + r2, y2, -(y1 + y2), u1 + u2, u2])


def from_pid_coords(q: np.ndarray) -> np.ndarray:
    kp_r, ki_r, kp_y, ki_y, s_u, d_u = q
    return np.array([kp_r + ki_r, -kp_r, s_u - d_u, d_u, -(kp_y + ki_y), kp_y])


def train_linear_start(*, wn: float = 55.0, rho: float = 0.02, max_iter: int = 40, fd_step: float = 1e-3,
                       late_weight: float = 5.0, step_s: float = 2.0, seed: int = 5,
                       gains: tuple[float, ...] = (1.0, 2.0, 4.0), progress=None,
                       current_limit: CurrentLimit | None = None, current_weight: float = 0.0,
                       foldback: bool = True) -> tuple[Mlp, dict]:
    """Stage 1 of ``refmodel``: the best *linear* controller on the same inputs, by LM.

    Starts from the paper's PID in incremental form on the network's (one
    sample older) inputs (:func:`pid_theta`), optimises the 6 coefficients
    through the simulator, and returns them embedded in a 6-10-1 network
    (:func:`linear_net`).
    """
    theta0 = pid_theta()
    residual_of = _objective(wn, rho, late_weight, step_s, (), current_limit=current_limit,
                             current_weight=current_weight, foldback=foldback)
    rng = np.random.default_rng(seed)
    zero = linear_net(np.zeros(len(REGRESSORS)), rng=rng)
    zero.w1[1:] = 0.0
    zero.w2[1:] = 0.0

    def embed(q: np.ndarray) -> Mlp:
        m = Mlp(zero.w1.copy(), zero.w2.copy())
        m.w1[0] = 0.1 * from_pid_coords(q)
        return m

    # LM restarted (fresh damping) while it still gains: the near-integrator loop is
    # badly conditioned and one run's damping stays high for a long time.
    best = None
    for gain in gains:                     # multi-start: the PID's gains times 1, 2, 4
        q0 = to_pid_coords(theta0)
        q0[:4] *= gain
        theta, hist, its, stop = q0, [], 0, ""
        while its < max_iter:
            res = _fd_lm(lambda th: residual_of(embed(th)), theta, max_iter=min(40, max_iter - its),
                         fd_step=fd_step, progress=progress, fd_floor=1e-2)
            its += res.iterations
            stop = res.stop
            gain_ = res.history[0] - res.cost
            hist.append(res.cost)
            theta = res.params
            if res.iterations == 0 or gain_ < 0.01 * res.history[0]:
                break
        if best is None or hist[-1] < best[1][-1]:
            best = (theta, hist, its, stop, gain)
    theta, hist, its, stop, gain = best
    first = residual_of(embed(to_pid_coords(theta0)))
    theta = from_pid_coords(theta)
    info = {"theta_start": theta0.tolist(), "theta": theta.tolist(), "lm_iterations": its,
            "lm_stop": stop, "cost_start": 0.5 * float(first @ first), "cost_end": hist[-1],
            "restart_costs": hist, "start_gain_factor": gain}
    return linear_net(theta, rng=rng), info


def train_refmodel(init: NarxModel | Mlp, *, wn: float = 55.0, rho: float = 0.02, max_iter: int = 30,
                   fd_step: float = 1e-3, late_weight: float = 5.0, step_s: float = 2.0,
                   variants: tuple[Perturbation, ...] = (), progress=None,
                   current_limit: CurrentLimit | None = None, current_weight: float = 0.0,
                   foldback: bool = True) -> ControllerResult:
    """Closed-loop LM of all the controller's weights through the simulated rack.

    ``late_weight`` multiplies the step errors after 0.3 s (steady state);
    ``variants`` adds perturbed plants (robust training) to the nominal one;
    ``current_limit`` / ``current_weight``: the board's foldback in the loop, the
    penalty on current above the limit, ``foldback`` whether the runs are behind
    the foldback too (see the module docstring).
    """
    net0 = init.net if isinstance(init, NarxModel) else init
    residual_of = _objective(wn, rho, late_weight, step_s, tuple(variants), current_limit=current_limit,
                             current_weight=current_weight, foldback=foldback)
    res = _fd_lm(lambda p: residual_of(net0.with_params(p)), net0.params(), max_iter=max_iter,
                 fd_step=fd_step, progress=progress, fd_floor=1e-2)
    net = net0.with_params(res.params)
    info = {"wn_rad_s": wn, "rho": rho, "late_weight": late_weight,
            "variants": [v.name for v in variants], "lm_iterations": res.iterations, "lm_stop": res.stop,
            "current_limit": None if current_limit is None else {
                "limit_a": current_limit.limit_a, "v_per_a_step": current_limit.v_per_a_step,
                "u_max": current_limit.u_max, "current_weight": current_weight, "foldback": foldback},
            "cost_start": res.history[0], "cost_end": res.cost}
    model = _model(net, "eps_controller_refmodel",
                   "6-10-1 tanh ANN controller (structure of 000 eq. (13)-(14), no biases) trained by "
                   "annfw with Levenberg-Marquardt on a closed-loop reference-model objective through "
                   "the simulated rack.",
                   {"training": "annfw train controller --method refmodel", **info})
    return ControllerResult(model, info)


# -- evaluation --------------------------------------------------------------------------
ROBUSTNESS = ROBUSTNESS_CASES
ROBUST_VARIANTS = (Perturbation("one extra sample of delay", extra_delay=1),
                   Perturbation("inertia +20%", inertia=1.2), Perturbation("friction -20%", friction=0.8))


SCENARIOS = ("step:+10", "step:-10", "sine:0.25:10", "sine:0.5:10", "sine:1:10")


def evaluate(ctrl, cfg: Perturbation | None = None,
             current_limit: CurrentLimit | None = None) -> dict[str, dict[str, float]]:
    """Table 4 figures (+/-10 deg steps, 2 s) and sine figures (0.25/0.5/1 Hz, +/-10 deg).

    Through :func:`annfw.models.closed_loop.run_scenario` on the board's rack, so the
    figures are those ``annfw sim eps --float`` reports (measured angle, default
    durations); with ``current_limit`` behind the firmware's foldback
    (:func:`.loop.run_scenario_limited`).
    """
    if current_limit is not None:
        return {sc: run_scenario_limited(sc, ctrl, current_limit, params=default_params(), perturbation=cfg)[1]
                for sc in SCENARIOS}
    return {sc: run_scenario(sc, ctrl, params=default_params(), perturbation=cfg)[1] for sc in SCENARIOS}


def meets_table4(fig: dict[str, dict[str, float]]) -> dict[str, bool]:
    """Table 4 bounds, checked on each of the +10 and -10 deg steps (|SSE|)."""
    s = [fig["step:+10"], fig["step:-10"]]

    def ok(key: str, bound: float) -> bool:
        return all(math.isfinite(x[key]) and abs(x[key]) <= bound for x in s)

    return {"rise<=0.07": ok("rise_time_s", 0.07), "settling<=0.18": ok("settling_time_s", 0.18),
            "overshoot<=6.3": ok("overshoot_pct", 6.3), "sse<=1.5": ok("steady_state_error_pct", 1.5)}
