"""PIL against the composed drive built for the Cortex-M4 and running in QEMU (mps2-an386).

The harness opens the firmware's UART0 as ``socket://127.0.0.1:PORT`` exactly as it
opens a board; every output record is compared bit for bit with the Python reference,
and the closed-loop trajectory equals the one through the host build of the same firmware.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from annfw.codegen.targets import qemu_m4
from annfw.hil.drive_target import board_identity, build_sim_drive, build_sim_drive_m4, run_drive_pil
from annfw.hil.link import ExpectedIdentity, LinkSession
from annfw.hil.simtarget import QemuTarget, SimTarget
from annfw.hil.transport import SerialMessageTransport, SerialTransport

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models" / "eps_rack.toml"
STEPS = 60

pytestmark = pytest.mark.skipif(
    bool(qemu_m4.missing_tools()),
    reason=f"the qemu-m4 target needs {', '.join(qemu_m4.missing_tools())} (scripts/bootstrap.sh)")


def _ref() -> np.ndarray:
    return np.where(np.arange(STEPS) >= 30, 10.0, 0.0)


def _session(target, timeout: float = 1.0):
    s = LinkSession(SerialMessageTransport(SerialTransport(target.endpoint)), timeout=timeout)
    ident = s.handshake(ExpectedIdentity(bytes(32), board_identity(BOARD)))
    assert (len(ident.inputs), len(ident.outputs)) == (8, 4)
    return s


def test_pil_against_the_m4_in_qemu_is_bit_exact_and_matches_the_host_build(tmp_path) -> None:
    elf = build_sim_drive_m4(BOARD, tmp_path / "m4")
    with QemuTarget(elf) as q:
        assert q.endpoint.startswith("socket://127.0.0.1:")
        s = _session(q)
        try:
            res = run_drive_pil(s, BOARD, _ref())
            link = s.summary()
        finally:
            s.close()
    assert res.events == STEPS * 5
    assert res.mismatches == 0, res.first_mismatch
    assert link["crc_errors"] == 0 and link["resets"] == 0
    # no fault is injected; a starved QEMU on a loaded machine may still answer after the RTT-based
    # per-try timeout, which a retry recovers: tolerated up to 1 % of the steps
    assert link["timeouts"] <= max(3, STEPS * 5 // 100), link
    assert {1, 2} & set(res.state)  # the supervisor left DISARMED through the link
    print(f"\nPIL against the M4 in QEMU: {res.control_steps / res.seconds:.0f} control steps/s "
          f"({res.events / res.seconds:.0f} events/s)")

    exe = build_sim_drive(BOARD, tmp_path / "host")
    with SimTarget([str(exe)], "pty") as st:
        s = _session(st)
        try:
            host = run_drive_pil(s, BOARD, _ref())
        finally:
            s.close()
    assert host.mismatches == 0
    assert host.steer_deg == res.steer_deg and host.state == res.state


def test_patched_constant_on_the_m4_is_caught(tmp_path) -> None:
    def patch(src: Path) -> None:
        f = src / "annfw_drive.c"
        text = f.read_text()
        assert "#define ALIGN_U          4096" in text
        f.write_text(text.replace("#define ALIGN_U          4096", "#define ALIGN_U          4097"))

    elf = build_sim_drive_m4(BOARD, tmp_path, patch=patch)
    with QemuTarget(elf) as q:
        s = _session(q)
        try:
            res = run_drive_pil(s, BOARD, np.zeros(12))
        finally:
            s.close()
    assert res.mismatches > 0 and res.first_mismatch is not None


def test_annfw_hil_sim_target_qemu_m4(tmp_path, capsys) -> None:
    """annfw hil --sim --target qemu-m4 --mode pil: summary with target, steps/s, 0 mismatches; recorded."""
    import json

    from annfw.cli import main

    scen = tmp_path / "ref.csv"
    scen.write_text("time_s,r_deg\n0,5\n0.1,5\n")
    rec = tmp_path / "rec"
    rc = main(["hil", "--sim", "--target", "qemu-m4", "--board", str(BOARD), "--mode", "pil",
               "--scenario", f"csv:{scen}", "--settle", "0.05", "--record", str(rec), "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0, doc
    assert doc["target"] == "qemu-m4" and doc["mismatches"] == 0 and doc["steps"] == 60
    assert doc["steps_per_s"] > 0 and doc["timeouts"] <= 3, doc  # late replies on a loaded machine: retried
    assert len((rec / "session.csv").read_text().splitlines()) == 1 + 60
    assert main(["hil", "--sim", "--target", "qemu-m4", "--transport", "can", "--mode", "pil"]) != 0
