"""A minimal 400 Hz closed loop on the simulated rack for controller training and evaluation.

The timing is :func:`models.closed_loop.run_closed_loop`'s (the plant
engineer's runner): per period k the encoder is latched, the controller turns
(r(k), y(k)) into u(k), and u(k) drives the rack (fast averaged-voltage path)
until k+1, optionally ``extra_delay`` periods later.

Controllers implement ``reset()`` and ``step(r_deg, y_meas_deg) -> u_volt``.
:class:`AnnController` feeds back the *applied* (limited) command as u(z-1),
as the firmware does.
"""

from __future__ import annotations

from collections import deque
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..closed_loop import Perturbation, run_closed_loop
from ..eps_rack import EpsRack, EpsRackParams
from ..pid_float import PidFloat
from .model_io import NarxModel

TS = 0.0025
U_MAX = 12.0


LoopConfig = Perturbation  # robustness cases: models.closed_loop.ROBUSTNESS_CASES
BOARD = Path(__file__).resolve().parents[1] / "eps_rack.toml"


@lru_cache(maxsize=1)
def default_params() -> EpsRackParams:
    """The rack as ``annfw sim eps`` runs it: the defaults with the board file's fixed values."""
    try:
        from ..board import load_board

        return EpsRackParams.from_board(load_board(BOARD))
    except Exception:  # pragma: no cover - no board file: the bare defaults
        return EpsRackParams()


class PidController:
    """The paper's PID (float, :class:`models.pid_float.PidFloat`)."""

    def __init__(self, **kw):
        self.pid = PidFloat(**kw)

    def reset(self) -> None:
        self.pid.reset()

    def step(self, r: float, y: float) -> float:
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

    def step(self, r: float, y: float) -> float:
        self.hist["r"].appendleft(r)
        self.hist["y"].appendleft(y)
        self.hist["u"].appendleft(0.0)         # placeholder for u(z), replaced below
        x = np.array([self.hist[s][lag] for s, lag in self._idx])
        xn = (x - self._off) * self._scale
        un = float(self.w2 @ np.tanh(self.w1 @ xn + self.b1) + self.b2)
        u = un * self._ou[0] + self._ou[1]
        u = min(max(u, -self.u_max), self.u_max)
        self.hist["u"][0] = u
        return u


def run_loop(ctrl, r: np.ndarray, cfg: Perturbation | None = None,
             params: EpsRackParams | None = None, seed: int = 0) -> dict[str, np.ndarray]:
    """Run ``ctrl`` on a fresh rack for the reference ``r`` (deg, one value per period).

    A thin wrapper of :func:`models.closed_loop.run_closed_loop` (fast path).
    """
    cfg = cfg or Perturbation("nominal")
    p = (params or default_params()).scaled(friction=cfg.friction, inertia=cfg.inertia)
    res = run_closed_loop(EpsRack(p), ctrl, np.asarray(r, dtype=float), fs=1.0 / TS,
                          extra_delay=cfg.extra_delay,
                          encoder_noise_counts=cfg.encoder_noise_counts, seed=seed)
    return {"t": res.t, "r": res.r, "y": res.y_true, "y_meas": res.y_meas, "u": res.u}
