"""Python codec against the C link layer's receive path and dispatcher.

Random request streams (clean and corrupted frames mixed, arbitrary chunking
by the pipe) go into the C test target; its answers are decoded by the Python
codec and compared with a Python model of the dispatcher and test application.
"""

from __future__ import annotations

import random
import struct
import subprocess

from hypothesis import given, settings
from hypothesis import strategies as st

from annfw.hil.protocol import Deframer, Identity, Message, MsgType, ParamValue, PilStep, Result, encode_frame

from .test_link_serial import AppModel


class DispatchModel:
    """What tests/hil/c/test_target.c answers (IDLE at start, PIL after MODE_SET 1)."""

    def __init__(self) -> None:
        self.app = AppModel()
        self.params = [0] * 8
        self.mode = 0
        self.watchdog = 100
        self.last_seq = 0  # the last request taken (the seq of a BAD_FRAME NACK)

    def damaged(self) -> Message:
        """The NACK a damaged frame gets at once (protocol 2)."""
        return Message(MsgType.NACK, self.last_seq, bytes([Result.BAD_FRAME, 0]))

    def answer(self, m: Message) -> Message | None:
        t, p, seq = m.type, m.payload, m.seq

        def nack(code: int) -> Message:
            return Message(MsgType.NACK, seq, bytes([code, t]))

        if t & 0x80:
            return None  # target-to-host types are ignored
        if not p and t in (MsgType.MODE_SET, MsgType.PIL_STEP, MsgType.PARAM_GET, MsgType.PARAM_SET):
            return nack(Result.NOT_CACHED)  # asks for a cached reply it does not hold; not taken
        self.last_seq = seq

        if t == MsgType.MODE_SET:
            if len(p) != 1 or p[0] > 2:
                return nack(Result.BAD_LENGTH)
            self.mode = p[0]
            return Message(MsgType.MODE_ACK, seq, bytes([self.mode, 0]))
        if t == MsgType.PIL_STEP:
            if self.mode != 1:
                return nack(Result.WRONG_MODE)
            if len(p) < 4 or (len(p) - 4) % 4 or (len(p) - 4) // 4 > 12:
                return nack(Result.BAD_LENGTH)
            s = PilStep.unpack(p)
            return Message(MsgType.PIL_RESULT, seq, PilStep(s.step, self.app.step(s.step, s.values)).pack())
        if t == MsgType.PARAM_SET:
            if len(p) != 5:
                return nack(Result.BAD_LENGTH)
            pid, v = struct.unpack("<Bi", p)
            if pid == 0xF0:  # the link's own watchdog parameter
                ok = 5 <= v <= 60000
                self.watchdog = v if ok else self.watchdog
                return Message(MsgType.PARAM_VALUE, seq,
                               ParamValue(pid, 0 if ok else Result.BAD_PARAM, self.watchdog).pack())
            if pid >= 8:
                return Message(MsgType.PARAM_VALUE, seq, ParamValue(pid, Result.BAD_PARAM, 0).pack())
            if pid == 0:
                v = max(-1000, min(1000, v))
            self.params[pid] = v
            return Message(MsgType.PARAM_VALUE, seq, ParamValue(pid, 0, v).pack())
        if t == MsgType.HEARTBEAT:
            return Message(MsgType.HEARTBEAT_ACK, seq, p[:4])
        return nack(Result.UNKNOWN_TYPE)


def _requests(rng: random.Random, n: int) -> list[Message]:
    out = [Message(MsgType.PARAM_SET, 1, struct.pack("<Bi", 0xF0, 60000)),  # no watchdog trips
           Message(MsgType.MODE_SET, 2, b"\x01")]
    for i in range(3, n + 3):
        k = rng.random()
        if k < 0.5:
            vals = [rng.randrange(-2**31, 2**31) for _ in range(rng.randrange(0, 13))]
            out.append(Message(MsgType.PIL_STEP, i, PilStep(rng.randrange(2**32), tuple(vals)).pack()))
        elif k < 0.6:
            out.append(Message(MsgType.PIL_STEP, i, rng.randbytes(rng.randrange(0, 60))))
        elif k < 0.75:
            pid = rng.choice([0, 1, 3, 6, 8, 200, 0xF0])
            out.append(Message(MsgType.PARAM_SET, i, struct.pack("<Bi", pid, rng.randrange(-2**31, 2**31))))
        elif k < 0.85:
            out.append(Message(MsgType.HEARTBEAT, i, rng.randbytes(rng.randrange(0, 9))))
        else:
            t = rng.choice([0x00, 0x09, 0x3C, 0x7E, 0x84, 0xFF])
            out.append(Message(t, i, rng.randbytes(rng.randrange(0, 121))))
    return out


def _corrupt(frame: bytes, rng: random.Random) -> bytes:
    f = bytearray(frame)
    bits = rng.sample(range(8 * (len(f) - 1)), rng.randrange(1, 4))  # 1..3 distinct bit flips
    for b in bits:
        f[b // 8] ^= 1 << (b % 8)
    return bytes(f)


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.3))
def test_c_dispatch_matches_python_model(c_target, seed: int, corrupt_rate: float) -> None:
    rng = random.Random(seed)
    reqs = _requests(rng, 300)
    model = DispatchModel()
    stream = bytearray(b"\x00")
    expected: list[Message] = []
    for i, m in enumerate(reqs):
        frame = encode_frame(m)
        if i >= 2 and rng.random() < corrupt_rate:
            # a corrupted frame, then a clean delimiter so the next one resyncs; every block
            # it makes (a flip can make a 0x00, splitting it) gets NACK(BAD_FRAME) at once
            bad = _corrupt(frame, rng) + b"\x00"
            stream += bad
            expected += [model.damaged() for block in bad.split(b"\x00") if block]
            continue
        stream += frame
        a = model.answer(m)
        if a is not None:
            expected.append(a)
    r = subprocess.run([str(c_target), "serve"], input=bytes(stream), capture_output=True, timeout=60)
    assert r.returncode == 0, r.stderr
    d = Deframer()
    got = d.feed(r.stdout)
    assert d.stats.bad_frames == 0
    assert got[0].type == MsgType.IDENTITY and Identity.unpack(got[0].payload).announce
    assert got[1:] == expected
