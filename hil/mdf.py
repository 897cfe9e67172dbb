"""MDF4 copies of session recordings (``annfw hil --record DIR --format mf4``), through asammdf.

ASAM MDF 4.10 is the measurement format that CANape and INCA read.  The CSV stays
the live, kill-safe record (docs/hil-protocol.md, section 9); the MF4 is made from
it when the recording is closed, whatever the ending, from the CSV's full rows:

* one channel group, one channel per CSV column with the column's unit, the
  ``event`` column as a UTF-8 string channel; a ``raw`` integer column that the
  sidecar's ``physical`` names (``{"u": {"unit": "V", "factor": 2**-u_frac}}``:
  the simulated drive's stream telemetry) keeps its raw integers, with a linear
  conversion to its physical unit, which CANape and INCA display;
* each channel's type is read off its text: integers (every cell an integer)
  as int64, numbers as float64 (parsed as Python's ``float`` parses them, so each
  sample is the CSV's value bit for bit), anything else as a string;
* the master is a time channel in seconds (``sync_type`` time): the CSV's own
  ``t [s]`` column when it has one (stream mode); else, when the recording knows
  its loop rate (``loop_hz`` in the sidecar: the simulated drive's PIL), ``t =
  step / loop_hz``, the simulated time of the control step; else (a PIL session
  of ``--target-cmd``, whose rate is unknown) the ``step`` column (or the row
  number) as an index master (``sync_type`` index);
* the rows go to asammdf a chunk at a time (``MDF.extend``, into asammdf's own
  temporary file), so memory stays bounded; the file is saved into a temporary
  file beside ``NAME.mf4`` and renamed into place: a complete ``NAME.mf4`` or none.

Why at the end: asammdf (8.x) writes an MDF file only in :meth:`asammdf.MDF.save`,
which writes every block from the start, the data blocks' lengths and links
last; ``MDF.append``/``extend`` only grow its working copy.  A file cut short
during ``save`` is not a readable MDF (asammdf can read an "unfinalized" MF4,
but writes none), and saving the whole file again every N rows costs O(rows^2).
So the MF4 is made once, when the session ends, and the CSV is the one that
survives a kill.
"""

from __future__ import annotations

import csv
import datetime as _dt
import io
import os
import re
from pathlib import Path
from typing import Any, BinaryIO, Callable, Iterable, Iterator, Sequence

import numpy as np

MDF_VERSION = "4.10"
#: rows parsed at a time (bounded memory while the CSV is read)
CHUNK_ROWS = 1 << 13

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


def csv_lines(path: str | Path, n_bytes: int) -> Iterator[str]:
    """The lines of the first ``n_bytes`` bytes of the file ``path`` (a recording's full rows),
    read as they are needed."""
    with open(path, "rb") as f:
        left = n_bytes
        for line in f:
            if left <= 0:
                break
            line = line[:left]
            left -= len(line)
            yield line.decode("utf-8")


Lines = Callable[[], Iterable[str]]


def _rows(lines: Lines) -> Iterator[list[list[str]]]:
    """The data rows of a recording's CSV (header skipped), CHUNK_ROWS at a time."""
    reader = csv.reader(lines())
    next(reader, None)
    chunk: list[list[str]] = []
    for r in reader:
        chunk.append(r)
        if len(chunk) == CHUNK_ROWS:
            yield chunk
            chunk = []
    if chunk:
        yield chunk


def _columns(lines: Lines, n_cols: int) -> Iterator[list[tuple[str, ...]]]:
    """The cells of each column, chunk by chunk."""
    for chunk in _rows(lines):
        for r in chunk:
            if len(r) != n_cols:
                raise ValueError(f"a row of {len(r)} fields for {n_cols} columns")
        yield list(zip(*chunk))


def _kind_of(cells: Sequence[str]) -> str:
    if all(_INT.match(c) for c in cells):
        return "int"
    try:
        for c in cells:
            float(c)
    except ValueError:
        return "text"
    return "float"


def scan_columns(lines: Lines, n_cols: int) -> tuple[list[str], list[int], int]:
    """First pass: each column's kind (``int`` if every cell is an integer that fits int64,
    ``float`` if every cell is a number, else ``text``), the widest cell in UTF-8 bytes (for
    a text column's fixed width), and the number of rows."""
    kinds, widths, rows = ["int"] * n_cols, [1] * n_cols, 0
    for cols in _columns(lines, n_cols):
        rows += len(cols[0])
        for j, cells in enumerate(cols):
            w = max(map(len, cells))
            if not all(map(str.isascii, cells)):
                w = max(len(c.encode("utf-8")) for c in cells)
            widths[j] = max(widths[j], w)
            if kinds[j] != "text":
                k = _kind_of(cells)
                if k == "int" and w > 18 and any(not -2**63 <= int(c) < 2**63 for c in cells):
                    k = "text"   # beyond int64: exact as text
                if _KINDS.index(k) > _KINDS.index(kinds[j]):
                    kinds[j] = k
    return kinds, widths, rows


def _convert(cells: Sequence[str], kind: str, width: int) -> np.ndarray:
    """One chunk of a column: int64, float64 (Python's ``float`` of each cell: the CSV's value
    bit for bit) or fixed-width UTF-8 bytes."""
    if kind == "int":
        return np.fromiter(map(int, cells), dtype=np.int64, count=len(cells))
    if kind == "float":
        return np.fromiter(map(float, cells), dtype=np.float64, count=len(cells))
    return np.array([c.encode("utf-8") for c in cells], dtype=f"S{width}")


def convert_chunks(lines: Lines, kinds: list[str], widths: list[int]) -> Iterator[list[np.ndarray]]:
    """Second pass: each chunk of rows as one array per column."""
    for cols in _columns(lines, len(kinds)):
        yield [_convert(cells, k, w) for cells, k, w in zip(cols, kinds, widths)]


def _master(named: list[tuple[str, str]], kinds: list[str], meta: dict[str, Any]) -> tuple[Any, ...]:
    """(column index or None, derive(arrays, first_row) -> float64 times, name, sync_type, unit, comment)."""
    by_name = {n: j for j, (n, _) in enumerate(named)}
    t, step = by_name.get("t"), by_name.get("step")
    if t is not None and named[t][1] == "s" and kinds[t] != "text":
        return (t, lambda a, r0: a[t].astype(np.float64), "t", SYNC_TIME, "s",
                "the CSV's t column: seconds since the session started")
    if meta.get("loop_hz") and step is not None and kinds[step] == "int":
        hz = float(meta["loop_hz"])
        return (None, lambda a, r0: a[step].astype(np.float64) / hz, _free_name("t", by_name), SYNC_TIME, "s",
                f"the simulated time of the control step: step / {hz:g} Hz")
    if step is not None and kinds[step] == "int":
        return (step, lambda a, r0: a[step].astype(np.float64), "step", SYNC_INDEX, "index",
                "the step number (the session's sample rate is not known)")
    return (None, lambda a, r0: np.arange(r0, r0 + len(a[0]), dtype=np.float64), _free_name("row", by_name),
            SYNC_INDEX, "index", "the row number (the recording has no time column)")


def build_mf4(lines: Lines, meta: dict[str, Any], out: BinaryIO) -> dict[str, Any]:
    """Write the MF4 of a recording's CSV (``lines()``: its full rows, read again for each of
    the two passes) into ``out``; returns what it
    holds (``rows``, ``channels``, ``master`` ...) for the sidecar.  ``meta`` is the sidecar's
    (``columns``, ``loop_hz``, ``mode``, ``started`` ...).  The rows go to asammdf a chunk at a
    time (``MDF.extend``: its own temporary file), so memory stays bounded."""
    from asammdf import MDF, Signal

    header = next(csv.reader(lines()), [])
    units = {c["name"]: c.get("unit", "") for c in meta.get("columns", [])}
    named = [(n, "" if n == "event" else units.get(n, u)) for n, u in map(split_header, header)]
    kinds, widths, n_rows = scan_columns(lines, len(named)) if named else ([], [], 0)
    kinds = [k if n_rows else "float" for k in kinds]
    mcol, times, mname, msync, munit, mcomment = _master(named, kinds, meta)
    csv_name = meta.get("csv", "session.csv")
    physical = meta.get("physical") or {}
    mdf = MDF(version=MDF_VERSION)
    try:
        mdf.header.comment = _header_comment(meta)
        started = _started(meta)
        if started is not None:
            mdf.header.start_time = started
        chunks = convert_chunks(lines, kinds, widths) if n_rows else iter(
            [[np.zeros(0, np.float64) for _ in named]])
        row0 = 0
        for arrays in chunks if named else ():
            t = times(arrays, row0)
            rest = [(j, a) for j, a in enumerate(arrays) if j != mcol]
            if row0 == 0:
                signals = []
                for j, a in rest:
                    name, unit = named[j]
                    extra: dict[str, Any] = {"encoding": "utf-8"} if kinds[j] == "text" else {}
                    comment = f"the {name} column of {csv_name}"
                    phys = physical.get(name)
                    if phys and kinds[j] == "int":   # raw integers as recorded, shown in physical units
                        extra["conversion"] = {"a": float(phys["factor"]), "b": float(phys.get("offset", 0.0))}
                        unit = str(phys["unit"])
                        comment += f" (raw {named[j][1]}); {unit} = raw * {float(phys['factor']):.17g}"
                    sig = Signal(a, t, name=name, unit=unit, comment=comment, **extra)
                    sig.master_metadata = (mname, msync)
                    signals.append(sig)
                mdf.append(signals, acq_name=f"annfw hil {meta.get('mode') or ''}".strip(),
                           comment=f"{csv_name}: master {mname} [{munit}], {mcomment}", common_timebase=True)
            else:
                mdf.extend(0, [(t, None)] + [(a, None) for _, a in rest])
            row0 += len(t)
        mdf.save(out, overwrite=True)
    finally:
        mdf.close()
    return {"rows": n_rows, "channels": len(named), "master": mname, "master_unit": munit,
            "master_sync": "time" if msync == SYNC_TIME else "index", "version": MDF_VERSION}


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


def _create(path: Path) -> BinaryIO:
    """A new file, opened for asammdf's writes (seeks and reads back)."""
    return open(path, "x+b")


def write_mf4(csv_path: Path, csv_bytes: int, mf4_path: Path, meta: dict[str, Any]) -> dict[str, Any]:
    """Write ``mf4_path`` atomically from the first ``csv_bytes`` bytes of ``csv_path`` (its full
    rows): into a temporary file beside it (``.NAME.mf4.XXXXXXXX.tmp``), then ``os.replace``.
    Returns what it holds; an OSError (or asammdf's error) is raised as it is, and then
    ``mf4_path`` is unchanged and the temporary file removed."""
    tmp = mf4_path.with_name(f".{mf4_path.name}.{os.urandom(4).hex()}.tmp")
    out = _create(tmp)
    try:
        with out:
            info = build_mf4(lambda: csv_lines(csv_path, csv_bytes), meta, out)
            out.flush()
            info["bytes"] = os.fstat(out.fileno()).st_size
        os.replace(tmp, mf4_path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return info


# ------------------------------------------------------------------ checking a copy
def compare_mf4(csv_path: str | Path, mf4_path: str | Path, meta: dict[str, Any] | None = None) -> list[str]:
    """Every difference between a recording's CSV and its MF4, sample by sample and bit
    for bit (integers equal, floats' 64 bits equal, strings' bytes equal; raw values where a
    channel has a conversion), units (a converted channel's: the physical one of ``meta``,
    default the sidecar beside the CSV), the number of samples, and a master of the group;
    [] when the MF4 is a true copy."""
    import json

    from asammdf import MDF

    from .recording import read_csv

    if meta is None:
        side = Path(csv_path).with_suffix(".json")
        meta = json.loads(side.read_text()) if side.exists() else {}
    physical = meta.get("physical") or {}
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
            conv = sig.conversion
            if name in physical:
                if conv is None or conv.conversion_type != 1 or conv.a != float(physical[name]["factor"]):
                    problems.append(f"{name}: expected the linear conversion of factor {physical[name]['factor']}")
                want_unit = str(physical[name]["unit"])
            elif conv is not None:
                problems.append(f"{name}: a conversion the sidecar does not name")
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
