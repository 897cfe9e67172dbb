"""Transports: pyserial URLs (loop://, socket:// with TCP_NODELAY, pty), faults, open_transport."""

from __future__ import annotations

import socket

import pytest

from annfw.hil.faults import ByteFaultInjector, CanFaultInjector, GroundTruth
from annfw.hil.protocol import Message, MsgType
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import (
    FaultySerial, SerialMessageTransport, SerialTransport, open_transport,
)


def test_loop_url_roundtrip() -> None:
    t = SerialMessageTransport(SerialTransport("loop://"), sync=False)
    try:
        msgs = [Message(MsgType.TELEMETRY, i, bytes([i]) * (i % 50)) for i in range(100)]
        for m in msgs:
            t.send(m)
        got = [t.recv(1.0) for _ in msgs]
        assert got == msgs
        assert t.recv(0.01) is None  # times out, does not hang
    finally:
        t.close()


def test_socket_url_sets_tcp_nodelay(c_target) -> None:
    with SimTarget([str(c_target), "serve"], "tcp") as st:
        st_ = SerialTransport(st.endpoint)
        try:
            sock = st_.ser._socket
            assert sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY) != 0
        finally:
            st_.close()


def test_open_transport_arguments() -> None:
    with pytest.raises(ValueError):
        open_transport()
    with pytest.raises(ValueError):
        open_transport(serial="loop://", can="virtual:x")
    t = open_transport(serial="loop://", fault_rate=0.5, seed=1)
    try:
        assert isinstance(t.io, FaultySerial)
    finally:
        t.close()
    c = open_transport(can="virtual:annfw-open-test")
    try:
        c.send(Message(MsgType.HEARTBEAT, 1, b"\x01\x02\x03\x04"))
        assert c.recv(0.05) is None  # own frames are not echoed on the virtual bus
    finally:
        c.close()


def test_faulty_loop_counts_undetected_honestly() -> None:
    # loop:// is one stream: faults on the read side only, so that the ground
    # truth (the stream as it came off the "wire") is the stream that was sent;
    # with both sides faulted a read fault can repair a write fault.
    t = SerialMessageTransport(FaultySerial(SerialTransport("loop://"), 0.02, seed=3, max_delay=0.0005,
                                            directions="r"), sync=False)
    try:
        n = 2000
        got = []
        for i in range(n):  # loop:// has a bounded queue: drain as we go
            t.send(Message(MsgType.TELEMETRY, i, bytes(range(i % 40))))
            while (m := t.recv(0.0)) is not None:
                got.append(m)
        while (m := t.recv(0.1)) is not None:
            got.append(m)
        io = t.io
        assert io.rx_faults.counts.total > 0 and io.tx_faults.counts.total == 0
        assert 0 < len(got) < n
        assert t.stats.undetected == 0
        assert all(m.payload == bytes(range(m.seq % 40)) for m in got)
        assert t.stats.crc_errors + t.stats.framing_errors > 0
    finally:
        t.close()


def test_injectors_are_reproducible() -> None:
    data = bytes(range(256)) * 40
    a = ByteFaultInjector(0.01, seed=7).apply(data)
    b = ByteFaultInjector(0.01, seed=7).apply(data)
    assert a == b
    clean = ByteFaultInjector(0.0, seed=7).apply(data)
    assert clean == [(0.0, data)]
    f = CanFaultInjector(0.5, seed=1)
    out = [f.apply(i) for i in range(1000)]
    assert sum(len(o) == 0 for o in out) > 0 and sum(len(o) == 2 for o in out) > 0
    with pytest.raises(ValueError):
        ByteFaultInjector(1.5)


def test_ground_truth() -> None:
    g = GroundTruth()
    m = Message(1, 2, b"x")
    g.expect([m])
    assert g.verify(m) and g.verify(m)  # a duplicate of a genuine message is genuine
    assert not g.verify(Message(1, 2, b"y"))
    assert g.undetected == 1
