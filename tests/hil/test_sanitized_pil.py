"""One PIL session against the simulated drive built with AddressSanitizer and UBSan
(``annfw hil --sim --sanitize``), and ``$CC`` for the simulated drive's build."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from annfw.cli import main
from annfw.codegen import build
from annfw.errors import BuildError
from annfw.hil.drive_sim import run_period
from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil
from annfw.hil.link import ExpectedIdentity, LinkSession
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import SerialMessageTransport, SerialTransport
from annfw.models.board import load_board

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"


@pytest.fixture(scope="module")
def sanitized_drive(tmp_path_factory) -> Path:
    try:
        exe = build_sim_drive(BOARD, tmp_path_factory.mktemp("sim_drive_san"), sanitize=True)
    except BuildError as exc:
        pytest.fail(f"the sanitized simulated drive does not build (run scripts/bootstrap.sh): {exc}")
    syms = subprocess.run(["nm", str(exe)], capture_output=True, text=True).stdout
    assert "__asan_init" in syms and "__ubsan_handle" in syms
    return exe


def test_sanitized_pil_session(sanitized_drive, capfd) -> None:
    """Arming, alignment, homing and a +10 deg step in RUN, every record bit-exact, and the
    target still alive at the end: no sanitizer report aborted it."""
    steps = run_period(load_board(BOARD)) + 400
    ref = np.where(np.arange(steps) >= steps - 360, 10.0, 0.0)
    with SimTarget([str(sanitized_drive)], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        try:
            s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)))
            res = run_drive_pil(s, BOARD, ref)
            link = s.summary()
        finally:
            s.close()
        alive = st.proc.poll() is None
    assert res.control_steps == steps and res.mismatches == 0 and res.resyncs == 0, res.first_mismatch
    assert link["resets"] == 0 and link["timeouts"] <= 3, link  # late replies on a loaded machine: retried
    assert alive
    assert abs(res.steer_deg[-1] - 10.0) < 1.0
    err = capfd.readouterr().err
    assert "Sanitizer" not in err and "runtime error" not in err, err[-3000:]


def test_hil_sim_sanitize_options(tmp_path, capsys, monkeypatch) -> None:
    assert main(["hil", "--sim", "--sanitize", "--target", "qemu-m4", "--mode", "pil"]) == 2
    assert "--sanitize" in capsys.readouterr().err
    monkeypatch.setenv("CC", str(tmp_path / "no-cc"))
    assert main(["hil", "--sim", "--mode", "pil"]) == 2
    assert "names no executable" in capsys.readouterr().err


def test_sim_drive_honours_cc(tmp_path, monkeypatch) -> None:
    real = shutil.which("gcc") or shutil.which("clang")
    if real is None:
        pytest.skip("no host C compiler")
    log = tmp_path / "cc.log"
    w = tmp_path / "my-cc"
    w.write_text(f"#!/bin/sh\necho \"$@\" >> '{log}'\nexec '{real}' \"$@\"\n")
    w.chmod(0o755)
    monkeypatch.setenv("CC", str(w))
    assert build.host_cc() == str(w)
    exe = build_sim_drive(BOARD, tmp_path / "b")
    assert exe.is_file() and "sim_drive.c" in log.read_text()
