"""A minimal 400 Hz closed loop on the simulated rack for controller training and evaluation.

The timing is :func:`annfw.models.closed_loop.run_closed_loop`'s (the plant
engineer's runner): per period k the encoder is latched, the controller turns
(r(k), y(k)) into u(k), and u(k) drives the rack (fast averaged-voltage path)
until k+1, optionally ``extra_delay`` periods later.

Controllers implement ``reset()`` and ``step(r_deg, y_meas_deg) -> u_volt``.
:class:`AnnController` feeds back the *applied* (limited) command as u(z-1),
as the firmware does.

:class:`CurrentLimited` puts the board's current limit into the loop: the
firmware's foldback law (``codegen/reference/control_step.py``, "current limit
foldback"; ``annfw.models.board.CL_V_PER_A_STEP``) in float, on the plant's
line current at the control instant (the fast path's ``i_line``; the firmware
reads the largest phase current, the same current while one pair conducts):

    cl(k) = clamp(cl(k-1) + v_per_a_step * (|i(k)| - limit_a), 0, u_max)
    u(k)  = clamp(u_ctrl(k), -(u_max - cl(k)), u_max - cl(k))

and the controller sees the limits (the ANN feeds back the limited command,
the PID's anti-windup works at them), as the firmware's blocks do.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..closed_loop import Perturbation, parse_scenario, run_closed_loop
from ..eps_rack import EpsRack, EpsRackParams
from ..pid_float import PidFloat
from .model_io import NarxModel

TS = 0.0025
U_MAX = 12.0


LoopConfig = Perturbation  # robustness cases: annfw.models.closed_loop.ROBUSTNESS_CASES
BOARD = Path(__file__).resolve().parents[1] / "eps_rack.toml"


@lru_cache(maxsize=1)
def default_params() -> EpsRackParams:
    """The rack as ``annfw sim eps`` runs it: the defaults with the board file's fixed values."""
    try:
        from ..board import load_board

        return EpsRackParams.from_board(load_board(BOARD))
    except Exception:  # pragma: no cover - no board file: the bare defaults
        return EpsRackParams()


@dataclass(frozen=True)
class CurrentLimit:
    """The firmware's current-limit foldback: ``v_per_a_step`` volts of allowed command
    removed per ampere above ``limit_a`` per control step (given back below it)."""

    limit_a: float
    v_per_a_step: float = 0.1
    u_max: float = U_MAX

    @property
    def name(self) -> str:
        return f"{self.limit_a:g} A current limit"


@lru_cache(maxsize=1)
def board_current_limit() -> CurrentLimit | None:
    """The board file's ``current_limit_a`` with the firmware's foldback constant (None: no limit)."""
    from ..board import CL_V_PER_A_STEP, load_board

    b = load_board(BOARD)
    if not b.current_limit_a:
        return None
    u_max = max(-b.controller.output_min, b.controller.output_max) if b.controller is not None else U_MAX
    return CurrentLimit(float(b.current_limit_a), CL_V_PER_A_STEP, min(U_MAX, u_max))


class CurrentLimited:
    """``ctrl`` behind the firmware's foldback on ``plant``'s current (see the module docstring).

    ``currents`` holds |i| at each control instant of the last run (A)."""

    def __init__(self, ctrl, plant: EpsRack, limit: CurrentLimit):
        self.ctrl, self.plant, self.limit = ctrl, plant, limit
        self.reset()

    def reset(self) -> None:
        self.cl = 0.0
        self.currents: list[float] = []
        self.ctrl.reset()

    def step(self, r: float, y: float) -> float:
        lim = self.limit
        i = abs(self.plant.state.i_line)
        self.currents.append(i)
        self.cl = min(max(self.cl + lim.v_per_a_step * (i - lim.limit_a), 0.0), lim.u_max)
        room = lim.u_max - self.cl
        return self.ctrl.step(r, y, -room, room)


class PidController:
    """The paper's PID (float, :class:`annfw.models.pid_float.PidFloat`)."""

    def __init__(self, **kw):
        self.pid = PidFloat(**kw)
        self._lim = (self.pid.u_min, self.pid.u_max)

    def reset(self) -> None:
        self.pid.u_min, self.pid.u_max = self._lim
        self.pid.reset()

    def step(self, r: float, y: float, lo: float | None = None, hi: float | None = None) -> float:
        """``lo``/``hi``: this step's command limits (the clamp and the anti-windup work at them)."""
        if lo is not None or hi is not None:
            self.pid.u_min = self._lim[0] if lo is None else max(self._lim[0], lo)
            self.pid.u_max = self._lim[1] if hi is None else min(self._lim[1], hi)
            if self.pid.u_max <= self.pid.u_min:
                self.pid.u_min, self.pid.u_max = -1e-9, 1e-9
        return self.pid.step(r, y)


class AnnController:
    """A NARX controller model file: inputs lags of r, u, y; output u (volts)."""

    def __init__(self, model: NarxModel, u_max: float = U_MAX):
        self.model = model
        self.u_max = u_max
        self.depth = max(lag for _, lag in model.regressors) + 1
        rg = model.ranges
        self._idx = []
        self._scale = []
        self._off = []
        for s, lag in model.regressors:
            r = rg[s]
            self._idx.append((s, lag))
            self._scale.append(2.0 / (r.max - r.min))
            self._off.append((r.max + r.min) / 2.0)
        self._scale = np.array(self._scale)
        self._off = np.array(self._off)
        out = rg[model.output]
        self._ou = ((out.max - out.min) / 2.0, (out.max + out.min) / 2.0)
        self.w1 = model.net.w1
        self.w2 = model.net.w2
        self.b1 = model.net.b1 if model.net.b1 is not None else 0.0
        self.b2 = model.net.b2 if model.net.b2 is not None else 0.0
        self.reset()

    def reset(self) -> None:
        self.hist = {s: deque([0.0] * self.depth, maxlen=self.depth) for s in ("r", "y", "u")}

    def step(self, r: float, y: float, lo: float | None = None, hi: float | None = None) -> float:
        """``lo``/``hi``: this step's command limits besides +/-u_max (the fed back u is the limited one)."""
        self.hist["r"].appendleft(r)
        self.hist["y"].appendleft(y)
        self.hist["u"].appendleft(0.0)         # placeholder for u(z), replaced below
        x = np.array([self.hist[s][lag] for s, lag in self._idx])
        xn = (x - self._off) * self._scale
        un = float(self.w2 @ np.tanh(self.w1 @ xn + self.b1) + self.b2)
        u = un * self._ou[0] + self._ou[1]
        u = min(max(u, -self.u_max), self.u_max)
        if hi is not None:
            u = min(u, hi)
        if lo is not None:
            u = max(u, lo)
        self.hist["u"][0] = u
        return u


def run_loop(ctrl, r: np.ndarray, cfg: Perturbation | None = None,
             params: EpsRackParams | None = None, seed: int = 0,
             current_limit: CurrentLimit | None = None) -> dict[str, np.ndarray]:
    """Run ``ctrl`` on a fresh rack for the reference ``r`` (deg, one value per period).

    A thin wrapper of :func:`annfw.models.closed_loop.run_closed_loop` (fast path);
    with ``current_limit`` the controller runs behind the firmware's foldback
    (:class:`CurrentLimited`) and the record has ``i``, |current| (A) per period.
    """
    cfg = cfg or Perturbation("nominal")
    p = (params or default_params()).scaled(friction=cfg.friction, inertia=cfg.inertia)
    plant = EpsRack(p)
    if current_limit is not None:
        ctrl = CurrentLimited(ctrl, plant, current_limit)
    res = run_closed_loop(plant, ctrl, np.asarray(r, dtype=float), fs=1.0 / TS,
                          extra_delay=cfg.extra_delay,
                          encoder_noise_counts=cfg.encoder_noise_counts, seed=seed)
    out = {"t": res.t, "r": res.r, "y": res.y_true, "y_meas": res.y_meas, "u": res.u}
    if current_limit is not None:
        out["i"] = np.asarray(ctrl.currents)
    return out


def run_scenario_limited(scenario: str, ctrl, current_limit: CurrentLimit, params: EpsRackParams | None = None,
                         perturbation: Perturbation | None = None, seed: int = 0):
    """:func:`annfw.models.closed_loop.run_scenario` (fast path, default duration) with ``ctrl``
    behind the foldback of ``current_limit``: (result, metrics)."""
    sc = parse_scenario(scenario)
    pert = perturbation or Perturbation("nominal")
    p = (params or default_params()).scaled(friction=pert.friction, inertia=pert.inertia)
    plant = EpsRack(p)
    res = run_closed_loop(plant, CurrentLimited(ctrl, plant, current_limit), sc.reference, fs=1.0 / TS,
                          duration=sc.default_duration, extra_delay=pert.extra_delay,
                          encoder_noise_counts=pert.encoder_noise_counts, seed=seed)
    return res, sc.metrics(res)
