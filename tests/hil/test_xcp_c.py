"""The XCP packet processor (firmware_templates/xcp/annfw_xcp.c) in C, under AddressSanitizer and
UBSan: the standard's error codes, block download applied with one write, BUILD_CHECKSUM, the DAQ
packets byte for byte, overload, and garbage or truncated packets (docs/xcp.md)."""

from __future__ import annotations

import random
import shutil
import struct
import subprocess
import zlib
from pathlib import Path

import pytest

from annfw.codegen.build import STRICT_FLAGS, sanitizer_env

from .conftest import C_DIR

XCP_DIR = Path(__file__).resolve().parents[2] / "firmware_templates" / "xcp"
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g", "-O1"]
RES, ERR = 0xFF, 0xFE
ERRS = {0x00, 0x10, 0x11, 0x20, 0x21, 0x22, 0x23, 0x24, 0x27, 0x29, 0x2A, 0x30, 0x31}
RAM = bytes((i * 7 + 3) & 0xFF for i in range(256))
ROM = bytes(ord("a") + i % 26 if i < 32 else (i * 13 + 1) & 0xFF for i in range(600))
ROM = ROM[:32] + b"unit" + ROM[36:]


def _cfg_dir(tmp: Path) -> Path:
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware
    from annfw.codegen.render_xcp import cfg_header
    from annfw.models import SHIPPED_BOARD

    d = tmp / "cfg"
    d.mkdir(exist_ok=True)
    (d / "annfw_xcp_cfg.h").write_text(cfg_header(plan_firmware(load_board_and_model(str(SHIPPED_BOARD), warn=False))))
    return d


@pytest.fixture(scope="module")
def unit(tmp_path_factory) -> Path:
    cc = shutil.which("clang") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    tmp = tmp_path_factory.mktemp("xcp_unit")
    exe = tmp / "xcp_unit"
    subprocess.run([cc, *STRICT_FLAGS, "-Werror", *SAN, "-DANNFW_XCP_MAX_SEGMENTS=4u", f"-I{_cfg_dir(tmp)}",
                    f"-I{XCP_DIR}", str(C_DIR / "xcp_unit.c"), str(XCP_DIR / "annfw_xcp.c"), "-o", str(exe)],
                   check=True, capture_output=True, text=True, timeout=120)
    return exe


class Slave:
    def __init__(self, exe: Path, max_cto: int = 255, max_dto: int = 512) -> None:
        self.p = subprocess.Popen([str(exe), str(max_cto), str(max_dto)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=sanitizer_env())

    def _rec(self, kind: int, data: bytes) -> None:
        self.p.stdin.write(struct.pack("<BH", kind, len(data)) + data)
        self.p.stdin.flush()

    def _read(self) -> list[bytes]:
        out = []
        while True:
            n = struct.unpack("<H", self.p.stdout.read(2))[0]
            if n == 0:
                return out
            out.append(self.p.stdout.read(n))

    def cmd(self, *b: int | bytes) -> list[bytes]:
        self._rec(0, b"".join(bytes([x]) if isinstance(x, int) else x for x in b))
        return self._read()

    def one(self, *b: int | bytes) -> bytes:
        r = self.cmd(*b)
        assert len(r) == 1, r
        return r[0]

    def event(self, ev: int, t: int) -> None:
        self._rec(3, struct.pack("<BI", ev, t))

    def drain(self) -> list[bytes]:
        self._rec(2, b"")
        return self._read()

    def ram(self, off: int, data: bytes) -> None:
        self._rec(4, struct.pack("<H", off) + data)

    def close(self) -> str:
        self.p.stdin.close()
        err = self.p.stderr.read().decode(errors="replace")
        assert self.p.wait(timeout=30) == 0, err
        assert "Sanitizer" not in err and "runtime error" not in err, err
        return err


def u32(v: int) -> bytes:
    return struct.pack("<I", v)


def connected(exe: Path, max_cto: int = 255, max_dto: int = 512) -> Slave:
    s = Slave(exe, max_cto, max_dto)
    r = s.one(0xFF, 0)
    assert r == bytes([RES, 0x05, 0x80, max_cto]) + struct.pack("<H", max_dto) + b"\x01\x01"
    return s


def err(code: int) -> bytes:
    return bytes([ERR, code])


def test_session_and_memory_commands(unit) -> None:
    s = Slave(unit)
    assert s.cmd(0xFD) == [] and s.cmd(0xF5, 4) == []          # before CONNECT: silence
    s.close()
    s = connected(unit)
    assert s.one(0xFD) == bytes([RES, 0, 0, 0, 0, 0])            # GET_STATUS: no DAQ running
    assert s.one(0xFC) == err(0x00)                              # SYNCH
    assert s.one(0xFB)[:5] == bytes([RES, 0, 1, 0, 2])           # master block mode, MAX_BS 2 (256 / 253)
    assert s.one(0xC0, 0) == err(0x20)                           # unknown: ERR_CMD_UNKNOWN
    assert s.one(0xEB, 0, 0, 0) == err(0x20)                     # SET_CAL_PAGE: not implemented
    assert s.one(0xF6, 0, 0) == err(0x21)                        # truncated SET_MTA: ERR_CMD_SYNTAX
    assert s.one(0xF5, 4) == err(0x29)                           # UPLOAD before any MTA: ERR_SEQUENCE
    assert s.one(0xF6, 0, 0, 9, u32(0)) == err(0x22)             # no segment 9: ERR_OUT_OF_RANGE
    assert s.one(0xF6, 0, 0, 0, u32(250)) == bytes([RES])
    assert s.one(0xF5, 6) == bytes([RES]) + RAM[250:256]
    assert s.one(0xF5, 1) == err(0x24)                           # past the segment's end: ERR_ACCESS_DENIED
    assert s.one(0xF4, 4, 0, 0, u32(0xFFFFFFFE)) == err(0x24)    # wrapping offset
    assert s.one(0xF4, 0, 0, 0, u32(0)) == err(0x22)             # zero length
    assert s.one(0xF4, 255, 0, 0, u32(0)) == err(0x22)           # more than MAX_CTO - 1
    assert s.one(0xF4, 254, 0, 2, u32(0))[1:] == ROM[:254]
    assert s.one(0xDC) == bytes([RES, 0, 0, 0]) + u32(0x12345678)   # GET_DAQ_CLOCK
    # GET_ID: the MTA moves into the ROM, the length says how much to upload
    assert s.one(0xFA, 0) == bytes([RES, 0, 0, 0]) + u32(4)
    assert s.one(0xF5, 4) == bytes([RES]) + b"unit"
    assert s.one(0xFA, 4) == err(0x22)                           # declared with length 0
    assert s.one(0xFA, 2) == err(0x22)                           # not declared
    s.ram(8, b"\xAA\xBB")
    assert s.one(0xF4, 2, 0, 0, u32(8)) == bytes([RES, 0xAA, 0xBB])
    assert s.one(0xFE) == bytes([RES])                           # DISCONNECT
    assert s.cmd(0xFD) == []
    s.close()


def test_checksum_is_crc32_in_chunks(unit) -> None:
    s = connected(unit)
    rom = b"".join(s.one(0xF4, 200, 0, 2, u32(o))[1:] for o in (0, 200, 400))
    assert len(rom) == 600
    for ext, off, n, data in ((2, 0, 600, rom), (2, 17, 583, rom[17:]), (0, 0, 256, RAM), (0, 255, 1, RAM[255:])):
        assert s.one(0xF6, 0, 0, ext, u32(off)) == bytes([RES])
        assert s.one(0xF3, 0, 0, 0, u32(n)) == bytes([RES, 0x09, 0, 0]) + u32(zlib.crc32(data))
    assert s.one(0xF6, 0, 0, 2, u32(1)) == bytes([RES])
    assert s.one(0xF3, 0, 0, 0, u32(600)) == err(0x24)
    assert s.one(0xF3, 0, 0, 0, u32(0)) == err(0x22)
    # the MTA moved on by the block: the next checksum continues
    assert s.one(0xF6, 0, 0, 0, u32(0)) == bytes([RES])
    assert s.one(0xF3, 0, 0, 0, u32(100)) == bytes([RES, 9, 0, 0]) + u32(zlib.crc32(RAM[:100]))
    assert s.one(0xF3, 0, 0, 0, u32(100)) == bytes([RES, 9, 0, 0]) + u32(zlib.crc32(RAM[100:200]))
    s.close()


def _calls(s: Slave) -> int:
    return struct.unpack("<I", s.one(0xF4, 4, 0, 3, u32(0))[1:])[0]


def test_downloads(unit) -> None:
    s = connected(unit)
    assert s.one(0xF6, 0, 0, 0, u32(0)) == bytes([RES])
    assert s.one(0xF0, 4, b"\1\2\3\4") == err(0x24)              # ext 0 is read only
    assert s.one(0xF6, 0, 0, 2, u32(0)) == bytes([RES])
    assert s.one(0xF0, 1, b"\0") == err(0x24)                    # so is the ROM
    assert s.one(0xF6, 0, 0, 1, u32(2)) == bytes([RES])
    assert s.one(0xF0, 4, u32(5)) == err(0x22)                   # misaligned: the segment's write refuses
    assert s.one(0xF6, 0, 0, 1, u32(0)) == bytes([RES])
    assert s.one(0xF0, 4, struct.pack("<i", 1001)) == err(0x22)  # out of range
    assert s.one(0xF0, 3, b"\1\2\3") == err(0x22)                # a partial value
    assert s.one(0xF0, 8, b"\1\2") == err(0x21)                  # fewer bytes than it says
    assert _calls(s) == 0 and s.one(0xF4, 32, 0, 1, u32(0)) == bytes([RES]) + bytes(32)
    vals = struct.pack("<8i", 1, -2, 3, -4, 5, 1000, -1000, 8)
    assert s.one(0xF6, 0, 0, 1, u32(0)) == bytes([RES])
    assert s.one(0xF0, 32, vals) == bytes([RES])
    assert _calls(s) == 1 and s.one(0xF4, 32, 0, 1, u32(0))[1:] == vals
    assert s.one(0xF0, 4, b"\0\0\0\0") == err(0x24)              # the MTA moved past the page's end
    assert s.one(0xED, 4, 0, 1, u32(4), struct.pack("<i", 77)) == bytes([RES])   # SHORT_DOWNLOAD
    assert _calls(s) == 2 and s.one(0xF4, 4, 0, 1, u32(4))[1:] == struct.pack("<i", 77)
    s.close()


def test_block_download_on_can_sized_packets_is_one_write(unit) -> None:
    s = connected(unit, 8, 8)
    vals = struct.pack("<4i", 10, 20, 30, 40)
    assert s.one(0xF6, 0, 0, 1, u32(8)) == bytes([RES])
    assert s.cmd(0xF0, 16, vals[:6]) == []                       # first of a block: no answer
    assert s.cmd(0xEF, 10, vals[6:12]) == []
    assert s.one(0xEF, 4, vals[12:16]) == bytes([RES])           # the last: one write of all 16 bytes
    assert _calls(s) == 1
    assert s.one(0xF4, 4, 0, 1, u32(8))[1:] == vals[:4] and s.one(0xF4, 4, 0, 1, u32(20))[1:] == vals[12:]
    # a DOWNLOAD_NEXT with the wrong remaining count: ERR_SEQUENCE with the count expected
    assert s.one(0xF6, 0, 0, 1, u32(0)) == bytes([RES])
    assert s.cmd(0xF0, 8, vals[:6]) == []
    assert s.one(0xEF, 1, vals[6:7]) == bytes([ERR, 0x29, 2])
    assert s.one(0xEF, 2, vals[6:8]) == err(0x29)                # the block was abandoned
    assert _calls(s) == 1
    # a refused block changes nothing: 4 values, the last out of range
    bad = struct.pack("<4i", 1, 2, 3, 5000)
    assert s.one(0xF6, 0, 0, 1, u32(0)) == bytes([RES])
    assert s.cmd(0xF0, 16, bad[:6]) == [] and s.cmd(0xEF, 10, bad[6:12]) == []
    assert s.one(0xEF, 4, bad[12:]) == err(0x22)
    assert _calls(s) == 1 and s.one(0xF4, 4, 0, 1, u32(0))[1:] == bytes(4)
    s.close()


def test_daq_packets(unit) -> None:
    s = connected(unit)
    assert s.one(0xD4, 0, 0, 0, 2) == err(0x29)                  # ALLOC_ODT before ALLOC_DAQ
    assert s.one(0xD6) == bytes([RES])                           # FREE_DAQ
    assert s.one(0xD5, 0, 5, 0) == err(0x30)                     # more lists than MAX_DAQ: ERR_MEMORY_OVERFLOW
    assert s.one(0xD5, 0, 1, 0) == bytes([RES])
    assert s.one(0xD5, 0, 1, 0) == err(0x29)                     # twice
    assert s.one(0xD4, 0, 1, 0, 2) == err(0x22)                  # list 1 does not exist
    assert s.one(0xD4, 0, 0, 0, 2) == bytes([RES])
    assert s.one(0xD3, 0, 0, 0, 0, 2) == bytes([RES])
    assert s.one(0xD3, 0, 0, 0, 1, 1) == bytes([RES])
    assert s.one(0xD3, 0, 0, 0, 1, 1) == err(0x29)               # entries of ODT 1 again
    assert s.one(0xE2, 0, 0, 0, 0, 2) == err(0x22)               # ODT 0 has 2 entries: 0, 1
    assert s.one(0xE1, 0xFF, 4, 0, u32(0)) == err(0x29)          # no valid DAQ pointer
    assert s.one(0xE2, 0, 0, 0, 0, 0) == bytes([RES])
    assert s.one(0xE1, 0x00, 4, 0, u32(0)) == err(0x22)          # bit entries: not supported
    assert s.one(0xE1, 0xFF, 9, 0, u32(0)) == err(0x22)          # > MAX_ODT_ENTRY_SIZE (8)
    assert s.one(0xE1, 0xFF, 4, 0, u32(254)) == err(0x24)        # crosses ext 0's end
    assert s.one(0xE1, 0xFF, 4, 0, u32(16)) == bytes([RES])
    assert s.one(0xE1, 0xFF, 8, 2, u32(32)) == bytes([RES])      # the pointer moved to entry 1; the ROM
    assert s.one(0xE1, 0xFF, 1, 0, u32(0)) == err(0x22)          # past the ODT's last entry
    assert s.one(0xE2, 0, 0, 0, 1, 0) == bytes([RES])
    assert s.one(0xE1, 0xFF, 2, 0, u32(100)) == bytes([RES])
    assert s.one(0xDE, 1, 0, 0) == err(0x2A)                     # no event yet: ERR_DAQ_CONFIG
    assert s.one(0xE0, 0x02, 0, 0, 0, 0, 1, 0) == err(0x27)      # STIM: ERR_MODE_NOT_VALID
    assert s.one(0xE0, 0x10, 0, 0, 5, 0, 1, 0) == err(0x22)      # no event 5
    assert s.one(0xE0, 0x10, 0, 0, 0, 0, 1, 0) == bytes([RES])   # timestamps, event 0, prescaler 1
    assert s.one(0xDF, 0, 0, 0) == bytes([RES, 0x10, 0, 0, 0, 0, 1, 0])
    assert s.one(0xDE, 1, 0, 0) == bytes([RES, 0])               # started, FIRST_PID 0
    assert s.one(0xFD)[1] == 0x40                                # DAQ_RUNNING
    assert s.one(0xE1, 0xFF, 4, 0, u32(0)) == err(0x11)          # running: ERR_DAQ_ACTIVE
    assert s.one(0xE2, 0, 0, 0, 0, 0) == err(0x11)               # running: ERR_DAQ_ACTIVE
    assert s.one(0xE0, 0x10, 0, 0, 1, 0, 1, 0) == err(0x11)
    s.event(1, 5)                                                # another event: nothing
    s.event(0, 0x01020304)
    s.ram(100, b"\x55\x66")
    s.event(0, 0x01020305)
    got = s.drain()
    first = bytes([0]) + u32(0x01020304) + RAM[16:20] + ROM[32:40]
    second = bytes([1]) + RAM[100:102]
    assert got[:2] == [first, second]
    assert got[2:] == [bytes([0]) + u32(0x01020305) + first[5:], bytes([1, 0x55, 0x66])]
    # a one-LSB change of the sampled state shows in the packet (the check above compares every byte)
    s.ram(16, bytes([RAM[16] ^ 1]))
    s.event(0, 7)
    assert s.drain()[0][5] == RAM[16] ^ 1
    # prescaler 3: every third event
    assert s.one(0xDE, 0, 0, 0) == bytes([RES, 0])
    assert s.one(0xE0, 0x00, 0, 0, 0, 0, 3, 0) == bytes([RES])
    assert s.one(0xDE, 2, 0, 0) == bytes([RES, 0])               # select
    assert s.one(0xDD, 1) == bytes([RES])                        # START_STOP_SYNCH: start selected
    for t in range(9):
        s.event(0, t)
    pk = s.drain()
    assert [p[0] for p in pk] == [0, 1] * 3 and len(pk[0]) == 1 + 12   # no timestamp now
    assert s.one(0xDD, 0) == bytes([RES])                        # stop all
    s.event(0, 1)
    assert s.drain() == []
    s.close()


def test_full_queue_drops_whole_samples_and_says_so(unit) -> None:
    s = connected(unit)
    for b in (bytes([0xD6]), bytes([0xD5, 0, 1, 0]), bytes([0xD4, 0, 0, 0, 1]), bytes([0xD3, 0, 0, 0, 0, 8]),
              bytes([0xE2, 0, 0, 0, 0, 0])):
        assert s.one(b) == bytes([RES])
    for k in range(8):
        assert s.one(0xE1, 0xFF, 8, 0, u32(8 * k)) == bytes([RES])
    assert s.one(0xE0, 0x10, 0, 0, 0, 0, 1, 0) == bytes([RES])
    assert s.one(0xDE, 1, 0, 0) == bytes([RES, 0])
    n = 400
    for t in range(n):                                           # 69-byte samples into a 4 KiB queue, none read
        s.event(0, t)
    pk = s.drain()
    assert pk[0] == bytes([0xFD, 0x09])                          # EV_DAQ_OVERLOAD first
    dto = pk[1:]
    assert 0 < len(dto) < n
    ts = [struct.unpack("<I", p[1:5])[0] for p in dto]
    assert ts == list(range(len(dto)))                           # the first samples, whole, in order
    assert all(p == bytes([0]) + u32(i) + RAM[:64] for i, p in enumerate(dto))
    s.event(0, 999)
    assert s.drain() == [bytes([0]) + u32(999) + RAM[:64]]       # room again; no second overload event
    s.close()


@pytest.mark.parametrize("prescaler", [1, 2])
def test_word_lists_wrap_and_overload_exactly(unit, prescaler) -> None:
    """A list of 4-byte entries (some unaligned) with timestamps: with prescaler 1 annfw_xcp_event's short path
    (one ODT of words), with 2 the general one; both give every packet byte for byte across many wraps of the
    queue, drained at random intervals, the sampled RAM changing between events, and a full queue drops whole
    samples with one EV_DAQ_OVERLOAD."""
    rng = random.Random(prescaler)
    offs = [1, 8, 13, 100, 150, 252]
    s = connected(unit)
    for b in (bytes([0xD6]), bytes([0xD5, 0, 1, 0]), bytes([0xD4, 0, 0, 0, 1]),
              bytes([0xD3, 0, 0, 0, 0, len(offs)]), bytes([0xE2, 0, 0, 0, 0, 0])):
        assert s.one(b) == bytes([RES])
    for o in offs:
        assert s.one(0xE1, 0xFF, 4, 0, u32(o)) == bytes([RES])
    assert s.one(0xE0, 0x10, 0, 0, 0, 0, prescaler, 0) == bytes([RES])
    assert s.one(0xDE, 1, 0, 0) == bytes([RES, 0])
    ram = bytearray(RAM)
    want: list[bytes] = []
    calls = 0

    def event(t: int) -> None:
        nonlocal calls
        calls += 1
        s.event(0, t)
        if calls % prescaler == 0:
            want.append(bytes([0]) + u32(t) + b"".join(bytes(ram[o:o + 4]) for o in offs))

    t = 0
    while t < 1500:
        for _ in range(rng.randrange(1, 60)):
            if rng.random() < 0.3:
                o = rng.randrange(0, 252)
                b = bytes(rng.randrange(256) for _ in range(4))
                s.ram(o, b)
                ram[o:o + 4] = b
            event(t)
            t += 1
        assert s.drain() == want
        want.clear()
    for _ in range(400 * prescaler):                               # 33-byte samples, 4 KiB, none read
        event(t)
        t += 1
    pk = s.drain()
    assert pk[0] == bytes([0xFD, 0x09]) and 0 < len(pk) - 1 < len(want)
    assert pk[1:] == want[:len(pk) - 1]                            # the first ones, whole, in order
    want.clear()
    event(t)
    assert s.drain() == want
    s.close()


def test_garbage_and_truncated_packets(unit) -> None:
    """20 000 random packets (half of them valid command codes with random or truncated bodies),
    with events and drains between: no sanitizer report, every answer a RES, a known ERR, an EV
    or a DAQ packet."""
    rng = random.Random(14)
    cmds = list(range(0xC0, 0x100))
    for max_cto in (255, 8):
        s = Slave(unit, max_cto, 512 if max_cto == 255 else 8)
        s.cmd(0xFF, 0)
        out: list[bytes] = []
        for i in range(10000):
            k = rng.random()
            if k < 0.02:
                s.event(rng.randrange(3), rng.randrange(1 << 32))
                continue
            if k < 0.04:
                out += s.drain()
                continue
            n = rng.choice([0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 12, 40, 255, 300])
            body = bytearray(rng.randbytes(n))
            if body and rng.random() < 0.6:
                body[0] = rng.choice(cmds)
            if len(body) > 1 and body[0] in (0xFF, 0xFE) and rng.random() < 0.9:
                body[0] = 0xFD                                   # keep the session up most of the time
            out += s.cmd(bytes(body))
            if rng.random() < 0.01:
                out += s.cmd(0xFF, 0)
        s.close()
        assert out
        for p in out:
            assert p[0] in (RES, 0xFD) or p[0] < 0xFC or (p[0] == ERR and p[1] in ERRS), p.hex()


@pytest.mark.parametrize("cc", ["gcc", "clang"])
@pytest.mark.parametrize("extra", [[], ["-DANNFW_XCP_MAX_CTO_BUF=8u", "-DANNFW_XCP_QUEUE_BYTES=256u"],
                                   ["-Os", "-DANNFW_XCP_MAX_DAQ=16u", "-DANNFW_XCP_MAX_ODT=252u"]])
def test_strict_compile_and_no_mutable_globals(cc, extra, tmp_path) -> None:
    if shutil.which(cc) is None:
        pytest.skip(f"{cc} not installed")
    obj = tmp_path / "x.o"
    for src in ("annfw_xcp.c", "annfw_xcp_tl.c"):
        r = subprocess.run([cc, *STRICT_FLAGS, "-Werror", "-Wcast-qual", "-Wstrict-prototypes", "-O2", *extra,
                            f"-I{_cfg_dir(tmp_path)}", f"-I{XCP_DIR}", "-c", str(XCP_DIR / src), "-o", str(obj)],
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, (src, r.stderr)
        syms = subprocess.run(["nm", str(obj)], capture_output=True, text=True).stdout
        kinds = {ln.split()[-2] for ln in syms.splitlines() if len(ln.split()) >= 2}
        assert not kinds & {"D", "d", "B", "b", "C"}, syms
        assert "malloc" not in syms
