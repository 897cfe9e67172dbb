"""Python codec unit and property tests, and Python vs C codec cross-checks."""

from __future__ import annotations

import random
import subprocess
import zlib

from hypothesis import given, settings
from hypothesis import strategies as st

from annfw.hil import can_layout, cobs
from annfw.hil.crc import CHECK_VALUE, crc32, crc32_nibble
from annfw.hil.protocol import (
    MAX_PAYLOAD, Deframer, Identity, IoFormat, Message, MsgType, PilStep, Status,
    check_baud, decode_frame, encode_frame,
)

messages = st.builds(
    Message,
    st.integers(0, 255),
    st.integers(0, 0xFFFF),
    st.binary(max_size=MAX_PAYLOAD),
)


def test_crc_check_value() -> None:
    assert crc32(b"123456789") == CHECK_VALUE
    assert crc32_nibble(b"123456789") == CHECK_VALUE


@given(st.binary(max_size=300))
def test_crc_forms_agree(data: bytes) -> None:
    assert crc32_nibble(data) == crc32(data) == zlib.crc32(data)


@given(st.binary(max_size=1200))
def test_cobs_roundtrip(data: bytes) -> None:
    enc = cobs.encode(data)
    assert 0 not in enc
    assert len(enc) <= cobs.max_encoded_len(len(data))
    assert cobs.decode(enc) == data


@given(messages)
def test_frame_roundtrip(msg: Message) -> None:
    f = encode_frame(msg)
    assert f.endswith(b"\x00") and 0 not in f[:-1]
    assert decode_frame(f) == msg


@settings(max_examples=200)
@given(st.lists(messages, min_size=1, max_size=20), st.data())
def test_deframer_any_chunking(msgs: list[Message], data: st.DataObject) -> None:
    stream = b"".join(encode_frame(m) for m in msgs)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    d = Deframer()
    got: list[Message] = []
    prev = 0
    for c in cuts + [len(stream)]:
        got += d.feed(stream[prev:c])
        prev = c
    assert got == msgs
    assert d.stats.bad_frames == 0


def test_deframer_resyncs_after_garbage() -> None:
    rng = random.Random(1)
    msgs = [Message(MsgType.TELEMETRY, i, rng.randbytes(rng.randrange(0, 60))) for i in range(200)]
    d = Deframer()
    got = d.feed(rng.randbytes(500).replace(b"\x00", b"\x01"))  # noise without delimiter
    stream = b"\x00"  # the sync byte a host sends first
    for m in msgs:
        stream += encode_frame(m)
    got += d.feed(stream)
    assert got == msgs
    assert d.stats.overflows == 1 and d.stats.crc_errors == 0


def test_deframer_corruption_never_yields_wrong_messages() -> None:
    rng = random.Random(7)
    msgs = [Message(rng.choice(list(MsgType)), i, rng.randbytes(rng.randrange(0, MAX_PAYLOAD + 1)))
            for i in range(3000)]
    sent = set(msgs)
    stream = bytearray(b"".join(encode_frame(m) for m in msgs))
    for _ in range(600):  # flip, drop and insert bytes
        i = rng.randrange(len(stream))
        op = rng.randrange(3)
        if op == 0:
            stream[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            del stream[i]
        else:
            stream.insert(i, rng.randrange(256))
    d = Deframer()
    got = []
    for off in range(0, len(stream), 97):
        got += d.feed(bytes(stream[off:off + 97]))
    assert all(m in sent for m in got)
    assert len(got) > 2000  # most frames survive; the rest are counted
    assert d.stats.bad_frames > 0
    assert d.stats.frames == len(got)


def test_oversized_block_is_dropped() -> None:
    d = Deframer()
    good = Message(MsgType.STATUS, 3, b"abc")
    assert d.feed(b"\x07" * 1000 + b"\x00" + encode_frame(good)) == [good]
    assert d.stats.overflows == 1


def test_payload_codecs() -> None:
    ident = Identity(1, "v1.2.3", bytes(range(32)), bytes(range(32, 64)),
                     (IoFormat(32, 0), IoFormat(16, 12)), (IoFormat(32, 16, False),) * 12)
    assert Identity.unpack(ident.pack()) == ident
    s = PilStep(2**32 - 1, (-(2**31), 2**31 - 1, 0))
    assert PilStep.unpack(s.pack()) == s
    st_ = Status(2, 0x10001, 123456, 99, 3, 4)
    assert Status.unpack(st_.pack()) == st_


def test_baud_warning() -> None:
    assert check_baud(921600, 12, warn=False) is None
    msg = check_baud(115200, 12, warn=False)
    assert msg is not None and "115200" in msg


@given(messages)
def test_can_segmentation_roundtrip(msg: Message) -> None:
    r = can_layout.Reassembler()
    frames = can_layout.segment(msg)
    assert all(len(d) <= 8 for _, d in frames)
    out = [r.feed(a, d) for a, d in frames]
    assert out[:-1] == [None] * (len(frames) - 1)
    assert out[-1] is not None and out[-1].payload == msg.payload and out[-1].type == msg.type
    assert out[-1].seq & 0xFF == msg.seq & 0xFF


def test_can_loss_duplicates_and_lateness() -> None:
    rng = random.Random(3)
    r = can_layout.Reassembler()
    msgs = [Message(MsgType.TELEMETRY, i & 0xFFFF, rng.randbytes(rng.randrange(0, 60))) for i in range(3000)]
    frames = [f for m in msgs for f in can_layout.segment(m)]
    faulty: list[tuple[int, bytes]] = []
    held: list[tuple[int, tuple[int, bytes]]] = []
    for i, f in enumerate(frames):
        x = rng.random()
        if x < 0.02:
            continue  # drop
        if x < 0.04:
            faulty += [f, f]  # duplicate
        elif x < 0.06:
            held.append((i + rng.randrange(1, 40), f))  # delay
        else:
            faulty.append(f)
        for h in [h for h in held if h[0] <= i]:
            faulty.append(h[1])
            held.remove(h)
    got = [m for a, d in faulty if (m := r.feed(a, d)) is not None]
    seqs = [m.seq for m in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)  # no duplicates, in order
    by_seq = {m.seq: m for m in msgs}
    assert all(by_seq[m.seq] == m for m in got)  # nothing wrong gets through
    assert len(got) > 2000


# ---------------------------------------------------------------- C against Python

def _run(exe, mode: str, text: str) -> list[str]:
    out = subprocess.run([str(exe), mode], input=text, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return out.stdout.splitlines()


def test_c_crc_and_cobs_match_python(c_target) -> None:
    rng = random.Random(11)
    blobs = [b"", b"\x00", b"123456789"] + [
        bytes(rng.choice([0, 255, rng.randrange(256)]) for _ in range(rng.randrange(0, 700)))
        for _ in range(400)]
    lines = _run(c_target, "crc", "".join(b.hex() + "\n" for b in blobs))
    assert len(lines) == len(blobs)
    for b, line in zip(blobs, lines):
        c, e = line.split(" ") if " " in line else (line, "")
        assert int(c, 16) == crc32(b)
        assert bytes.fromhex(e) == cobs.encode(b)


def test_c_frames_match_python(c_target) -> None:
    rng = random.Random(12)
    msgs = [Message(rng.randrange(256), rng.randrange(65536), rng.randbytes(rng.randrange(MAX_PAYLOAD + 1)))
            for _ in range(2000)]
    text = "".join(f"{m.type:x} {m.seq:x} {m.payload.hex() or '-'}\n" for m in msgs)
    lines = _run(c_target, "encode", text)
    assert len(lines) == len(msgs)
    for m, line in zip(msgs, lines):
        frame = bytes.fromhex(line)
        assert frame == encode_frame(m)
        assert decode_frame(frame) == m
