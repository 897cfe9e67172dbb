"""A DBC file for the annfw CAN layout, written with cantools.

Single-frame messages are described signal by signal, so any DBC-aware tool
decodes them.  Segmented messages (PIL step/result, telemetry, identity,
status) are described as their segment frames: ``seq``, ``pci`` and the raw
segment bytes; reassembly is the harness's job (see ``annfw.hil.can_layout``).
"""

from __future__ import annotations

from pathlib import Path

from .can_layout import can_id
from .protocol import MsgType

# (type, name, sender, [(signal, start_byte, bits, signed, unit)])
_SINGLE: list[tuple[MsgType, str, str, list[tuple[str, int, int, bool, str]]]] = [
    (MsgType.HELLO, "HELLO", "HOST", [("protocol_version", 2, 8, False, "")]),
    (MsgType.MODE_SET, "MODE_SET", "HOST", [("mode", 2, 8, False, "")]),
    (MsgType.SETPOINT, "SETPOINT", "HOST", [("reference", 2, 32, True, "raw")]),
    (MsgType.PARAM_GET, "PARAM_GET", "HOST", [("param_id", 2, 8, False, "")]),
    (MsgType.PARAM_SET, "PARAM_SET", "HOST", [("param_id", 2, 8, False, ""), ("value", 3, 32, True, "raw")]),
    (MsgType.STATUS_GET, "STATUS_GET", "HOST", []),
    (MsgType.HEARTBEAT, "HEARTBEAT", "HOST", [("counter", 2, 32, False, "")]),
    (MsgType.MODE_ACK, "MODE_ACK", "TARGET", [("mode", 2, 8, False, ""), ("result", 3, 8, False, "")]),
    (MsgType.PARAM_VALUE, "PARAM_VALUE", "TARGET",
     [("param_id", 2, 8, False, ""), ("result", 3, 8, False, ""), ("value", 4, 32, True, "raw")]),
    (MsgType.HEARTBEAT_ACK, "HEARTBEAT_ACK", "TARGET", [("counter", 2, 32, False, "")]),
    (MsgType.NACK, "NACK", "TARGET", [("code", 2, 8, False, ""), ("request_type", 3, 8, False, "")]),
]

_SEGMENTED = [
    (MsgType.PIL_STEP, "PIL_STEP", "HOST"),
    (MsgType.PIL_RESULT, "PIL_RESULT", "TARGET"),
    (MsgType.TELEMETRY, "TELEMETRY", "TARGET"),
    (MsgType.IDENTITY, "IDENTITY", "TARGET"),
    (MsgType.STATUS, "STATUS", "TARGET"),
    (MsgType.STATUS_EVENT, "STATUS_EVENT", "TARGET"),
]

_CHOICES = {
    "mode": {0: "IDLE", 1: "PIL", 2: "STREAM"},
    "result": {0: "OK", 1: "UNKNOWN_TYPE", 2: "BAD_LENGTH", 3: "WRONG_MODE", 4: "BAD_PARAM",
               5: "REJECTED", 6: "BUSY"},
}


def build_database(node: int = 0):  # -> cantools.database.Database
    """cantools database of the layout for target ``node``."""
    from cantools.database import Database
    from cantools.database.can import Message, Node, Signal

    def sig(name: str, start_byte: int, bits: int, signed: bool = False, unit: str = "",
            comment: str | None = None) -> Signal:
        kw = {}
        if name in _CHOICES:
            from collections import OrderedDict

            from cantools.database.conversion import BaseConversion

            kw["conversion"] = BaseConversion.factory(choices=OrderedDict(_CHOICES[name]))
        return Signal(name, start=8 * start_byte, length=bits, byte_order="little_endian",
                      is_signed=signed, unit=unit or None, comment=comment, **kw)

    header = [sig("seq", 0, 8, comment="low 8 bits of the message sequence number"),
              sig("pci", 1, 8, comment="0x00 single, 0x40 first segment, 0x80|k segment k")]
    msgs = []
    for t, name, sender, fields in _SINGLE:
        length = 2 + sum(bits // 8 for _, _, bits, _, _ in fields)
        signals = header + [sig(n, b, bits, s, u) for n, b, bits, s, u in fields]
        msgs.append(Message(frame_id=can_id(t, node), name=name, length=length,
                            signals=signals, senders=[sender],
                            comment=f"annfw link {name} (single frame)"))
    for t, name, sender in _SEGMENTED:
        signals = header + [sig("segment_data", 2, 48, comment="payload || crc32 stream bytes")]
        msgs.append(Message(frame_id=can_id(t, node), name=name, length=8, signals=signals,
                            senders=[sender],
                            comment=f"annfw link {name} (segmented; reassemble with annfw.hil.can_layout)"))
    return Database(messages=msgs, nodes=[Node("HOST"), Node("TARGET")], version="annfw-link-1")


def write_dbc(path: str | Path, node: int = 0) -> Path:
    """Write the DBC for ``node`` to ``path``."""
    path = Path(path)
    path.write_text(build_database(node).as_dbc_string())
    return path
