"""annfw.hil.drive_sim / annfw.hil.drive_plant: the composed firmware reference on the calibrated rack.

The sim == PIL identity (a target over a link) is in tests/hil/test_sim_pil_identity.py."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from annfw.codegen.cli_codegen import load_board_and_model
from annfw.hil.drive_plant import CalibratedRack, make_drive_plant
from annfw.hil.drive_sim import DrivePeriods, default_settle_s, drive_metrics, scenario_reference, simulate_drive
from annfw.codegen.firmware import plan_firmware
from annfw.models.closed_loop import PAPER_TABLE3
from annfw.models.eps_rack import EpsRack, EpsRackParams, Phase

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"


@pytest.fixture(scope="module")
def fw():
    return plan_firmware(load_board_and_model(str(BOARD), warn=False))


def test_calibrated_rack_is_the_eps_rack_phase_path(fw) -> None:
    """step(states, duty) is EpsRack.step_phases with the firmware's phase code and duty ticks, bit for bit;
    the HAL readings are the rack's counter, phase current, angle; edges and index as ScalarRack reports them."""
    dt = 1 / 1600
    rack = CalibratedRack(fw, dt)
    ref = EpsRack(EpsRackParams.from_board(fw.board))
    # sector walk of the firmware's codes (U bits 0-1, V 2-3, W 4-5; PWM 1, LOW 2), positive and negative
    codes = [1 | 2 << 2, 1 | 2 << 4, 1 << 2 | 2 << 4, 2 | 1 << 2, 2 | 1 << 4, 1 << 4 | 2 << 2]
    fw_to_phase = {0: Phase.FLOAT, 1: Phase.PWM, 2: Phase.LOW}
    t_edges, crossings, last = set(), 0, rack.cnt
    for k in range(600):
        e = math.degrees(ref.electrical_angle_rad)
        code = codes[int(((e - 30) % 360) // 60)] if k < 400 else 2 | 2 << 2 | 2 << 4   # then brake
        duty = 1200 if k < 400 else 0
        cross, cap = rack.step(code, duty)
        ref.step_phases([fw_to_phase[(code >> 2 * x) & 3] for x in range(3)], [duty / 2400] * 3, dt)
        assert rack.th == ref.state.theta_m and rack.steer_deg() == ref.steering_angle_deg, k
        assert rack.counter() == ref.encoder_counter
        assert rack.current_ma() == round(max(abs(x) for x in ref.state.i_abc) * 1000)
        assert rack.t_ticks == (k + 1) * 625
        if rack.cnt != last:
            t_edges.add(rack.t_edge)
            assert k * 625 < rack.t_edge <= (k + 1) * 625
        if cross:
            crossings += 1
            assert cap % fw.board.counts_per_rev == fw.board.index_count
        last = rack.cnt
    assert rack.steer_deg() > 1.0 and crossings > 0 and len(t_edges) > 10


def test_plants(fw) -> None:
    assert isinstance(make_drive_plant(fw, "calibrated", 1e-3), CalibratedRack)
    test = make_drive_plant(fw, "test", 1e-3, seed=3)
    assert type(test).__name__ == "ScalarRack" and abs(test.steer_deg()) > 0
    with pytest.raises(ValueError):
        make_drive_plant(fw, "nope", 1e-3)
    # rack parameters: the calibrated rack with those physics (annfw sim eps --no-stribeck / --no-end-stops)
    p = EpsRackParams.from_board(fw.board, stribeck=False)
    rack = make_drive_plant(fw, p, 1e-3)
    assert isinstance(rack, CalibratedRack) and rack.p is p


def test_cli_firmware_sim_without_stribeck_or_end_stops() -> None:
    import json

    from tests.conftest import annfw

    figs = {}
    for flags in ((), ("--no-stribeck",), ("--no-end-stops",)):
        res = annfw("sim", "eps", "--scenario", "step:+10", "--json", *flags)
        assert res.returncode == 0, res.stderr
        figs[flags] = json.loads(res.stdout.strip().splitlines()[-1])
    # the Stribeck term decides the end of the step; the stops, 36 deg away, do not
    assert figs[("--no-stribeck",)] != figs[()]
    assert figs[("--no-end-stops",)] == figs[()]


def test_the_trajectory_is_the_period_records(fw) -> None:
    """simulate_drive is DrivePeriods.prepare period after period (what run_drive_pil sends and expects)."""
    ref, _ = scenario_reference("step:+10", fw.board.loop_hz, 0.5, 0.1)
    tr = simulate_drive(BOARD, None, ref, keep_records=True)
    per = DrivePeriods(fw)
    q = per.quantise(ref)
    for kc in range(len(ref)):
        rec = per.prepare(kc, q[kc])
        assert rec["words"] == tr.words[kc] and rec["want"] == tr.want[kc]
        assert rec["steer"] == tr.steer_deg[kc] and rec["state"] == tr.state[kc]


def test_pid_firmware_on_the_calibrated_rack(fw) -> None:
    """The bit-exact PID firmware on the calibrated rack: aligned, homed and in RUN before the step; rise and
    settling time within +-25 % of Table 3 (the overshoot and the steady-state error: docs/plants.md)."""
    paper = {k: (PAPER_TABLE3["step:+10"][k] + PAPER_TABLE3["step:-10"][k]) / 2
             for k in ("rise_time_s", "settling_time_s")}
    figs = []
    settle = default_settle_s(fw.board)   # the board's alignment + 0.5 s in RUN (1 s at align_ms = 200)
    k = int(round(settle * 400.0))
    for spec in ("step:+10", "step:-10"):
        ref, sc = scenario_reference(spec, 400.0, settle)
        tr = simulate_drive(BOARD, None, ref)
        assert (tr.state[k - 100:] == 3).all()
        assert abs(tr.steer_deg[k - 1]) < 0.5
        m = drive_metrics(tr, sc, 400.0, settle)
        assert 0 < m["steady_state_error_pct"] < 10 and m["overshoot_pct"] < 6
        figs.append(m)
    for k, v in paper.items():
        avg = (figs[0][k] + figs[1][k]) / 2
        assert abs(avg - v) <= 0.25 * v, (k, avg, v)


def test_calibrated_rack_is_step_phases_on_any_outputs(fw) -> None:
    """The inlined phase path of CalibratedRack.step (trapezoid, diode clamps, open phases) is
    EpsRack.step_phases bit for bit on every phase code (coast, brake, guard entries, one, two or three
    phases floating) and random duties, from a spinning rack."""
    dt = 1 / 1600
    rack = CalibratedRack(fw, dt)
    ref = EpsRack(EpsRackParams.from_board(fw.board))
    rng = np.random.default_rng(11)
    fw_to_phase = {0: Phase.FLOAT, 1: Phase.PWM, 2: Phase.LOW, 3: Phase.FLOAT}
    codes = [1 | 2 << 2, 1 | 2 << 4, 1 << 2 | 2 << 4, 2 | 1 << 2, 2 | 1 << 4, 1 << 4 | 2 << 2]
    stops = 0
    for k in range(2400):
        e = math.degrees(ref.electrical_angle_rad)
        if k < 300 or rng.random() < 0.5 or k >= 1500:
            code = codes[int(((e - 30) % 360) // 60)]
        else:
            code = int(rng.integers(0, 64))
        duty = 2400 if 1500 <= k < 2000 else int(rng.integers(0, 2401))   # then into the end stop
        if k >= 2200:
            code = 2 | 2 << 2 | 2 << 4 if k < 2300 else 0    # brake off the stop, then coast
        rack.step(code, duty)
        ref.step_phases([fw_to_phase[(code >> 2 * x) & 3] for x in range(3)], [duty / 2400] * 3, dt)
        s, r = rack.rack.state, ref.state
        assert (s.theta_m, s.omega_m, s.theta_s, s.omega_s, s.stuck, s.motor_stuck, list(s.i_abc)) == \
            (r.theta_m, r.omega_m, r.theta_s, r.omega_s, r.stuck, r.motor_stuck, list(r.i_abc)), k
        assert rack.rack.torque_m == ref.torque_m and rack.rack.t == ref.t, k
        stops += r.omega_m == 0.0
    assert stops > 10


@pytest.mark.parametrize("plant", ["calibrated", "test"])
def test_scalar_fast_step_gives_the_numpy_records(fw, plant) -> None:
    """DrivePeriods with its default scalar fast step and with the numpy reference (fast_step=None):
    the same PIL period records and the same output records, period for period."""
    ref, _ = scenario_reference("step:+10", fw.board.loop_hz, 0.5, 0.3)
    a, b = DrivePeriods(fw, 4, plant, 2), DrivePeriods(fw, 4, plant, 2, fast_step=None)
    for kc, r in enumerate(a.quantise(ref)):
        ra, rb = a.prepare(kc, r), b.prepare(kc, r)
        assert ra == rb, kc


def test_calibrated_rack_with_a_centring_peak_is_step_phases(fw) -> None:
    """A centring peak is not inlined: CalibratedRack then takes EpsRack's mechanics, still bit for bit."""
    from dataclasses import replace

    p = replace(EpsRackParams.from_board(fw.board), centring_peak_deg=2.0, centring_fall=0.5, centring_fall_deg=3.0)
    dt = 1 / 1600
    rack, ref = CalibratedRack(fw, dt, params=p), EpsRack(p)
    code = 1 | 2 << 2
    for k in range(1200):
        e = math.degrees(ref.electrical_angle_rad)
        codes = [1 | 2 << 2, 1 | 2 << 4, 1 << 2 | 2 << 4, 2 | 1 << 2, 2 | 1 << 4, 1 << 4 | 2 << 2]
        code = codes[int(((e - 30) % 360) // 60)]
        rack.step(code, 900)
        ref.step_phases([{0: Phase.FLOAT, 1: Phase.PWM, 2: Phase.LOW}[(code >> 2 * x) & 3] for x in range(3)],
                        [900 / 2400] * 3, dt)
        assert (rack.rack.state.theta_m, rack.rack.state.omega_m) == (ref.state.theta_m, ref.state.omega_m), k
    assert abs(ref.steering_angle_deg) > 2.0   # the rack went past the peak
