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
