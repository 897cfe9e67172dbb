"""The encoder index in PIL and ``annfw sim eps``: the timer's index capture latch.

On a counter board the 400 Hz control step reads the index (``annfw_hal_encoder_index``) while the
pulse comes during one of the period's fast commutation steps: the timer latches the count at the
edge and holds it (with a flag) until the control step reads and clears it.  The period generator
(``annfw.hil.drive_sim.DrivePeriods``) and the simulated target (``sim_drive.c``) model that latch the
same way, so the pulse homes the encoder in both, bit for bit.  The board copy homes the steering
zero on an end stop (a long travel, many index pulses), on the calibrated rack."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

import annfw.hil.drive_target as drive_target
from annfw.codegen.cli_codegen import load_board_and_model
from annfw.hil.drive_sim import DrivePeriods, scenario_reference, simulate_drive
from annfw.codegen.firmware import plan_firmware
from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil
from annfw.hil.link import ExpectedIdentity, LinkSession
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import SerialMessageTransport, SerialTransport

ROOT = Path(__file__).resolve().parents[2]
HOMED = 0x04          # ENCODER_F_HOMED
K_FAST = 4
SETTLE = 1.6          # end-stop homing on the calibrated rack: RUN from period ~535


@pytest.fixture(scope="module")
def board(tmp_path_factory) -> Path:
    src = (ROOT / "models" / "eps_rack.toml").read_text()
    assert 'homing = "absolute"' in src and "index = true" in src
    p = tmp_path_factory.mktemp("index_board") / "eps_rack_endstop.toml"
    p.write_text(src.replace('homing = "absolute"', 'homing = "end_stop"'))
    return p


@pytest.fixture(scope="module")
def ref() -> np.ndarray:
    r, _ = scenario_reference("step:+10", 400.0, SETTLE, 0.1)
    return r


@pytest.fixture(scope="module")
def periods_run(board, ref) -> dict:
    """The harness side alone, with every index edge of the rack recorded as (period, fast step)."""
    fw = plan_firmware(load_board_and_model(str(board), None, warn=False))
    per = DrivePeriods(fw, K_FAST, "calibrated", 0)
    step, edges, kc_now = per.rack.step, [], [0]
    j_now = [0]

    def rack_step(states: int, duty: int):
        cross, cap = step(states, duty)
        if cross:
            edges.append((kc_now[0], j_now[0] % K_FAST, cap))
        j_now[0] += 1
        return cross, cap

    per.rack.step = rack_step
    q = per.quantise(ref)
    homed, state = [], []
    for kc in range(len(ref)):
        kc_now[0] = kc
        rec = per.prepare(kc, q[kc])
        homed.append(bool(int(per.st["enc"]["flags"][0]) & HOMED))
        state.append(rec["state"])
    enc = {k: int(v[0]) for k, v in per.st["enc"].items()}
    return {"edges": edges, "homed": homed, "state": state, "enc": enc}


def test_the_pulse_between_control_samples_homes_the_encoder(periods_run) -> None:
    edges, homed = periods_run["edges"], periods_run["homed"]
    assert edges, "the rack must cross the index in this run"
    # pulses that fall between control samples: an edge in a fast period other than the last one is
    # never present at the control step's instant; only the latch carries it there
    between = [e for e in edges if e[1] < K_FAST - 1]
    assert between
    kc0 = edges[0][0]
    assert not any(homed[:kc0]) and all(homed[kc0:]), "the first pulse homes in its own period's control step"
    # every period with an edge hands exactly one capture (the latest) to its control step
    periods = sorted({e[0] for e in edges})
    enc = periods_run["enc"]
    assert enc["index_good"] + enc["index_bad"] == len(periods)
    assert 3 in periods_run["state"]


def _pil_with_encoder(exe: Path, board: Path, ref) -> tuple:
    with SimTarget([str(exe)], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        try:
            s.handshake(ExpectedIdentity(bytes(32), board_identity(board)))
            res = run_drive_pil(s, board, ref)
            enc = {name: s.param_get(pid).value for pid, name in ((3, "flags"), (4, "index_good"),
                                                                    (5, "index_bad"))}
            return res, enc
        finally:
            s.close()


def test_pil_sees_the_index_as_annfw_sim(board, ref, periods_run, tmp_path) -> None:
    exe = build_sim_drive(board, tmp_path)
    pil, enc = _pil_with_encoder(exe, board, ref)
    sim = simulate_drive(board, None, ref)
    assert pil.mismatches == 0, pil.first_mismatch
    assert pil.steer_deg == sim.steer_deg.tolist()
    assert pil.state == sim.state.tolist() == periods_run["state"] and 3 in pil.state
    py = periods_run["enc"]
    assert enc == {k: py[k] for k in enc}
    assert enc["flags"] & HOMED and enc["index_good"] >= 2


def test_a_target_without_the_latch_is_caught(board, ref, periods_run, tmp_path, monkeypatch) -> None:
    """sim_drive.c with the old HAL (the index only if the control step's own record has one)."""
    link = tmp_path / "link"
    shutil.copytree(drive_target.LINK_DIR, link)
    c = link / "sim_drive.c"
    text = c.read_text()
    old = "    if (!h->latched) return 0;\n    *captured = h->latch;\n    h->latched = 0u;\n    return 1;\n"
    assert old in text
    c.write_text(text.replace(old, "    *captured = h->cap;\n    return (h->hal & 1u) != 0u;\n"))
    monkeypatch.setattr(drive_target, "LINK_DIR", link)
    exe = build_sim_drive(board, tmp_path / "build")
    _, enc = _pil_with_encoder(exe, board, ref)
    py = periods_run["enc"]
    assert enc["index_good"] + enc["index_bad"] < py["index_good"] + py["index_bad"]
