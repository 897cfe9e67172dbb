"""Session recordings: CSV with units, a JSON sidecar, and CAN traffic logs.

* ``<name>.csv``: one header row ``name [unit]``, then one row per sample,
  plus an ``event`` column (``reset``, ``gap`` ...).  Every row goes to the OS
  as one ``write`` of the whole line the moment it is recorded, so a SIGKILL of
  the harness loses nothing that was recorded.  A write that fails (a full
  disk: ENOSPC; a file-size limit: EFBIG) is cut back to the last full row
  (``ftruncate``), the recording stops with :class:`RecordingError` (exit 2,
  naming the file) and the sidecar says ``"failed"``.
* ``<name>.json``: the sidecar (docs/hil-protocol.md, "Recordings")::

      {"status": "running" | "complete" | "interrupted" | "failed",
       "reason": null | "...", "rows": N, "link": {...}, ...}

  written at the start (``"running"``) and always at the end
  (:meth:`Recording.close`, :meth:`Recording.finish`): ``rows`` is the number
  of data rows in the CSV.  Each write is atomic (a temporary file, then
  ``os.replace``).  The ``"running"`` sidecar is padded with spaces to
  :data:`SIDECAR_RESERVE` bytes, so that on a disk too full for the temporary
  file the final sidecar can still be written over it in place, in blocks the
  file already holds (compact, without the gap list, if it would not fit).
* ``<name>.asc``: on CAN, every frame as a python-can ASC log, flushed per
  frame; ``<name>.blf`` is converted from it at the end (python-can buffers
  BLF, so it is never written live).
* ``<name>.mf4`` (``fmt="mf4"``): an MDF4 copy of the CSV's full rows, made at
  the end whatever the ending (:mod:`annfw.hil.mdf`), after the final sidecar;
  the sidecar's ``mf4`` says ``writing``, then ``written`` (with what it holds)
  or ``failed`` (with why: the session's status becomes ``failed`` unless it was
  ``interrupted``, and :meth:`Recording.close` raises :class:`RecordingError`).
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Sequence

from annfw.errors import InputError, Terminated
from annfw.files import replace_file, write_all

#: The ``"running"`` sidecar's size on disk (padded), reserved for the final one.
SIDECAR_RESERVE = 8192
#: At most this many gaps are listed in the sidecar (``gaps_total`` counts them all).
MAX_GAPS_LISTED = 200

STATUSES = ("running", "complete", "interrupted", "failed")
#: ``--format``: the CSV alone, or the CSV and an MDF4 copy made at the end
FORMATS = ("csv", "mf4")
_O_CLOEXEC = getattr(os, "O_CLOEXEC", 0)


def _dump(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, default=str) + "\n"


def _write_json_atomic(path: Path, obj: Any, pad_to: int = 0) -> None:
    """``path`` holds ``obj`` as JSON, or (on an OSError, which is raised) is unchanged."""
    text = _dump(obj).encode()
    if len(text) < pad_to:   # trailing whitespace is valid JSON: blocks kept for the final sidecar
        text = text[:-1] + b" " * (pad_to - len(text)) + b"\n"
    replace_file(path, text)


def _write_json_in_place(path: Path, obj: Any) -> None:
    """Overwrite ``path`` from its first byte and cut it to length: needs no new blocks when
    the text fits in what the file holds (the padded ``"running"`` sidecar)."""
    text = _dump(obj).encode()
    fd = os.open(path, os.O_WRONLY | _O_CLOEXEC)
    try:
        size = os.fstat(fd).st_size
        if len(text) > size:
            raise OSError(errno.ENOSPC, f"the final sidecar ({len(text)} bytes) does not fit in the "
                                        f"{size} bytes reserved")
        os.lseek(fd, 0, os.SEEK_SET)
        write_all(fd, text)
        os.ftruncate(fd, len(text))
    finally:
        os.close(fd)


def describe_write_error(exc: OSError) -> str:
    """``disk full (ENOSPC: No space left on device)`` and the like."""
    code = errno.errorcode.get(exc.errno or 0, str(exc.errno))
    what = {errno.ENOSPC: "disk full", errno.EFBIG: "file size limit reached",
            errno.EDQUOT: "disk quota exceeded", errno.EROFS: "read-only file system",
            errno.EIO: "I/O error"}.get(exc.errno or 0, "write failed")
    return f"{what} ({code}: {exc.strerror or exc})"


class RecordingError(InputError):
    """The recording could not be written (exit 2): the file, why, and what is on disk."""

    def __init__(self, path: Path, exc: BaseException, detail: str) -> None:
        if isinstance(exc, OSError):
            self.reason = describe_write_error(exc)
            self.errno = exc.errno
        else:   # a converter's own error (asammdf)
            self.reason = f"{type(exc).__name__}: {str(exc).strip().splitlines()[0][:300] if str(exc).strip() else ''}"
            self.errno = None
        super().__init__(str(path), "--record", f"{self.reason}; {detail}")


def target_exit(target: Any) -> str | None:
    """How a simulated target's process ended (``was killed by SIGKILL``, ``exited with status 3``),
    or None while it runs (or when there is no process to ask)."""
    proc = getattr(target, "proc", None)
    if proc is None:
        proc = getattr(getattr(target, "backend", None), "proc", None)
    if proc is None:
        return None
    try:
        rc = proc.poll()
    except Exception:  # pragma: no cover - a foreign process object
        return None
    if rc is None:
        return None
    if rc < 0:
        try:
            return f"was killed by {signal.Signals(-rc).name}"
        except ValueError:
            return f"was killed by signal {-rc}"
    return f"exited with status {rc}"


def ending(exc: BaseException | None, target: Any = None) -> tuple[str, str | None]:
    """(status, reason) of a session that ended with ``exc`` (None: it ran to its end)."""
    if exc is None:
        return "complete", None
    if isinstance(exc, Terminated):
        return "interrupted", "SIGTERM"
    if isinstance(exc, KeyboardInterrupt):
        return "interrupted", "SIGINT (Ctrl-C)"
    if isinstance(exc, RecordingError):
        return "failed", f"{exc.reason} writing {Path(exc.file or '').name}"
    lines = str(exc).strip().splitlines() or [type(exc).__name__]
    reason = lines[0][:500] + (" ..." if len(lines) > 1 or len(lines[0]) > 500 else "")
    if isinstance(exc, SystemExit):
        reason = f"exit {exc.code}"
    gone = target_exit(target)
    if gone is not None and gone.removeprefix("was ") not in reason:   # not said by the error already
        reason = f"{reason}; the target {gone}"
    return "failed", reason


class _SignalsHeld:
    """Hold SIGINT and SIGTERM while the sidecar is written (main thread only); a
    signal that arrives meanwhile is delivered right after."""

    def __enter__(self) -> None:
        self._old = None
        if hasattr(signal, "pthread_sigmask") and threading.current_thread() is threading.main_thread():
            self._old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})

    def __exit__(self, *exc: Any) -> None:
        if self._old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._old)


class Recording:
    """Write one session's CSV (+ JSON sidecar, + CAN logs when asked)."""

    def __init__(self, directory: str | Path, columns: Sequence[tuple[str, str]] = (),
                 meta: dict[str, Any] | None = None, name: str = "session",
                 can_log: bool = False, fmt: str = "csv") -> None:
        if fmt not in FORMATS:
            raise ValueError(f"fmt must be one of {FORMATS}, not {fmt!r}")
        self.fmt = fmt
        self.dir = Path(directory)
        self.name = name
        self.columns = list(columns)
        self.csv_path = self.dir / f"{name}.csv"
        self.json_path = self.dir / f"{name}.json"
        self.asc_path = self.dir / f"{name}.asc" if can_log else None
        self.mf4_path = self.dir / f"{name}.mf4" if fmt == "mf4" else None
        self.meta: dict[str, Any] = dict(meta or {})
        self.meta.update(started=time.strftime("%Y-%m-%dT%H:%M:%S%z"), status="running", reason=None,
                         rows=0, link={}, csv=self.csv_path.name,
                         columns=[{"name": n, "unit": u} for n, u in self.columns], format=fmt)
        if self.mf4_path is not None:
            self.meta["mf4"] = {"file": self.mf4_path.name, "status": "pending", "reason": None}
        self.gaps: list[dict[str, Any]] = []
        self.error: RecordingError | None = None
        self.closed = False
        # (bytes, rows) of the CSV up to its last full row, and what they become once the
        # write under way is done (one attribute store each: a signal between two bytecodes
        # leaves them consistent, and close() settles a write that finished unbooked)
        self._committed = (0, 0)
        self._pending: tuple[int, int] | None = None
        self._buf = io.StringIO()
        self._w = csv.writer(self._buf, lineterminator="\n")
        self._header_done = False
        self._event = ""
        self._asc: Any = None
        self._fd = -1
        current = self.dir
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            current = self.csv_path
            self._fd = os.open(self.csv_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | _O_CLOEXEC, 0o666)
            current = self.dir / f"{name}.mf4"
            try:   # an earlier session's copy must not sit beside this session's CSV
                os.unlink(current)
            except FileNotFoundError:
                pass
            current = self.json_path
            _write_json_atomic(self.json_path, self.meta, SIDECAR_RESERVE)
            if self.asc_path is not None:
                import can

                current = self.asc_path
                self._asc = can.ASCWriter(str(self.asc_path))
        except OSError as exc:
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1
            self.closed = True
            raise InputError(str(current), "--record", f"cannot start the recording: {describe_write_error(exc)}"
                             ) from None
        if self.columns:
            self.set_columns(self.columns)

    # ------------------------------------------------------------------ CSV
    @property
    def rows(self) -> int:
        """Data rows in the CSV, up to its last full line."""
        return self._committed[1]

    @property
    def has_columns(self) -> bool:
        return self._header_done

    def _emit(self, fields: list[Any], is_row: bool) -> None:
        if self.error is not None:
            raise self.error
        if self._fd < 0:
            raise ValueError("the recording is closed")
        self._buf.seek(0)
        self._buf.truncate()
        self._w.writerow(fields)
        data = self._buf.getvalue().encode()
        size, rows = self._committed
        after = (size + len(data), rows + int(is_row))
        self._pending = after
        try:
            write_all(self._fd, data)
        except OSError as exc:
            self._write_failed(exc)
        self._committed = after

    def _write_failed(self, exc: OSError) -> None:
        """Cut the CSV back to its last full row, remember the error, raise it."""
        size, rows = self._committed
        self._pending = None
        try:
            os.ftruncate(self._fd, size)   # frees blocks: works on a full disk
            detail = f"the CSV ends at its last full row ({rows} rows)"
        except OSError:
            self.meta["torn_tail"] = True
            detail = (f"the CSV holds {rows} full rows in its first {size} bytes, and a torn line after them "
                      f"(the sidecar says csv_bytes)")
        self.error = RecordingError(self.csv_path, exc, f"{detail}; the recording stopped")
        raise self.error

    def set_columns(self, columns: Sequence[tuple[str, str]]) -> None:
        """Set the columns (once, before the first row) when not known at open."""
        if self._header_done:
            raise ValueError("columns already written")
        self.columns = list(columns)
        self.meta["columns"] = [{"name": n, "unit": u} for n, u in self.columns]
        self._emit([f"{n} [{u}]" if u else n for n, u in self.columns] + ["event"], is_row=False)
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
        self._emit(vals + [self._event], is_row=True)
        self._event = ""

    def can_frame(self, msg: Any) -> None:
        """Log one python-can Message (usable as ``CanTransport(log=...)``)."""
        if self._asc is None:
            return
        if self.error is not None:
            raise self.error
        try:
            self._asc.on_message_received(msg)
            self._asc.file.flush()
        except OSError as exc:
            self._stop_asc()
            self.error = RecordingError(self.asc_path, exc, "the CAN log stopped")  # type: ignore[arg-type]
            raise self.error from None

    __call__ = can_frame

    def _stop_asc(self) -> None:
        asc, self._asc = self._asc, None
        if asc is not None:
            try:
                asc.stop()
            except OSError:
                pass

    # ------------------------------------------------------------------ end
    def _settle_csv(self) -> None:
        """Book a row whose write finished but was not booked (a signal in between), or cut
        a torn tail back to the last full row."""
        if self._fd < 0:
            return
        try:
            size = os.fstat(self._fd).st_size
        except OSError:
            return
        if self._pending is not None and self._pending != self._committed and size == self._pending[0]:
            self._committed = self._pending
        good = self._committed[0]
        if size > good:
            try:
                os.ftruncate(self._fd, good)
            except OSError:
                self.meta["torn_tail"] = True
        self._pending = None

    def close(self, stats: dict[str, Any] | None = None, status: str | None = None,
              reason: str | None = None, blf: bool = True) -> None:
        """Close the files and write the final sidecar.

        ``status``: ``"complete"`` (default), ``"interrupted"`` or ``"failed"``, with a
        ``reason``; a write error of the recording itself makes it ``"failed"`` whatever
        is given.  ``stats``: the link's counters.  Closing twice does nothing."""
        if self.closed:
            return
        with _SignalsHeld():
            self.closed = True
            status = status or "complete"
            if status not in STATUSES[1:]:
                raise ValueError(f"status must be one of {STATUSES[1:]}, not {status!r}")
            if self.error is not None and status != "interrupted":
                status, reason = "failed", f"{self.error.reason} writing {Path(self.error.file or '').name}"
            self._settle_csv()
            if self._fd >= 0:
                os.close(self._fd)
                self._fd = -1
            if self._asc is not None:
                self._stop_asc()
                if blf and self.error is None:
                    try:
                        self.meta["blf"] = convert_asc_to_blf(self.asc_path).name  # type: ignore[arg-type]
                    except OSError as exc:
                        status, reason = "failed", f"{describe_write_error(exc)} writing {self.name}.blf"
            size, rows = self._committed
            self.meta.update(status=status, reason=reason, rows=rows, csv_bytes=size,
                             gaps=self.gaps[:MAX_GAPS_LISTED], gaps_total=len(self.gaps),
                             link=dict(stats or {}), finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"))
            if self.mf4_path is not None:
                self.meta["mf4"] = {"file": self.mf4_path.name, "status": "writing", "reason": None}
            self._write_sidecar()
        if self.mf4_path is not None:
            self._write_mf4()

    def _write_mf4(self) -> None:
        """The MF4 copy of the CSV's full rows, after the final sidecar (which says ``writing``);
        the sidecar then says ``written`` or ``failed`` and why.  A failure makes a complete
        session ``failed`` and raises :class:`RecordingError` (exit 2); an interrupted or failed
        one keeps its status and reason.  Ctrl-C while it is written: ``interrupted`` in ``mf4``, then re-raised."""
        from . import mdf

        assert self.mf4_path is not None
        size, rows = self._committed
        try:
            info = mdf.write_mf4(self.csv_path, size, self.mf4_path, self.meta)
        except KeyboardInterrupt as exc:   # Ctrl-C (or SIGTERM) while it is written
            with _SignalsHeld():
                self.meta["mf4"] = {"file": None, "status": "interrupted",
                                    "reason": f"{ending(exc)[1]} while {self.mf4_path.name} was written"}
                self._write_sidecar()
            raise
        except Exception as exc:   # OSError (full disk ...) or asammdf's own error
            err = RecordingError(self.mf4_path, exc, f"{self.csv_path.name} holds the recording "
                                                     f"({rows} rows) and {self.json_path.name} says so; "
                                                     f"{self.mf4_path.name} was not written")
            with _SignalsHeld():
                self.meta["mf4"] = {"file": None, "status": "failed",
                                    "reason": f"{err.reason} writing {self.mf4_path.name}"}
                if self.meta.get("status") == "complete":   # failed or interrupted: the session's reason stays
                    self.meta["status"] = "failed"
                    self.meta["reason"] = (f"{err.reason} writing {self.mf4_path.name} (the session ran to its "
                                           f"end; {self.csv_path.name} holds all {rows} rows)")
                if self.error is None:
                    self.error = err
                self._write_sidecar()
            raise err from None
        with _SignalsHeld():
            self.meta["mf4"] = {"file": self.mf4_path.name, "status": "written", "reason": None, **info}
            self._write_sidecar()

    def finish(self, exc: BaseException | None, stats: dict[str, Any] | None = None, target: Any = None) -> None:
        """:meth:`close` with the status and reason of a session that ended with ``exc``
        (None: complete; KeyboardInterrupt: interrupted; anything else: failed, with
        how ``target``'s process ended when it did)."""
        status, reason = ending(exc, target)
        try:
            self.close(stats=stats, status=status, reason=reason)
        except RecordingError as err:
            if exc is None:
                raise
            import sys

            print(f"annfw: warning: {err}", file=sys.stderr)   # the session's own error goes on

    def _write_sidecar(self) -> None:
        try:
            _write_json_atomic(self.json_path, self.meta)
            return
        except OSError:
            pass
        # no room for the temporary file: over the padded "running" sidecar, in place
        compact = {k: self.meta.get(k) for k in ("status", "reason", "rows", "csv", "csv_bytes", "link",
                                                  "started", "finished", "gaps_total", "torn_tail")
                   if k in self.meta}
        compact["sidecar"] = "compact: written in place on a full disk"
        for obj in (dict(self.meta, sidecar="written in place on a full disk"), compact):
            try:
                _write_json_in_place(self.json_path, obj)
                return
            except OSError as exc:
                last = exc
        err = RecordingError(self.json_path, last, 'the sidecar could not be updated and still says "running"')
        if self.error is None:
            self.error = err
        raise err

    def __enter__(self) -> "Recording":
        return self

    def __exit__(self, exc_type: Any, exc: Any, tb: Any) -> None:
        if not self.closed:
            self.finish(exc)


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
