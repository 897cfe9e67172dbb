"""The lag variant of the rack (models/calibrate.py): Table 3 and the sine lag together, and its price."""

import pytest

from models.calibrate import LAG_VARIANT, LAG_VARIANT_U_PID, TARGETS, figures, lag_variant, params_from_design
from models.closed_loop import run_scenario


@pytest.fixture(scope="module")
def variant_figures():
    params, _ = lag_variant()
    return figures(params, LAG_VARIANT_U_PID, six_step=True)


@pytest.mark.parametrize("key", list(TARGETS))
def test_variant_reproduces_table3_and_the_lag_within_25pct(variant_figures, key):
    assert abs(variant_figures[key] / TARGETS[key] - 1) <= 0.25, (key, variant_figures[key], TARGETS[key])


def test_variant_rounded_params_are_the_design_point():
    exact = params_from_design(LAG_VARIANT)
    rounded, pid = lag_variant()
    for name in ("ke_phase", "j_rack", "centring_nm_per_rad", "coulomb_pos_nm", "static_nm"):
        assert getattr(rounded, name) == pytest.approx(getattr(exact, name), rel=0.01), name
    assert pid.u_max == LAG_VARIANT_U_PID == pytest.approx(LAG_VARIANT.u_pid, rel=0.01)


def test_variant_pid_limit_is_what_buys_the_lag_and_what_it_costs():
    params, pid = lag_variant()
    # without the limit the same PID on the same rack rises far faster than 0.155 s and overshoots
    _, free = run_scenario("step:+10", type(pid)(), params=params)
    assert free["rise_time_s"] < 0.6 * 0.155 and free["overshoot_pct"] > 10.0
    # with it, a +20 deg step stalls: the limit holds about +-11 deg against the centring torque
    res, m = run_scenario("step:+20", pid, params=params)
    assert 10.0 < res.y_true[-1] < 13.0 and m["steady_state_error_pct"] > 35.0
