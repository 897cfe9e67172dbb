"""The calibration of the rack (models/calibrate.py): Table 3 and the sine lag together, and what buys them."""

from dataclasses import replace

import pytest

from models.calibrate import SHIPPED, SHIPPED_PEAK, TARGETS, figures, params_from_design
from models.closed_loop import run_scenario
from models.eps_rack import EpsRackParams
from models.pid_float import PID_OUTPUT_LIMIT_V, PidFloat


@pytest.fixture(scope="module")
def shipped_figures():
    return figures(EpsRackParams(), PID_OUTPUT_LIMIT_V, six_step=True)


@pytest.mark.parametrize("key", list(TARGETS))
def test_shipped_rack_reproduces_table3_and_the_lag_within_25pct(shipped_figures, key):
    assert abs(shipped_figures[key] / TARGETS[key] - 1) <= 0.25, (key, shipped_figures[key], TARGETS[key])


def test_shipped_params_are_the_design_point_rounded():
    exact = params_from_design(SHIPPED)
    p = EpsRackParams()
    for name in ("ke_phase", "r_phase", "j_rack", "centring_nm_per_rad", "coulomb_pos_nm", "static_nm",
                 "stribeck_rad_s"):
        assert getattr(p, name) == pytest.approx(getattr(exact, name), rel=0.005), name
    assert {k: getattr(p, k) for k in SHIPPED_PEAK} == SHIPPED_PEAK
    assert PID_OUTPUT_LIMIT_V == pytest.approx(SHIPPED.u_pid, rel=0.01)


def test_the_pid_limit_buys_the_rise_time_and_the_peak_buys_the_range():
    # without the limit the same PID rises far faster than 0.155 s and overshoots
    _, free = run_scenario("step:+10", PidFloat(u_max=12.0, u_min=-12.0))
    assert free["rise_time_s"] < 0.6 * 0.155 and free["overshoot_pct"] > 10.0
    # with the limit and the peaked centring the rack reaches +35 deg ...
    res, _ = run_scenario("step:+35", PidFloat(), duration=4.0)
    assert abs(res.y_true[-400:].mean() - 35.0) < 1.0
    # ... and without the peak (a linear centring) it stalls near 11 deg
    linear = replace(EpsRackParams(), centring_peak_deg=0.0)
    res, _ = run_scenario("step:+35", PidFloat(), params=linear, duration=4.0)
    assert 9.0 < res.y_true[-1] < 13.0
