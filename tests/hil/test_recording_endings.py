"""``annfw hil --record``: the sidecar says how every session ended (issue 11, "Honest recordings").

complete, SIGINT (exit 130, "interrupted"), SIGTERM of the harness (exit 143, "interrupted"), SIGKILL of the target ("failed", naming it), an abort
with 0 rows, a failed build, and a full disk (RLIMIT_FSIZE: writes past it fail with EFBIG): each
time ``rows`` equals the CSV's data rows and the CSV ends with a full line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from annfw.cli import main

ROOT = Path(__file__).resolve().parents[2]
SHORT = ["--scenario", "step:+10", "--settle", "0.1", "--duration", "0.2"]   # 120 control periods
LONG = ["--scenario", "step:+10", "--duration", "60"]


def _sidecar(d: Path) -> dict:
    return json.loads((d / "session.json").read_text())


def _csv_rows(d: Path) -> int:
    text = (d / "session.csv").read_text()
    assert text == "" or text.endswith("\n"), f"torn last line {text[-60:]!r}"
    return max(0, len(text.splitlines()) - 1)


def _check(d: Path, status: str) -> dict:
    m = _sidecar(d)
    assert m["status"] == status, m
    assert m["rows"] == _csv_rows(d), (m["rows"], _csv_rows(d))
    assert isinstance(m["link"], dict) and "reason" in m
    return m


def _annfw(args: list[str], **kw) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "annfw", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT, **kw)


def _wait_rows(d: Path, p: subprocess.Popen, n_bytes: int = 4000, timeout: float = 60.0) -> None:
    deadline = time.monotonic() + timeout
    f = d / "session.csv"
    while time.monotonic() < deadline:
        if f.exists() and f.stat().st_size > n_bytes:
            return
        assert p.poll() is None, p.communicate()
        time.sleep(0.05)
    raise AssertionError("no rows recorded in time")


def _children(pid: int) -> list[int]:
    kids = []
    for t in os.listdir(f"/proc/{pid}/task"):
        try:
            kids += [int(x) for x in Path(f"/proc/{pid}/task/{t}/children").read_text().split()]
        except OSError:
            pass
    return kids


def test_complete(tmp_path, capsys) -> None:
    rc = main(["hil", "--sim", "--mode", "pil", *SHORT, "--record", str(tmp_path), "--json"])
    assert rc == 0
    m = _check(tmp_path, "complete")
    assert m["reason"] is None and m["rows"] == 120 and m["link"]["frames_sent"] >= 120


def test_sigint_is_interrupted_with_every_row_counted(tmp_path) -> None:
    # its own process group, as a terminal's Ctrl-C: the target gets the SIGINT too
    p = _annfw(["hil", "--sim", "--mode", "pil", *LONG, "--record", str(tmp_path)], start_new_session=True)
    try:
        _wait_rows(tmp_path, p)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    m = _check(tmp_path, "interrupted")
    assert m["reason"].startswith("SIGINT") and 0 < m["rows"] < 24_000


def test_sigterm_of_the_harness_is_interrupted_not_lost(tmp_path) -> None:
    """SIGTERM to the harness alone (a service manager stopping it): the session ends as on Ctrl-C,
    the sidecar says interrupted / SIGTERM with every row counted, exit 143; the target goes with it."""
    p = _annfw(["hil", "--sim", "--mode", "pil", *LONG, "--record", str(tmp_path)])
    try:
        _wait_rows(tmp_path, p)
        target = [c for c in _children(p.pid) if Path(f"/proc/{c}/comm").read_text().strip() == "sim_drive"]
        os.kill(p.pid, signal.SIGTERM)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 143, err
    assert "Traceback" not in err and "terminated (SIGTERM)" in err
    m = _check(tmp_path, "interrupted")
    assert m["reason"] == "SIGTERM" and 0 < m["rows"] < 24_000
    time.sleep(0.2)
    assert not [t for t in target if Path(f"/proc/{t}").exists()
                and Path(f"/proc/{t}/stat").read_text().split()[2] != "Z"], "the target outlived the harness"


@pytest.mark.parametrize("mode", ["pil", "stream"])
def test_sigkill_of_the_target_fails_naming_it(tmp_path, mode) -> None:
    """PIL notices at its next request; stream at its next setpoint write (a port error, not a traceback)."""
    p = _annfw(["hil", "--sim", "--mode", mode, *LONG, "--record", str(tmp_path)])
    try:
        _wait_rows(tmp_path, p)
        target = [c for c in _children(p.pid) if Path(f"/proc/{c}/comm").read_text().strip() == "sim_drive"]
        assert len(target) == 1
        os.kill(target[0], signal.SIGKILL)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 4, err   # the link failed
    assert "Traceback" not in err and "the target was killed by SIGKILL" in err
    m = _check(tmp_path, "failed")
    assert "the target was killed by SIGKILL" in m["reason"] and m["rows"] > 0


def test_abort_with_0_rows(c_target, tmp_path, capsys) -> None:
    """The C test target's identity is not the shipped board's: refused before the first step."""
    rc = main(["hil", "--sim", "--target-cmd", f"{c_target} serve", "--mode", "pil", "--steps", "50",
               "--record", str(tmp_path)])
    assert rc != 0
    m = _check(tmp_path, "failed")
    assert m["rows"] == 0 and "board sha256" in m["reason"] and m["link"]["frames_sent"] >= 1


def test_failed_build(tmp_path, monkeypatch, capsys) -> None:
    from annfw.errors import BuildError
    from annfw.hil import drive_target

    def broken(*a, **kw):
        raise BuildError("building the simulated drive failed:\nsim_drive.c:1: error: ...")

    monkeypatch.setattr(drive_target, "build_sim_drive", broken)
    assert main(["hil", "--sim", "--mode", "pil", *SHORT, "--record", str(tmp_path)]) == 3
    m = _check(tmp_path, "failed")
    assert m["rows"] == 0 and m["reason"] == "building the simulated drive failed: ..."


FULL_DISK = r"""
import resource, signal, sys
from annfw.hil import drive_target

build = drive_target.build_sim_drive

def build_then_fill_the_disk(*a, **kw):
    exe = build(*a, **kw)           # the compiler is not limited; the recording is
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG instead of a core dump
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
    return exe

drive_target.build_sim_drive = build_then_fill_the_disk
from annfw.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.skipif(not hasattr(__import__("signal"), "SIGXFSZ"), reason="needs RLIMIT_FSIZE / SIGXFSZ")
def test_full_disk_ends_with_a_clear_error_and_a_failed_sidecar(tmp_path) -> None:
    limit = 16384
    r = subprocess.run([sys.executable, "-c", FULL_DISK, str(limit), "hil", "--sim", "--mode", "pil", *LONG,
                        "--record", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    assert str(tmp_path / "session.csv") in r.stderr and "EFBIG" in r.stderr and "last full row" in r.stderr
    m = _check(tmp_path, "failed")
    assert m["reason"].startswith("file size limit reached (EFBIG") and "session.csv" in m["reason"]
    assert 0 < m["rows"] and (tmp_path / "session.csv").stat().st_size <= limit
