"""CAN: slcan emulator over loopback, python-can clients, DBC, sessions."""

from __future__ import annotations

import subprocess
import sys
import time

import can
import cantools
import pytest

from annfw.hil import can_layout
from annfw.hil.dbc import write_dbc
from annfw.hil.link import LinkSession
from annfw.hil.protocol import Message, Mode, MsgType, ParamValue, heartbeat, mode_set, param_set
from annfw.hil.recording import Recording
from annfw.hil.simtarget import VirtualCanTarget
from annfw.hil.slcan_emu import EchoBackend, SlcanServer, format_frame, parse_frame
from annfw.hil.transport import CanMessageTransport, CanTransport, FaultyCan

from .test_link_serial import AppModel


def test_slcan_line_codec() -> None:
    assert parse_frame(b"t1232ABCD") == (0x123, b"\xab\xcd", False)
    assert parse_frame(b"T1ABCDEF08" + b"00" * 8) == (0x1ABCDEF0, bytes(8), True)
    assert parse_frame(b"r1230") == (0x123, b"", False)
    for bad in [b"t12", b"t1239", b"t8001", b"t1232ABC", b"tXYZ0", b"x"]:
        assert parse_frame(bad) is None
    assert format_frame(0x7FF, b"\x01", False) == b"t7FF101"


def test_slcan_emulator_with_python_can_client() -> None:
    srv = SlcanServer(EchoBackend(id_xor=0x400)).start()
    try:
        bus = can.Bus(interface="slcan", channel=srv.url, bitrate=500000, sleep_after_open=0)
        try:
            sent = [can.Message(arbitration_id=i, data=bytes([i & 0xFF] * (i % 9)), is_extended_id=False)
                    for i in range(1, 200)]
            for m in sent:
                bus.send(m)
            got = []
            deadline = time.monotonic() + 10
            while len(got) < len(sent) and time.monotonic() < deadline:
                r = bus.recv(0.5)
                if r is not None:
                    got.append(r)
            assert [(r.arbitration_id, bytes(r.data)) for r in got] == \
                   [(m.arbitration_id ^ 0x400, bytes(m.data)) for m in sent]
            assert srv.frames_from_client == len(sent) and srv.errors == 0
        finally:
            bus.shutdown()
    finally:
        srv.stop()


def test_dbc_decodes_single_frames(tmp_path) -> None:
    db = cantools.database.load_file(str(write_dbc(tmp_path / "annfw.dbc")))
    cases = [
        (param_set(0x1234, 3, -123456), {"seq": 0x34, "pci": 0, "param_id": 3, "value": -123456}),
        (mode_set(7, Mode.STREAM), {"seq": 7, "pci": 0, "mode": "STREAM"}),
        (heartbeat(300, 77), {"seq": 44, "pci": 0, "counter": 77}),
        (Message(MsgType.PARAM_VALUE, 4, ParamValue(3, 4, -9).pack()),
         {"seq": 4, "pci": 0, "param_id": 3, "result": "BAD_PARAM", "value": -9}),
        (Message(MsgType.NACK, 9, bytes([3, 0x03])), {"seq": 9, "pci": 0, "code": 3, "request_type": 3}),
    ]
    for msg, want in cases:
        (arb, data), = can_layout.segment(msg)
        dec = db.decode_message(arb, data)
        assert {k: (str(v) if not isinstance(v, (int, float)) else v) for k, v in dec.items()} == want
    # segmented messages are described by their segment frames
    arb, data = can_layout.segment(Message(MsgType.TELEMETRY, 1, bytes(20)))[0]
    assert db.get_message_by_frame_id(arb).name == "TELEMETRY"
    assert db.decode_message(arb, data)["pci"] == 0x40


def _pil(s: LinkSession, n: int) -> int:
    s.set_watchdog(3000)
    s.set_mode(Mode.PIL)
    ref = AppModel()
    bad = 0
    for k in range(n):
        ins = (k + 1, k, -k)
        if s.pil_step(k, ins).values != ref.step(k, ins):
            bad += 1
    return bad


def test_can_session_across_processes_over_slcan(c_target, tmp_path) -> None:
    p = subprocess.Popen([sys.executable, "-m", "annfw.hil.simtarget", "--transport", "slcan", "--",
                          str(c_target), "serve", "can"],
                         stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    try:
        url = p.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:")
        rec = Recording(tmp_path, [("step", ""), ("out0", "raw")], meta={"test": True}, can_log=True)
        ct = CanTransport("slcan", url, bitrate=1_000_000, log=rec)
        s = LinkSession(CanMessageTransport(ct), timeout=0.2)
        try:
            ident = s.handshake()
            assert ident.fw_version == "test-1.0"
            assert _pil(s, 300) == 0
            # stream: telemetry is a segmented message, setpoints single frames
            s.set_watchdog(500)
            s.set_mode(Mode.STREAM)
            n_tlm = 0
            for k in range(60):
                s.setpoint([k])
                m = s.poll(0.5)
                n_tlm += m is not None and m.type == MsgType.TELEMETRY
            s.set_mode(Mode.IDLE)
            assert n_tlm >= 50
            c = s.summary()
            assert c["crc_errors"] == 0 and c["undetected"] == 0
        finally:
            s.close()
            rec.close(stats=s.summary())
        frames = list(can.ASCReader(str(tmp_path / "session.asc")))
        assert len(frames) > 600
        assert (tmp_path / "session.blf").exists()
        assert len(list(can.BLFReader(str(tmp_path / "session.blf")))) == len(frames)
    finally:
        p.stdin.close()
        p.wait(timeout=10)


def test_can_session_with_frame_faults(c_target) -> None:
    with VirtualCanTarget([str(c_target), "serve", "can"], channel="annfw-faults") as vt:
        ct = CanTransport("virtual", vt.channel)
        tr = CanMessageTransport(FaultyCan(ct, 0.01, seed=2, max_delay=0.003))
        s = LinkSession(tr, timeout=0.03, retries=10)
        try:
            s.handshake()
            assert _pil(s, 1000) == 0
            c = s.summary()
            inj = tr.io.rx_faults.counts.total + tr.io.tx_faults.counts.total
            assert inj > 0
            assert c["retries"] > 0 and c["undetected"] == 0
        finally:
            s.close()


@pytest.mark.parametrize("payload", [b"", b"\x01" * 6, b"\x02" * 7, b"\x03" * 120])
def test_segment_sizes(payload: bytes) -> None:
    frames = can_layout.segment(Message(MsgType.PIL_RESULT, 1, payload))
    assert len(frames) == can_layout.n_segments(len(payload))
    assert all(a == 0x400 | 0x03 for a, _ in frames)


def test_socketcand_emulator_with_python_can_client() -> None:
    from annfw.hil.socketcand_emu import SocketcandServer

    srv = SocketcandServer(EchoBackend(id_xor=0x400)).start()
    try:
        bus = can.Bus(interface="socketcand", channel="can0", host="127.0.0.1", port=srv.port)
        try:
            sent = [can.Message(arbitration_id=i, data=bytes(range(i % 9)), is_extended_id=False)
                    for i in range(1, 100)]
            for m in sent:
                bus.send(m)
            got = []
            deadline = time.monotonic() + 10
            while len(got) < len(sent) and time.monotonic() < deadline:
                r = bus.recv(0.5)
                if r is not None:
                    got.append(r)
            assert [(r.arbitration_id, bytes(r.data)) for r in got] == \
                   [(m.arbitration_id ^ 0x400, bytes(m.data)) for m in sent]
            assert srv.errors == 0
        finally:
            bus.shutdown()
    finally:
        srv.stop()


def test_rarely_used_identifier_is_not_taken_for_a_late_frame(c_target) -> None:
    """The seq is shared by all identifiers: a MODE_ACK 250 requests after the previous
    one has a low seq byte just below it, which a per-identifier window took for late."""
    with VirtualCanTarget([str(c_target), "serve", "can"], channel="annfw-seq-window") as vt:
        s = LinkSession(CanMessageTransport(CanTransport("virtual", vt.channel)), timeout=0.5)
        try:
            s.handshake()
            s.set_watchdog(5000)
            s.set_mode(Mode.STREAM)          # MODE_ACK with seq 3
            while s._seq < 252:
                s.heartbeat(s._seq)
            s.set_mode(Mode.IDLE)            # seq 253: low byte 0xFD, 6 "behind" 0x03
            assert s.counters.timeouts == 0
        finally:
            s.close()
