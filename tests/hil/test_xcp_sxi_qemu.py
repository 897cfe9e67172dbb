"""XCP on SxI to the simulated drive on the QEMU Cortex-M4 (mps2-an386 UART1), pyxcp as the master over a
pyserial ``socket://`` URL, annfw's link on UART0 beside it (docs/xcp.md, "SxI").

PIL: the drive's steps come over the link and are compared bit for bit with the Python reference, so
what pyxcp uploads at a step is checked against what the link and the reference say; a DOWNLOAD's
step is exact.  Stream (``annfw hil --sim --target qemu-m4 --mode stream --xcp sxi:...``): the drive's
own 400 Hz loop, DAQ on event 0 with every sample present.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("pyxcp")

from annfw.codegen.targets import qemu_m4  # noqa: E402
from annfw.hil.drive_sim import run_period  # noqa: E402
from annfw.hil.drive_target import board_identity, build_sim_drive_m4, run_drive_pil  # noqa: E402
from annfw.hil.link import ExpectedIdentity, LinkSession  # noqa: E402
from annfw.hil.transport import SerialMessageTransport, SerialTransport  # noqa: E402
from annfw.hil.xcp_sxi import QemuSxiTarget  # noqa: E402
from annfw.models.board import load_board  # noqa: E402
from tests.conftest import ROOT  # noqa: E402

from .test_xcp_daq import four_byte_signals  # noqa: E402
from .test_xcp_tcp import ERR_OUT_OF_RANGE, SIZE  # noqa: E402
from .xcp_helpers import (BOARD, characteristics, daq_collector, error_code, free_port, gaps, measurements, sxi_config_file,  # noqa: E402
                          s32, sxi_master, u32, wait_listening)

pytestmark = pytest.mark.skipif(
    bool(qemu_m4.missing_tools()),
    reason=f"the qemu-m4 target needs {', '.join(qemu_m4.missing_tools())} (scripts/bootstrap.sh)")

DAQ_S = 5.5


@pytest.fixture(scope="module")
def elf(tmp_path_factory) -> Path:
    return build_sim_drive_m4(BOARD, tmp_path_factory.mktemp("xcp_sxi_m4"), xcp_sxi=True)


@pytest.fixture(scope="module")
def sig() -> dict:
    return measurements(BOARD)


@pytest.fixture
def target(elf):
    t = QemuSxiTarget(elf, "127.0.0.1", free_port())
    t.start()
    s = LinkSession(SerialMessageTransport(SerialTransport(t.endpoint)), timeout=1.0)
    s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)), force=True)
    yield t, s
    s.close()
    t.stop()


def test_identification_and_fetch_a2l_over_sxi(target, elf, tmp_path) -> None:
    t, _ = target
    src = elf.parent.parent / "src"
    a2l = (src / "eps_rack.a2l").read_bytes()
    epk = re.search(rb'#define ANNFW_XCP_EPK "([0-9a-f]{32})"', (src / "annfw_xcp_rom.h").read_bytes()).group(1)
    assert b"XCP_ON_SxI" in a2l and b"CHECKSUM_WORD" in a2l
    with sxi_master(t.xcp_url) as x:
        p = x.slaveProperties
        assert (p.maxCto, p.maxDto, p.byteOrder, p.supportsDaq, p.supportsCalpag) == (64, 64, "INTEL", True, True)
        assert x.identifier(0) == "eps_rack"
        assert x.identifier(1) == "eps_rack.a2l"
        assert x.identifier(5) == epk.decode()
        with pytest.raises(Exception) as e:
            x.getId(2)
        assert error_code(e.value) == ERR_OUT_OF_RANGE
    # pyxcp's own script, its SxI port a socket:// URL (python -m annfw.hil.xcp_sxi: pyxcp opens the port with
    # serial.Serial, which takes device names only), in an empty directory
    work = tmp_path / "fetch"
    work.mkdir()
    cfg = sxi_config_file(tmp_path / "pyxcp_conf.py", t.xcp_url)
    r = subprocess.run([sys.executable, "-m", "annfw.hil.xcp_sxi", "xcp-fetch-a2l", "-c", str(cfg)], cwd=work,
                       capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(q.name for q in work.iterdir()) == ["eps_rack.a2l"]
    assert (work / "eps_rack.a2l").read_bytes() == a2l   # byte-identical to the generated NAME.a2l


def test_uploads_and_downloads_in_pil(target, sig) -> None:
    """At control steps of a PIL session over UART0: SHORT_UPLOAD and UPLOAD at A2L addresses read what the
    link's PARAM_GET and the bit-exact reference say; a DOWNLOAD of two gains is refused out of range (both
    ends) and for half a field, the page unchanged, and an in-range one is in force at the next step, which
    cal_applied_step names."""
    t, s = target
    ch = characteristics(BOARD)
    k1, k2 = ch["pid_k1"], ch["pid_k2"]
    raw = {n: (round(c.lo / c.factor), round(c.hi / c.factor)) for n, c in ch.items()}
    run_at = run_period(load_board(BOARD))
    steps = run_at + 50
    ref = np.where(np.arange(steps) >= run_at + 10, 8.0, 0.0)
    probes = {5, run_at + 40, steps - 1}
    at = 20
    names = ("control_step_count", "rack_angle", "reference_angle", "drive_state")
    got: dict[int, dict] = {}
    seen: dict[str, Any] = {}
    with sxi_master(t.xcp_url) as x:
        def hook(k: int) -> None:
            if k in probes:
                row = {n: x.shortUpload(SIZE[sig[n].ctype], sig[n].address, sig[n].ext) for n in names}
                x.setMta(sig["control_step_count"].address, 0)
                row["block"] = x.upload(20)
                row["param_state"] = s.param_get(0).value
                row["param_reference"] = s.param_get(2).value
                got[k] = row
            if k == at:
                before = x.shortUpload(8, k1.address, 1)
                seen["before"] = before
                for bad in (raw["pid_k1"][1] + 1, raw["pid_k1"][0] - 1):
                    x.setMta(k1.address, 1)
                    with pytest.raises(Exception) as e:
                        x.download(bad.to_bytes(4, "little", signed=True) + before[4:])
                    seen.setdefault("codes", []).append(error_code(e.value))
                x.setMta(k1.address, 1)
                with pytest.raises(Exception) as e:
                    x.download(before[:2])
                seen["codes"].append(error_code(e.value))
                seen["after_refusals"] = x.shortUpload(8, k1.address, 1)
                new = raw["pid_k1"][1].to_bytes(4, "little", signed=True) + \
                    raw["pid_k2"][0].to_bytes(4, "little", signed=True)
                x.setMta(k1.address, 1)
                x.download(new)
                seen["new"] = new
                seen["same_step"] = x.shortUpload(8, k1.address, 1)
            elif k == at + 1:
                seen["next_step"] = x.shortUpload(8, k1.address, 1)
                seen["applied"] = u32(x.shortUpload(4, sig["cal_applied_step"].address, 0))

        res = run_drive_pil(s, BOARD, ref, hook=hook)
    assert (k1.ext, k2.ext, k2.address - k1.address) == (1, 1, 4)
    assert seen["codes"] == [ERR_OUT_OF_RANGE] * 3
    assert seen["after_refusals"] == seen["before"] == seen["same_step"]
    assert seen["next_step"] == seen["new"] != seen["before"]
    assert seen["applied"] == at + 1
    # the reference does not know of the write: the trajectory may differ from the step it took effect
    assert res.first_mismatch is None or res.first_mismatch["step"] >= at
    assert sorted(got) == sorted(probes)
    fa = 2 ** (int(sig["rack_angle"].factor.denominator).bit_length() - 1)
    for k, row in got.items():
        assert u32(row["control_step_count"]) == k
        assert row["block"][:4] == row["control_step_count"]
        assert s32(row["reference_angle"]) == row["param_reference"]
        assert row["drive_state"][0] == row["param_state"] == res.state[k - 1]
        assert abs(s32(row["rack_angle"]) - res.steer_deg[k - 1] * fa) <= 4
        assert row["block"][8:12] == row["rack_angle"]


def slave_span(daq: Any) -> float:
    """Seconds of the slave's DAQ timestamps the collector has."""
    with daq.lock:
        return (daq.rows[-1][0] - daq.rows[0][0]) / 1e9 if len(daq.rows) > 1 else 0.0


def test_daq_on_event_0_over_sxi_in_stream_mode_has_every_sample(sig) -> None:
    """annfw hil --sim --target qemu-m4 --mode stream --xcp sxi:socket://...: eight 4-byte signals on event 0
    for 5.5 s of the slave's clock, every sample present (control_step_count consecutive), timestamps 2.5 ms
    apart."""
    names = four_byte_signals(sig)
    port = free_port()
    url = f"socket://127.0.0.1:{port}"
    cli = subprocess.Popen([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--target", "qemu-m4", "--mode",
                            "stream", "--seconds", "30", "--xcp", f"sxi:{url}", "--json"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        wait_listening(port, timeout=120, proc=cli)
        time.sleep(1.0)                       # the stream has started
        daq = daq_collector(names, sig, event=0)
        with sxi_master(url, policy=daq) as x:
            daq.setup()
            daq.start()
            t0 = time.monotonic()
            while time.monotonic() - t0 < 30 and slave_span(daq) < DAQ_S:
                time.sleep(0.25)
            daq.stop()
            time.sleep(0.2)
            assert not x.getStatus().sessionStatus.daqRunning
        rows = daq.named()
    finally:
        cli.send_signal(signal.SIGINT)
        out, err = cli.communicate(timeout=60)
    assert "XCP on SxI on UART1 at " + url in err
    # the slave's own clock spans DAQ_S (QEMU on a loaded host may run the drive's loop below 400 Hz of wall
    # time; it then skips periods, which are not control steps and so not lost samples)
    assert (rows[-1]["ts_ns"] - rows[0]["ts_ns"]) / 1e9 >= DAQ_S, err[-2000:]
    assert len(rows) >= DAQ_S * 400 * 0.9, (len(rows), err[-2000:])
    counts = [r["control_step_count"] for r in rows]
    assert gaps(counts) == 0, "control_step_count is not consecutive"
    assert all(b > a for a, b in zip(counts, counts[1:]))
    dt = np.diff(np.array([r["ts_ns"] for r in rows], dtype=np.int64)) / 1e6
    # never backwards; two steps may share a microsecond when QEMU, late on a loaded host, has not yet run
    # SysTick's reload (its counter then reads 0 until it does) and the loop runs a late period right away
    assert (dt >= 0).all(), dt.min()
    assert 2.4 <= float(np.median(dt)) <= 2.6, np.median(dt)
    assert cli.returncode in (0, 130), err[-2000:]


@pytest.mark.parametrize("argv,why", [
    (["--xcp", "sxi:/dev/ttyUSB0"], "expected sxi:socket://HOST:PORT"),
    (["--xcp", "sxi:socket://127.0.0.1:0"], "expected sxi:socket://HOST:PORT"),
    (["--xcp", "sxi:socket://example.com:5555"], "the host 'example.com'"),
    (["--target", "host", "--xcp", "sxi:socket://127.0.0.1:5555"], "served on UART1 of qemu-m4"),
    (["--target", "qemu-m0", "--xcp", "sxi:socket://127.0.0.1:5555"], "served on UART1 of qemu-m4"),
    (["--target", "qemu-m4", "--xcp", "tcp:127.0.0.1:5555"], "sxi:socket://HOST:PORT"),
])
def test_bad_sxi_values_exit_2_before_any_work(argv, why, tmp_path) -> None:
    r = subprocess.run([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--mode", "stream", *argv,
                        "--record", str(tmp_path / "rec")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2, r.stderr
    assert "--xcp" in r.stderr and why in r.stderr, r.stderr
    assert not (tmp_path / "rec").exists()


def test_a_port_in_use_is_refused_before_the_build(tmp_path) -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen(1)
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--target", "qemu-m4", "--mode",
                            "stream", "--xcp", f"sxi:socket://127.0.0.1:{port}", "--record", str(tmp_path / "rec")],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--xcp" in r.stderr and "cannot be bound" in r.stderr, r.stderr
    assert not (tmp_path / "rec").exists()
