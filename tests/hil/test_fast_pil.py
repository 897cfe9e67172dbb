"""The fast drive PIL path: ScalarRack is RackPlant bit for bit; period records give the
event records' trajectory with every output still compared with the reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annfw.codegen.checks.control_step import RackPlant
from annfw.codegen.cli_codegen import load_board_and_model
from annfw.hil.drive_sim import run_period
from annfw.codegen.firmware import plan_firmware
from annfw.hil.drive_target import build_sim_drive
from annfw.hil.drive_plant import ScalarRack
from annfw.models.board import load_board
from tests.hil.pil_helpers import drive_pil_on_pty

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
RUN_AT = run_period(load_board(BOARD))   # arming, the board's alignment, homing: 84 at align_ms = 200
# six-step conduction patterns (PWM/LOW pairs), brake (all LOW), coast, and odd ones
STATES = [0b000110, 0b001001, 0b011000, 0b100100, 0b100001, 0b010010, 0b101010, 0, 0b010101, 0b011001]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_scalar_rack_is_rackplant_bit_for_bit(seed) -> None:
    fw = plan_firmware(load_board_and_model(str(BOARD), warn=False))
    plant = RackPlant(fw, np.random.default_rng(seed), 1, 1.0 / fw.board.loop_hz / 4)
    rack = ScalarRack(plant)
    rng = np.random.default_rng(50 + seed)
    one = np.ones(1, dtype=bool)
    crossings = 0
    states = int(rng.choice(STATES))
    for k in range(6000):
        if k % 40 == 0:   # hold a pattern for a while so the rack moves, crosses the index, hits the stops
            states, duty = int(rng.choice(STATES)), int(rng.integers(0, plant.period + 1))
        if k % 1000 >= 600:   # and commutate for a while (a rotating field: the motor turns over)
            e = int(rack.theta_e_deg() // 60)
            states, duty = STATES[(e + 2) % 6], plant.period
        cross, cap = plant.step({"states": np.array([states]), "duty": np.array([duty])}, one)
        c2, cap2 = rack.step(states, duty)
        assert (bool(cross[0]), int(cap[0]) if cross[0] else None) == (c2, cap2 if c2 else None), k
        crossings += c2
        assert (plant.th[0], plant.w[0], plant.i[0]) == (rack.th, rack.w, rack.i), k
        assert (int(plant.cnt[0]), int(plant.t_edge[0]), int(plant.t_ticks[0])) == \
               (rack.cnt, rack.t_edge, rack.t_ticks), k
        assert int(plant.counter()[0]) == rack.counter() and float(plant.steer_deg()[0]) == rack.steer_deg()
        assert int(np.round(np.abs(plant.i) * 1000)[0]) == rack.current_ma()
    assert crossings > 0


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("sim_drive_fast"))


def _pil(exe: Path, ref, **kw):
    return drive_pil_on_pty(exe, BOARD, ref, **kw)


def test_period_records_give_the_event_trajectory(sim_drive) -> None:
    n = RUN_AT + 116
    ref = np.where(np.arange(n) >= RUN_AT + 16, 10.0, 0.0)
    ev, ev_link = _pil(sim_drive, ref, frames="event")
    per, per_link = _pil(sim_drive, ref, frames="period")
    assert ev.mismatches == 0 and per.mismatches == 0, (ev.first_mismatch, per.first_mismatch)
    assert per.events == ev.events == n * 5
    assert per_link["frames_sent"] < ev_link["frames_sent"] / 4     # one PIL_STEP per control period
    assert per.steer_deg == ev.steer_deg and per.state == ev.state
    assert 3 in per.state


def test_period_records_catch_a_patched_constant(tmp_path) -> None:
    def patch(src: Path) -> None:
        f = src / "annfw_drive.c"
        text = f.read_text()
        assert "#define ALIGN_U          4096" in text
        f.write_text(text.replace("#define ALIGN_U          4096", "#define ALIGN_U          4097"))

    res, _ = _pil(build_sim_drive(BOARD, tmp_path, patch=patch), np.zeros(12))
    assert res.mismatches > 0
    fm = res.first_mismatch
    assert fm is not None and fm["target"] != fm["reference"]
    assert fm["event"] in ("control_step", "commutation_step")
