"""Link sessions against the C test target across processes, over a pty and TCP."""

from __future__ import annotations

import struct
import time

import pytest

from annfw.hil.link import ExpectedIdentity, IdentityMismatch, LinkNack, LinkSession, TargetReset
from annfw.hil.protocol import Message, Mode, MsgType, PilStep, Result, encode_frame
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import FaultySerial, SerialMessageTransport, SerialTransport

MODEL = bytes(range(32))
BOARD = bytes(0xA0 + i for i in range(32))


def _i32(x: int) -> int:
    x &= 0xFFFFFFFF
    return x - (1 << 32) if x & 0x80000000 else x


class AppModel:
    """Python reference of tests/hil/c/test_target.c's PIL step."""

    def __init__(self) -> None:
        self.acc = 0

    def step(self, step: int, ins: tuple[int, ...]) -> tuple[int, ...]:
        i = list(ins) + [0, 0, 0]
        self.acc = (self.acc + i[0]) & 0xFFFFFFFF
        return (_i32(self.acc), _i32(2 * i[1]), _i32(i[2] - step), len(ins))


def _session(endpoint: str, fault_rate: float = 0.0, **kw) -> LinkSession:
    bt = SerialTransport(endpoint)
    if fault_rate:
        bt = FaultySerial(bt, fault_rate, seed=4)
    return LinkSession(SerialMessageTransport(bt), **kw)


@pytest.fixture(params=["pty", "tcp"])
def target(request, c_target):
    with SimTarget([str(c_target), "serve"], request.param) as st:
        yield st


def test_handshake_and_identity_check(target) -> None:
    s = _session(target.endpoint)
    try:
        ident = s.handshake(ExpectedIdentity(MODEL, BOARD))
        assert ident.fw_version == "test-1.0"
        assert (len(ident.inputs), len(ident.outputs)) == (3, 4)
        assert ident.inputs[1].total_bits == 16 and ident.inputs[1].frac_bits == 12
        with pytest.raises(IdentityMismatch):
            s.handshake(ExpectedIdentity(bytes(32), BOARD))
        assert s.handshake(ExpectedIdentity(bytes(32), BOARD), force=True) == ident
    finally:
        s.close()


def test_pil_steps_match_reference(target) -> None:
    s = _session(target.endpoint)
    try:
        s.handshake()
        with pytest.raises(LinkNack) as e:
            s.pil_step(0, (1, 2, 3))  # still idle
        assert e.value.code == Result.WRONG_MODE
        s.set_watchdog(2000)
        s.set_mode(Mode.PIL)
        ref = AppModel()
        for k in range(1500):
            ins = (k * 7919 - 3000, -k, 2**31 - 1 - k)
            assert s.pil_step(k, ins).values == ref.step(k, ins), k
        c = s.summary()
        assert c["timeouts"] == c["retries"] == c["crc_errors"] == 0
        assert c["frames_received"] >= 1500
    finally:
        s.close()


def test_params_status_heartbeat_and_nacks(target) -> None:
    s = _session(target.endpoint)
    try:
        s.handshake()
        assert s.param_set(0, 5000).value == 1000  # clamped by the application
        assert s.param_get(0).value == 1000
        assert s.param_set(3, -77).value == -77
        assert s.param_get(9).result == Result.BAD_PARAM
        assert s.heartbeat(0xDEADBEEF) == 0xDEADBEEF
        st = s.status()
        assert st.mode == Mode.IDLE and st.rx_errors == 0
        with pytest.raises(LinkNack) as e:
            s.request(0x3C)  # unknown request type  # type: ignore[arg-type]
        assert e.value.code == Result.UNKNOWN_TYPE
    finally:
        s.close()


def test_retry_is_answered_from_cache_not_executed_twice(target) -> None:
    s = _session(target.endpoint)
    try:
        s.handshake()
        s.set_watchdog(2000)
        s.set_mode(Mode.PIL)
        t = s.transport
        # the session's next seq: the target drops a request older than the last one it took
        req = Message(MsgType.PIL_STEP, s._next_seq(), PilStep(0, (5, 0, 0)).pack())
        t.send(req)
        t.send(req)  # a retry: same seq
        a, b = t.recv(1.0), t.recv(1.0)
        assert a is not None and b is not None and a == b
        assert PilStep.unpack(a.payload).values[0] == 5
        assert s.pil_step(1, (5, 0, 0)).values[0] == 10  # accumulated once, not twice
    finally:
        s.close()


def test_watchdog_coasts_when_link_goes_quiet(target) -> None:
    s = _session(target.endpoint)
    try:
        s.handshake()
        s.set_watchdog(50)
        s.set_mode(Mode.STREAM)
        ev = None
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline:
            m = s.poll(0.2)
            if m is not None and m.type == MsgType.STATUS_EVENT:
                ev = m
                break
        assert ev is not None, "no watchdog event"
        st = s.status()
        assert st.mode == Mode.IDLE
        assert st.faults & 1 and st.faults & (1 << 16)  # link watchdog + app coasting
        s.set_mode(Mode.STREAM)  # re-entering clears the latched watchdog fault
        assert not s.status().faults & 1
    finally:
        s.close()


def test_stream_telemetry_and_setpoints(target) -> None:
    s = _session(target.endpoint)
    try:
        s.handshake()
        s.set_watchdog(500)
        s.set_mode(Mode.STREAM)
        got = []
        for k in range(120):
            s.setpoint([1000 + k])
            m = s.poll(0.5)
            assert m is not None
            if m.type == MsgType.TELEMETRY:
                got.append(PilStep.unpack(m.payload))
        assert len(got) >= 100
        assert got[-1].values[0] >= 1000  # the setpoint is echoed in telemetry
        ticks = [g.step for g in got]
        assert ticks == sorted(ticks)
        s.set_mode(Mode.IDLE)
        assert s.summary()["crc_errors"] == 0
    finally:
        s.close()


def test_target_reset_is_detected_and_resynchronised(target) -> None:
    s = _session(target.endpoint)
    try:
        s.handshake()
        s.set_watchdog(2000)
        s.set_mode(Mode.PIL)
        assert s.pil_step(0, (1, 0, 0)).values[0] == 1
        s.param_set(7, 0x5EB007)  # test hook: the target reboots
        with pytest.raises((TargetReset, LinkNack)):
            for k in range(1, 5):
                s.pil_step(k, (1, 0, 0))
        s.handshake()
        s.set_watchdog(2000)
        s.set_mode(Mode.PIL)
        assert s.pil_step(10, (1, 0, 0)).values[0] == 1  # fresh state after the reset
        assert s.counters.resets == 1
    finally:
        s.close()


def test_pil_under_serial_faults(c_target) -> None:
    with SimTarget([str(c_target), "serve"], "pty") as st:
        s = _session(st.endpoint, fault_rate=1e-3, timeout=0.05, retries=8)
        try:
            s.handshake()
            s.set_watchdog(5000)
            s.set_mode(Mode.PIL)
            ref = AppModel()
            mismatches = 0
            for k in range(1500):
                ins = (k, -k, 3 * k)
                if s.pil_step(k, ins).values != ref.step(k, ins):
                    mismatches += 1
            c = s.summary()
            assert mismatches == 0
            assert c["undetected"] == 0
            faults = s.transport.io.rx_faults.counts.total + s.transport.io.tx_faults.counts.total
            assert faults > 0
            assert c["retries"] > 0 or c["crc_errors"] + c["framing_errors"] > 0
        finally:
            s.close()


def test_garbage_never_crashes_the_target(c_target) -> None:
    import random

    rng = random.Random(5)
    with SimTarget([str(c_target), "serve"], "pty") as st:
        s = _session(st.endpoint)
        try:
            s.handshake()
            io = s.transport.io
            for _ in range(200):
                io.write(rng.randbytes(rng.randrange(1, 400)))
            # frames with valid CRC but nonsense bodies
            for _ in range(300):
                t = rng.randrange(256)
                io.write(encode_frame(Message(t, rng.randrange(65536), rng.randbytes(rng.randrange(0, 121)))))
            io.write(b"\x00")
            time.sleep(0.1)
            s.transport.recv(0.2)
            while s.transport.recv(0.05) is not None:
                pass
            assert s.handshake().fw_version == "test-1.0"
            assert st.proc.poll() is None
            assert s.status().rx_errors > 0
        finally:
            s.close()


def test_bad_payload_lengths_are_nacked(c_target) -> None:
    with SimTarget([str(c_target), "serve"], "pty") as st:
        s = _session(st.endpoint)
        try:
            s.handshake()
            for t, p in [(MsgType.PARAM_GET, b"\x01\x02"), (MsgType.PARAM_SET, b"\x01"),
                         (MsgType.MODE_SET, b"\x09")]:
                with pytest.raises(LinkNack) as e:
                    s.request(t, p)
                assert e.value.code == Result.BAD_LENGTH
            # protocol 2: an empty MODE_SET asks for the cached reply of its seq, which the
            # target does not hold: NOT_CACHED, nothing executed
            with pytest.raises(LinkNack) as e:
                s.request(MsgType.MODE_SET, b"")
            assert e.value.code == Result.NOT_CACHED
            s.set_watchdog(1000)
            s.set_mode(Mode.PIL)
            with pytest.raises(LinkNack):
                s.request(MsgType.PIL_STEP, struct.pack("<Ib", 1, 2))
        finally:
            s.close()
