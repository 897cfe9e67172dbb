"""PIL links that survive faults (issue 11): recovery without timeouts, the response cache,
the step budget and the abort messages.

The full sweep (seeds 0-9 at 1e-3, 1e-2 and 5e-2, steps/s against the fault-free run)
is ``benchmarks/pil_faults.py``; here short sessions (0.25 s of sine, 100 control periods).
"""

from __future__ import annotations

import json
import random
import signal
from pathlib import Path

import pytest

from annfw.cli import main
from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil, scenario_reference
from annfw.hil.link import (ErrorModel, ExpectedIdentity, LinkDown, LinkSession, TargetExited,
                            process_status)
from annfw.hil.protocol import Message, Mode, MsgType, PilStep, Result
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import (CanMessageTransport, CanTransport, FaultyCan, FaultySerial,
                                 SerialMessageTransport, SerialTransport)

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
PIL_STEPS = 6  # sim_drive.c PARAM_GET 6: PIL steps executed since boot
SEEDS = range(10)


@pytest.fixture(scope="module")
def sim_drive(tmp_path_factory) -> Path:
    return build_sim_drive(BOARD, tmp_path_factory.mktemp("sim_drive_faults"))


def _ref(seconds: float = 0.25):
    ref, _ = scenario_reference("sine:1:10", 400.0, 0.0, seconds)
    return ref


def _session(exe: Path, transport: str, rate: float, seed: int) -> tuple[SimTarget, LinkSession]:
    if transport == "serial":
        st = SimTarget([str(exe)], "pty")
        bt = SerialTransport(st.start())
        if rate:
            bt = FaultySerial(bt, rate, seed)
        tr = SerialMessageTransport(bt)
    else:
        st = SimTarget([str(exe), "can"], "slcan")
        ft = CanTransport("slcan", st.start(), 1_000_000)
        if rate:
            ft = FaultyCan(ft, rate, seed)
        tr = CanMessageTransport(ft)
    s = LinkSession(tr, target_status=process_status(st))
    return st, s


@pytest.mark.parametrize("rate", [1e-3, 1e-2])
@pytest.mark.parametrize("transport", ["serial", "can"])
def test_faulty_pil_sessions_complete_bit_exact(sim_drive, transport, rate) -> None:
    """Seeds 0-9 with the shipped defaults: every session completes, bit-exact, and every
    control period ran exactly once on the target however often it was re-sent."""
    ref = _ref()
    injected = resent = 0
    for seed in SEEDS:
        st, s = _session(sim_drive, transport, rate, seed)
        try:
            s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)))
            res = run_drive_pil(s, BOARD, ref)
            ran = s.param_get(PIL_STEPS).value
            c = s.summary()
            io = s.transport.io
            injected += io.rx_faults.counts.total + io.tx_faults.counts.total
            resent += c["retries"]
        finally:
            s.close()
            st.stop()
        assert res.control_steps == len(ref) and res.mismatches == 0, (seed, res.first_mismatch)
        assert res.resyncs == 0 and c["undetected"] == 0, (seed, c)
        assert ran == len(ref), f"seed {seed}: {ran} periods ran on the target for {len(ref)} sent"
    assert injected > 0 and resent > 0
    if rate >= 1e-2:
        # recovered at once, not by waiting: damaged frames are NACKed or asked for again
        assert c["resends"] > 2 * c["timeouts"], c


def test_retried_step_is_answered_from_cache_and_runs_once(sim_drive) -> None:
    st, s = _session(sim_drive, "serial", 0.0, 0)
    try:
        s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)))
        s.set_watchdog(5000)
        s.set_mode(Mode.PIL)
        t = s.transport
        words = (2, 0, 0, 0, 0, 0, 0, 0, *(0, 0, 0, 0) * 4)   # a control period record, k = 4
        req = Message(MsgType.PIL_STEP, s._next_seq(), PilStep(0, words).pack())
        t.send(req)
        first = t.recv(1.0)
        t.send(req)                                          # a retry: the same seq, whole
        again = t.recv(1.0)
        t.send(Message(MsgType.PIL_STEP, req.seq, b""))      # the reply asked for again (empty)
        replay = t.recv(1.0)
        assert first is not None and first.type == MsgType.PIL_RESULT
        assert again == first and replay == first
        assert s.param_get(PIL_STEPS).value == 1             # ran once, answered three times
        # an empty request for a seq the target does not hold is refused, not executed
        t.send(Message(MsgType.PIL_STEP, s._next_seq(), b""))
        nack = t.recv(1.0)
        assert nack is not None and nack.type == MsgType.NACK and nack.payload[0] == Result.NOT_CACHED
        assert s.param_get(PIL_STEPS).value == 1
        # a late copy of an older request is dropped unexecuted (CAN may deliver one late)
        t.send(req)
        assert t.recv(0.2) is None
        assert s.param_get(PIL_STEPS).value == 1
    finally:
        s.close()
        st.stop()


def test_killed_target_names_its_exit_status(sim_drive) -> None:
    st, s = _session(sim_drive, "serial", 0.0, 0)
    try:
        s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)))

        def kill(kc: int) -> None:
            if kc == 20:
                st.proc.send_signal(signal.SIGKILL)
                st.proc.wait(timeout=5)

        with pytest.raises(TargetExited) as e:
            run_drive_pil(s, BOARD, _ref(), hook=kill)
        assert e.value.exit_code == 4 and e.value.cause == "exited"
        assert "was killed by SIGKILL" in str(e.value) and "messages sent" in str(e.value)
    finally:
        s.close()
        st.stop()


def _json(capsys) -> tuple[dict, str]:
    cap = capsys.readouterr()
    return json.loads(cap.out.strip().splitlines()[-1]), cap.err


def test_abort_at_a_high_fault_rate_names_the_rate_and_exits_4(c_target, capsys) -> None:
    rc = main(["hil", "--sim", "--target-cmd", f"{c_target} serve", "--force", "--mode", "pil",
               "--steps", "200", "--fault-rate", "0.3", "--step-budget", "0.5", "--json"])
    out, err = _json(capsys)
    assert rc == 4, err
    assert "measured error rate" in out["error"] and "per byte" in out["error"]
    assert "--fault-rate" in out["error"] and "--step-budget" in out["error"]
    assert out["error_rate"] > 0.5 and out["error_rate_per_unit"] > 0.05


def test_target_that_exits_mid_session_exits_4_with_its_status(c_target, capsys) -> None:
    # the target command: a shell that serves the link for 1 s, then stops it and exits 3
    cmd = f"sh -c '{c_target} serve <&0 & p=$!; sleep 1; kill -9 $p; exit 3'"
    rc = main(["hil", "--sim", "--target-cmd", cmd, "--force", "--mode", "pil", "--steps", "100000000",
               "--json"])
    out, err = _json(capsys)
    assert rc == 4, err
    assert "the target exited with status 3" in out["error"], out["error"]
    assert "messages sent" in out["error"]


def test_hil_help_documents_exit_codes_and_step_budget(capsys) -> None:
    assert main(["hil", "--help"]) == 0
    text = capsys.readouterr().out
    for code in ("  1 ", "  2 ", "  3 ", "  4 ", "  130 "):
        assert code in text
    assert "--step-budget" in text


def test_error_model_recovers_the_rate_per_unit() -> None:
    """Messages of mixed lengths (PIL steps, NACKs) through a link with byte error rate p."""
    rng = random.Random(1)
    for p in (1e-3, 1e-2, 5e-2):
        m = ErrorModel()
        for _ in range(20000):
            n = rng.choice((12, 97, 109))
            m.add(n, rng.random() < (1 - p) ** n)
        assert abs(m.estimate() / p - 1) < 0.1, (p, m.estimate())


def test_budget_message_says_silence(c_target) -> None:
    """Nothing comes back: the error says so, and what to check."""
    with SimTarget([str(c_target), "serve"], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)), step_budget=0.3)
        try:
            s.handshake()
            st.proc.send_signal(signal.SIGSTOP)   # alive but silent
            try:
                with pytest.raises(LinkDown) as e:
                    s.status()
            finally:
                st.proc.send_signal(signal.SIGCONT)
            assert e.value.cause == "silence" and "silent" in str(e.value)
        finally:
            s.close()
