"""Step and tracking metrics on signals whose figures are known in closed form."""

import math

import numpy as np
import pytest

from annfw.models import metrics

FS = 400.0


def first_order(tau, a=10.0, dur=2.0):
    t = np.arange(int(dur * FS)) / FS
    return t, np.full_like(t, a), a * (1 - np.exp(-t / tau))


def test_rise_time_first_order_is_tau_ln9():
    t, r, y = first_order(0.05, dur=3.0)
    m = metrics.step_metrics(t, r, y)
    assert m["rise_time_s"] == pytest.approx(0.05 * math.log(9), rel=2e-3)
    assert m["overshoot_pct"] == 0.0


def test_settling_time_first_order_2pct():
    t, r, y = first_order(0.05, dur=3.0)
    m = metrics.step_metrics(t, r, y)
    # y_final is the mean of the last 0.25 s, ~a; |y - a| = a exp(-t/tau) = 0.02 a
    assert m["settling_time_s"] == pytest.approx(0.05 * math.log(50), rel=2e-3)


def test_negative_step_is_mirror_image():
    t, r, y = first_order(0.07)
    mp = metrics.step_metrics(t, r, y)
    mn = metrics.step_metrics(t, -r, -y)
    for k in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_pct", "rms_error_deg"):
        assert mn[k] == pytest.approx(mp[k], abs=1e-12)


def test_overshoot_second_order():
    zeta, wn = 0.5, 20.0
    t = np.arange(int(3 * FS)) / FS
    wd = wn * math.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t))
    m = metrics.step_metrics(t, np.ones_like(t), y)
    expected = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta**2))
    assert m["overshoot_pct"] == pytest.approx(expected, rel=5e-3)


def test_steady_state_error_sign_and_window():
    t = np.arange(800) / FS
    y = np.where(t < 1.75, 5.0, 9.8)  # only the last 0.25 s counts
    m = metrics.step_metrics(t, np.full_like(t, 10.0), y)
    assert m["steady_state_error_pct"] == pytest.approx(2.0)
    m = metrics.step_metrics(t, np.full_like(t, -10.0), -y)
    assert m["steady_state_error_pct"] == pytest.approx(2.0)
    y2 = np.where(t < 1.75, 5.0, 10.3)  # past the reference: negative
    assert metrics.step_metrics(t, np.full_like(t, 10.0), y2)["steady_state_error_pct"] == pytest.approx(-3.0)


def test_settling_nan_when_never_settles():
    t = np.arange(800) / FS
    y = 10 + 2 * np.sin(2 * np.pi * 3 * t) * (t > 0.1)
    y[-1] = 13.0
    assert math.isnan(metrics.step_metrics(t, np.full_like(t, 10.0), y)["settling_time_s"])


def test_rms_error():
    t = np.arange(800) / FS
    r = np.sin(t)
    assert metrics.rms_error(t, r, r + 0.5) == pytest.approx(0.5)


@pytest.mark.parametrize("delay", [0.0425, 0.01, 0.1, 0.00375])
def test_lag_recovers_a_pure_delay(delay):
    t = np.arange(1600) / FS
    r = 10 * np.sin(2 * np.pi * 0.5 * t)
    y = 10 * np.sin(2 * np.pi * 0.5 * (t - delay))
    assert metrics.lag_xcorr(t, r, y) == pytest.approx(delay, abs=1.5e-3)


def test_lag_sign_when_leading():
    t = np.arange(1600) / FS
    r = np.sin(2 * np.pi * 0.5 * t)
    y = np.sin(2 * np.pi * 0.5 * (t + 0.02))
    assert metrics.lag_xcorr(t, r, y) == pytest.approx(-0.02, abs=1.5e-3)


def test_sine_metrics_keys_and_step_nans():
    t = np.arange(800) / FS
    m = metrics.sine_metrics(t, np.sin(t), np.sin(t))
    assert set(m) == set(metrics.METRIC_KEYS)
    assert math.isnan(m["rise_time_s"]) and m["rms_error_deg"] == 0.0


def test_length_mismatch_raises():
    with pytest.raises(ValueError):
        metrics.step_metrics(np.arange(10), np.ones(10), np.ones(9))
