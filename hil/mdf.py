"""MDF4 copies of session recordings (``annfw hil --record DIR --format mf4``), through asammdf.

ASAM MDF 4.10 is the measurement format that CANape and INCA read.  The CSV stays
the live, kill-safe record (docs/hil-protocol.md, section 9); the MF4 is made from
it when the recording is closed, whatever the ending, from the CSV's full rows:

* one channel group, one channel per CSV column with the column's unit, the
  ``event`` column as a UTF-8 string channel;
* each channel's type is read off its text: integers (every cell an integer)
  as int64, numbers as float64 (parsed as Python's ``float`` parses them, so each
  sample is the CSV's value bit for bit), anything else as a string;
* the master is a time channel in seconds (``sync_type`` time): the CSV's own
  ``t [s]`` column when it has one (stream mode); else, when the recording knows
  its loop rate (``loop_hz`` in the sidecar: the simulated drive's PIL), ``t =
  step / loop_hz``, the simulated time of the control step; else (a PIL session
  of ``--target-cmd``, whose rate is unknown) the ``step`` column (or the row
  number) as an index master (``sync_type`` index);
* the file is written whole to a temporary file beside it and renamed into place
  (:func:`annfw.files.replace_file`): there is a complete ``NAME.mf4`` or none.

Why at the end: asammdf (8.x) builds a file only in :meth:`asammdf.MDF.save`,
which writes every block, and the data blocks' lengths last; ``MDF.extend`` only
grows the in-memory copy.  A file cut short during ``save`` is not a readable
MDF, and re-saving the whole file every N rows costs O(rows^2).  So the MF4 is
made once, when the session ends, and the CSV is the one that survives a kill.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import re
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from annfw.files import replace_file

MDF_VERSION = "4.10"
#: rows parsed at a time (bounded memory while the CSV is read)
CHUNK_ROWS = 1 << 16

_INT = re.compile(r"-?[0-9]+\Z")
_KINDS = ("int", "float", "text")
SYNC_TIME, SYNC_INDEX = 1, 4


def unavailable() -> str | None:
    """Why MF4 cannot be written here (asammdf missing), or None."""
    try:
        import asammdf  # noqa: F401
    except ImportError as exc:
        return f"--format mf4 needs asammdf ({exc}); install the xcp extra: pip install -e '.[xcp]'"
    return None


def split_header(cell: str) -> tuple[str, str]:
    """``"u [V]"`` -> ``("u", "V")``; ``"step"`` -> ``("step", "")``."""
    m = re.fullmatch(r"(.*) \[(.*)\]", cell)
    return (m.group(1), m.group(2)) if m else (cell, "")


def _rows(text: str) -> Iterator[list[list[str]]]:
    """The data rows of a recording's CSV text (header skipped), CHUNK_ROWS at a time."""
    reader = csv.reader(io.StringIO(text, newline=""))
    next(reader, None)
    chunk: list[list[str]] = []
    for r in reader:
        chunk.append(r)
        if len(chunk) == CHUNK_ROWS:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def _kind_of(cells: Sequence[str]) -> str:
    if all(_INT.match(c) for c in cells):
        return "int"
    try:
        for c in cells:
            float(c)
    except ValueError:
        return "text"
    return "float"


def _convert(cells: Sequence[str], kind: str) -> np.ndarray:
    if kind == "int":
        try:
            return np.fromiter(map(int, cells), dtype=np.int64, count=len(cells))
        except OverflowError:   # beyond int64: exact as text
            raise _Promote("text") from None
    if kind == "float":
        return np.fromiter(map(float, cells), dtype=np.float64, count=len(cells))
    return np.array([c.encode("utf-8") for c in cells], dtype=object)


class _Promote(Exception):
    def __init__(self, kind: str) -> None:
        self.kind = kind


def parse_columns(text: str, n_cols: int, forced: dict[int, str] | None = None) -> list[tuple[str, np.ndarray]]:
    """(kind, values) per column of a recording's CSV ``text`` (its full rows only).

    A column is int64 if every cell is an integer, float64 if every cell is a number,
    else its UTF-8 bytes; a column found to be text after earlier chunks were numbers
    is read again as text."""
    kinds = dict(forced or {})
    parts: list[list[np.ndarray]] = [[] for _ in range(n_cols)]
    seen: list[str] = ["int"] * n_cols
    for chunk in _rows(text):
        for r in chunk:
            if len(r) != n_cols:
                raise ValueError(f"a row of {len(r)} fields for {n_cols} columns")
        cols = list(zip(*chunk))
        for j, cells in enumerate(cols):
            kind = kinds.get(j) or _kind_of(cells)
            if _KINDS.index(kind) < _KINDS.index(seen[j]):
                kind = seen[j]
            try:
                arr = _convert(cells, kind)
            except _Promote as p:
                kind, arr = p.kind, _convert(cells, p.kind)
            if kind == "text" and seen[j] != "text" and parts[j]:
                return parse_columns(text, n_cols, {**kinds, j: "text"})
            seen[j] = kind
            parts[j].append(arr)
    out = []
    for j in range(n_cols):
        kind = seen[j]
        if not parts[j]:
            arr = np.zeros(0, dtype=np.float64)
            kind = "float"
        elif kind == "float":   # int chunks join exactly as float(text) would parse them
            arr = np.concatenate([a.astype(np.float64) for a in parts[j]])
        elif kind == "int":
            arr = np.concatenate(parts[j])
        else:
            arr = np.concatenate(parts[j])
        out.append((kind, arr))
    return out


def _text_array(values: np.ndarray) -> np.ndarray:
    width = max(1, max((len(v) for v in values), default=1))
    return np.array(list(values), dtype=f"S{width}")


def build_mf4(csv_text: str, meta: dict[str, Any]) -> tuple[bytes, dict[str, Any]]:
    """The MF4 file image of a recording's CSV text (full rows only), and what it holds
    (``rows``, ``channels``, ``master``) for the sidecar.  ``meta`` is the sidecar's
    (``columns``, ``loop_hz``, ``mode``, ``started`` ...)."""
    from asammdf import MDF, Signal

    header_line = csv_text.split("\n", 1)[0]
    header = next(csv.reader([header_line])) if header_line else []
    named = [split_header(h) for h in header]
    units = {c["name"]: c.get("unit", "") for c in meta.get("columns", [])}
    named = [(n, units.get(n, u) if n != "event" else "") for n, u in named]
    cols = parse_columns(csv_text, len(named)) if named else []
    n_rows = len(cols[0][1]) if cols else 0
    by_name = {n: (j, u) for j, (n, u) in enumerate(named)}

    master_col: int | None = None
    comment = ""
    if "t" in by_name and by_name["t"][1] == "s" and cols[by_name["t"][0]][0] != "text":
        master_col = by_name["t"][0]
        t = cols[master_col][1].astype(np.float64)
        master = ("t", SYNC_TIME, "s")
        comment = "the CSV's t column: seconds since the session started"
    elif meta.get("loop_hz") and "step" in by_name and cols[by_name["step"][0]][0] == "int":
        hz = float(meta["loop_hz"])
        t = cols[by_name["step"][0]][1].astype(np.float64) / hz
        master = (_free_name("t", by_name), SYNC_TIME, "s")
        comment = f"simulated time of the control step: step / {hz:g} Hz"
    elif "step" in by_name and cols[by_name["step"][0]][0] == "int":
        master_col = by_name["step"][0]
        t = cols[master_col][1].astype(np.float64)
        master = ("step", SYNC_INDEX, "index")
        comment = "the step number (the session's sample rate is not known)"
    else:
        t = np.arange(n_rows, dtype=np.float64)
        master = (_free_name("row", by_name), SYNC_INDEX, "index")
        comment = "the row number (the recording has no time column)"

    signals = []
    for j, ((name, unit), (kind, values)) in enumerate(zip(named, cols)):
        if j == master_col:
            continue
        if kind == "text":
            sig = Signal(_text_array(values), t, name=name, unit=unit, encoding="utf-8",
                         comment=f"{name} column of {meta.get('csv', 'the CSV')}")
        else:
            sig = Signal(values, t, name=name, unit=unit, comment=f"{name} column of {meta.get('csv', 'the CSV')}")
        signals.append(sig)
    mdf = MDF(version=MDF_VERSION)
    try:
        mdf.header.comment = _header_comment(meta)
        started = _started(meta)
        if started is not None:
            mdf.header.start_time = started
        if signals:
            for s in signals:
                s.master_metadata = master[:2]
            mdf.append(signals, acq_name=f"annfw hil {meta.get('mode', '')}".strip(),
                       comment=f"{meta.get('csv', 'session.csv')}: master {master[0]} [{master[2]}], {comment}",
                       common_timebase=True)
        buf = io.BytesIO()
        mdf.save(buf, overwrite=True)
    finally:
        mdf.close()
    info = {"rows": n_rows, "channels": len(named), "master": master[0], "master_unit": master[2],
            "master_sync": "time" if master[1] == SYNC_TIME else "index", "version": MDF_VERSION}
    return buf.getvalue(), info


def _free_name(want: str, taken: dict[str, Any]) -> str:
    name = want
    while name in taken:
        name = f"{name}_"
    return name


def _started(meta: dict[str, Any]) -> _dt.datetime | None:
    try:
        return _dt.datetime.strptime(str(meta.get("started")), "%Y-%m-%dT%H:%M:%S%z")
    except ValueError:
        return None


def _header_comment(meta: dict[str, Any]) -> str:
    keys = ("mode", "board", "model", "scenario", "target", "loop_hz", "fault_rate", "seed", "csv")
    parts = [f"{k}={meta[k]}" for k in keys if meta.get(k) is not None]
    ident = meta.get("identity") or {}
    if ident:
        parts.append(f"fw_version={ident.get('fw_version')}")
    return "annfw hil recording: " + ", ".join(parts)


def write_mf4(csv_path: Path, csv_bytes: int, mf4_path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Write ``mf4_path`` atomically from the first ``csv_bytes`` bytes of ``csv_path`` (its full
    rows).  Returns what it holds; an OSError (or asammdf's error) is raised as it is, and
    then ``mf4_path`` is unchanged (no temporary file is left)."""
    with open(csv_path, "rb") as f:
        text = f.read(csv_bytes).decode("utf-8")
    data, info = build_mf4(text, meta)
    replace_file(mf4_path, data)
    info["bytes"] = len(data)
    return info


# ------------------------------------------------------------------ checking a copy
def compare_mf4(csv_path: str | Path, mf4_path: str | Path) -> list[str]:
    """Every difference between a recording's CSV and its MF4, sample by sample and bit
    for bit (integers equal, floats' 64 bits equal, strings' bytes equal), units, the
    number of samples, and a master of the group; [] when the MF4 is a true copy."""
    from asammdf import MDF

    from .recording import read_csv

    header, rows = read_csv(csv_path)
    problems: list[str] = []
    with MDF(str(mf4_path)) as mdf:
        if rows and len(mdf.groups) != 1:
            return [f"{len(mdf.groups)} channel groups, expected 1"]
        if not mdf.groups:
            return [] if not rows else ["no channel group"]
        master = mdf.groups[0].channels[mdf.masters_db.get(0, 0)]
        if master.sync_type not in (SYNC_TIME, SYNC_INDEX):
            problems.append(f"master {master.name}: sync_type {master.sync_type}, expected time or index")
        names = {ch.name for ch in mdf.groups[0].channels}
        for j, cell in enumerate(header):
            name, unit = split_header(cell)
            if name not in names:
                problems.append(f"column {name}: no channel")
                continue
            sig = mdf.get(name, group=0, raw=True)
            want_unit = "" if name == "event" else unit
            if (sig.unit or "") != want_unit and not (name == master.name and sig.unit in ("s", "index")):
                problems.append(f"{name}: unit {sig.unit!r}, expected {want_unit!r}")
            vals = sig.timestamps if name == master.name else sig.samples
            if len(vals) != len(rows):
                problems.append(f"{name}: {len(vals)} samples, expected {len(rows)}")
                continue
            problems += _compare_values(name, [r[j] for r in rows], vals)
    return problems


def _compare_values(name: str, cells: list[str], vals: np.ndarray) -> list[str]:
    bad: list[str] = []
    kind = vals.dtype.kind
    for i, (c, v) in enumerate(zip(cells, vals)):
        if kind in "iu":
            ok = _INT.match(c) is not None and int(c) == int(v)
        elif kind == "f":
            try:
                ok = np.float64(float(c)).view(np.int64) == np.float64(v).view(np.int64)
            except ValueError:
                ok = False
        else:
            b = v if isinstance(v, bytes) else str(v).encode("utf-8")
            ok = c.encode("utf-8") == b
        if not ok:
            bad.append(f"{name}: row {i}: CSV {c!r}, MF4 {v!r}")
            if len(bad) >= 5:
                bad.append(f"{name}: ... (first 5 shown)")
                break
    return bad
