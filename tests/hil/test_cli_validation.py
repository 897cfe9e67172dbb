"""``annfw hil`` (and ``annfw sim eps``) bad input: exit 2, a message naming the option and what
was expected, no traceback, nothing written, and nothing generated or built (issue 11).

The suite runs as root, where permission bits do not stop a write and nothing can be mounted
read-only: read-only file systems are injected (EROFS from ``os.open`` / ``os.mkdir``)."""

from __future__ import annotations

import errno
import os
import subprocess
import sys
from pathlib import Path

import pytest

from annfw.cli import main


# (arguments after "annfw hil --sim --mode pil", the option the message names, what it says was expected)
HIL_CASES = [
    (["--fault-rate", "2"], "--fault-rate", "in [0, 0.5]"),
    (["--fault-rate", "-0.5"], "--fault-rate", "in [0, 0.5]"),
    (["--fault-rate", "nan"], "--fault-rate", "in [0, 0.5]"),
    (["--duration", "nan"], "--duration", "in (0, 3600]"),
    (["--duration", "inf"], "--duration", "in (0, 3600]"),
    (["--duration", "1e7"], "--duration", "in (0, 3600]"),       # was 29.8 GiB of reference
    (["--duration", "-5"], "--duration", "in (0, 3600]"),        # was exit 0, no scenario run
    (["--duration", "0"], "--duration", "in (0, 3600]"),
    (["--settle", "-1"], "--settle", "in [0, 600]"),
    (["--settle", "1e9"], "--settle", "in [0, 600]"),            # was 2.9 TiB
    (["--settle", "nan"], "--settle", "in [0, 600]"),
    (["--scenario", "step:1e308"], "--scenario", "within +-93 deg"),
    (["--scenario", "step:nan"], "--scenario", "must be finite"),
    (["--scenario", "step:0"], "--scenario", "non-zero"),
    (["--scenario", "sine:1e9:10"], "--scenario", "below 200 Hz"),
    (["--scenario", "sine:200:10"], "--scenario", "below 200 Hz"),
    (["--scenario", "sine:1:500"], "--scenario", "within +-93 deg"),
    (["--scenario", "sine:0.0001:10"], "--scenario", "3600 s limit"),  # two periods: 20000 s
    (["--scenario", "wobble:3"], "--scenario", "expected step:ANGLE"),
    (["--timeout", "0"], "--timeout", "in (0, 60]"),
    (["--timeout", "nan"], "--timeout", "in (0, 60]"),
    (["--retries", "-1"], "--retries", "in [0, 100]"),
    (["--retries", "1.5"], "--retries", "in [0, 100]"),
    (["--node", "8"], "--node", "in [0, 7]"),
    (["--steps", "0"], "--steps", "in [1, 100000000]"),
    (["--seconds", "-1"], "--seconds", "in (0, 3600]"),
    (["--signals", "13"], "--signals", "in [1, 12]"),
    (["--baud", "0"], "--baud", "in [1, 100000000]"),
    (["--seed", "-1"], "--seed", "in [0, 4294967295]"),
]

SIM_CASES = [   # annfw sim eps: the same scenario limits
    (["--scenario", "step:1e308"], "--scenario", "within +-93 deg"),
    (["--scenario", "sine:1e9:10"], "--scenario", "below 200 Hz"),
    (["--scenario", "sine:1e9:10", "--float"], "--scenario", "below 200 Hz"),
    (["--scenario", "step:+100", "--board", "none", "--float"], "--scenario", "within +-92 deg"),
    (["--scenario", "sine:0.0001:10", "--float"], "--scenario", "3600 s limit"),
    (["--scenario", "step:+10", "--duration", "1e7"], "--duration", "in (0, 3600]"),
    (["--scenario", "step:+10", "--settle", "1e9"], "--settle", "in [0, 600]"),
    (["--scenario", "step:+10", "--settle", "-1"], "--settle", "in [0, 600]"),
    (["--scenario", "step:+10", "--plot", "/nonexistent-dir/p.png"], "--plot", "is missing"),
    (["--scenario", "step:+10", "--float", "--encoder-noise", "nan"], "--encoder-noise", "in [0.0, 1000.0]"),
    (["--scenario", "step:+10", "--float", "--encoder-noise", "-2"], "--encoder-noise", "in [0.0, 1000.0]"),
    (["--scenario", "step:+10", "--float", "--seed", "-1"], "--seed", "in [0, 4294967295]"),
]


@pytest.fixture
def no_build(monkeypatch):
    """Fail the test if anything is generated or built."""
    from annfw.hil import drive_target

    def forbidden(*a, **kw):
        raise AssertionError("the target was generated or built before the arguments were checked")

    for name in ("build_sim_drive", "build_sim_drive_m4", "generate_sim_drive_sources"):
        monkeypatch.setattr(drive_target, name, forbidden)


def _run(argv: list[str], capsys) -> tuple[int, str]:
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.err + out.out


def _nothing_in(d: Path) -> None:
    assert sorted(p.name for p in d.iterdir()) == [], "something was written"


@pytest.mark.parametrize("args,option,expected", HIL_CASES, ids=[" ".join(c[0]) for c in HIL_CASES])
def test_hil_bad_argument(args, option, expected, tmp_path, monkeypatch, capsys, no_build) -> None:
    monkeypatch.chdir(tmp_path)
    rc, err = _run(["hil", "--sim", "--mode", "pil", "--record", str(tmp_path / "rec"),
                    "--plot", str(tmp_path / "p.png"), *args], capsys)
    assert rc == 2, err
    assert option in err and expected in err, err
    assert "Traceback" not in err
    _nothing_in(tmp_path)


@pytest.mark.parametrize("args,option,expected", SIM_CASES, ids=[" ".join(c[0]) for c in SIM_CASES])
def test_sim_eps_bad_argument(args, option, expected, tmp_path, monkeypatch, capsys) -> None:
    monkeypatch.chdir(tmp_path)
    rc, err = _run(["sim", "eps", "--plot", str(tmp_path / "p.png"), *args], capsys)
    assert rc == 2, err
    assert option in err and expected in err, err
    assert "Traceback" not in err
    _nothing_in(tmp_path)


def test_scenarios_within_the_limits_still_run(capsys) -> None:
    """Past the rack's stops (to test them) is allowed; so is a sine just below Nyquist."""
    from annfw.models.closed_loop import ScenarioLimits, parse_scenario

    assert parse_scenario("step:+50").amplitude == 50
    assert parse_scenario("sine:199:10").freq_hz == 199
    assert parse_scenario("sine:0.001:10").freq_hz == 0.001   # fine with a short --duration
    assert ScenarioLimits.for_board(type("B", (), {"steer_min_deg": -46.0, "steer_max_deg": 46.0,
                                                   "home_stop_offset_deg": 0.5, "loop_hz": 400.0})()
                                    ).max_angle_deg == 93.0


# ------------------------------------------------------------ output paths, checked before any work
def _record_cases(tmp_path: Path) -> list[tuple[str, str]]:
    f = tmp_path / "a_file"
    f.write_text("x")
    return [(str(f), "got an existing file"),                          # onto a file
            (str(f / "rec"), "is a file, not a directory"),             # under a non-directory
            (str(f / "deeper" / "rec"), "is a file, not a directory")]


def test_record_onto_a_file_or_under_a_non_directory(tmp_path, capsys, no_build) -> None:
    for path, expected in _record_cases(tmp_path):
        rc, err = _run(["hil", "--sim", "--mode", "pil", "--record", path], capsys)
        assert rc == 2 and "--record" in err and expected in err and path in err, err
        assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
    assert (tmp_path / "a_file").read_text() == "x"


@pytest.fixture
def read_only(tmp_path, monkeypatch):
    """tmp_path/ro on a read-only file system: creating anything under it fails with EROFS."""
    ro = tmp_path / "ro"
    ro.mkdir()
    real_open, real_mkdir = os.open, os.mkdir

    def under(path) -> bool:
        return os.path.abspath(os.fspath(path)).startswith(str(ro))

    def fake_open(path, flags, *a, **kw):
        if under(path) and flags & (os.O_CREAT | os.O_WRONLY | os.O_RDWR):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fspath(path))
        return real_open(path, flags, *a, **kw)

    def fake_mkdir(path, *a, **kw):
        if under(path):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fspath(path))
        return real_mkdir(path, *a, **kw)

    monkeypatch.setattr(os, "open", fake_open)
    monkeypatch.setattr(os, "mkdir", fake_mkdir)
    return ro


@pytest.mark.parametrize("option,sub", [("--record", "rec"), ("--record", "new/deeper"), ("--record", ""),
                                        ("--plot", "p.png"), ("--write-dbc", "annfw.dbc")])
def test_outputs_on_a_read_only_file_system(option, sub, read_only, capsys, no_build) -> None:
    path = str(read_only / sub) if sub else str(read_only)
    rc, err = _run(["hil", "--sim", "--mode", "pil", option, path], capsys)
    assert rc == 2, err
    assert option in err and "Read-only file system" in err and "Traceback" not in err, err
    assert list(read_only.iterdir()) == []


def test_plot_and_dbc_paths(tmp_path, capsys, no_build) -> None:
    for option, path, expected in (("--plot", tmp_path, "got a directory"),
                                   ("--plot", tmp_path / "missing" / "p.png", "is missing"),
                                   ("--write-dbc", tmp_path / "missing" / "a.dbc", "is missing")):
        rc, err = _run(["hil", "--sim", "--mode", "pil", option, str(path)], capsys)
        assert rc == 2 and option in err and expected in err, err
    # no link given: the DBC is not written either
    rc, err = _run(["hil", "--serial", "loop://", "--can", "virtual:x", "--write-dbc",
                    str(tmp_path / "a.dbc")], capsys)
    assert rc == 2 and "exactly one of" in err
    assert list(tmp_path.iterdir()) == []


def test_bad_record_path_from_the_command_line(tmp_path) -> None:
    """End to end, in its own interpreter: exit 2, the message, no traceback, nothing written
    (that nothing is generated or built first: ``no_build`` in the tests above)."""
    f = tmp_path / "a_file"
    f.write_text("x")
    r = subprocess.run([sys.executable, "-m", "annfw", "hil", "--sim", "--mode", "pil", "--record", str(f / "rec")],
                       capture_output=True, text=True, cwd=tmp_path, timeout=60)
    assert r.returncode == 2 and "--record" in r.stderr and "Traceback" not in r.stderr, r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]
