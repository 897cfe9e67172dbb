"""Shared by the drive PIL tests: run_drive_pil against a simulated target over a pty."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from annfw.hil.drive_target import board_identity, run_drive_pil
from annfw.hil.link import ExpectedIdentity, LinkSession
from annfw.hil.simtarget import SimTarget
from annfw.hil.transport import SerialMessageTransport, SerialTransport


def drive_pil_on_pty(exe: Path, board: Path, ref: Any, **kw: Any) -> tuple[Any, dict]:
    """Start ``exe`` behind a pty, handshake for ``board`` and run the drive PIL on ``ref``:
    the PIL result and the link's summary."""
    with SimTarget([str(exe)], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        try:
            s.handshake(ExpectedIdentity(bytes(32), board_identity(board)))
            return run_drive_pil(s, board, ref, **kw), s.summary()
        finally:
            s.close()
