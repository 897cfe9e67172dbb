"""The rack variants of models/calibrate.py: Table 3 and the sine lag together (a PID command limit, a reference rate limit), and their price."""

import pytest

from annfw.models.calibrate import LAG_VARIANT, LAG_VARIANT_U_PID, TARGETS, figures, lag_variant, params_from_design
from annfw.models.closed_loop import run_scenario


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


# ---------------------------------------------------------------- the rate variant (reference rate limit)
from annfw.models.calibrate import RATE_VARIANT_RATE_DPS, rate_figures, rate_variant  # noqa: E402


@pytest.fixture(scope="module")
def rate_variant_figures():
    return rate_figures(rate_variant()[0], RATE_VARIANT_RATE_DPS)


@pytest.mark.parametrize("key", list(TARGETS))
def test_rate_variant_reproduces_table3_and_the_lag_within_25pct(rate_variant_figures, key):
    assert abs(rate_variant_figures[key] / TARGETS[key] - 1) <= 0.25, (key, rate_variant_figures[key], TARGETS[key])


def test_rate_variant_rate_limit_is_what_buys_it_and_full_authority_holds_the_range():
    params, pid = rate_variant()
    assert pid.u_max == 12.0 and pid.r_rate_dps == RATE_VARIANT_RATE_DPS
    # without the rate limit the same PID on the same rack rises twice as fast and overshoots by half the step
    _, free = run_scenario("step:+10", type(pid)(), params=params)
    assert free["rise_time_s"] < 0.5 * 0.155 and free["overshoot_pct"] > 30.0
    # with it, at +-12 V, a +35 deg step (the identification records' largest) gets there
    res, m = run_scenario("step:+35", pid, params=params)
    assert abs(m["steady_state_error_pct"]) < 2.0 and res.y_true[-1] > 34.0


def test_rate_variant_price_a_small_motor_constant():
    # what 60 A (the shipped board's current limit) holds against the centring and the breakaway: about 29 deg
    p, _ = rate_variant()
    t60 = p.gear * 2 * p.ke_phase * 60.0
    held_deg = (t60 - p.static_nm) / p.centring_nm_per_rad * 180.0 / 3.141592653589793
    assert 25.0 < held_deg < 32.0
