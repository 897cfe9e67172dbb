"""A synthetic stand-in for the rack's PID loop: a nonlinear 2nd-order servo.

Used by the training tests so they do not depend on the plant simulator:
motor-like plant ``J w' = k u - b w - Fc tanh(w / w0)``, angle ``y' = w``,
voltage limit, under a discrete PI at 400 Hz.  Output in degrees.
"""

from __future__ import annotations

import numpy as np


def pid_loop(r_deg: np.ndarray, ts: float = 0.0025, kp: float = 0.9, ki: float = 4.0,
             umax: float = 12.0, fc: float = 1.5) -> np.ndarray:
    y = np.zeros_like(np.asarray(r_deg, dtype=float))
    w = 0.0
    a = 0.0
    integ = 0.0
    for k in range(1, y.size):
        e = r_deg[k - 1] - a
        u_raw = kp * e + ki * (integ + e * ts)
        if abs(u_raw) < umax:          # conditional integration (anti-windup)
            integ += e * ts
        u = float(np.clip(u_raw, -umax, umax))
        for _ in range(4):
            dw = (400.0 * u - 15.0 * w - fc * 400.0 * np.tanh(w / 2.0)) * (ts / 4)
            w += dw
            a += w * ts / 4
        y[k] = a
    return y
