"""The XCP slave's files in a board's firmware (docs/xcp.md).

``render_xcp(fw, files)`` returns, for the rendered firmware ``files`` of a board:

* ``annfw_xcp.h``/``annfw_xcp.c``: the transport-independent packet processor (copied from
  ``firmware_templates/xcp/``);
* ``annfw_xcp_tl.h``/``annfw_xcp_tl.c``: the transport framing (ETH, SxI, CAN) around it;
* ``annfw_xcp_drive.h``/``annfw_xcp_drive.c``: annfw's address map on an ``annfw_drive_t``;
* ``annfw_xcp_cfg.h``: the board's events (cycle and time unit from ``loop_hz``, the commutation
  prescaler), MAX_CTO/MAX_DTO per transport, the CAN identifiers, the sizes;
* ``NAME.a2l`` and ``annfw_xcp_rom.h``/``annfw_xcp_rom.c``, the identification ROM that holds it
  (:mod:`annfw.codegen.a2l`; the ROM's role is ``source``, so that every verify build also compiles its
  checks of the A2L's addresses).

Role ``xcp``: built into the library (CMake, Make), not into verify's block runners.
"""

from __future__ import annotations

from fractions import Fraction

from annfw import __version__
from annfw.firmware_templates import TEMPLATE_DIR

XCP_DIR = TEMPLATE_DIR / "xcp"
ROLE = "xcp"
MAX_CTO = {"tcp": 255, "udp": 255, "sxi": 64, "can": 8}
MAX_DTO = {"tcp": 512, "udp": 512, "sxi": 64, "can": 8}
CAN_ID_CMD = 0x18FFA000
CAN_ID_RES = 0x18FFA001
ETH_PORT = 5555
MAX_DAQ = 4
MAX_ENTRY_SIZE = 8
COMM_EVENT_HZ = 2000.0
COPIED = ("annfw_xcp.h", "annfw_xcp.c", "annfw_xcp_tl.h", "annfw_xcp_tl.c", "annfw_xcp_drive.h",
          "annfw_xcp_drive.c")
# the identification ROM's layout (docs/xcp.md, "Address map"): EPK, name, A2L file name, A2L text
ROM_EPK_LEN, ROM_NAME_OFF, ROM_A2LNAME_OFF, ROM_A2L_OFF = 32, 32, 64, 128


def time_unit(period_s: Fraction) -> tuple[int, int]:
    """(cycle, XCP time unit code) of an event period: the coarsest unit (0 = 1 ns .. 6 = 1 ms) in which
    the period is a whole number of at most 255 units (2.5 ms: 25 x 100 us), else the nearest of 1 us."""
    for code in range(6, -1, -1):
        cyc = period_s / Fraction(10) ** (code - 9)
        if cyc.denominator == 1 and 1 <= cyc <= 255:
            return int(cyc), code
    for code in range(6, -1, -1):
        cyc = period_s / Fraction(10) ** (code - 9)
        if cyc >= 25:
            return min(255, round(cyc)), code
    return 1, 0


def comm_prescaler(commutation_hz: float) -> int:
    """Event 1 fires every this many commutation steps (about 2 kHz: 10 at 20 kHz)."""
    return max(1, int(round(commutation_hz / COMM_EVENT_HZ)))


def events(board) -> list[dict]:
    """The two event channels of a board: name, cycle, unit code, priority, rate (Hz)."""
    pre = comm_prescaler(board.commutation_hz)
    ctl = Fraction(1) / Fraction(board.loop_hz).limit_denominator(10**6)
    com = Fraction(pre) / Fraction(board.commutation_hz).limit_denominator(10**6)
    out = []
    for name, period, prio in (("control", ctl, 0), ("commutation", com, 1)):
        cyc, unit = time_unit(period)
        out.append({"name": name, "cycle": cyc, "unit": unit, "priority": prio, "hz": float(1 / period)})
    return out


def can_ids(board) -> tuple[int, int]:
    """XCP on CAN's 29-bit (CMD, RES) identifiers of a board: its [xcp] table, else the defaults."""
    return (int(getattr(board, "xcp_can_id_cmd", CAN_ID_CMD)), int(getattr(board, "xcp_can_id_res", CAN_ID_RES)))


def cfg_header(fw) -> str:
    """annfw_xcp_cfg.h of the board."""
    from .render import environment

    b = fw.board
    ev = events(b)
    init = "{" + ", ".join(f'{{"{e["name"]}", {e["cycle"]}u, {e["unit"]}u, {e["priority"]}u}}' for e in ev) + "}"
    ctx = {"version": __version__, "b": b, "ev": ev, "events_init": init, "prescaler": comm_prescaler(b.commutation_hz),
           "comm_hz": ev[1]["hz"], "max_cto": MAX_CTO, "max_dto": MAX_DTO,
           "can_id_cmd": can_ids(b)[0], "can_id_res": can_ids(b)[1],
           "port": ETH_PORT, "max_daq": MAX_DAQ, "max_entry": MAX_ENTRY_SIZE}
    return environment().get_template("xcp/annfw_xcp_cfg.h.j2").render(ctx)


def render_xcp(fw, files: dict[str, tuple[str, str]]) -> dict[str, tuple[str, str]]:
    """The XCP slave's files of board firmware ``fw`` ({name: (role, text)}; module docstring)."""
    out: dict[str, tuple[str, str]] = {}
    for n in COPIED:
        text = (XCP_DIR / n).read_text(encoding="utf-8")
        out[n] = ("header" if n.endswith(".h") else ROLE, text)
    out["annfw_xcp_cfg.h"] = ("header", cfg_header(fw))
    from .a2l import xcp_files   # NAME.a2l and the identification ROM that holds it (docs/a2l.md)
    out.update(xcp_files(fw, {**files, **out}))
    return out
