"""``annfw hil --record DIR --format mf4`` (issue 14): an MDF4 copy of the CSV, made at the end.

Each MF4 is checked against its CSV with :func:`annfw.hil.mdf.compare_mf4` (every sample of every
column, bit for bit, units, sample counts), which is shown to catch a one-LSB difference, and read
back with asammdf independently (channels, units, the master)."""

from __future__ import annotations

import errno
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

asammdf = pytest.importorskip("asammdf")

from annfw.cli import main  # noqa: E402
from annfw.hil import mdf  # noqa: E402
from annfw.hil.mdf import compare_mf4  # noqa: E402
from annfw.hil.recording import Recording, RecordingError, read_csv  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
PIL_200 = ["--scenario", "step:+10", "--settle", "0.1", "--duration", "0.4"]   # 200 control periods at 400 Hz
LONG = ["--scenario", "step:+10", "--duration", "60"]
UNITS = {"step": "", "ref": "deg", "steer": "deg", "state": "", "u": "V", "phase_states": "",
         "mismatch": "", "speed": "rpm", "event": ""}


def _sidecar(d: Path) -> dict:
    return json.loads((d / "session.json").read_text())


def _leftovers(d: Path) -> list[str]:
    return sorted(p.name for p in d.iterdir() if p.name.startswith("."))


def _read_back(path: Path) -> tuple[dict, dict, tuple]:
    """{name: samples}, {name: unit}, (master name, unit, sync_type, timestamps) read with asammdf."""
    with asammdf.MDF(str(path)) as f:
        assert len(f.groups) == 1
        chans = f.groups[0].channels
        m = chans[f.masters_db[0]]
        vals, units = {}, {}
        for ch in chans:
            if ch is m:
                continue
            s = f.get(ch.name, group=0, raw=True)
            vals[ch.name], units[ch.name] = s.samples, s.unit
            ts = s.timestamps
        return vals, units, (m.name, m.unit, m.sync_type, ts)


# ------------------------------------------------------------------ the drive's PIL session
def test_pil_session_writes_an_mf4_equal_to_the_csv(tmp_path, capsys) -> None:
    rc = main(["hil", "--sim", "--mode", "pil", *PIL_200, "--record", str(tmp_path), "--format", "mf4", "--json"])
    assert rc == 0
    m = _sidecar(tmp_path)
    assert m["status"] == "complete" and m["rows"] == 200 and m["format"] == "mf4"
    assert m["mf4"]["status"] == "written" and m["mf4"]["file"] == "session.mf4" and m["mf4"]["rows"] == 200
    assert m["mf4"]["master"] == "t" and m["mf4"]["master_sync"] == "time"
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4") == []
    header, rows = read_csv(tmp_path / "session.csv")
    vals, units, (mname, munit, msync, ts) = _read_back(tmp_path / "session.mf4")
    # every CSV column, with its unit, and every sample (independently of compare_mf4)
    assert [h.split(" [")[0] for h in header] == list(vals) == list(UNITS)
    assert units == UNITS
    for j, name in enumerate(vals):
        col = [r[j] for r in rows]
        if name == "event":
            assert [v.decode() for v in vals[name]] == col
        elif vals[name].dtype.kind == "i":
            assert vals[name].tolist() == [int(c) for c in col]
        else:
            assert vals[name].dtype == np.float64
            assert vals[name].tobytes() == np.array([float(c) for c in col]).tobytes()
    assert vals["step"].dtype.kind == "i" and vals["steer"].dtype == np.float64
    # the master: the simulated time of each control step, step / 400 Hz
    assert (mname, munit, msync) == ("t", "s", 1)
    assert ts.tobytes() == (vals["step"] / 400.0).tobytes()
    assert _leftovers(tmp_path) == []


def test_the_check_catches_one_lsb(tmp_path) -> None:
    """compare_mf4 finds a float one ULP off, an integer one off, a changed event, a missing row."""
    with Recording(tmp_path, [("step", ""), ("steer", "deg")], meta={"loop_hz": 400.0}, fmt="mf4") as rec:
        for k in range(50):
            if k == 20:
                rec.mark_gap("reset")
            rec.row([k, round(0.1 * k - 1.7, 6)])
    csv_path, mf4 = tmp_path / "session.csv", tmp_path / "session.mf4"
    assert compare_mf4(csv_path, mf4) == []
    good = csv_path.read_text()
    lines = good.splitlines(keepends=True)
    step, steer, event = lines[31].rstrip("\n").split(",")
    one_ulp = repr(float(np.nextafter(float(steer), np.inf)))
    cases = {"steer": f"{step},{one_ulp},{event}\n", "step": f"{int(step) + 1},{steer},{event}\n"}
    for name, line in cases.items():
        csv_path.write_text("".join(lines[:31] + [line] + lines[32:]))
        problems = compare_mf4(csv_path, mf4)
        assert len(problems) == 1 and problems[0].startswith(f"{name}: row 30:"), problems
    csv_path.write_text(good.replace(",reset\n", ",watchdog\n"))
    assert [p.split(":")[0] for p in compare_mf4(csv_path, mf4)] == ["event"]
    csv_path.write_text("".join(lines[:-1]))
    assert any("50 samples, expected 49" in p for p in compare_mf4(csv_path, mf4))


def test_sigint_still_yields_an_mf4_of_the_rows_recorded(tmp_path) -> None:
    p = subprocess.Popen([sys.executable, "-m", "annfw", "hil", "--sim", "--mode", "pil", *LONG, "--record",
                          str(tmp_path), "--format", "mf4"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, cwd=ROOT, start_new_session=True)   # a terminal's Ctrl-C: the group
    try:
        deadline = time.monotonic() + 60
        f = tmp_path / "session.csv"
        while not (f.exists() and f.stat().st_size > 4000):
            assert p.poll() is None and time.monotonic() < deadline, p.communicate()
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGINT)
        _, err = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130, err
    assert "Traceback" not in err
    m = _sidecar(tmp_path)
    assert m["status"] == "interrupted" and 0 < m["rows"] < 24_000
    _, rows = read_csv(tmp_path / "session.csv")
    assert m["rows"] == len(rows) == m["mf4"]["rows"] and m["mf4"]["status"] == "written"
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4") == []
    assert _leftovers(tmp_path) == []


# ------------------------------------------------------------------ bad values, before any work
def test_invalid_format_exits_2_before_work(tmp_path, monkeypatch, capsys) -> None:
    from annfw.hil import drive_target

    def no_build(*a, **kw):
        raise AssertionError("built before the arguments were checked")

    monkeypatch.setattr(drive_target, "build_sim_drive", no_build)
    d = tmp_path / "rec"
    assert main(["hil", "--sim", "--mode", "pil", *PIL_200, "--record", str(d), "--format", "mdf"]) == 2
    err = capsys.readouterr().err
    assert "--format: invalid choice: 'mdf'" in err and not d.exists()
    assert main(["hil", "--sim", "--mode", "pil", *PIL_200, "--format", "mf4"]) == 2
    assert "--format" in capsys.readouterr().err
    monkeypatch.setattr(mdf, "unavailable", lambda: "--format mf4 needs asammdf (No module named 'asammdf')")
    assert main(["hil", "--sim", "--mode", "pil", *PIL_200, "--record", str(d), "--format", "mf4"]) == 2
    err = capsys.readouterr().err
    assert "--format" in err and "asammdf" in err and not d.exists()


# ------------------------------------------------------------------ a failing MF4 write
def _enospc_for_the_mf4(monkeypatch) -> None:
    """ENOSPC from every write into the MF4's temporary file (.session.mf4.XXXXXXXX.tmp), as a full disk."""
    class Full(io.BufferedRandom):
        def write(self, data) -> int:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def create(path: Path):
        assert path.name.startswith(".session.mf4.") and path.name.endswith(".tmp")
        return Full(io.FileIO(path, "x+"))

    monkeypatch.setattr(mdf, "_create", create)


def test_failing_mf4_write_keeps_csv_and_sidecar_and_exits_2(tmp_path, monkeypatch, capsys) -> None:
    _enospc_for_the_mf4(monkeypatch)
    rc = main(["hil", "--sim", "--mode", "pil", *PIL_200, "--record", str(tmp_path), "--format", "mf4"])
    assert rc == 2
    err = capsys.readouterr().err
    assert str(tmp_path / "session.mf4") in err and "ENOSPC" in err and "200 rows" in err
    m = _sidecar(tmp_path)
    assert m["status"] == "failed" and m["reason"].startswith("disk full (ENOSPC")
    assert "writing session.mf4" in m["reason"] and "ran to its end" in m["reason"]
    assert m["mf4"] == {"file": None, "status": "failed",
                        "reason": "disk full (ENOSPC: No space left on device) writing session.mf4"}
    header, rows = read_csv(tmp_path / "session.csv")
    assert m["rows"] == len(rows) == 200 and (tmp_path / "session.csv").read_text().endswith("\n")
    assert not (tmp_path / "session.mf4").exists() and _leftovers(tmp_path) == []


FILE_SIZE_LIMIT_AFTER_THE_BUILD = r"""
import resource, signal, sys
from annfw.hil import drive_target

build = drive_target.build_sim_drive

def build_then_limit(*a, **kw):
    exe = build(*a, **kw)           # the compiler is not limited; the recording is
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)   # EFBIG instead of a core dump
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(sys.argv[1]), resource.RLIM_INFINITY))
    return exe

drive_target.build_sim_drive = build_then_limit
from annfw.cli import main
sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.skipif(not hasattr(signal, "SIGXFSZ"), reason="needs RLIMIT_FSIZE / SIGXFSZ")
def test_a_file_size_limit_the_csv_fits_in_but_not_the_mf4(tmp_path) -> None:
    """A real EFBIG from the kernel: 200 rows of CSV (about 7.4 kB) fit in 12 kB, their MF4 (20 kB) does not."""
    r = subprocess.run([sys.executable, "-c", FILE_SIZE_LIMIT_AFTER_THE_BUILD, "12000", "hil", "--sim", "--mode",
                        "pil", *PIL_200, "--record", str(tmp_path), "--format", "mf4"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and "EFBIG" in r.stderr and "session.mf4" in r.stderr
    m = _sidecar(tmp_path)
    assert m["status"] == "failed" and m["reason"].startswith("file size limit reached (EFBIG")
    assert m["mf4"]["status"] == "failed" and m["mf4"]["file"] is None
    _, rows = read_csv(tmp_path / "session.csv")
    assert m["rows"] == len(rows) == 200
    assert not (tmp_path / "session.mf4").exists() and _leftovers(tmp_path) == []


def test_failing_mf4_write_of_an_interrupted_session_stays_interrupted(tmp_path, monkeypatch, capsys) -> None:
    _enospc_for_the_mf4(monkeypatch)
    rec = Recording(tmp_path, [("step", ""), ("u", "V")], fmt="mf4")
    rec.row([0, 1.5])
    rec.finish(KeyboardInterrupt())   # the session's own ending goes on; a warning names the MF4
    assert "session.mf4" in capsys.readouterr().err
    m = _sidecar(tmp_path)
    assert m["status"] == "interrupted" and m["reason"] == "SIGINT (Ctrl-C)" and m["rows"] == 1
    assert m["mf4"]["status"] == "failed" and "ENOSPC" in m["mf4"]["reason"]


def test_a_converter_error_is_reported_too(tmp_path, monkeypatch) -> None:
    def broken(lines, meta, out):
        raise ValueError("unsupported data type\nmore")

    monkeypatch.setattr(mdf, "build_mf4", broken)
    rec = Recording(tmp_path, [("step", "")], fmt="mf4")
    rec.row([1])
    with pytest.raises(RecordingError) as e:
        rec.close()
    assert "ValueError: unsupported data type" in str(e.value)
    m = _sidecar(tmp_path)
    assert m["status"] == "failed" and m["mf4"]["reason"] == "ValueError: unsupported data type writing session.mf4"
    assert m["rows"] == 1 and not (tmp_path / "session.mf4").exists() and _leftovers(tmp_path) == []


# ------------------------------------------------------------------ other recordings
def test_stream_time_column_is_the_master(tmp_path) -> None:
    cols = [("tick", ""), ("t", "s"), ("v0", "raw")]
    with Recording(tmp_path, cols, meta={"mode": "stream"}, fmt="mf4") as rec:
        for i in range(300):
            rec.row([1000 + i, round(0.0025 * i + 1e-4 * (i % 7), 6), (-1) ** i * i])
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4") == []
    vals, units, (mname, munit, msync, ts) = _read_back(tmp_path / "session.mf4")
    assert (mname, munit, msync) == ("t", "s", 1) and list(vals) == ["tick", "v0", "event"]
    assert units == {"tick": "", "v0": "raw", "event": ""}
    _, rows = read_csv(tmp_path / "session.csv")
    assert ts.tobytes() == np.array([float(r[1]) for r in rows]).tobytes()


def test_drive_stream_raw_telemetry_gets_physical_units(tmp_path, capsys) -> None:
    """The drive's stream telemetry is raw fixed point in the CSV; in the MF4 the same integers carry
    a linear conversion to deg and V (the sidecar's physical), and t [s] is the master."""
    rc = main(["hil", "--sim", "--mode", "stream", *PIL_200, "--record", str(tmp_path), "--format", "mf4"])
    assert rc == 0
    m = _sidecar(tmp_path)
    assert m["mf4"]["status"] == "written" and m["mf4"]["master"] == "t" and m["rows"] > 50
    phys = m["physical"]
    assert {k: v["unit"] for k, v in phys.items()} == {"steer_encoder": "deg", "u": "V", "steer_rack": "deg",
                                                         "reference": "deg"}
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4") == []
    header, rows = read_csv(tmp_path / "session.csv")
    vals, units, (mname, munit, msync, ts) = _read_back(tmp_path / "session.mf4")
    assert (mname, munit, msync) == ("t", "s", 1) and units["reference"] == "deg" and units["u"] == "V"
    j = header.index("reference [raw]")
    assert vals["reference"].tolist() == [int(r[j]) for r in rows]   # raw: as recorded
    with asammdf.MDF(str(tmp_path / "session.mf4")) as f:
        deg = f.get("reference").samples   # physical: raw * 2^-angle_frac
    assert deg.tobytes() == (vals["reference"] * phys["reference"]["factor"]).tobytes() and deg.max() == 10.0
    # a sidecar naming another factor is caught
    wrong = dict(m, physical=dict(phys, u={"unit": "V", "factor": phys["u"]["factor"] * 2}))
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4", wrong) == [
        f"u: expected the linear conversion of factor {phys['u']['factor'] * 2}"]


def test_target_cmd_pil_has_an_index_master(c_target, tmp_path, capsys) -> None:
    """A --target-cmd PIL session has no loop rate: the step number is the master (sync_type index)."""
    assert main(["hil", "--sim", "--target-cmd", f"{c_target} serve", "--force", "--mode", "pil", "--steps", "60",
                 "--record", str(tmp_path), "--format", "mf4"]) == 0
    m = _sidecar(tmp_path)
    assert m["mf4"]["status"] == "written" and m["mf4"]["master_sync"] == "index" and m["mf4"]["rows"] == 60
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4") == []
    vals, units, (mname, munit, msync, ts) = _read_back(tmp_path / "session.mf4")
    assert (mname, msync) == ("step", 4) and ts.tolist() == list(range(60))
    assert set(units.values()) <= {"raw", ""} and "in0" in vals and "out0" in vals


def test_mixed_text_and_empty_recordings(tmp_path) -> None:
    # a column of numbers and one text cell after the first chunk is a string channel, exactly
    big = mdf.CHUNK_ROWS + 10
    with Recording(tmp_path, [("k", ""), ("x", "V"), ("note", "")], fmt="mf4") as rec:
        for i in range(big):
            rec.row([i, i if i % 2 else i + 0.5, "n/a" if i == big - 1 else i])
    assert compare_mf4(tmp_path / "session.csv", tmp_path / "session.mf4") == []
    vals, _, (mname, _, msync, ts) = _read_back(tmp_path / "session.mf4")
    assert vals["x"].dtype == np.float64 and vals["note"].dtype.kind == "S" and vals["k"].dtype.kind == "i"
    assert (mname, msync) == ("row", 4) and ts.tolist() == list(range(big))   # across chunks
    # 0 rows: an MF4 with the channels and no samples; no columns at all: an MF4 without groups
    d0, d1 = tmp_path / "zero", tmp_path / "none"
    Recording(d0, [("step", ""), ("u", "V")], fmt="mf4").close()
    assert compare_mf4(d0 / "session.csv", d0 / "session.mf4") == []
    assert _sidecar(d0)["mf4"]["rows"] == 0
    Recording(d1, fmt="mf4").finish(RuntimeError("building failed"))
    assert _sidecar(d1)["mf4"]["status"] == "written" and _sidecar(d1)["status"] == "failed"
    with asammdf.MDF(str(d1 / "session.mf4")) as f:
        assert len(f.groups) == 0


def test_an_earlier_mf4_is_removed_when_a_recording_starts(tmp_path) -> None:
    (tmp_path / "session.mf4").write_bytes(b"an earlier session")
    rec = Recording(tmp_path, [("step", "")], fmt="csv")
    assert not (tmp_path / "session.mf4").exists()
    rec.close()
    assert "mf4" not in _sidecar(tmp_path) and _sidecar(tmp_path)["format"] == "csv"
