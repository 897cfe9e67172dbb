"""Session recordings: CSV with units, a JSON sidecar, and CAN traffic logs.

* ``<name>.csv``: one header row ``name [unit]``, then one row per sample,
  plus an ``event`` column (``reset``, ``gap`` ...).  The file is line-buffered
  and every row is flushed to the OS as it is written, so a SIGKILL of the
  harness loses nothing that was recorded (well within the 100 ms budget).
* ``<name>.json``: firmware identity, scenario, link statistics.  Written at
  the start (``"status": "running"``) and replaced atomically at the end.
* ``<name>.asc``: on CAN, every frame as a python-can ASC log, flushed per
  frame; ``<name>.blf`` is converted from it at the end (python-can buffers
  BLF, so it is never written live).
"""

from __future__ import annotations

import csv
import json
import os
import time
from pathlib import Path
from typing import Any, Iterable, Sequence


def _write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n")
    os.replace(tmp, path)


class Recording:
    """Write one session's CSV (+ JSON sidecar, + CAN logs when asked)."""

    def __init__(self, directory: str | Path, columns: Sequence[tuple[str, str]] = (),
                 meta: dict[str, Any] | None = None, name: str = "session",
                 can_log: bool = False) -> None:
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.name = name
        self.columns = list(columns)
        self.csv_path = self.dir / f"{name}.csv"
        self.json_path = self.dir / f"{name}.json"
        self.asc_path = self.dir / f"{name}.asc" if can_log else None
        self.meta: dict[str, Any] = dict(meta or {})
        self.meta.update(started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), status="running",
                         csv=self.csv_path.name,
                         columns=[{"name": n, "unit": u} for n, u in self.columns])
        self.gaps: list[dict[str, Any]] = []
        self.rows = 0
        self._f = open(self.csv_path, "w", newline="", buffering=1)
        self._w = csv.writer(self._f, lineterminator="\n")
        self._header_done = False
        if self.columns:
            self.set_columns(self.columns)
        self._event = ""
        self._asc: Any = None
        if self.asc_path is not None:
            import can

            self._asc = can.ASCWriter(str(self.asc_path))
        _write_json_atomic(self.json_path, self.meta)

    @property
    def has_columns(self) -> bool:
        return self._header_done

    def set_columns(self, columns: Sequence[tuple[str, str]]) -> None:
        """Set the columns (once, before the first row) when not known at open."""
        if self._header_done:
            raise ValueError("columns already written")
        self.columns = list(columns)
        self.meta["columns"] = [{"name": n, "unit": u} for n, u in self.columns]
        self._w.writerow([f"{n} [{u}]" if u else n for n, u in self.columns] + ["event"])
        self._f.flush()
        self._header_done = True

    def mark_gap(self, reason: str, **info: Any) -> None:
        """Mark a discontinuity (e.g. a target reset); the next row carries it."""
        self._event = reason
        self.gaps.append({"row": self.rows, "reason": reason, **info})

    def row(self, values: Iterable[Any]) -> None:
        vals = list(values)
        if not self._header_done:
            raise ValueError("set_columns() first")
        if len(vals) != len(self.columns):
            raise ValueError(f"{len(vals)} values for {len(self.columns)} columns")
        self._w.writerow(vals + [self._event])
        self._event = ""
        self.rows += 1
        self._f.flush()

    def can_frame(self, msg: Any) -> None:
        """Log one python-can Message (usable as ``CanTransport(log=...)``)."""
        if self._asc is not None:
            self._asc.on_message_received(msg)
            self._asc.file.flush()

    __call__ = can_frame

    def close(self, stats: dict[str, Any] | None = None, status: str = "complete",
              blf: bool = True) -> None:
        self._f.close()
        if self._asc is not None:
            self._asc.stop()
            self._asc = None
            if blf:
                self.meta["blf"] = convert_asc_to_blf(self.asc_path).name  # type: ignore[arg-type]
        self.meta.update(status=status, rows=self.rows, gaps=self.gaps,
                         finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
        if stats is not None:
            self.meta["link"] = stats
        _write_json_atomic(self.json_path, self.meta)

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, exc_type: Any, *rest: Any) -> None:
        if not self._f.closed:
            self.close(status="complete" if exc_type is None else "aborted")


def convert_asc_to_blf(asc: Path) -> Path:
    """Convert an ASC log to BLF next to it; returns the BLF path."""
    import can

    out = asc.with_suffix(".blf")
    with can.BLFWriter(str(out)) as w:
        for msg in can.ASCReader(str(asc)):
            w.on_message_received(msg)
    return out


def read_csv(path: str | Path) -> tuple[list[str], list[list[str]]]:
    """Header and rows of a recording (tolerates a torn last line)."""
    with open(path, newline="") as f:
        lines = f.read().split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines:
        lines.pop()  # torn last line after a kill
    rows = list(csv.reader(lines))
    return rows[0], rows[1:]
