"""Closed-loop figures of merit, as issue 4 defines them.  Pure functions on arrays.

Step metrics follow MATLAB ``stepinfo`` on sampled data, with two choices
written down here because the paper (``000_3e97e16e7bdeaa94.txt``, Table 3)
does not state them:

* ``y_init`` is the response at the step instant, ``y_final`` the mean of the
  response over the last ``final_window_s`` (0.25 s) of the record.  The same
  ``y_final`` is used by every step metric, so they are consistent with
  ``steady_state_error_pct``.
* Crossing times are linearly interpolated between samples.

Definitions (``A = y_final - y_init``, the achieved step; ``R = r_final - r_init``,
the commanded step):

* ``rise_time_s``: time from ``y_init + 0.1 A`` to ``y_init + 0.9 A`` (first crossings).
* ``settling_time_s``: time after the step of the last instant at which
  ``|y - y_final| > 0.02 |A|`` (stepinfo's ``SettlingTimeThreshold``); ``nan``
  if the last sample is still outside.
* ``overshoot_pct``: ``100 * max(0, (peak - y_final) / A)``, peak taken in the
  direction of the step (stepinfo's ``Overshoot``).
* ``steady_state_error_pct``: ``100 * (r_final - y_final) / R``: positive when the
  response stops short of the reference, for either step direction.
* ``rms_error_deg``: ``sqrt(mean((r - y)**2))`` over the record (or from ``start_s``).
* ``lag_s``: the delay of ``y`` behind ``r`` that maximises their normalised
  cross-correlation (Pearson coefficient of the overlapping parts, lags up
  to a quarter of the record), refined by a parabola through the peak and
  its neighbours; positive when ``y`` lags.  A pure delay is recovered
  exactly, whatever the record length.
"""

from __future__ import annotations

import math

import numpy as np

METRIC_KEYS = (
    "rise_time_s",
    "settling_time_s",
    "overshoot_pct",
    "steady_state_error_pct",
    "rms_error_deg",
    "lag_s",
)


def _as_arrays(*xs):
    out = [np.asarray(x, dtype=float).ravel() for x in xs]
    n = len(out[0])
    if any(len(x) != n for x in out):
        raise ValueError("arrays must have the same length")
    if n < 3:
        raise ValueError("need at least 3 samples")
    return out


def final_value(t, y, window_s: float = 0.25) -> float:
    """Mean of ``y`` over the last ``window_s`` seconds (at least one sample)."""
    t, y = _as_arrays(t, y)
    sel = t >= t[-1] - window_s + 1e-12
    return float(np.mean(y[sel]))


def _first_crossing(t, y, level: float, sign: float) -> float:
    """First time ``sign * (y - level)`` becomes >= 0, linearly interpolated."""
    s = sign * (y - level)
    idx = np.flatnonzero(s >= 0)
    if idx.size == 0:
        return math.nan
    i = int(idx[0])
    if i == 0:
        return float(t[0])
    s0, s1 = s[i - 1], s[i]
    return float(t[i - 1] + (t[i] - t[i - 1]) * (-s0) / (s1 - s0))


def rise_time(t, y, y_init: float, y_final: float, lo: float = 0.1, hi: float = 0.9) -> float:
    """10-90 % rise time (by default) between ``y_init`` and ``y_final``."""
    a = y_final - y_init
    if a == 0:
        return math.nan
    sign = 1.0 if a > 0 else -1.0
    t_lo = _first_crossing(t, y, y_init + lo * a, sign)
    t_hi = _first_crossing(t, y, y_init + hi * a, sign)
    return t_hi - t_lo


def settling_time(t, y, y_init: float, y_final: float, t_step: float = 0.0, band: float = 0.02) -> float:
    """Time after ``t_step`` of the last exit from the ``band`` around ``y_final``."""
    tol = band * abs(y_final - y_init)
    sel = t >= t_step
    tt, err = t[sel], np.abs(y[sel] - y_final)
    out = np.flatnonzero(err > tol)
    if out.size == 0:
        return 0.0
    i = int(out[-1])
    if i == len(tt) - 1:
        return math.nan
    e0, e1 = err[i] - tol, err[i + 1] - tol  # e0 > 0 >= e1
    t_cross = tt[i] + (tt[i + 1] - tt[i]) * e0 / (e0 - e1)
    return float(t_cross - t_step)


def overshoot_pct(y, y_init: float, y_final: float) -> float:
    """Peak excursion beyond ``y_final``, in percent of the achieved step."""
    a = y_final - y_init
    if a == 0:
        return math.nan
    peak = np.max(y) if a > 0 else np.min(y)
    return float(max(0.0, 100.0 * (peak - y_final) / a))


def steady_state_error_pct(r_init: float, r_final: float, y_final: float) -> float:
    """``100 * (r_final - y_final) / (r_final - r_init)``."""
    step = r_final - r_init
    if step == 0:
        return math.nan
    return float(100.0 * (r_final - y_final) / step)


def rms_error(t, r, y, start_s: float | None = None) -> float:
    """RMS tracking error ``r - y`` (from ``start_s`` if given)."""
    t, r, y = _as_arrays(t, r, y)
    sel = slice(None) if start_s is None else t >= start_s
    e = r[sel] - y[sel]
    return float(np.sqrt(np.mean(e * e)))


def lag_xcorr(t, r, y, start_s: float | None = None, max_lag_s: float | None = None) -> float:
    """Delay of ``y`` behind ``r`` (s) at the cross-correlation peak, sub-sample by parabola."""
    t, r, y = _as_arrays(t, r, y)
    if start_s is not None:
        sel = t >= start_s
        t, r, y = t[sel], r[sel], y[sel]
    dt = float(np.median(np.diff(t)))
    n = len(r)
    if max_lag_s is None:
        max_lag_s = 0.25 * n * dt  # at least three quarters of the record overlap
    kmax = max(1, min(n - 3, int(max_lag_s / dt)))
    lags = np.arange(-kmax, kmax + 1)
    c = np.empty(len(lags))
    for j, k in enumerate(lags):
        a, b = (y[k:], r[: n - k]) if k >= 0 else (y[: n + k], r[-k:])
        a = a - a.mean()
        b = b - b.mean()
        den = math.sqrt(float(a @ a) * float(b @ b))
        c[j] = float(a @ b) / den if den > 0 else 0.0
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < len(c) - 1:
        c0, c1, c2 = c[i - 1], c[i], c[i + 1]
        den = c0 - 2.0 * c1 + c2
        if den != 0:
            frac = 0.5 * (c0 - c2) / den
    return float((lags[i] + frac) * dt)


def step_metrics(t, r, y, t_step: float = 0.0, final_window_s: float = 0.25) -> dict[str, float]:
    """Rise, settling, overshoot, steady-state error and RMS error of a step record."""
    t, r, y = _as_arrays(t, r, y)
    before = t < t_step
    r_init = float(r[before][-1]) if before.any() else 0.0
    y_init = float(y[before][-1]) if before.any() else float(y[0])
    r_final = float(r[-1])
    y_final = final_value(t, y, final_window_s)
    after = t >= t_step
    ta, ya = t[after], y[after]
    return {
        "rise_time_s": rise_time(ta, ya, y_init, y_final),
        "settling_time_s": settling_time(ta, ya, y_init, y_final, t_step=t_step),
        "overshoot_pct": overshoot_pct(ya, y_init, y_final),
        "steady_state_error_pct": steady_state_error_pct(r_init, r_final, y_final),
        "rms_error_deg": rms_error(t, r, y),
        "lag_s": math.nan,
    }


def sine_metrics(t, r, y, start_s: float | None = None) -> dict[str, float]:
    """RMS error and cross-correlation lag of a tracking record; step figures are ``nan``."""
    return {
        "rise_time_s": math.nan,
        "settling_time_s": math.nan,
        "overshoot_pct": math.nan,
        "steady_state_error_pct": math.nan,
        "rms_error_deg": rms_error(t, r, y, start_s),
        "lag_s": lag_xcorr(t, r, y, start_s),
    }
