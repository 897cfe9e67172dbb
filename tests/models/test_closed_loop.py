"""Closed loop on the simulated rack: calibration against 000 Table 3, nonlinear parts, scenarios, CLI."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest

from annfw.cli import main
from annfw.errors import InputError
from annfw.models import metrics
from annfw.models.closed_loop import (
    ROBUSTNESS_CASES,
    Perturbation,
    parse_scenario,
    run_closed_loop,
    run_scenario,
)
from annfw.models.eps_rack import EpsRack, EpsRackParams
from annfw.models.pid_float import PidFloat

# 000_3e97e16e7bdeaa94.txt, Table 3 (PID, +-10 deg steps)
TABLE3 = {
    "+10": {"rise_time_s": 0.155, "settling_time_s": 0.307, "steady_state_error_pct": 2.1, "overshoot_pct": 3.6},
    "-10": {"rise_time_s": 0.155, "settling_time_s": 0.310, "steady_state_error_pct": 1.2, "overshoot_pct": 3.3},
}
STEP_KEYS = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_pct")
PAPER_SINE_LAG_S = 0.0425  # 000 Sec. II-B, Fig. 4(b)


def step_figures(params=None, pert=None):
    out = {}
    for name in ("+10", "-10"):
        _, m = run_scenario(f"step:{name}", PidFloat(), params=params, perturbation=pert)
        out[name] = m
    return out


@pytest.fixture(scope="module")
def nominal():
    return step_figures()


@pytest.mark.parametrize("key", STEP_KEYS)
def test_calibration_table3_average_within_25pct(nominal, key):
    sim = (nominal["+10"][key] + nominal["-10"][key]) / 2
    paper = (TABLE3["+10"][key] + TABLE3["-10"][key]) / 2
    assert abs(sim - paper) <= 0.25 * paper, (key, sim, paper)


def test_calibration_is_symmetric_and_coulomb_asymmetry_is_available(nominal):
    # calibrated without direction asymmetry (docs/plants.md: every asymmetric
    # Coulomb split tried pulled the averages away from Table 3)
    for k in STEP_KEYS:
        assert nominal["+10"][k] == pytest.approx(nominal["-10"][k], rel=0.02, abs=1e-3)
    p = EpsRackParams()
    skew = replace(p, coulomb_pos_nm=1.2 * p.coulomb_pos_nm, coulomb_neg_nm=0.8 * p.coulomb_neg_nm)
    f = step_figures(skew)
    assert f["+10"]["steady_state_error_pct"] != pytest.approx(f["-10"]["steady_state_error_pct"], rel=0.05)


def test_sine_lag_documented_gap():
    # The calibrated rack lags the 0.5 Hz +-10 deg sine by about 0.14 s, not the
    # paper's 0.0425 s (docs/plants.md explains why the step calibration and this
    # lag conflict for the paper's PID gains).  This pins the reported gap.
    _, m = run_scenario("sine:0.5:10", PidFloat())
    assert PAPER_SINE_LAG_S < m["lag_s"] < 4 * PAPER_SINE_LAG_S
    assert m["lag_s"] == pytest.approx(0.142, abs=0.01)
    assert m["rms_error_deg"] < 4.0


def _changed(a, b, rel=0.05):
    """True if any step figure differs by more than ``rel`` (relative to the larger)."""
    for k in STEP_KEYS:
        x, y = a[k], b[k]
        if abs(x - y) > rel * max(abs(x), abs(y), 1e-9):
            return True
    return False


def test_switching_off_stribeck_changes_the_closed_loop(nominal):
    off = step_figures(replace(EpsRackParams(), stribeck=False))
    assert _changed(nominal["+10"], off["+10"]) or _changed(nominal["-10"], off["-10"])


def test_end_stops_matter_in_a_scenario_that_reaches_them():
    p = EpsRackParams()
    _, with_stops = run_scenario("step:+50", PidFloat(), params=p)
    res_free, free = run_scenario("step:+50", PidFloat(), params=replace(p, end_stops=False))
    assert with_stops["steady_state_error_pct"] == pytest.approx(100 * 4 / 50, abs=0.5)  # held at 46 deg
    assert res_free.y_true.max() > 46.0  # without the stops the rack swings past them
    assert _changed(with_stops, free, rel=0.2)


def test_robustness_cases_change_figures_and_are_deterministic(nominal):
    names = [c.name for c in ROBUSTNESS_CASES]
    assert names[0] == "nominal" and len(set(names)) == len(names)
    plus = step_figures(pert=Perturbation("f", friction=1.2))
    assert _changed(nominal["+10"], plus["+10"], rel=0.02)
    heavy = step_figures(pert=Perturbation("j", inertia=1.2))
    assert _changed(nominal["+10"], heavy["+10"], rel=0.02)


def test_extra_delay_shifts_the_command_by_one_sample():
    p = replace(EpsRackParams(), coulomb_pos_nm=0.0, coulomb_neg_nm=0.0, static_nm=0.0)
    a = run_closed_loop(EpsRack(p), PidFloat(), np.full(200, 60.0))
    b = run_closed_loop(EpsRack(p), PidFloat(), np.full(200, 60.0), extra_delay=1)
    assert a.y_meas[1] > 0 and b.y_meas[1] == 0.0  # nothing applied during the first period
    assert not np.allclose(a.y_meas, b.y_meas)


def test_encoder_noise_is_seeded():
    p = EpsRackParams()
    r = np.full(200, 10.0)
    a = run_closed_loop(EpsRack(p), PidFloat(), r, encoder_noise_counts=2.0, seed=1)
    b = run_closed_loop(EpsRack(p), PidFloat(), r, encoder_noise_counts=2.0, seed=1)
    c = run_closed_loop(EpsRack(p), PidFloat(), r, encoder_noise_counts=2.0, seed=2)
    np.testing.assert_array_equal(a.y_meas, b.y_meas)
    assert not np.array_equal(a.y_meas, c.y_meas)
    # the measurement stays on the encoder grid
    counts = a.y_meas / p.deg_per_count
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-6)


def test_reference_function_and_array_agree():
    p = EpsRackParams()
    sc = parse_scenario("sine:1:5")
    a = run_closed_loop(EpsRack(p), PidFloat(), sc.reference, duration=1.0)
    b = run_closed_loop(EpsRack(p), PidFloat(), sc.reference(np.arange(400) / 400.0))
    np.testing.assert_array_equal(a.y_meas, b.y_meas)
    assert len(a.t) == 400


def test_six_step_drive_closes_the_loop_like_the_fast_path():
    _, fast = run_scenario("step:+10", PidFloat(), duration=0.6)
    _, six = run_scenario("step:+10", PidFloat(), duration=0.6, six_step=True)
    assert six["rise_time_s"] == pytest.approx(fast["rise_time_s"], rel=0.15)


# ------------------------------------------------------------------ PID
def test_pid_proportional_and_integral_parts():
    c = PidFloat(k3=0.0)
    u0 = c.step(10.0, 0.0)
    assert u0 == pytest.approx(0.113 * 10 + 2.016 * 10 / 400)
    u1 = c.step(10.0, 0.0)
    assert u1 - u0 == pytest.approx(2.016 * 10 / 400)


def test_pid_output_limit_and_anti_windup():
    c = PidFloat(k3=0.0)
    for _ in range(4000):  # 10 s at 60 deg error: the integral alone would reach 1210 V
        u = c.step(60.0, 0.0)
    assert u == 12.0
    # conditional integration stops the integral where P + I reaches the limit
    assert c.integral == pytest.approx(12.0 - 0.113 * 60)
    # so the output leaves the limit as soon as the error drops
    assert c.step(50.0, 0.0) < 12.0
    c2 = PidFloat(k3=0.0, u_max=5.0, u_min=-5.0)
    assert c2.step(-1000.0, 0.0) == -5.0


def test_pid_derivative_on_measurement_has_no_reference_kick():
    c = PidFloat(k1=0.0, k2=0.0, k3=1.0)
    assert c.step(10.0, 0.0) == 0.0  # reference step, measurement still: no D
    u = c.step(10.0, 1.0)  # measurement moves: D opposes it
    assert u < 0
    c.reset()
    assert c.integral == 0.0 and c.step(0.0, 5.0) == 0.0


# ------------------------------------------------------------ scenarios
@pytest.mark.parametrize("text,kind,amp,freq", [
    ("step:+10", "step", 10.0, 0.0), ("step:-10", "step", -10.0, 0.0), ("sine:0.5:10", "sine", 10.0, 0.5),
])
def test_parse_scenarios(text, kind, amp, freq):
    sc = parse_scenario(text)
    assert (sc.kind, sc.amplitude, sc.freq_hz) == (kind, amp, freq)


def test_sine_amplitude_is_the_peak():
    sc = parse_scenario("sine:0.5:10")
    r = sc.reference(np.arange(800) / 400)
    assert r.max() == pytest.approx(10.0) and r.min() == pytest.approx(-10.0)
    assert sc.default_duration == 4.0 and parse_scenario("step:-10").default_duration == 2.0


@pytest.mark.parametrize("text", ["step", "step:", "step:abc", "step:0", "sine:0.5", "sine:-1:10", "sine:x:1",
                                  "ramp:1", "step:1:2", "sine:nan:1"])
def test_bad_scenarios_raise_input_error(text):
    with pytest.raises(InputError) as ei:
        parse_scenario(text)
    assert ei.value.field == "--scenario"


def test_csv_scenario(tmp_path):
    f = tmp_path / "ref.csv"
    f.write_text("# my rack\ntime_s,r_deg\n0,0\n0.5,5\n1.0,-5\n")
    sc = parse_scenario(f"csv:{f}")
    assert sc.default_duration == 1.0
    np.testing.assert_array_equal(sc.reference(np.array([0.0, 0.49, 0.5, 0.99, 2.0])), [0, 0, 5, 5, -5])
    res, m = run_scenario(sc, PidFloat())
    assert len(res.t) == 400 and math.isfinite(m["rms_error_deg"])


@pytest.mark.parametrize("body,column", [
    ("t,r_deg\n0,1\n1,2\n", "time_s"),
    ("time_s,angle\n0,1\n1,2\n", "r_deg"),
    ("time_s,r_deg\n0,1\n1,x\n", "r_deg"),
    ("time_s,r_deg\n0,1\n0,2\n", "time_s"),
    ("time_s,r_deg\n0,1\n", "time_s"),
])
def test_bad_csv_names_file_and_column(tmp_path, body, column):
    f = tmp_path / "bad.csv"
    f.write_text(body)
    with pytest.raises(InputError) as ei:
        parse_scenario(f"csv:{f}")
    assert ei.value.file == str(f) and ei.value.field == column


# ------------------------------------------------------------------ CLI
def test_cli_sim_json_last_line(capsys):
    assert main(["sim", "eps", "--scenario", "step:-10", "--float", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert set(doc) == set(metrics.METRIC_KEYS)
    assert doc["lag_s"] is None and doc["rise_time_s"] > 0


def test_cli_sim_sine_and_plot(tmp_path, capsys):
    png = tmp_path / "s.png"
    assert main(["sim", "eps", "--scenario", "sine:1:5", "--duration", "2", "--json", "--plot", str(png)]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["lag_s"] > 0 and doc["rise_time_s"] is None
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_cli_sim_board_none_uses_plant_defaults(capsys):
    assert main(["sim", "eps", "--scenario", "step:+50", "--board", "none", "--float", "--json"]) == 0
    a = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["sim", "eps", "--scenario", "step:+50", "--float", "--json"]) == 0  # board: stop 0.5 deg out
    b = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert a["steady_state_error_pct"] == pytest.approx(8.0, abs=0.2)
    assert b["steady_state_error_pct"] == pytest.approx(7.0, abs=0.2)


def test_cli_sim_bad_input_exit_2(tmp_path, capsys):
    assert main(["sim", "eps", "--scenario", "wobble:3"]) == 2
    f = tmp_path / "r.csv"
    f.write_text("time_s,r\n0,1\n")
    assert main(["sim", "eps", "--scenario", f"csv:{f}"]) == 2
    err = capsys.readouterr().err
    assert str(f) in err and "r_deg" in err
    assert main(["sim", "eps", "--scenario", "step:+10", "--controller", "nope.json"]) == 2
    assert main(["sim", "eps", "--scenario", "step:+10", "--board", str(tmp_path / "missing.toml")]) == 2
    assert main(["sim", "eps", "--scenario", "step:+10", "--encoder-noise", "-1"]) == 2
