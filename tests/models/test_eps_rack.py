"""EPS rack simulator: electrical and mechanical physics, friction, end stops, encoder, six-step drive."""

import math
from dataclasses import replace

import numpy as np
import pytest

from annfw.models.closed_loop import ideal_commutation
from annfw.models.eps_rack import (
    DEG,
    EpsRack,
    EpsRackParams,
    Phase,
    SIX_STEP_TABLE,
    sector_of,
    six_step_outputs,
    trapezoid,
)

FRICTIONLESS = dict(coulomb_pos_nm=0.0, coulomb_neg_nm=0.0, static_nm=0.0, viscous_nms=0.0,
                    centring_nm_per_rad=0.0, end_stops=False)


def test_no_load_speed_is_voltage_over_ke():
    p = replace(EpsRackParams(), **FRICTIONLESS)
    rack = EpsRack(p)
    for _ in range(400):  # 1 s, many mechanical time constants
        rack.step_voltage(6.0, 0.0025)
    assert rack.state.omega_m == pytest.approx(6.0 / p.ke_line, rel=1e-3)
    assert abs(rack.state.i_line) < 0.05


def test_locked_rotor_current_follows_l_over_r():
    p = replace(EpsRackParams(), static_nm=1e6, end_stops=False)
    rack = EpsRack(p)
    tau = p.l_phase / p.r_phase
    rack.step_voltage(1.0, tau)
    i_inf = 1.0 / (2 * p.r_phase)
    assert rack.state.i_line == pytest.approx(i_inf * (1 - math.exp(-1)), rel=1e-3)
    assert rack.state.omega_m == 0.0


def test_voltage_limit_clips_the_command():
    p = replace(EpsRackParams(), v_limit=6.0, **FRICTIONLESS)
    a, b = EpsRack(p), EpsRack(p)
    for _ in range(100):
        a.step_voltage(6.0, 0.0025)
        b.step_voltage(50.0, 0.0025)
    assert a.steering_angle_deg == b.steering_angle_deg


def _breakaway_voltage(p):
    return p.static_nm / p.gear * (2 * p.r_phase) / p.ke_line


def test_stiction_holds_below_breakaway_and_releases_above():
    p = replace(EpsRackParams(), centring_nm_per_rad=0.0)
    vb = _breakaway_voltage(p)
    rack = EpsRack(p)
    for _ in range(100):
        rack.step_voltage(0.9 * vb, 0.0025)
    assert rack.steering_angle_deg == 0.0 and rack.encoder_count == 0
    rack.reset()
    for _ in range(100):
        rack.step_voltage(1.1 * vb, 0.0025)
    assert rack.steering_angle_deg > 0.1


def test_stribeck_flag_lowers_breakaway():
    p = replace(EpsRackParams(), centring_nm_per_rad=0.0)
    assert p.static_nm > max(p.coulomb_pos_nm, p.coulomb_neg_nm)
    v = 0.5 * (_breakaway_voltage(p) + max(p.coulomb_pos_nm, p.coulomb_neg_nm) / p.gear * 2 * p.r_phase / p.ke_line)
    with_s, without = EpsRack(p), EpsRack(replace(p, stribeck=False))
    for _ in range(100):
        with_s.step_voltage(v, 0.0025)
        without.step_voltage(v, 0.0025)
    assert with_s.steering_angle_deg == 0.0
    assert without.steering_angle_deg > 0.1


def test_coulomb_direction_asymmetry_is_used():
    base = replace(EpsRackParams(), centring_nm_per_rad=0.0, stribeck=False)
    p = replace(base, coulomb_pos_nm=base.coulomb_pos_nm * 2, static_nm=base.coulomb_pos_nm * 2)
    a, b = EpsRack(p), EpsRack(p)
    for _ in range(20):
        a.step_voltage(8.0, 0.0025)
        b.step_voltage(-8.0, 0.0025)
    assert a.steering_angle_deg < -b.steering_angle_deg


@pytest.mark.parametrize("sign", [1, -1])
def test_end_stops_clamp_at_46_deg(sign):
    p = EpsRackParams()
    rack = EpsRack(p)
    for _ in range(800):
        rack.step_voltage(sign * 12.0, 0.0025)
    assert rack.steering_angle_deg == pytest.approx(sign * 46.0, abs=1e-9)
    free = EpsRack(replace(p, end_stops=False))
    for _ in range(800):
        free.step_voltage(sign * 12.0, 0.0025)
    assert abs(free.steering_angle_deg) > 46.0
    # and it leaves the stop when driven back
    for _ in range(10):
        rack.step_voltage(-sign * 12.0, 0.0025)
    assert 30.0 < sign * rack.steering_angle_deg < 46.0


def test_encoder_quantisation_and_quadrature():
    p = EpsRackParams()
    rack = EpsRack(p)
    assert p.deg_per_count == pytest.approx(360 / (4096 * 26))
    seen = []
    for th in np.linspace(-0.01, 0.01, 400):
        rack.state.theta_m = float(th)
        c = rack.encoder_count
        assert c == math.floor(th / (2 * math.pi) * 4096)
        assert rack.measured_angle_deg == pytest.approx(c * p.deg_per_count)
        assert abs(rack.measured_angle_deg - th / (26 * DEG)) <= p.deg_per_count
        seen.append((c, rack.encoder_abi))
    # one count changes exactly one of A, B (Gray code); index only on count % cpr == 0
    for (c0, (a0, b0, _)), (c1, (a1, b1, i1)) in zip(seen, seen[1:]):
        if c1 == c0 + 1:
            assert (a0 != a1) + (b0 != b1) == 1
        assert i1 == int(c1 % 4096 == 0)


def test_trapezoid_shape_and_six_step_table_face_flat_tops():
    assert trapezoid(math.radians(90)) == 1.0 and trapezoid(math.radians(270)) == -1.0
    assert trapezoid(0.0) == 0.0 and trapezoid(math.radians(15)) == pytest.approx(0.5)
    for k in range(6):
        centre = math.radians(60 + 60 * k)
        assert sector_of(centre) == k
        hi, lo = SIX_STEP_TABLE[k]
        f = [trapezoid(centre - j * 2 * math.pi / 3) for j in range(3)]
        assert f[hi] == 1.0 and f[lo] == -1.0
    states, duties = six_step_outputs(math.radians(60), -6.0, 12.0)
    assert states == (Phase.LOW, Phase.PWM, Phase.FLOAT) and duties[1] == 0.5


def test_six_step_phase_drive_agrees_with_fast_path():
    p = replace(EpsRackParams(), centring_nm_per_rad=0.0)
    com = ideal_commutation(p)
    fast, phased = EpsRack(p), EpsRack(p)
    for _ in range(40):
        fast.step_voltage(6.0, 0.0025)
        phased.run_commutated(lambda pl: com(pl.encoder_count, 6.0), 0.0025)
    assert phased.steering_angle_deg == pytest.approx(fast.steering_angle_deg, rel=0.06)
    assert sum(phased.state.i_abc) == pytest.approx(0.0, abs=1e-9)
    # commutation ripple makes the six-step drive a little slower, never faster
    assert phased.steering_angle_deg < fast.steering_angle_deg


def test_reversed_commutation_turns_the_other_way():
    p = replace(EpsRackParams(), centring_nm_per_rad=0.0)
    com = ideal_commutation(p)
    rack = EpsRack(p)
    for _ in range(20):
        rack.run_commutated(lambda pl: com(pl.encoder_count, -6.0), 0.0025)
    assert rack.steering_angle_deg < -0.5


def test_floating_phase_carries_no_current_in_steady_conduction():
    p = replace(EpsRackParams(), static_nm=1e6, end_stops=False)  # locked rotor
    rack = EpsRack(p)
    states, duties = six_step_outputs(math.radians(60), 3.0, p.v_bus)
    rack.step_phases(states, duties, 0.01)
    ia, ib, ic = rack.state.i_abc
    assert ic == 0.0
    assert ia == pytest.approx(3.0 / (2 * p.r_phase), rel=1e-3) and ib == pytest.approx(-ia)


def test_floating_phase_freewheels_through_diode_after_commutation():
    p = replace(EpsRackParams(), static_nm=1e6, end_stops=False)
    rack = EpsRack(p)
    rack.step_phases((Phase.PWM, Phase.LOW, Phase.FLOAT), (0.25, 0, 0), 0.01)
    i0 = rack.state.i_abc[1]
    assert i0 < 0
    # commutate B off, C low: B's current decays through its high-side diode, then stops
    rack.step_phases((Phase.PWM, Phase.FLOAT, Phase.LOW), (0.25, 0, 0), 1 / p.phase_rate_hz)
    ib = rack.state.i_abc[1]
    assert i0 < ib < 0
    rack.step_phases((Phase.PWM, Phase.FLOAT, Phase.LOW), (0.25, 0, 0), 0.01)
    assert rack.state.i_abc[1] == 0.0
    assert sum(rack.state.i_abc) == pytest.approx(0.0, abs=1e-9)


def test_pwm_duty_average_equals_line_voltage():
    p = replace(EpsRackParams(), static_nm=1e6, end_stops=False)
    rack = EpsRack(p)
    rack.step_phases((Phase.PWM, Phase.LOW, Phase.FLOAT), (0.3, 0.0, 0.0), 0.02)
    assert rack.state.i_abc[0] == pytest.approx(0.3 * p.v_bus / (2 * p.r_phase), rel=1e-4)


def test_all_floating_coasts_and_currents_decay():
    p = replace(EpsRackParams(), **FRICTIONLESS)
    rack = EpsRack(p)
    for _ in range(40):
        rack.step_voltage(6.0, 0.0025)
    rack.state.i_abc = [10.0, -10.0, 0.0]
    rack.step_phases((Phase.FLOAT,) * 3, (0, 0, 0), 0.01)
    assert rack.state.i_abc == [0.0, 0.0, 0.0]
    w = rack.state.omega_m
    rack.step_phases((Phase.FLOAT,) * 3, (0, 0, 0), 0.01)
    assert rack.state.omega_m == pytest.approx(w, rel=1e-6)  # no friction, no current: coasts


def test_reset_and_deterministic():
    rack = EpsRack()
    for _ in range(50):
        rack.step_voltage(5.0, 0.0025)
    a = rack.encoder_count
    rack.reset()
    assert rack.encoder_count == 0 and rack.state.omega_m == 0.0
    for _ in range(50):
        rack.step_voltage(5.0, 0.0025)
    assert rack.encoder_count == a


def test_scaled_params():
    p = EpsRackParams()
    q = p.scaled(friction=1.2, inertia=0.8)
    assert q.static_nm == pytest.approx(1.2 * p.static_nm) and q.viscous_nms == pytest.approx(1.2 * p.viscous_nms)
    assert q.j_total == pytest.approx(0.8 * p.j_total)


def test_params_from_the_board_file():
    from pathlib import Path

    from annfw.models.board import load_board

    board = load_board(Path(__file__).resolve().parents[2] / "models" / "eps_rack.toml")
    p = EpsRackParams.from_board(board)
    assert (p.pole_pairs, p.encoder_cpr, p.gear, p.v_bus) == (board.pole_pairs, board.counts_per_rev,
                                                             board.gear_ratio, board.supply_v)
    assert p.stop_deg == pytest.approx(46.0 + board.home_stop_offset_deg)
    assert p.counter_modulus == board.counter_modulus
    assert EpsRackParams.from_board(board, encoder_cpr=1200).encoder_cpr == 1200


def test_hardware_counter_wraps_at_the_modulus():
    rack = EpsRack(replace(EpsRackParams(), counter_modulus=65536))
    rack.state.theta_m = -1e-3  # just below zero: count -1
    assert rack.encoder_count == -1 and rack.encoder_counter == 65535


def test_compliant_drive_train_deflects_by_torque_over_stiffness():
    kb = 5000.0
    p = replace(EpsRackParams(), belt_nm_per_rad=kb, belt_damping_nms=20.0, centring_nm_per_rad=0.0,
                stribeck=False, viscous_nms=0.0, motor_coulomb_nm=0.0, end_stops=False)
    rack = EpsRack(p)
    for _ in range(400):  # 1 s at constant voltage: steady speed, belt carries the rack's Coulomb torque
        rack.step_voltage(4.0, 0.0025)
    s = rack.state
    assert s.omega_s == pytest.approx(s.omega_m / p.gear, rel=1e-3)
    deflection = s.theta_m / p.gear - s.theta_s
    assert deflection == pytest.approx(p.coulomb_pos_nm / kb, rel=0.02)
    # the encoder reads the motor side
    assert rack.measured_angle_deg == pytest.approx(math.degrees(s.theta_m / p.gear), abs=p.deg_per_count)


def test_centring_peak_falls_past_the_peak_and_is_off_by_default():
    from annfw.models.eps_rack import _centring

    k, kmax = 49.4, float("inf")
    at = math.radians(10.0)
    assert _centring(k, kmax, 0.1, ()) == k * 0.1
    peak = (at, 0.6, math.radians(5.0))
    assert _centring(k, kmax, 0.5 * at, peak) == k * 0.5 * at                       # unchanged below the peak
    assert _centring(k, kmax, at + 1e-9, peak) == pytest.approx(k * at, rel=1e-6)   # continuous at it
    far = _centring(k, kmax, math.radians(40.0), peak)
    assert far == pytest.approx(0.6 * k * at, rel=3e-3) and _centring(k, kmax, -math.radians(40.0), peak) == -far
    assert EpsRackParams().centring_peak_deg == 0.0
