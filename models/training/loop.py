"""A minimal 400 Hz closed loop on the simulated rack for controller training and evaluation.

Per control period k: read the angle (encoder, plus optional noise), the
controller computes u(k) from r(k) and the reading, the drive applies the
command (optionally one or more periods later) as an average line voltage
over the period (:meth:`models.eps_rack.EpsRack.step_voltage`, the fast path).

Controllers implement ``reset()`` and ``step(r_deg, y_meas_deg) -> u_volt``.
:class:`AnnController` feeds back the *applied* (limited) command as u(z-1),
as the firmware does.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from ..eps_rack import EpsRack, EpsRackParams
from ..pid_float import PidFloat
from .model_io import NarxModel

TS = 0.0025
U_MAX = 12.0


@dataclass(frozen=True)
class LoopConfig:
    """Plant variation for robustness runs (all neutral by default)."""

    friction: float = 1.0        # factor on every friction torque
    inertia: float = 1.0         # factor on motor and rack inertia
    noise_deg: float = 0.0       # std of Gaussian noise added to the angle reading
    extra_delay: int = 0         # extra control periods between command and drive
    seed: int = 0

    def label(self) -> str:
        parts = []
        if self.friction != 1.0:
            parts.append(f"friction x{self.friction:g}")
        if self.inertia != 1.0:
            parts.append(f"inertia x{self.inertia:g}")
        if self.noise_deg:
            parts.append(f"noise {self.noise_deg:g} deg")
        if self.extra_delay:
            parts.append(f"+{self.extra_delay} sample delay")
        return ", ".join(parts) or "nominal"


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


def run_loop(ctrl, r: np.ndarray, cfg: LoopConfig = LoopConfig(),
             params: EpsRackParams | None = None) -> dict[str, np.ndarray]:
    """Run ``ctrl`` on the rack for the reference ``r`` (deg, one value per period)."""
    p = (params or EpsRackParams()).scaled(cfg.friction, cfg.inertia)
    rack = EpsRack(p)
    rack.reset(0.0)
    ctrl.reset()
    rng = np.random.default_rng(cfg.seed)
    noise = rng.normal(0.0, cfg.noise_deg, len(r)) if cfg.noise_deg else np.zeros(len(r))
    n = len(r)
    y = np.empty(n)
    ym = np.empty(n)
    u = np.empty(n)
    pipe = deque([0.0] * cfg.extra_delay)
    for k in range(n):
        y[k] = rack.steering_angle_deg
        ym[k] = rack.measured_angle_deg + noise[k]
        u[k] = ctrl.step(float(r[k]), float(ym[k]))
        pipe.append(u[k])
        rack.step_voltage(pipe.popleft(), TS)
    return {"t": np.arange(n) * TS, "r": np.asarray(r, dtype=float), "y": y, "y_meas": ym, "u": u}
