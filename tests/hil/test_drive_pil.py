"""PIL against the simulated target that runs the generated composed drive (C), closed loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annfw.hil.drive_sim import run_period
from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil
from annfw.hil.link import ExpectedIdentity, LinkSession
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import SerialMessageTransport, SerialTransport
from annfw.models.board import load_board

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
# the periods before RUN (arming, the board's alignment, homing): 84 at align_ms = 200
RUN_AT = run_period(load_board(BOARD))


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("sim_drive"))


def _pil(exe: Path, steps: int):
    with SimTarget([str(exe)], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        try:
            ident = s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)))
            assert (len(ident.inputs), len(ident.outputs)) == (8, 4)
            ref = np.where(np.arange(steps) >= RUN_AT + 36, 10.0, 0.0)
            return run_drive_pil(s, BOARD, ref), s.summary()
        finally:
            s.close()


def test_closed_loop_pil_is_bit_exact(sim_drive) -> None:
    res, link = _pil(sim_drive, RUN_AT + 116)
    assert res.events == (RUN_AT + 116) * 5
    assert res.mismatches == 0, res.first_mismatch
    assert link["crc_errors"] == 0 and link["timeouts"] <= 3, link  # late replies on a loaded machine: retried
    assert 3 in res.state  # the supervisor reached RUN (aligned, homed) through the link


def test_patched_constant_in_generated_c_is_caught(tmp_path) -> None:
    def patch(src: Path) -> None:
        f = src / "annfw_drive.c"
        text = f.read_text()
        assert "#define ALIGN_U          4096" in text
        f.write_text(text.replace("#define ALIGN_U          4096", "#define ALIGN_U          4097"))

    exe = build_sim_drive(BOARD, tmp_path, patch=patch)
    res, _ = _pil(exe, 40)
    assert res.mismatches > 0
    fm = res.first_mismatch
    assert fm is not None and fm["event"] in ("control_step", "commutation_step")
    assert fm["target"] != fm["reference"]


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_sim_drive_source_is_strict_c99(sim_drive, cc, tmp_path) -> None:
    import shutil
    import subprocess

    from .conftest import LINK_DIR, STRICT

    if shutil.which(cc) is None:
        pytest.skip(f"{cc} not installed")
    r = subprocess.run([cc, *STRICT, f"-I{sim_drive.parent / 'src'}", f"-I{LINK_DIR}", "-c",
                        str(LINK_DIR / "sim_drive.c"), "-o", str(tmp_path / "sd.o")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr


def test_target_reset_mid_session_is_resynchronised(sim_drive, tmp_path) -> None:
    from annfw.hil.recording import Recording, read_csv

    with SimTarget([str(sim_drive)], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        rec = Recording(tmp_path)
        try:
            s.handshake()
            ref = np.where(np.arange(160) >= 100, 5.0, 0.0)
            res = run_drive_pil(s, BOARD, ref, recording=rec,
                                hook=lambda k: st.restart() if k == 60 else None)
        finally:
            s.close()
            rec.close(stats=s.summary())
    assert res.resyncs == 1 and s.counters.resets + s.counters.timeouts >= 1
    assert res.mismatches == 0, res.first_mismatch  # the reference restarted with the target
    header, rows = read_csv(tmp_path / "session.csv")
    assert [r[-1] for r in rows].count("reset") + [r[-1] for r in rows].count("idle") == 1
    assert len(rows) == 159  # the period the reset hit is the gap
