"""XCP on SxI framing (firmware_templates/xcp/annfw_xcp_tl.c) in C under AddressSanitizer and UBSan:
LEN + CTR + packet + FILL + CHECKSUM_WORD byte for byte as pyxcp frames it, and resynchronisation after
garbage, dropped, flipped and truncated bytes against a Python model of the same rules (docs/xcp.md, "SxI").
"""

from __future__ import annotations

import random
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from annfw.codegen.build import STRICT_FLAGS, sanitizer_env

from .conftest import C_DIR
from .test_xcp_c import SAN, XCP_DIR, _cfg_dir

MAX_CTO = 64


def checksum(b: bytes) -> int:
    """pyxcp's CHECKSUM_WORD: the sum of the little-endian words (an odd length: a 0x00 fill), mod 2^16."""
    if len(b) % 2:
        b += b"\0"
    return sum(struct.unpack(f"<{len(b) // 2}H", b)) & 0xFFFF


def frame(pkt: bytes, ctr: int) -> bytes:
    body = struct.pack("<HH", len(pkt), ctr & 0xFFFF) + pkt
    if len(body) % 2:
        body += b"\0"
    return body + struct.pack("<H", checksum(body))


class Model:
    """The receiver's rules in Python: a header with LEN 0 or > MAX_CTO, or a failed checksum, drops one
    byte; a whole message that checks is taken.  Tracks the stream offset of every delivery."""

    def __init__(self, max_cto: int = MAX_CTO) -> None:
        self.max_cto = max_cto
        self.buf = bytearray()
        self.base = 0                    # stream offset of buf[0]
        self.out: list[tuple[int, int, bytes]] = []   # (offset, message length, packet)
        self.bad = self.dropped = 0

    def _drop(self, k: int) -> None:
        del self.buf[:k]
        self.base += k

    def _scan(self) -> None:
        while len(self.buf) >= 4:
            n = self.buf[0] | self.buf[1] << 8
            if n == 0 or n > self.max_cto:
                self.bad += 1
                self.dropped += 1
                self._drop(1)
                continue
            body = 4 + n + (4 + n) % 2
            if len(self.buf) < body + 2:
                return
            if checksum(bytes(self.buf[:body])) == self.buf[body] | self.buf[body + 1] << 8:
                self.out.append((self.base, body + 2, bytes(self.buf[4:4 + n])))
                self._drop(body + 2)
            else:
                self.bad += 1
                self.dropped += 1
                self._drop(1)

    def rx(self, b: bytes) -> None:
        self.buf += b
        self._scan()

    def idle(self) -> None:
        while self.buf:
            self.dropped += 1
            self._drop(1)
            self._scan()


@pytest.fixture(scope="module")
def unit(tmp_path_factory) -> Path:
    cc = shutil.which("clang") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    tmp = tmp_path_factory.mktemp("xcp_sxi")
    exe = tmp / "xcp_sxi_unit"
    subprocess.run([cc, *STRICT_FLAGS, "-Werror", *SAN, "-DANNFW_XCP_MAX_CTO_BUF=64u", f"-I{_cfg_dir(tmp)}",
                    f"-I{XCP_DIR}", str(C_DIR / "xcp_sxi_unit.c"), str(XCP_DIR / "annfw_xcp_tl.c"), "-o", str(exe)],
                   check=True, capture_output=True, text=True, timeout=120)
    return exe


class Sxi:
    def __init__(self, exe: Path, max_cto: int = MAX_CTO) -> None:
        self.p = subprocess.Popen([str(exe), str(max_cto)], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, env=sanitizer_env())

    def _call(self, kind: int, data: bytes = b"") -> list[tuple[int, bytes]]:
        self.p.stdin.write(struct.pack("<BH", kind, len(data)) + data)
        self.p.stdin.flush()
        out = []
        while True:
            k, n = struct.unpack("<BH", self.p.stdout.read(3))
            if k == 0:
                return out
            out.append((k, self.p.stdout.read(n)))

    def rx(self, data: bytes) -> list[bytes]:
        out = []
        for i in range(0, len(data), 60000):
            out += [b for k, b in self._call(0, data[i:i + 60000]) if k == 1]
        return out

    def idle(self) -> list[bytes]:
        return [b for k, b in self._call(1) if k == 1]

    def tx(self, pkt: bytes, cap: int = 7 + MAX_CTO) -> bytes:
        (k, b), = self._call(2, struct.pack("<H", cap) + pkt)
        assert k == 2
        return b

    def counters(self) -> dict[str, int]:
        (k, b), = self._call(3)
        return dict(zip(("have", "msgs", "bad", "dropped", "ctr"), struct.unpack("<5I", b)))

    def close(self) -> None:
        self.p.stdin.close()
        err = self.p.stderr.read().decode(errors="replace")
        assert self.p.wait(timeout=30) == 0, err
        assert "Sanitizer" not in err and "runtime error" not in err, err


@pytest.fixture
def sxi(unit):
    s = Sxi(unit)
    yield s
    s.close()


def test_tx_frames_every_length_as_pyxcp_does(sxi) -> None:
    """LEN, CTR (one up per message), the packet, a fill byte when 4 + LEN is odd, the word checksum; pyxcp's
    own framing of the same bytes is identical and its receiver takes every message."""
    pytest.importorskip("pyxcp")
    from pyxcp.transport.transport_ext import (ChecksumType, SxiFrLCWC16, XcpFraming, XcpFramingConfig,
                                               XcpTransportLayerType)

    cfg = XcpFramingConfig(transport_layer_type=XcpTransportLayerType.SXI, header_len=2, header_ctr=2,
                           header_fill=0, tail_fill=False, tail_cs=ChecksumType.WORD_CHECKSUM)
    theirs = XcpFraming(cfg)
    got: list[tuple[bytes, int, int]] = []
    recv = SxiFrLCWC16(lambda d, n, c: got.append((bytes(d), n, c)))
    rng = random.Random(14)
    for ctr, n in enumerate(range(1, MAX_CTO + 1)):
        pkt = bytes(rng.randrange(256) for _ in range(n))
        mine = sxi.tx(pkt)
        assert mine == frame(pkt, ctr)
        assert mine == bytes(theirs.prepare_request(pkt[0], *pkt[1:]))   # the master's framing: the same bytes
        assert len(mine) == 6 + n + (n % 2)
        recv.feed_bytes(mine)
        assert got[-1] == (pkt, n, ctr)
    assert sxi.counters()["ctr"] == MAX_CTO
    assert sxi.tx(b"\xff" * 10, cap=7) == b""                               # too small a buffer: nothing


def test_rx_takes_every_length_in_any_chunking(sxi) -> None:
    rng = random.Random(1)
    pkts = [bytes(rng.randrange(256) for _ in range(n)) for n in range(1, MAX_CTO + 1)] * 3
    stream = b"".join(frame(p, i) for i, p in enumerate(pkts))
    got, i = [], 0
    while i < len(stream):
        k = rng.choice((1, 1, 2, 3, 7, 50, 200))
        got += sxi.rx(stream[i:i + k])
        i += k
    assert got == pkts
    c = sxi.counters()
    assert (c["have"], c["msgs"], c["bad"], c["dropped"]) == (0, len(pkts), 0, 0)


def test_refused_headers_and_every_single_bit_flip(sxi) -> None:
    """LEN 0 and LEN > MAX_CTO are refused at once; every one-bit change anywhere in a message fails its
    checksum (or its header); the message after it is taken."""
    ok = frame(b"\xfd", 0)
    assert sxi.rx(frame(b"", 0) + ok) == [b"\xfd"]
    assert sxi.rx(frame(bytes(MAX_CTO + 1), 0)[:8] + ok) == [b"\xfd"]
    pkt = bytes(range(0xF0, 0xF0 + 9))
    good = frame(pkt, 7)
    for bit in range(8 * len(good)):
        bad = bytearray(good)
        bad[bit // 8] ^= 1 << (bit % 8)
        got = sxi.rx(bytes(bad) + ok + ok)
        got += sxi.idle()
        assert pkt not in got, bit
        assert got[-2:] == [b"\xfd", b"\xfd"], (bit, got)
    assert sxi.counters()["have"] == 0


def test_a_lost_byte_costs_its_message_not_the_link(sxi) -> None:
    """Request and answer, as a master runs it: a command with a byte lost gets no answer; after the line's idle
    timeout (the master waits for the answer, so nothing else comes) the next command is taken."""
    cmds = [bytes([0xF4, 4, 0, 0]) + struct.pack("<I", 0x100 + i) for i in range(40)]
    for i, c in enumerate(cmds):
        f = frame(c, i)
        if i % 3 == 1:
            j = (i * 5) % len(f)
            f = f[:j] + f[j + 1:]                    # one byte lost on the wire
            assert sxi.rx(f) == []                   # no answer
            assert sxi.idle() == []                  # the master's timeout: the partial message goes
            assert sxi.counters()["have"] == 0
        else:
            assert sxi.rx(f) == [c]


def test_idle_finds_a_message_behind_a_stale_header(sxi) -> None:
    """A header whose message never completes (its rest was lost) holds back a whole message behind it; the idle
    scan takes that message and leaves nothing."""
    stale = frame(bytes(60), 0)[:10]                 # LEN 60: waits for 68 bytes
    ok = frame(b"\xfa\x01", 1)
    assert sxi.rx(stale + ok) == []
    assert sxi.idle() == [b"\xfa\x01"]
    assert sxi.counters()["have"] == 0
    assert sxi.idle() == []


def _corrupted_stream(rng: random.Random, n: int) -> tuple[list[bytes], list[tuple[int, int, bytes]]]:
    """n messages, a third of them damaged (a byte dropped, a bit flipped, the tail cut, a byte doubled), garbage
    between some; returns the byte chunks and the intact messages (stream offset, length, packet)."""
    chunks, intact, off = [], [], 0
    for i in range(n):
        if rng.random() < 0.1:
            g = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 12)))
            chunks.append(g)
            off += len(g)
        pkt = bytes(rng.randrange(256) for _ in range(rng.randrange(1, MAX_CTO + 1)))
        f = orig = frame(pkt, i)
        r = rng.random()
        if r < 0.08:
            j = rng.randrange(len(f))
            f = f[:j] + f[j + 1:]
        elif r < 0.16:
            j = rng.randrange(len(f))
            f = f[:j] + bytes([f[j] ^ (1 << rng.randrange(8))]) + f[j + 1:]
        elif r < 0.24:
            f = f[:rng.randrange(1, len(f))]
        elif r < 0.32:
            j = rng.randrange(len(f))
            f = f[:j + 1] + f[j:]
        if orig in f:                    # undamaged (also a doubled first or last byte: garbage beside it)
            intact.append((off + f.index(orig), len(orig), pkt))
        chunks.append(f)
        off += len(f)
    return chunks, intact


def test_garbage_drops_and_flips_resynchronise_as_the_model(sxi) -> None:
    """8000 messages with garbage and damage, fed in random pieces: the C takes exactly the messages the model
    takes, at the same offsets; every intact message is among them except where a false header that happened
    to check (about 1 in 65536 tries) overlapped it; the counters agree."""
    rng = random.Random(20240514)
    chunks, intact = _corrupted_stream(rng, 8000)
    stream = b"".join(chunks)
    m = Model()
    got, i = [], 0
    while i < len(stream):
        k = rng.randrange(1, 300)
        got += sxi.rx(stream[i:i + k])
        m.rx(stream[i:i + k])
        i += k
    got += sxi.idle()
    m.idle()
    assert got == [p for _, _, p in m.out]
    c = sxi.counters()
    assert (c["have"], c["msgs"], c["bad"], c["dropped"]) == (0, len(m.out), m.bad, m.dropped)
    true = {(o, n) for o, n, _ in intact}
    false = [(o, n) for o, n, _ in m.out if (o, n) not in true]
    hidden = [(o, n) for o, n, _ in intact if any(fo < o + n and o < fo + fn for fo, fn in false)]
    taken = {(o, n) for o, n, _ in m.out}
    missing = [(o, n) for o, n, _ in intact if (o, n) not in taken and (o, n) not in hidden]
    assert missing == []
    assert len(intact) > 5000 and len(false) <= 3 and len(hidden) <= 2 * len(false), (len(false), len(hidden))


def test_pure_garbage_leaves_nothing(sxi) -> None:
    rng = random.Random(3)
    junk = bytes(rng.randrange(256) for _ in range(200000))
    m = Model()
    m.rx(junk)
    m.idle()
    got = sxi.rx(junk) + sxi.idle()
    assert got == [p for _, _, p in m.out]
    assert sxi.counters()["have"] == 0
    assert sxi.rx(frame(b"\xff\x00", 0)) == [b"\xff\x00"]     # and the link works after it
