"""XCP on CAN against the simulated host target, pyxcp as the master through python-can (docs/xcp.md).

pyxcp's CAN transport opens python-can's ``slcan`` interface on ``socket://127.0.0.1:PORT`` (or
``socketcand`` on 127.0.0.1:PORT): the adapter the harness emulates on the target's bus
(hil/canbus.py).  The board's 29-bit identifiers, MAX_CTO = MAX_DTO = 8.  With the link on CAN too, the
link's 11-bit frames and XCP's 29-bit ones share one emulated bus.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyxcp")

from annfw.hil.canbus import (CanBus, SocketLineBackend, XcpCanSim, extended_only, frame_bits,  # noqa: E402
                              parse_line, standard_only)
from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil  # noqa: E402
from annfw.hil.link import ExpectedIdentity, LinkSession  # noqa: E402
from annfw.hil.slcan_emu import format_line  # noqa: E402
from annfw.hil.transport import (CanMessageTransport, CanTransport, SerialMessageTransport,  # noqa: E402
                                 SerialTransport)
from annfw.models.board import load_board  # noqa: E402
from tests.conftest import ROOT, annfw  # noqa: E402

from .xcp_helpers import (BOARD, can_config_file, characteristics, can_master, daq_collector, error_code, free_port,  # noqa: E402
                          gaps, measurements, s32, u32)

ERR_OUT_OF_RANGE, ERR_ACCESS_DENIED = 0x22, 0x24
SIZE = {"int8_t": 1, "uint8_t": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("xcp_can_sim"))


@pytest.fixture(scope="module")
def sig() -> dict:
    return measurements(BOARD)


class CanTarget:
    """The simulated drive serving XCP on CAN: annfw's link over ``link`` (serial: a pty; slcan, socketcand:
    the same emulated bus as XCP), the master's adapter ``iface`` on a free port; handshaken."""

    def __init__(self, exe: Path, link: str = "serial", iface: str = "slcan") -> None:
        self.port = free_port()
        self.iface = iface
        self.sim = XcpCanSim(str(exe), link, iface, self.port)
        ep = self.sim.start()
        if link == "serial":
            t = SerialMessageTransport(SerialTransport(ep))
        elif link == "slcan":
            t = CanMessageTransport(CanTransport("slcan", ep, 1_000_000))
        else:
            host, _, port = ep.partition(":")
            t = CanMessageTransport(CanTransport("socketcand", "can0", host=host, port=int(port), tcp_tune=True))
        self.s = LinkSession(t)
        self.s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)), force=True)

    def master(self, **kw):
        return can_master(self.iface, self.port, **kw)

    def close(self) -> None:
        self.s.close()
        self.sim.stop()


@pytest.fixture
def target(built):
    t = CanTarget(built)
    yield t
    t.close()


def test_sim_lines_carry_29_bit_identifiers() -> None:
    """The simulated targets' CAN lines: 8 id digits are a 29-bit identifier, 3 an 11-bit one."""
    assert format_line(0x18FFA000, b"\xff\x00", True) == b"18FFA000 2 FF00\n"
    assert format_line(0x401, b"\x01", False) == b"401 1 01\n"
    assert format_line(0x12, b"", True) == b"00000012 0 \n"
    assert parse_line(b"18FFA001 2 FF00") == (0x18FFA001, b"\xff\x00", True)
    assert parse_line(b"00000012 0") == (0x12, b"", True)
    assert parse_line(b"012 1 AB") == (0x12, b"\xab", False)
    for bad in (b"1234 1 AB", b"18FFA001 2 FF", b"18FFA001 9 000000000000000000", b"401 x 00", b"zz"):
        assert parse_line(bad) is None, bad
    assert frame_bits(8, True) == 131 and frame_bits(8, False) == 111


def test_bus_delivers_to_every_other_party() -> None:
    """CanBus: a frame reaches every party but its sender, in one order."""
    bus = CanBus()
    got: dict[str, list] = {"a": [], "b": []}
    pa, pb = bus.port(), bus.port()
    pa.start(lambda *f: got["a"].append(f))
    pb.start(lambda *f: got["b"].append(f))
    mine, theirs = socket.socketpair()
    dev = bus.attach(SocketLineBackend(mine))
    pa.send(0x18FFA000, b"\x01", True)
    assert theirs.recv(100) == b"18FFA000 1 01\n" and got["a"] == [] and got["b"] == [(0x18FFA000, b"\x01", True)]
    theirs.sendall(b"401 2 0102\nnot a frame\n")
    deadline = time.monotonic() + 5
    while len(got["a"]) < 1 and time.monotonic() < deadline:
        time.sleep(0.01)
    assert got["a"] == got["b"][1:] == [(0x401, b"\x01\x02", False)]
    assert dev.bad_lines == 1 and (bus.frames, bus.frames_extended) == (2, 1)
    bus.close()
    theirs.close()


def test_bus_acceptance_filters() -> None:
    """CanBus.port(accept): an adapter's acceptance filter. The link's adapter takes the 11-bit frames
    only, the XCP master's the 29-bit ones only; a port without one takes both."""
    bus = CanBus()
    got: dict[str, list] = {"link": [], "xcp": [], "all": []}
    for name, accept in (("link", standard_only), ("xcp", extended_only), ("all", None)):
        bus.port(accept).start(lambda *f, name=name: got[name].append(f))
    sender = bus.port()
    sender.start(lambda *f: None)
    sender.send(0x401, b"\x01", False)
    sender.send(0x18FFA001, b"\x02", True)
    sender.send(0x7FF, b"", True)             # a 29-bit id that fits 11 bits is still a 29-bit frame
    assert got["link"] == [(0x401, b"\x01", False)]
    assert got["xcp"] == [(0x18FFA001, b"\x02", True), (0x7FF, b"", True)]
    assert got["all"] == [(0x401, b"\x01", False), *got["xcp"]]
    assert (bus.frames, bus.frames_extended) == (3, 2)


def test_connect_identification_and_fetch_a2l_over_slcan(target, built, tmp_path) -> None:
    src = built.parent / "src"
    a2l = (src / "eps_rack.a2l").read_bytes()
    epk = re.search(rb'#define ANNFW_XCP_EPK "([0-9a-f]{32})"', (src / "annfw_xcp_rom.h").read_bytes()).group(1)
    cfg = (src / "annfw_xcp_cfg.h").read_text()
    assert "ANNFW_XCP_CAN_ID_CMD 0x18FFA000u" in cfg and "ANNFW_XCP_CAN_ID_RES 0x18FFA001u" in cfg
    assert b"CAN_ID_MASTER 0x98FFA000" in a2l and b"CAN_ID_SLAVE 0x98FFA001" in a2l   # bit 31: 29-bit
    with target.master() as x:
        p = x.slaveProperties
        assert (p.maxCto, p.maxDto, p.byteOrder, p.supportsDaq) == (8, 8, "INTEL", True)
        assert x.identifier(0) == "eps_rack"
        assert x.identifier(1) == "eps_rack.a2l"
        assert x.identifier(5) == epk.decode()
        with pytest.raises(Exception) as e:
            x.getId(2)
        assert error_code(e.value) == ERR_OUT_OF_RANGE
    # pyxcp's own script over CAN, in an empty directory: GET_ID 1, GET_ID 4 and the UPLOADs of 7 bytes
    # per frame (about 3 300 round trips for the shipped A2L)
    work = tmp_path / "fetch"
    work.mkdir()
    conf = can_config_file(tmp_path / "pyxcp_conf.py", "slcan", target.port)
    t0 = time.monotonic()
    r = subprocess.run([str(Path(sys.executable).parent / "xcp-fetch-a2l"), "-c", str(conf)], cwd=work,
                       capture_output=True, text=True, timeout=180, env={**os.environ, "COLUMNS": "200"})
    took = time.monotonic() - t0
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(q.name for q in work.iterdir()) == ["eps_rack.a2l"]
    assert (work / "eps_rack.a2l").read_bytes() == a2l      # byte-identical to the generated NAME.a2l
    print(f"xcp-fetch-a2l over slcan: {len(a2l)} bytes in {took:.1f} s")
    assert took < 120


@pytest.mark.parametrize("link,iface", [("slcan", "slcan"), ("socketcand", "socketcand")])
def test_uploads_and_calibration_on_a_shared_bus(built, sig, link: str, iface: str) -> None:
    """The link on the same emulated bus (its 11-bit frames beside XCP's 29-bit ones) in a PIL session:
    SHORT_UPLOAD/UPLOAD at A2L addresses read what the link and the reference say; pid_k1 + pid_k2 in one
    DOWNLOAD (+ DOWNLOAD_NEXT: 8 bytes at MAX_CTO 8) are refused out of range (both ends) and half a field,
    unchanged, and otherwise in force at the next control step, which cal_applied_step names."""
    ch = characteristics()
    k1, k2 = ch["pid_k1"], ch["pid_k2"]
    raw = {n: (round(s.lo / s.factor), round(s.hi / s.factor)) for n, s in ch.items()}
    at, probe = 30, 12
    seen: dict[str, object] = {}
    t = CanTarget(built, link, iface)
    try:
        with t.master() as x:
            cm = x.getCommModeInfo()   # master block mode, MAX_BS: what pyxcp's push() needs to know
            assert cm.commModeOptional.masterBlockMode and cm.maxBs == 43   # ceil(256 / (8 - 2))

            def page() -> bytes:   # pid_k1, pid_k2: SHORT_UPLOAD takes at most MAX_CTO - 1 = 7 bytes
                return x.shortUpload(4, k1.address, 1) + x.shortUpload(4, k2.address, 1)

            def write8(data: bytes) -> None:
                """One write of 8 bytes in master block mode: DOWNLOAD (6 bytes of 8) + DOWNLOAD_NEXT (2).
                (pyxcp 0.29's push() sends the tail of a 7..12-byte block as a second DOWNLOAD.)"""
                x.setMta(k1.address, 1)
                x.download(data[:6], block_mode_length=8)
                x.downloadNext(data[6:], 2, last=True)

            def hook(k: int) -> None:
                if k == probe:
                    seen["count"] = u32(x.shortUpload(4, sig["control_step_count"].address, 0))
                    seen["ref"] = s32(x.shortUpload(4, sig["reference_angle"].address, 0))
                    x.setMta(sig["control_step_count"].address, 0)
                    seen["block"] = x.fetch(20)          # UPLOADs of at most 7 bytes
                    seen["param_ref"] = t.s.param_get(2).value
                elif k == at:
                    before = page()
                    seen["before"] = before
                    codes = []
                    for bad in (raw["pid_k1"][1] + 1, raw["pid_k1"][0] - 1):
                        with pytest.raises(Exception) as e:
                            write8(bad.to_bytes(4, "little", signed=True) + before[4:])
                        codes.append(error_code(e.value))
                    x.setMta(k1.address + 2, 1)
                    with pytest.raises(Exception) as e:
                        x.download(before[2:4])           # half a field, misaligned
                    codes.append(error_code(e.value))
                    seen["codes"] = codes
                    seen["after_refusals"] = page()
                    new = raw["pid_k1"][1].to_bytes(4, "little", signed=True) + \
                        raw["pid_k2"][0].to_bytes(4, "little", signed=True)
                    write8(new)
                    seen["new"] = new
                    seen["same_step"] = page()
                elif k == at + 1:
                    seen["next_step"] = page()
                    seen["applied"] = u32(x.shortUpload(4, sig["cal_applied_step"].address, 0))

            res = run_drive_pil(t.s, BOARD, np.zeros(at + 3), hook=hook)
        bus = t.sim.bus
        assert bus is not None and bus.frames_extended > 0 and bus.frames - bus.frames_extended > 0
        if iface == "slcan":   # the master's adapter passed every 29-bit frame but its own, no 11-bit one
            srv = t.sim.endpoint.server
            assert srv.frames_to_client == bus.frames_extended - srv.frames_from_client
    finally:
        t.close()
    assert seen["count"] == probe                               # probe control steps done before period probe
    assert seen["block"][:4] == seen["count"].to_bytes(4, "little")
    assert seen["ref"] == seen["param_ref"]
    assert seen["codes"] == [ERR_OUT_OF_RANGE] * 3
    assert seen["after_refusals"] == seen["before"] == seen["same_step"]
    assert seen["next_step"] == seen["new"]
    assert seen["applied"] == at + 1
    # the link's session was bit-exact with the reference until the write (which the reference does not know)
    assert res.first_mismatch is None or res.first_mismatch["step"] >= at


def test_downloads_outside_the_calibration_page_refused(target, sig) -> None:
    a = sig["reference_angle"].address
    with target.master() as x:
        before = x.shortUpload(4, a, 0)
        x.setMta(a, 0)
        with pytest.raises(Exception) as e:
            x.download(b"\x01\x00\x00\x00")
        assert error_code(e.value) == ERR_ACCESS_DENIED
        assert x.shortUpload(4, a, 0) == before
        x.setMta(0, 2)
        with pytest.raises(Exception) as e:
            x.download(b"x")
        assert error_code(e.value) == ERR_ACCESS_DENIED


DAQ_S = 5.5


def test_daq_over_slcan_beside_the_link_on_can_for_5_s() -> None:
    """annfw hil --sim --mode stream --transport can --can-mode slcan --xcp can:slcan:...: the link's
    stream and pyxcp's DAQ on event 0 (eight 4-byte signals + the timestamp) on one emulated bus for 5.5 s:
    every sample present (control_step_count consecutive), timestamps 2.5 ms apart."""
    sig = measurements()
    four = [k for k, s in sig.items() if s.ctype in ("int32_t", "uint32_t") and k != "control_step_count"]
    names = ["control_step_count", *four[:7]]
    port = free_port()
    cli = subprocess.Popen([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--mode", "stream", "--seconds", "30",
                            "--transport", "can", "--can-mode", "slcan",
                            "--xcp", f"can:slcan:socket://127.0.0.1:{port}", "--json"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_port(port, cli)
        time.sleep(1.0)                       # the stream has started (the link's MODE_SET)
        daq = daq_collector(names, sig, event=0)
        with can_master("slcan", port, policy=daq, timeout=5.0) as x:   # the DAQ frames ahead of a response
            daq.setup()
            placed = len(daq.daq_lists[0].headers)   # the signals pyxcp placed in ODT entries
            odts = daq.daq_lists[0].measurements_opt  # its ODTs: one CAN frame each per sample
            frames = len(odts)
            payload = [sum(e.length for e in o.entries) for o in odts]
            daq.start()
            time.sleep(DAQ_S)
            daq.stop()
            time.sleep(0.3)
            assert not x.getStatus().sessionStatus.daqRunning
        rows = daq.named()
    finally:
        cli.send_signal(signal.SIGINT)
        out, err = cli.communicate(timeout=60)
    assert placed == 8
    # a real bus: every sample is `frames` 29-bit frames (PID + payload; the first with the 4-byte timestamp)
    bits = sum(frame_bits(1 + n + (4 if i == 0 else 0), True) for i, n in enumerate(payload))
    print(f"DAQ over CAN: 8 signals in {frames} frames per sample ({payload} payload bytes), {400 * frames} "
          f"frames/s, {400 * bits / 1e3:.0f} kbit/s before bit stuffing ({400 * bits / 1e4:.0f} % of 1 Mbit/s)")
    assert 400 * bits * 1.2 < 1_000_000             # fits a 1 Mbit/s bus even with 20 % stuff bits
    assert len(rows) >= DAQ_S * 400 * 0.9, (len(rows), err[-2000:])
    counts = [r["control_step_count"] for r in rows]
    assert gaps(counts) == 0, "control_step_count is not consecutive"
    ts = np.array([r["ts_ns"] for r in rows], dtype=np.int64)
    dt = np.diff(ts) / 1e6
    assert (dt > 0).all() and 2.4 <= float(np.median(dt)) <= 2.6, np.median(dt)
    refs = {r["reference_angle"] for r in rows}
    assert refs <= {0, 10 * 2 ** 9} and refs, refs
    assert cli.returncode in (0, 130), err[-2000:]


def test_stream_with_the_link_on_the_virtual_bus_and_xcp_over_slcan() -> None:
    """--transport can --can-mode virtual: the target on python-can's virtual channel, the master's slcan
    adapter bridged onto it; the drive's counter runs at 400 Hz as pyxcp reads it."""
    sig = measurements()
    port = free_port()
    cli = subprocess.Popen([sys.executable, "-m", "annfw.cli", "hil", "--sim", "--mode", "stream", "--seconds", "20",
                            "--transport", "can", "--can-mode", "virtual",
                            "--xcp", f"can:slcan:socket://127.0.0.1:{port}", "--json"], cwd=ROOT,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_port(port, cli)
        time.sleep(1.0)
        with can_master("slcan", port) as x:
            assert x.identifier(0) == "eps_rack"
            a = sig["control_step_count"].address
            c0, t0 = u32(x.shortUpload(4, a, 0)), time.monotonic()
            time.sleep(1.0)
            c1, t1 = u32(x.shortUpload(4, a, 0)), time.monotonic()
    finally:
        cli.send_signal(signal.SIGINT)
        out, err = cli.communicate(timeout=60)
    assert "XCP slave on CAN through slcan" in err, err[-2000:]
    assert abs((c1 - c0) / (t1 - t0) - 400) < 60, (c0, c1, t1 - t0)
    assert cli.returncode in (0, 130), err[-2000:]


def test_cli_pil_with_xcp_on_can_beside_the_link_on_socketcand() -> None:
    """A PIL session of annfw hil with the link on socketcand and the XCP master's slcan adapter on the same
    bus (no master attached): bit-exact, exit 0."""
    port = free_port()
    r = annfw("hil", "--sim", "--mode", "pil", "--scenario", "step:+5", "--duration", "0.3", "--transport", "can",
              "--can-mode", "socketcand", "--xcp", f"can:slcan:socket://127.0.0.1:{port}", "--json")
    assert r.returncode == 0, r.stderr[-2000:]
    import json

    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["mismatches"] == 0 and res["steps"] > 400
    assert f"slcan socket://127.0.0.1:{port}: CMD 0x18FFA000, RES/DAQ 0x18FFA001 (29-bit), MAX_CTO 8" in r.stderr


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        if proc.poll() is not None:
            raise RuntimeError(f"annfw hil exited ({proc.returncode}): {proc.stderr.read()[-2000:]}")
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return
        except OSError:
            time.sleep(0.1)
    raise TimeoutError(f"nothing listens on 127.0.0.1:{port}")


@pytest.mark.parametrize("spec,why", [
    ("can:virtual:annfw", "virtual bus reaches only the annfw process"),
    ("can:slcan:/dev/ttyACM0", "the slcan channel '/dev/ttyACM0'"),
    ("can:pcan:PCAN_USBBUS1", "the interface 'pcan'"),
    ("can:socketcand:10.0.0.1:29536", "loopback only"),
    ("can:socketcand:127.0.0.1:0", "the port '0'"),
    ("can:slcan:socket://127.0.0.1:99999", "the port '99999'"),
    ("can:", "the interface ''"),
])
def test_bad_xcp_can_spec_exits_2(spec: str, why: str) -> None:
    r = annfw("hil", "--sim", "--mode", "stream", "--xcp", spec)
    assert r.returncode == 2 and "--xcp" in r.stderr and why in r.stderr, r.stderr


def test_xcp_can_port_in_use_exits_2_before_the_build(tmp_path) -> None:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        r = annfw("hil", "--sim", "--mode", "pil", "--xcp", f"can:slcan:socket://127.0.0.1:{s.getsockname()[1]}",
                  "--record", str(tmp_path / "rec"))
    finally:
        s.close()
    assert r.returncode == 2 and "--xcp" in r.stderr and "cannot be bound" in r.stderr, r.stderr
    assert not (tmp_path / "rec").exists()


def test_xcp_can_only_on_the_host_drive() -> None:
    r = annfw("hil", "--sim", "--mode", "pil", "--target", "qemu-m4", "--xcp", "can:slcan:socket://127.0.0.1:5555")
    assert r.returncode == 2 and "--xcp" in r.stderr, r.stderr


def test_board_xcp_ids_reach_the_c_and_the_a2l(tmp_path) -> None:
    """A board's [xcp] can_id_cmd/can_id_res: in annfw_xcp_cfg.h, the A2L's XCP_ON_CAN (bit 31 set) and the
    banner; the slave answers on them."""
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware, render_firmware

    text = BOARD.read_text() + "\n[xcp]\ncan_id_cmd = 0x1234567\ncan_id_res = 0x0000042\n"
    bp = tmp_path / "eps_rack.toml"
    bp.write_text(text)
    b = load_board(bp)
    assert (b.xcp_can_id_cmd, b.xcp_can_id_res) == (0x1234567, 0x42)
    files = render_firmware(plan_firmware(load_board_and_model(str(bp), warn=False)))
    cfg, a2l = files["annfw_xcp_cfg.h"][1], files["eps_rack.a2l"][1]
    assert "ANNFW_XCP_CAN_ID_CMD 0x01234567u" in cfg and "ANNFW_XCP_CAN_ID_RES 0x00000042u" in cfg
    assert "CAN_ID_MASTER 0x81234567" in a2l and "CAN_ID_SLAVE 0x80000042" in a2l


@pytest.mark.parametrize("table,field,why", [
    ("can_id_cmd = 0x20000000", "xcp.can_id_cmd", "29-bit CAN identifier"),
    ("can_id_res = -1", "xcp.can_id_res", "29-bit CAN identifier"),
    ("can_id_cmd = true", "xcp.can_id_cmd", "29-bit CAN identifier"),
    ("can_id_cmd = 5\ncan_id_res = 5", "xcp.can_id_res", "other than xcp.can_id_cmd"),
    ("can_id = 5", "xcp.can_id", "unknown field"),
])
def test_board_xcp_errors_name_the_field(tmp_path, table: str, field: str, why: str) -> None:
    bp = tmp_path / "board.toml"
    bp.write_text(BOARD.read_text() + f"\n[xcp]\n{table}\n")
    out = tmp_path / "out"
    r = annfw("generate", "--board", str(bp), "-o", str(out))
    assert r.returncode == 2 and field in r.stderr and why in r.stderr and str(bp) in r.stderr, r.stderr
    assert not out.exists()


def test_pyxcp_push_of_eight_bytes_is_applied_whole_or_refused_unchanged(target, sig) -> None:
    """pyxcp 0.29's push() sends the tail of an 8-byte block at MAX_CTO 8 as a second DOWNLOAD (not
    DOWNLOAD_NEXT): the slave refuses the half field it then gets, and the page stays as it was.  (Should
    pyxcp send DOWNLOAD_NEXT, the write is applied whole instead: either way never half.)"""
    ch = characteristics()
    k1, k2 = ch["pid_k1"], ch["pid_k2"]
    with target.master() as x:
        x.getCommModeInfo()
        before = x.shortUpload(4, k1.address, 1) + x.shortUpload(4, k2.address, 1)
        new = (s32(before[:4]) + 1000).to_bytes(4, "little", signed=True) + \
            (s32(before[4:]) - 1000).to_bytes(4, "little", signed=True)
        try:
            x.push(k1.address, 1, new)
            refused = None
        except Exception as exc:   # noqa: BLE001 - pyxcp's XcpResponseError
            refused = error_code(exc)
        # PIL steps are what apply a staged write: run one period, then read the page in force
        run_drive_pil(target.s, BOARD, np.zeros(1))
        after = x.shortUpload(4, k1.address, 1) + x.shortUpload(4, k2.address, 1)
    if refused is None:
        assert after == new
    else:
        assert refused == ERR_OUT_OF_RANGE and after == before


def test_sim_drive_can_lines_under_asan_ubsan(tmp_path) -> None:
    """The target's CAN line parsers (XCP's on its own fd, the link's with `can --xcp can`) under
    AddressSanitizer + UBSan: malformed, overlong, truncated and foreign lines are dropped, the slave
    still answers CONNECT on its 29-bit id; no sanitizer report, exit 0 when the harness closes."""
    import random

    from annfw.codegen.build import sanitizer_env

    exe = build_sim_drive(BOARD, tmp_path, sanitize=True)
    rng = random.Random(14)
    junk = [b"", b" ", b"18FFA000", b"18FFA000 ", b"18FFA000 9 00", b"18FFA000 2 F", b"18FFA000 2 FFZZ",
            b"18FFA0001 2 FF00", b"1FFFFFFFF 1 00", b"800 1 00", b"18FFA000 -1 00", b"x" * 300,
            b"18FFA000 8 " + b"F" * 200, b"18FFA002 2 FF00", b"7FF 8 0011223344556677"]
    junk += [bytes(rng.randrange(32, 127) for _ in range(rng.randrange(0, 40))) for _ in range(400)]
    connect = b"18FFA000 2 FF00\n"
    for mode in ("fd", "stdio"):
        if mode == "fd":
            mine, theirs = socket.socketpair()
            p = subprocess.Popen([str(exe), "--xcp", f"can:{theirs.fileno()}"], pass_fds=[theirs.fileno()],
                                 stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                 env=sanitizer_env())
            theirs.close()
            send, fd = mine.sendall, mine
        else:
            p = subprocess.Popen([str(exe), "can", "--xcp", "can"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, env=sanitizer_env(), bufsize=0)
            send, fd = p.stdin.write, None
        send(b"\n".join(junk) + b"\n" + connect)
        deadline, got = time.monotonic() + 20, b""
        src = fd if fd is not None else p.stdout
        os.set_blocking(src.fileno(), False)
        while b"18FFA001 8 FF" not in got and time.monotonic() < deadline:
            try:
                chunk = src.recv(4096) if fd is not None else src.read(4096)
            except BlockingIOError:
                chunk = None
            got += chunk or b""
            time.sleep(0.02)
        assert b"18FFA001 8 FF" in got, (mode, got[-300:])   # CONNECT's positive response, MAX_CTO 8 in it
        line = next(ln for ln in got.split(b"\n") if ln.startswith(b"18FFA001 8 FF"))
        assert bytes.fromhex(line.split()[2].decode())[3] == 8
        if fd is not None:
            mine.close()
        p.stdin.close()
        assert p.wait(timeout=20) == 0, (mode, p.stderr.read()[-3000:])
