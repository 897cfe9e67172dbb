"""Fault injection with ground truth: 0 undetected corrupt frames at 1e-3."""

from __future__ import annotations

import random

from annfw.hil import can_layout
from annfw.hil.faults import ByteFaultInjector, CanFaultInjector, GroundTruth
from annfw.hil.protocol import MAX_PAYLOAD, Deframer, Message, MsgType, encode_frame

N_FRAMES = 100_000


def test_serial_faults_1e3_over_1e5_frames() -> None:
    rng = random.Random(2026)
    types = [int(t) for t in MsgType]
    msgs = [Message(rng.choice(types), i & 0xFFFF, rng.randbytes(rng.randrange(0, MAX_PAYLOAD + 1)))
            for i in range(N_FRAMES)]
    stream = b"".join(encode_frame(m) for m in msgs)
    inj = ByteFaultInjector(1e-3, seed=5)
    truth = GroundTruth()
    clean, rx = Deframer(), Deframer()
    accepted = []
    for off in range(0, len(stream), 4096):
        chunk = stream[off:off + 4096]
        truth.expect(clean.feed(chunk))
        for _stall, part in inj.apply(chunk):
            accepted += rx.feed(part)
    undetected = sum(not truth.verify(m) for m in accepted)
    c = inj.counts
    assert clean.stats.frames == N_FRAMES
    assert c.total > 1000 and set(c.by_kind) == {"corrupt", "drop", "insert", "delay"}
    assert undetected == 0
    lost = N_FRAMES - len(accepted)
    # every frame hit by a data fault is rejected (or, rarely, survives intact)
    assert 0 < lost <= c.frames_hit + c.by_kind["drop"]
    assert rx.stats.bad_frames > 0
    assert rx.stats.frames == len(accepted)


def test_can_faults_1e3() -> None:
    rng = random.Random(9)
    msgs = [Message(MsgType.TELEMETRY, i & 0xFFFF, rng.randbytes(rng.randrange(0, 60)))
            for i in range(8_000)]
    inj = CanFaultInjector(1e-2, seed=3)
    truth = GroundTruth()
    clean, rx = can_layout.Reassembler(), can_layout.Reassembler()
    late: list[tuple[int, tuple[int, bytes]]] = []
    accepted = []
    k = 0
    for m in msgs:
        for f in can_layout.segment(m):
            if (g := clean.feed(*f)) is not None:
                truth.expect([g])
            for delay, h in inj.apply(f):
                late.append((k + int(delay * 4000), h))  # delay in "frame slots"
            k += 1
            due = [x for x in late if x[0] <= k]
            late = [x for x in late if x[0] > k]
            for _, h in due:
                if (g := rx.feed(*h)) is not None:
                    accepted.append(g)
    assert sum(not truth.verify(m) for m in accepted) == 0
    assert set(inj.counts.by_kind) == {"drop", "delay", "duplicate"}
    assert len(accepted) < len(msgs)
    assert len({m.seq for m in accepted}) == len(accepted)
