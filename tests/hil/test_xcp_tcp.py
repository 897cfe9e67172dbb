"""XCP on TCP against the simulated host target, pyxcp as the master (docs/xcp.md).

The target runs the generated drive of the shipped board in PIL mode through annfw's own link
(every step compared bit for bit with the Python reference), and serves XCP beside it; pyxcp
reads what the link and the reference say the drive holds at that step.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("pyxcp")

from annfw.hil.drive_sim import run_period  # noqa: E402
from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil  # noqa: E402
from annfw.hil.link import ExpectedIdentity, LinkSession  # noqa: E402
from annfw.hil.simtarget import SimTarget  # noqa: E402
from annfw.hil.transport import SerialMessageTransport, SerialTransport  # noqa: E402
from annfw.models.board import load_board  # noqa: E402

from .xcp_helpers import (BOARD, characteristics, config_file, error_code, free_port, master, measurements, s32, u32,  # noqa: E402
                          wait_listening)

ERR_CMD_UNKNOWN, ERR_OUT_OF_RANGE, ERR_ACCESS_DENIED = 0x20, 0x22, 0x24
SIZE = {"int8_t": 1, "uint8_t": 1, "int16_t": 2, "uint16_t": 2, "int32_t": 4, "uint32_t": 4}


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("xcp_sim"))


@pytest.fixture(scope="module")
def sig() -> dict:
    return measurements(BOARD)


class Target:
    """The simulated drive with --xcp tcp on a free port, handshaken over its pty link."""

    def __init__(self, exe: Path, board: Path = BOARD) -> None:
        self.port = free_port()
        self.st = SimTarget([str(exe), "--xcp", f"tcp:127.0.0.1:{self.port}"], "pty")
        self.st.start()
        wait_listening(self.port, proc=self.st.proc)
        self.s = LinkSession(SerialMessageTransport(SerialTransport(self.st.endpoint)))
        self.s.handshake(ExpectedIdentity(bytes(32), board_identity(board)), force=True)

    def close(self) -> None:
        self.s.close()
        self.st.stop()


@pytest.fixture
def target(built):
    t = Target(built)
    yield t
    t.close()


def test_connect_and_identification(target, built, tmp_path) -> None:
    src = built.parent / "src"
    a2l = (src / "eps_rack.a2l").read_bytes()
    epk = re.search(rb'#define ANNFW_XCP_EPK "([0-9a-f]{32})"', (src / "annfw_xcp_rom.h").read_bytes()).group(1)
    with master(target.port) as x:
        p = x.slaveProperties
        assert (p.maxCto, p.maxDto, p.byteOrder, p.supportsDaq) == (255, 512, "INTEL", True)
        assert x.identifier(0) == "eps_rack"
        assert x.identifier(1) == "eps_rack.a2l"
        assert x.identifier(5) == epk.decode()
        assert epk in a2l                              # the A2L carries the same EPK
        with pytest.raises(Exception) as e:
            x.getId(2)                                 # file name with path: not available
        assert error_code(e.value) == ERR_OUT_OF_RANGE
    # pyxcp's own script, in an empty directory (it prompts when the file exists)
    work = tmp_path / "fetch"
    work.mkdir()
    cfg = config_file(tmp_path / "pyxcp_conf.py", target.port)
    r = subprocess.run([str(Path(sys.executable).parent / "xcp-fetch-a2l"), "-c", str(cfg)], cwd=work,
                       capture_output=True, text=True, timeout=120, env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(p.name for p in work.iterdir()) == ["eps_rack.a2l"]
    assert (work / "eps_rack.a2l").read_bytes() == a2l   # byte-identical to the generated NAME.a2l


def test_uploads_match_the_link_and_the_reference(target, sig) -> None:
    """At control steps k of a PIL session, SHORT_UPLOAD/UPLOAD at A2L addresses read what the link's
    PARAM_GET reads and what the bit-exact reference computed."""
    run_at = run_period(load_board(BOARD))
    steps = run_at + 60
    ref = np.where(np.arange(steps) >= run_at + 10, 8.0, 0.0)
    probes = {5, run_at + 40, steps - 1}
    got: dict[int, dict] = {}
    s = target.s
    names = ("control_step_count", "rack_angle", "reference_angle", "drive_state")
    with master(target.port) as x:
        def hook(k: int) -> None:
            if k not in probes:
                return
            row = {n: x.shortUpload(SIZE[sig[n].ctype], sig[n].address, sig[n].ext) for n in names}
            # one UPLOAD of the block from control_step_count to the end of meas_speed (20 bytes)
            first = sig["control_step_count"].address
            x.setMta(first, 0)
            row["block"] = x.upload(20)
            row["param_state"] = s.param_get(0).value
            row["param_reference"] = s.param_get(2).value
            got[k] = row

        res = run_drive_pil(s, BOARD, ref, hook=hook)
    assert res.mismatches == 0, res.first_mismatch
    assert sorted(got) == sorted(probes)
    fa = 2.0 ** _angle_frac(sig)
    for k, row in got.items():
        assert u32(row["control_step_count"]) == k                  # k control steps done before period k
        assert row["block"][:4] == row["control_step_count"]
        assert s32(row["reference_angle"]) == row["param_reference"]
        assert row["drive_state"][0] == row["param_state"] == res.state[k - 1]
        # the steering angle the last control step measured from the encoder, against the rack's true
        # angle then (the encoder's quantisation: 360 / (4096 * 26) deg = 1.7 LSB of 2^-9 deg)
        assert abs(s32(row["rack_angle"]) - res.steer_deg[k - 1] * fa) <= 4
        assert row["block"][8:12] == row["rack_angle"]                # meas_angle inside the block
    assert got[steps - 1]["drive_state"][0] == 3                       # RUN


def _angle_frac(sig: dict) -> int:
    f = sig["rack_angle"].factor
    return int(f.denominator).bit_length() - 1


def test_checksum_and_access_errors(target, sig) -> None:
    with master(target.port) as x:
        # BUILD_CHECKSUM (XCP_CRC_32) of the ROM against zlib.crc32 of the same bytes uploaded
        a2l_len = x.getId(4).length
        rom_len = 128 + a2l_len
        x.setMta(0, 2)
        rom = x.fetch(rom_len)
        x.setMta(0, 2)
        ck = x.buildChecksum(rom_len)
        assert str(ck.checksumType) == "XCP_CRC_32"
        assert ck.checksum == zlib.crc32(rom)
        # and of the drive's state (idle: nothing changes it between the two)
        n = sig["control_step_count"].address + 20
        x.setMta(0, 0)
        block = x.upload(n)
        x.setMta(0, 0)
        assert x.buildChecksum(n).checksum == zlib.crc32(block)
        # past the ROM's end: refused
        x.setMta(rom_len - 2, 2)
        with pytest.raises(Exception) as e:
            x.upload(4)
        assert error_code(e.value) == ERR_ACCESS_DENIED
        with pytest.raises(Exception) as e:
            x.shortUpload(4, rom_len - 1, 2)
        assert error_code(e.value) == ERR_ACCESS_DENIED
        # an address extension with no segment
        with pytest.raises(Exception) as e:
            x.shortUpload(4, 0, 7)
        assert error_code(e.value) == ERR_OUT_OF_RANGE
        # unknown / unsupported commands
        from pyxcp.types import Command

        for cmd in (Command.GET_VERSION, Command.SET_CAL_PAGE, Command.GET_SEED, Command.PROGRAM_START):
            with pytest.raises(Exception) as e:
                x.transport.request(cmd, 0, 0, 0)
            assert error_code(e.value) == ERR_CMD_UNKNOWN, cmd


def test_calibration_download_takes_effect_at_the_next_step(target, sig) -> None:
    """Two gains in one DOWNLOAD at A2L addresses: refused outside their range or partial (unchanged),
    else in force from the next control step on, which cal_applied_step names."""
    ch = characteristics(BOARD)
    if not ch:
        pytest.skip("the shipped board has no [calibration] table")
    k1, k2 = ch["pid_k1"], ch["pid_k2"]
    assert (k1.ext, k2.ext, k2.address - k1.address) == (1, 1, 4)
    raw = {n: (round(s.lo / s.factor), round(s.hi / s.factor)) for n, s in ch.items()}
    at = 12
    seen: dict[str, object] = {}
    with master(target.port) as x:
        def hook(k: int) -> None:
            if k == at:
                before = x.shortUpload(8, k1.address, 1)
                seen["before"] = before
                x.setMta(k1.address, 1)
                for bad in (raw["pid_k1"][1] + 1, raw["pid_k1"][0] - 1):
                    with pytest.raises(Exception) as e:
                        x.download(bad.to_bytes(4, "little", signed=True) + before[4:])
                    seen.setdefault("codes", []).append(error_code(e.value))
                with pytest.raises(Exception) as e:
                    x.download(before[:2])                     # half a field
                seen["codes"].append(error_code(e.value))
                seen["after_refusals"] = x.shortUpload(8, k1.address, 1)
                new = (raw["pid_k1"][1]).to_bytes(4, "little", signed=True) + \
                    (raw["pid_k2"][0]).to_bytes(4, "little", signed=True)
                x.setMta(k1.address, 1)
                x.download(new)
                seen["new"] = new
                seen["same_step"] = x.shortUpload(8, k1.address, 1)   # staged, not yet in force
            elif k == at + 1:
                seen["next_step"] = x.shortUpload(8, k1.address, 1)
                seen["applied"] = u32(x.shortUpload(4, sig["cal_applied_step"].address, 0))

        res = run_drive_pil(target.s, BOARD, np.zeros(at + 3), hook=hook)
    assert seen["codes"] == [ERR_OUT_OF_RANGE] * 3
    assert seen["after_refusals"] == seen["before"] == seen["same_step"]
    assert seen["next_step"] == seen["new"]
    assert seen["applied"] == at + 1                 # the first step after the write
    # the reference does not know of the write: the trajectory may differ from the step it took effect
    assert res.first_mismatch is None or res.first_mismatch["step"] >= at


@pytest.fixture(scope="module")
def literal(tmp_path_factory) -> Path:
    from tests.codegen.test_byte_identity import literal_board

    d = tmp_path_factory.mktemp("xcp_literal")
    return build_sim_drive(literal_board(d / "eps_rack.toml"), d / "build")


def test_download_refusals(target, sig, literal) -> None:
    """ext 0 (the drive's state) and the ROM are never written; ext 1 is empty without [calibration]."""
    a = sig["reference_angle"].address
    lit = Target(literal, BOARD)
    try:
        assert "ANNFW_CAL_PAGE 0" in (literal.parent / "src" / "annfw_drive.h").read_text()
        with master(lit.port) as x:
            x.setMta(0, 1)
            with pytest.raises(Exception) as e:
                x.download(b"\x01\x00\x00\x00")
            assert error_code(e.value) == ERR_ACCESS_DENIED
            with pytest.raises(Exception) as e:
                x.shortUpload(1, 0, 1)
            assert error_code(e.value) == ERR_ACCESS_DENIED
    finally:
        lit.close()
    with master(target.port) as x:
        before = x.shortUpload(4, a, 0)
        x.setMta(a, 0)
        with pytest.raises(Exception) as e:
            x.download(b"\x01\x00\x00\x00")
        assert error_code(e.value) == ERR_ACCESS_DENIED
        assert x.shortUpload(4, a, 0) == before
        assert target.s.param_get(2).value == s32(before)
        # the ROM is read-only too
        x.setMta(0, 2)
        with pytest.raises(Exception) as e:
            x.download(b"x")
        assert error_code(e.value) == ERR_ACCESS_DENIED


def test_udp_connect_identify_upload_and_a_refused_download(built, sig) -> None:
    """XCP on UDP (the same LEN + CTR header per datagram): pyxcp connects, reads the identification,
    uploads the step counter at its A2L address, and an out-of-range calibration write is refused."""
    import time

    port = free_port("udp")
    st = SimTarget([str(built), "--xcp", f"udp:127.0.0.1:{port}"], "pty")
    st.start()
    try:
        time.sleep(0.3)   # UDP has no listen() to poll for; the target binds before its first link frame
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)), force=True)
        try:
            with master(port, "UDP") as x:
                p = x.slaveProperties
                assert (p.maxCto, p.maxDto, p.byteOrder) == (255, 512, "INTEL")
                assert x.identifier(0) == "eps_rack" and x.identifier(1) == "eps_rack.a2l"
                n = sig["control_step_count"]
                assert len(x.shortUpload(4, n.address, n.ext)) == 4
                k1 = characteristics(BOARD)["pid_k1"]   # its A2L address (ext 1) and proven upper limit
                assert k1.ext == 1
                before = x.shortUpload(4, k1.address, k1.ext)
                raw_max = round(k1.hi / k1.factor)
                x.setMta(k1.address, k1.ext)
                with pytest.raises(Exception) as e:
                    x.download((raw_max + 1).to_bytes(4, "little", signed=True))
                assert error_code(e.value) == ERR_OUT_OF_RANGE
                assert x.shortUpload(4, k1.address, k1.ext) == before
        finally:
            s.close()
    finally:
        st.stop()
