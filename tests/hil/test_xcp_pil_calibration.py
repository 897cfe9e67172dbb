"""The issue's PIL check: a gain change by pyxcp during a step scenario in PIL mode, the trajectory
against the Python reference given the same change at the step cal_applied_step reports (docs/xcp.md).

The simulated host target runs the shipped board's drive in PIL over its pty link and serves XCP on TCP.
A thread DOWNLOADs pid_k1 and pid_k2 together (one write) while the step response is under way; the
harness (annfw.hil.xcp_pil.run_pil_calibrated) records every period's answer and follows the change at
the step the target reports.  Then the reference alone (replay) must give every bit of every period;
the change one step late, or one LSB of an output off, must not.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

pytest.importorskip("pyxcp")

from annfw.hil.drive_sim import run_period  # noqa: E402
from annfw.hil.drive_target import board_identity, build_sim_drive  # noqa: E402
from annfw.hil.link import ExpectedIdentity, LinkSession  # noqa: E402
from annfw.hil.simtarget import SimTarget  # noqa: E402
from annfw.hil.transport import SerialMessageTransport, SerialTransport  # noqa: E402
from annfw.hil.xcp_pil import CalChange, compare, replay, run_pil_calibrated  # noqa: E402
from annfw.models.board import load_board  # noqa: E402

from .xcp_helpers import BOARD, characteristics, free_port, master, measurements, wait_listening  # noqa: E402


@pytest.fixture(scope="module")
def session_record(tmp_path_factory):
    """One PIL session of a +10 deg step with pid_k1 x 1.4 and pid_k2 x 0.6 written by a pyxcp thread
    about 0.1 s into the step; what it recorded and what the master saw."""
    exe = build_sim_drive(BOARD, tmp_path_factory.mktemp("xcp_pil_cal"))
    sig = measurements(BOARD)
    ch = characteristics()
    k1, k2 = ch["pid_k1"], ch["pid_k2"]
    assert k2.address - k1.address == 4 and k1.ext == k2.ext == 1
    run_at = run_period(load_board(BOARD))
    step_at = run_at + 20
    steps = step_at + 160
    ref = np.where(np.arange(steps) >= step_at, 10.0, 0.0)
    port = free_port()
    st = SimTarget([str(exe), "--xcp", f"tcp:127.0.0.1:{port}"], "pty")
    st.start()
    lock = threading.Lock()
    progress = {"kc": 0}
    go = threading.Event()
    seen: dict = {}
    try:
        wait_listening(port, proc=st.proc)
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)), force=True)
        count = sig["control_step_count"].address
        applied = sig["cal_applied_step"].address
        with master(port) as x:
            raw0 = {n: int.from_bytes(x.shortUpload(4, c.address, 1), "little", signed=True) for n, c in
                    (("pid_k1", k1), ("pid_k2", k2))}
            new = {"pid_k1": round(raw0["pid_k1"] * 1.4), "pid_k2": round(raw0["pid_k2"] * 0.6)}
            seen.update(raw0=raw0, new=new)

            def writer() -> None:
                go.wait(30)
                data = b"".join(new[n].to_bytes(4, "little", signed=True) for n in ("pid_k1", "pid_k2"))
                with lock:
                    seen["c0"] = int.from_bytes(x.shortUpload(4, count, 0), "little")
                    seen["kc_sent"] = progress["kc"]
                    x.setMta(k1.address, 1)
                    x.download(data)                       # one DOWNLOAD of both fields (MAX_CTO 255)
                    seen["kc_ack"] = progress["kc"]
                    seen["c1"] = int.from_bytes(x.shortUpload(4, count, 0), "little")

            def hook(kc: int) -> None:
                progress["kc"] = kc
                if kc == step_at + 40:
                    go.set()                               # the thread writes while the periods run on

            def poll():
                with lock:
                    n = int.from_bytes(x.shortUpload(4, applied, 0), "little")
                return (dict(new), n) if n else None

            t = threading.Thread(target=writer, daemon=True)
            t.start()
            rec = run_pil_calibrated(s, BOARD, ref, poll, hook=hook)
            t.join(10)
            seen["applied"] = int.from_bytes(x.shortUpload(4, applied, 0), "little")
            seen["page"] = {n: int.from_bytes(x.shortUpload(4, c.address, 1), "little", signed=True)
                            for n, c in (("pid_k1", k1), ("pid_k2", k2))}
        s.close()
    finally:
        st.stop()
    return {"rec": rec, "ref": ref, "seen": seen, "step_at": step_at}


def test_trajectory_equals_the_reference_with_the_change_at_cal_applied_step(session_record) -> None:
    rec, seen, ref = session_record["rec"], session_record["seen"], session_record["ref"]
    assert rec.mismatches == 0, rec.first_mismatch
    assert seen["page"] == seen["new"]                         # the page holds what was written
    n = seen["applied"]
    assert [(c.values, c.step) for c in rec.changes] == [(seen["new"], n)]
    assert n > session_record["step_at"]                       # during the step response, in RUN
    # the reference alone, the same change at that step: every bit of every period's answer
    assert compare(rec.got, replay(BOARD, ref, [CalChange(seen["new"], n)])) == (0, None)
    # and the change did change the trajectory (from its step on)
    bad, first = compare(rec.got, replay(BOARD, ref, []))
    assert bad > 0 and first == n - 1
    print(f"gain change in force at control step {n} (written with {seen['c0']}..{seen['c1']} steps done); "
          f"{bad} of {len(rec.got)} periods differ from the unchanged reference; {rec.rewound} periods rerun")


def test_write_to_effect_latency_is_at_most_one_control_step(session_record) -> None:
    """The first control step after the write is processed applies it: cal_applied_step is one more than the
    control_step_count read just before the DOWNLOAD at the earliest, and just after its answer at the latest."""
    seen = session_record["seen"]
    assert seen["c0"] + 1 <= seen["applied"] <= seen["c1"] + 1, seen


def test_the_check_catches_a_change_one_step_late_or_one_lsb_off(session_record) -> None:
    """The change one step late (or early), a gain off by enough to move an output, one output bit."""
    rec, seen, ref = session_record["rec"], session_record["seen"], session_record["ref"]
    n = seen["applied"]
    bad, first = compare(rec.got, replay(BOARD, ref, [CalChange(seen["new"], n + 1)]))
    assert bad > 0 and first == n - 1                          # one step late: that very step differs
    bad, first = compare(rec.got, replay(BOARD, ref, [CalChange(seen["new"], n - 1)]))
    assert bad > 0 and first == n - 2                          # one step early too
    for name in ("pid_k1", "pid_k2"):
        # a gain off by 2^16 raw LSB (K1: 1.5e-5 V/deg, 0.012 % of it) shows in the outputs
        off = {**seen["new"], name: seen["new"][name] + (1 << 16)}
        bad, first = compare(rec.got, replay(BOARD, ref, [CalChange(off, n)]))
        assert bad > 0 and first >= n - 1, name
    # one raw LSB of a gain (2^-32 V/deg for K1) moves no output bit in this run: the PID's product is
    # shifted down to the command's resolution, so the trajectory cannot tell (docs/xcp.md)
    off = {**seen["new"], "pid_k1": seen["new"]["pid_k1"] + 1}
    assert compare(rec.got, replay(BOARD, ref, [CalChange(off, n)])) == (0, None)
    # and a single bit flipped in one recorded answer is one differing period
    got = list(rec.got)
    k = len(got) // 2
    got[k] = got[k][:-1] + (got[k][-1] ^ 1,)
    assert compare(got, replay(BOARD, ref, [CalChange(seen["new"], n)])) == (1, k)


def test_a_write_that_shows_only_later_is_placed_at_its_step(tmp_path) -> None:
    """pid_k2 written during the alignment (the PID not yet running, nothing differs for hundreds of
    periods): the first differing answer comes in RUN, the harness places the write at the target's
    cal_applied_step far back and reruns the periods since; the replay agrees bit for bit."""
    exe = build_sim_drive(BOARD, tmp_path / "b")
    sig = measurements(BOARD)
    k2 = characteristics()["pid_k2"]
    run_at = run_period(load_board(BOARD))
    steps = run_at + 60
    ref = np.where(np.arange(steps) >= run_at + 10, 8.0, 0.0)
    port = free_port()
    st = SimTarget([str(exe), "--xcp", f"tcp:127.0.0.1:{port}"], "pty")
    st.start()
    try:
        wait_listening(port, proc=st.proc)
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)), force=True)
        with master(port) as x:
            raw = int.from_bytes(x.shortUpload(4, k2.address, 1), "little", signed=True)
            new = {"pid_k2": round(raw * 1.5)}

            def hook(kc: int) -> None:
                if kc == 10:
                    x.setMta(k2.address, 1)
                    x.download(new["pid_k2"].to_bytes(4, "little", signed=True))

            def poll():
                return dict(new), int.from_bytes(x.shortUpload(4, sig["cal_applied_step"].address, 0), "little")

            rec = run_pil_calibrated(s, BOARD, ref, poll, hook=hook)
        s.close()
    finally:
        st.stop()
    assert rec.mismatches == 0, rec.first_mismatch
    assert [(c.values, c.step) for c in rec.changes] == [(new, 11)]    # written before period 10's control step
    assert rec.rewound > 100                                            # placed far behind the first difference
    assert compare(rec.got, replay(BOARD, ref, rec.changes)) == (0, None)
    assert compare(rec.got, replay(BOARD, ref, []))[0] > 0
