"""``annfw sim eps`` and ``annfw hil --sim --mode pil`` run the same composition on the same calibrated rack:
the same trajectory, bit for bit (issue 5: "PIL trajectories identical to annfw sim")."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from annfw.cli import main
from annfw.hil.drive_sim import default_settle_s, scenario_reference, simulate_drive
from annfw.hil.drive_target import build_sim_drive
from annfw.models.board import load_board
from tests.hil.pil_helpers import drive_pil_on_pty

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
SETTLE = default_settle_s(load_board(BOARD))   # the board's alignment + 0.5 s in RUN (1 s at align_ms = 200)


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("sim_drive_identity"))


def _pil(exe: Path, ref, **kw):
    return drive_pil_on_pty(exe, BOARD, ref, **kw)[0]


@pytest.mark.parametrize("plant", ["calibrated", "test"])
def test_pil_trajectory_is_the_sim_trajectory(sim_drive, plant) -> None:
    ref, _ = scenario_reference("step:+10", 400.0, SETTLE, 0.3 if plant == "calibrated" else 0.1)
    pil = _pil(sim_drive, ref, plant=plant)
    sim = simulate_drive(BOARD, None, ref, plant=plant)
    assert pil.mismatches == 0, pil.first_mismatch
    assert pil.steer_deg == sim.steer_deg.tolist()        # float for float
    assert pil.state == sim.state.tolist() and 3 in pil.state
    assert pil.ref_deg == sim.ref_deg.tolist()


def test_annfw_sim_equals_annfw_hil_pil(capsys) -> None:
    """The two command lines, default board and controller, step:+10: the same metrics to the last bit."""
    args = ["--scenario", "step:+10", "--duration", "0.4", "--json"]
    assert main(["sim", "eps", *args]) == 0
    sim = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert main(["hil", "--sim", "--mode", "pil", *args]) == 0
    pil = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert pil["mismatches"] == 0 and pil["steps"] == round((SETTLE + 0.4) * 400)
    assert sim["rise_time_s"] is not None
    assert {k: pil[k] for k in sim} == sim
