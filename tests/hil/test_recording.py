"""Recordings: CSV with units flushed as it goes, JSON sidecar, SIGKILL survival."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

from annfw.hil.recording import Recording, read_csv

WRITER = r"""
import sys, time
from annfw.hil.recording import Recording
rec = Recording(sys.argv[1], [("t", "s"), ("angle", "deg"), ("u", "V")], meta={"scenario": "step"})
i = 0
while True:
    rec.row([f"{i * 0.0025:.4f}", i % 17, -i])
    if i == 100:
        rec.mark_gap("reset")
    i += 1
    if i % 40 == 0:
        print(i, flush=True)
    time.sleep(0.0005)
"""


def test_csv_units_sidecar_and_gaps(tmp_path) -> None:
    with Recording(tmp_path, [("t", "s"), ("angle", "deg")], meta={"scenario": "sine"}) as rec:
        rec.row([0.0, 1])
        rec.mark_gap("reset", step=1)
        rec.row([0.0025, 2])
        assert json.loads((tmp_path / "session.json").read_text())["status"] == "running"
    header, rows = read_csv(tmp_path / "session.csv")
    assert header == ["t [s]", "angle [deg]", "event"]
    assert rows == [["0.0", "1", ""], ["0.0025", "2", "reset"]]
    meta = json.loads((tmp_path / "session.json").read_text())
    assert meta["status"] == "complete" and meta["rows"] == 2
    assert meta["gaps"] == [{"row": 1, "reason": "reset", "step": 1}]
    assert meta["columns"][1] == {"name": "angle", "unit": "deg"}


def test_sigkill_leaves_parseable_files(tmp_path) -> None:
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    p = subprocess.Popen([sys.executable, "-c", WRITER, str(tmp_path)], stdout=subprocess.PIPE,
                         text=True, env=env, cwd=os.path.dirname(os.path.dirname(os.path.dirname(__file__))))
    try:
        written = 0
        deadline = time.monotonic() + 20
        while written < 400 and time.monotonic() < deadline:
            line = p.stdout.readline()
            if not line:
                break
            written = int(line)
    finally:
        p.send_signal(signal.SIGKILL)
        p.wait(timeout=10)
    assert written >= 400
    header, rows = read_csv(tmp_path / "session.csv")
    assert header == ["t [s]", "angle [deg]", "u [V]", "event"]
    # every row the writer reported before the kill is on disk
    assert len(rows) >= written
    assert all(len(r) == 4 for r in rows)
    assert rows[101][3] == "reset"
    assert json.loads((tmp_path / "session.json").read_text())["status"] == "running"


# ------------------------------------------------------------ honest endings, full disks (issue 11)
import errno  # noqa: E402

import pytest  # noqa: E402

from annfw.errors import InputError  # noqa: E402
from annfw.hil.recording import RecordingError, ending  # noqa: E402


def _meta(d) -> dict:
    return json.loads((d / "session.json").read_text())


def _data_rows(d) -> list[str]:
    text = (d / "session.csv").read_text()
    assert text == "" or text.endswith("\n"), "torn last line"
    return text.splitlines()[1:]


def test_sidecar_format_running_then_each_ending(tmp_path) -> None:
    for status, exc, reason in (("complete", None, None),
                                ("interrupted", KeyboardInterrupt(), "SIGINT (Ctrl-C)"),
                                ("failed", RuntimeError("no answer to 0x03\ncompiler said"), "no answer to 0x03 ...")):
        d = tmp_path / status
        rec = Recording(d, [("t", "s")])
        m = _meta(d)
        assert (m["status"], m["reason"], m["rows"], m["link"]) == ("running", None, 0, {})
        for i in range(5):
            rec.row([i])
        rec.finish(exc, stats={"frames_sent": 5})
        m = _meta(d)
        assert (m["status"], m["reason"], m["rows"], m["link"]) == (status, reason, 5, {"frames_sent": 5})
        assert len(_data_rows(d)) == 5 and m["csv_bytes"] == (d / "session.csv").stat().st_size
    with Recording(tmp_path / "ctx", [("t", "s")]) as rec:
        rec.row([1])
    assert _meta(tmp_path / "ctx")["status"] == "complete"
    with pytest.raises(KeyboardInterrupt):
        with Recording(tmp_path / "ctx2", [("t", "s")]) as rec:
            raise KeyboardInterrupt
    assert _meta(tmp_path / "ctx2")["status"] == "interrupted"


def test_ending_names_how_the_target_process_ended() -> None:
    class Proc:
        def __init__(self, rc):
            self.rc = rc

        def poll(self):
            return self.rc

    class Target:
        def __init__(self, rc):
            self.proc = Proc(rc)

    assert ending(TimeoutError("no answer"), Target(-9)) == ("failed", "no answer; the target was killed by SIGKILL")
    assert ending(TimeoutError("no answer"), Target(3)) == ("failed", "no answer; the target exited with status 3")
    assert ending(TimeoutError("no answer"), Target(None)) == ("failed", "no answer")


class _DiskFills:
    """os.write on the CSV fails once ``room`` bytes are written: a short write, then ENOSPC."""

    def __init__(self, monkeypatch, csv_path, room: int, code: int = errno.ENOSPC) -> None:
        self.csv, self.room, self.code = str(csv_path), room, code
        self.real_write, self.real_open = os.write, os.open
        self.fds: set[int] = set()
        monkeypatch.setattr(os, "open", self.open)
        monkeypatch.setattr(os, "write", self.write)

    def open(self, path, flags, mode=0o777, **kw):
        fd = self.real_open(path, flags, mode, **kw)
        if os.fspath(path) == self.csv:
            self.fds.add(fd)
        return fd

    def write(self, fd, data):
        if fd in self.fds:
            left = self.room - os.fstat(fd).st_size
            if left <= 0:
                raise OSError(self.code, os.strerror(self.code))
            data = bytes(data)[:left]
        return self.real_write(fd, data)


@pytest.mark.parametrize("code,reason", [(errno.ENOSPC, "disk full (ENOSPC"),
                                         (errno.EFBIG, "file size limit reached (EFBIG")])
def test_full_disk_cuts_the_csv_back_to_its_last_full_row(tmp_path, monkeypatch, code, reason) -> None:
    d = tmp_path / "rec"
    _DiskFills(monkeypatch, d / "session.csv", room=1000, code=code)
    rec = Recording(d, [("t", "s"), ("angle", "deg")])
    with pytest.raises(RecordingError) as ei:
        for i in range(1000):
            rec.row([i * 0.0025, f"{i % 17}.123456"])
    err = ei.value
    assert isinstance(err, InputError) and err.exit_code == 2 and err.field == "--record"
    assert str(d / "session.csv") in str(err) and reason in str(err) and "last full row" in str(err)
    with pytest.raises(RecordingError):   # sticky: no row after the failure
        rec.row([0, 0])
    rec.finish(err, stats={"frames_sent": 1})
    m = _meta(d)
    rows = _data_rows(d)
    assert m["status"] == "failed" and m["reason"].startswith(reason) and "session.csv" in m["reason"]
    assert m["rows"] == len(rows) == rec.rows > 0 and all(r.count(",") == 2 for r in rows)
    assert (d / "session.csv").stat().st_size <= 1000


def test_sidecar_on_a_disk_too_full_for_its_temporary_file(tmp_path, monkeypatch) -> None:
    """The final sidecar is written in place over the padded "running" one."""
    d = tmp_path / "rec"
    rec = Recording(d, [("t", "s")])
    for i in range(3):
        rec.row([i])
    for i in range(500):
        rec.mark_gap("reset", step=i)
    real_open = os.open

    def no_room(path, flags, *a, **kw):
        if os.fspath(path).endswith(".tmp") and flags & os.O_CREAT:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_open(path, flags, *a, **kw)

    monkeypatch.setattr(os, "open", no_room)
    rec.finish(KeyboardInterrupt())
    m = _meta(d)
    assert (m["status"], m["rows"]) == ("interrupted", 3) and "in place" in m["sidecar"]
    assert m["gaps_total"] == 500
    assert not list(d.glob(".*.tmp"))


def test_a_signal_between_the_write_and_its_bookkeeping_still_counts_the_row(tmp_path, monkeypatch) -> None:
    d = tmp_path / "rec"
    rec = Recording(d, [("t", "s")])
    rec.row([0])
    real_write = os.write

    def write_then_interrupt(fd, data):
        real_write(fd, data)
        raise KeyboardInterrupt   # as a SIGINT right after the write returned

    monkeypatch.setattr(os, "write", write_then_interrupt)
    with pytest.raises(KeyboardInterrupt):
        rec.row([1])
    monkeypatch.setattr(os, "write", real_write)
    rec.finish(KeyboardInterrupt())
    assert _meta(d)["rows"] == len(_data_rows(d)) == 2


def test_recording_into_a_read_only_directory_is_an_input_error(tmp_path, monkeypatch) -> None:
    real_open = os.open

    def erofs(path, flags, *a, **kw):
        if os.fspath(path).startswith(str(tmp_path)) and flags & os.O_CREAT:
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        return real_open(path, flags, *a, **kw)

    monkeypatch.setattr(os, "open", erofs)
    with pytest.raises(InputError) as ei:
        Recording(tmp_path / "rec", [("t", "s")])
    assert "read-only file system (EROFS" in str(ei.value) and ei.value.field == "--record"
