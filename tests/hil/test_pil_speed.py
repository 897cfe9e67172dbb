"""The encoder's M/T speed estimate in PIL: the control step gets real edge times, on both sides.

The period records answer the target's speed estimate after each control step (docs/hil-protocol.md,
period records), compared bit for bit with the reference's.  The control step reads the counter and
``t_edge``/``t_now`` itself, together, at its own instant (after the period's fast steps), and the plant
gives them as they are then, as a real timer would (docs/porting.md).  A target that drops the times
(0) is caught, and so is the old firmware fault: a speed sample that counts from the last fast step's
reading while the times are the control instant's (a 14 600 rpm spike, 730 rpm RMS)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annfw.hil.drive_sim import default_settle_s, scenario_reference, simulate_drive
from annfw.hil.drive_target import build_sim_drive
from annfw.models.board import load_board
from tests.hil.pil_helpers import drive_pil_on_pty

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
SETTLE = default_settle_s(load_board(BOARD))
SPEED_FRAC = 6   # the rack's speed format (docs/encoder.md): rpm * 2^6


def _drop_times(src: Path) -> None:
    """The target variant of the old harness: the control step's speed sample on edge times of 0."""
    f = src / "annfw_drive.c"
    s = f.read_text()
    assert s.count("annfw_hal_encoder_times(&te, &tn);") == 1
    f.write_text(s.replace("annfw_hal_encoder_times(&te, &tn);", "{ te = 0u; tn = 0u; }"))


def _stale_count(src: Path) -> None:
    """The target variant of the old firmware: the control step counts from the last fast step's counter
    reading (raw_in) while its edge times are read at the control instant."""
    f = src / "annfw_drive.c"
    s = f.read_text()
    fast = "    const uint32_t raw = annfw_hal_encoder_counter();\n"
    ctrl = "    const uint16_t raw = annfw_hal_encoder_counter();\n"
    assert s.count(fast) == 1 and s.count(ctrl) == 1
    s = s.replace(fast, fast + "    stale_raw = (uint16_t)raw;\n")
    s = s.replace(ctrl, "    const uint16_t raw = stale_raw;\n")
    s = s.replace('#include "annfw_hal.h"\n', '#include "annfw_hal.h"\nstatic uint16_t stale_raw;\n', 1)
    f.write_text(s)


class _StaleCount:
    """annfw sim's reference with the old firmware's speed fault: the control step's counter is the last fast
    step's reading, its edge times the control instant's."""

    def __init__(self, monkeypatch):
        import annfw.hil.drive_sim as ds

        orig = ds.DrivePeriods.prepare

        def prepare(self, kc, ref_q):
            cs, fs = self.drv.control_step, self.fast_step
            last = {}

            def fast(st, counter, *a):
                last["counter"] = counter
                return fs(st, counter, *a)

            def control(st, hal, m=None):
                return cs(st, dict(hal, counter=np.array([last["counter"]])), m)

            self.drv.control_step, self.fast_step = control, fast
            try:
                return orig(self, kc, ref_q)
            finally:
                self.drv.control_step, self.fast_step = cs, fs

        monkeypatch.setattr(ds.DrivePeriods, "prepare", prepare)


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("sim_drive_speed"))


def _pil(exe: Path, ref, **kw):
    return drive_pil_on_pty(exe, BOARD, ref, **kw)[0]


def _moving(speed, true_rpm, k0: int):
    est = np.asarray(speed[k0:], dtype=float) / 2.0**SPEED_FRAC
    true = np.asarray(true_rpm[k0:], dtype=float)
    return est, true


@pytest.mark.parametrize("frames", ["period", "event"])
def test_pil_speed_is_the_sim_speed_and_the_rack_speed(sim_drive, frames) -> None:
    ref, _ = scenario_reference("sine:2:8", 400.0, SETTLE, 0.5)
    pil = _pil(sim_drive, ref, frames=frames)
    sim = simulate_drive(BOARD, None, ref)
    assert pil.mismatches == 0, pil.first_mismatch
    assert pil.steer_deg == sim.steer_deg.tolist()
    # the speed (the target's, answered and compared every period with frames="period") is annfw sim's
    assert pil.speed == sim.speed.tolist()
    assert pil.true_rpm == sim.true_rpm.tolist()
    est, true = _moving(pil.speed, pil.true_rpm, int(SETTLE * 400))
    assert np.abs(true).max() > 100 and np.count_nonzero(est) > 0.9 * len(est)
    # against the rack's true motor speed: the M/T estimate over the last control period (a lag of
    # about half a period at 400 Hz) within a few rpm, 1.6 % of the peak here
    rms = float(np.sqrt(np.mean((est - true) ** 2)))
    assert rms < 0.02 * np.abs(true).max(), rms


def _sine_1_10():
    ref, _ = scenario_reference("sine:1:10", 400.0, SETTLE, 1.0)
    sim = simulate_drive(BOARD, None, ref)
    k0 = int(SETTLE * 400)
    est, true = sim.speed_rpm[k0:], sim.true_rpm[k0:]
    return est, true, float(np.sqrt(np.mean((est - true) ** 2)))


def test_sim_speed_tracks_the_rack() -> None:
    """The count and the times of the control instant: 2.2 rpm RMS (max 6.8) against a 265 rpm peak."""
    est, true, rms = _sine_1_10()
    assert np.abs(true).max() > 200
    assert rms < 0.02 * np.abs(true).max() and rms < 5.0, rms
    assert np.abs(est - true).max() < 20.0


def test_sim_speed_from_a_stale_count_is_caught(monkeypatch) -> None:
    """Counting from the last fast step's reading with the control instant's times (the old firmware): an
    edge between the two has its time but not its count.  730 rpm RMS, 14 600 rpm spikes."""
    _StaleCount(monkeypatch)
    est, true, rms = _sine_1_10()
    assert rms > 0.5 * np.abs(true).max() and np.abs(est - true).max() > 5000.0, rms


def test_a_target_counting_from_the_stale_reading_is_caught(tmp_path) -> None:
    """The old firmware on the target (its control step counts from the fast step's reading): the period
    records catch it against the reference, which reads the counter at the control instant."""
    exe = build_sim_drive(BOARD, tmp_path, patch=_stale_count)
    ref, _ = scenario_reference("sine:1:10", 400.0, SETTLE, 0.5)
    pil = _pil(exe, ref)
    assert pil.mismatches > 0, pil.first_mismatch
    assert pil.first_mismatch["event"] in ("control_step", "speed"), pil.first_mismatch


def test_a_target_dropping_the_times_is_caught(tmp_path) -> None:
    exe = build_sim_drive(BOARD, tmp_path, patch=_drop_times)
    ref, _ = scenario_reference("step:+10", 400.0, SETTLE, 0.1)
    pil = _pil(exe, ref)
    assert pil.mismatches > 0
    m = pil.first_mismatch
    assert m["event"] == "speed" and m["inputs"]["t_edge"] != 0, m
    # every other output record still matches: only the speed word shows it
    assert pil.state[-1] == 3


def test_a_reference_dropping_the_times_is_caught(sim_drive, monkeypatch) -> None:
    """The reference side dropping the times (a harness regression) is caught against the real target."""
    import annfw.hil.drive_sim as ds

    orig = ds.DrivePeriods.prepare

    def prepare(self, kc, ref_q):
        cs = self.drv.control_step

        def zero_times(st, hal, m=None):
            hal = dict(hal, t_edge=hal["t_edge"] * 0, t_now=hal["t_now"] * 0)
            return cs(st, hal, m)

        self.drv.control_step = zero_times
        try:
            return orig(self, kc, ref_q)
        finally:
            self.drv.control_step = cs

    monkeypatch.setattr(ds.DrivePeriods, "prepare", prepare)
    ref, _ = scenario_reference("step:+10", 400.0, SETTLE, 0.1)
    pil = _pil(sim_drive, ref)
    assert pil.mismatches > 0 and pil.first_mismatch["event"] == "speed", pil.first_mismatch
