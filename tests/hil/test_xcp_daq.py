"""``annfw hil --sim --mode stream --xcp tcp:...``: the drive in real-time closed loop at 400 Hz, pyxcp
measuring it by DAQ on event 0 (docs/xcp.md); and the option's validation."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

pytest.importorskip("pyxcp")

from tests.conftest import ROOT, annfw  # noqa: E402

from .xcp_helpers import daq_collector, free_port, gaps, master, measurements, wait_listening  # noqa: E402

DAQ_S = 5.5


def four_byte_signals(sig: dict, n: int = 8) -> list[str]:
    """control_step_count first, then the next n - 1 four-byte MEASUREMENTs."""
    rest = [k for k, s in sig.items() if s.ctype in ("int32_t", "uint32_t") and k != "control_step_count"]
    return ["control_step_count", *rest[:n - 1]]


def test_daq_on_event_0_for_5_s_has_every_sample() -> None:
    sig = measurements()
    names = four_byte_signals(sig)
    assert len(names) == 8
    port = free_port()
    cli = subprocess.Popen([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--mode", "stream", "--seconds", "30",
                            "--xcp", f"tcp:127.0.0.1:{port}", "--json"], cwd=ROOT, stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(port, timeout=120, proc=cli)
        time.sleep(1.0)                      # the stream has started (the link's MODE_SET)
        daq = daq_collector(names, sig, event=0)
        with master(port, policy=daq) as x:
            info = x.getDaqEventInfo(0)
            assert (info.eventChannelTimeCycle, int(info.eventChannelTimeUnit)) == (25, 5)   # 25 x 100 us
            daq.setup()
            daq.start()
            time.sleep(DAQ_S)
            daq.stop()
            time.sleep(0.2)
            status = x.getStatus()
            assert not status.sessionStatus.daqRunning
        rows = daq.named()
    finally:
        cli.send_signal(signal.SIGINT)
        out, err = cli.communicate(timeout=60)
    assert len(rows) >= DAQ_S * 400 * 0.9, (len(rows), err[-2000:])
    counts = [r["control_step_count"] for r in rows]
    assert gaps(counts) == 0, "control_step_count is not consecutive"
    assert all(b > a for a, b in zip(counts, counts[1:]))
    ts = np.array([r["ts_ns"] for r in rows], dtype=np.int64)
    dt = np.diff(ts) / 1e6                  # ms (pyxcp gives the slave's timestamp in ns)
    assert (dt > 0).all(), "timestamps not monotone"
    assert 2.4 <= float(np.median(dt)) <= 2.6, np.median(dt)
    assert abs(float(dt.mean()) - 2.5) < 0.25, dt.mean()   # real time: periods late on a loaded host catch up
    # the values are the drive's: reference_angle is what the harness streams (step:+10: 0, then 10 deg)
    refs = {r["reference_angle"] for r in rows}
    assert refs <= {0, 10 * 2 ** 9} and refs, refs
    assert cli.returncode in (0, 130), err[-2000:]


def test_daq_list_gap_check_catches_a_missing_sample() -> None:
    assert gaps([7, 8, 9, 10]) == 0
    assert gaps([7, 8, 10, 11]) == 1
    assert gaps([0xFFFFFFFF, 0, 1]) == 0


@pytest.mark.parametrize("spec,why", [
    ("tcp:127.0.0.1", "expected tcp:HOST:PORT"),
    ("tcp:127.0.0.1:0", "expected tcp:HOST:PORT"),
    ("tcp:127.0.0.1:70000", "expected tcp:HOST:PORT"),
    ("sctp:127.0.0.1:5555", "expected tcp:HOST:PORT"),
    ("udp:host.example:5555", "the host 'host.example'"),
])
def test_bad_xcp_spec_exits_2(spec: str, why: str) -> None:
    r = annfw("hil", "--sim", "--mode", "stream", "--xcp", spec)
    assert r.returncode == 2 and "--xcp" in r.stderr and why in r.stderr, r.stderr


def test_xcp_port_in_use_exits_2_before_the_build(tmp_path) -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        t0 = time.monotonic()
        r = annfw("hil", "--sim", "--mode", "stream", "--xcp", f"tcp:127.0.0.1:{s.getsockname()[1]}",
                  "--record", str(tmp_path / "rec"))
    finally:
        s.close()
    assert r.returncode == 2 and "--xcp" in r.stderr and "cannot be bound" in r.stderr, r.stderr
    assert not (tmp_path / "rec").exists()        # nothing written
    assert time.monotonic() - t0 < 30


@pytest.mark.parametrize("extra", [["--target-cmd", "true"], ["--target", "qemu-m4"]])
def test_xcp_only_on_the_host_drive(extra: list[str]) -> None:
    r = annfw("hil", "--sim", "--mode", "stream", "--xcp", "tcp:127.0.0.1:5555", *extra)
    assert r.returncode == 2 and "--xcp" in r.stderr, r.stderr
