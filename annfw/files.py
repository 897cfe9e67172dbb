"""Reading user input with a size cap, and writing output all at once or not at all.

Below every layer (like :mod:`annfw.errors`): it imports nothing from
``annfw.models``, ``annfw.codegen`` or ``annfw.hil``.  Every failure is an
:class:`annfw.errors.InputError` (exit code 2) naming the file, the field
where there is one, and what was expected, never an ``OSError`` traceback.

- :func:`read_bytes_capped` and :func:`read_text_capped` read a model, board
  or manifest file of at most :data:`MAX_INPUT_BYTES` (16 MiB).  The size is
  checked before the read, and the read itself stops one byte past the cap,
  so a file that grows, or a device such as ``/dev/zero``, cannot fill memory.
- :func:`check_output_dir` (and :func:`check_output_file` for one file) is the check before any work that a directory can
  be written: not an existing file, not under a file, and writable (a probe
  file is created and removed, which also finds a read-only file system when
  running as root, where permission bits do not stop a write).
- :func:`write_files_atomic` writes several files into one directory (or its sub-directories) so that
  either all of them appear or none changes: each goes to a temporary file in
  the same directory (on the cleanup list before its first byte is written),
  and only when every one is complete are they renamed into place.  On an
  error (a full disk: ENOSPC; a file-size limit: EFBIG; a read-only file
  system: EROFS; ...) every temporary file is removed, as are the directories
  it created.
- :func:`replace_file` writes one file the same way and leaves the OSError to
  the caller (a recording's sidecar, an imported model document);
  :func:`write_all` is the loop of ``os.write`` until every byte is out.
"""

from __future__ import annotations

import errno
import os
import stat
from pathlib import Path
from typing import Mapping

from annfw.errors import InputError

#: The largest model, board or manifest file annfw reads (16 MiB).
MAX_INPUT_BYTES = 16 * 1024 * 1024


def _size(n: int) -> str:
    return f"{n / 2**20:g} MiB" if n % 2**20 == 0 else f"{n} bytes"


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc)


def read_bytes_capped(path: str | os.PathLike, what: str, field: str | None = None,
                      limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of the file ``path``, a ``what`` (e.g. "model file"), of at most ``limit`` bytes.

    Raises InputError(path, field, ...) if it is missing, a directory, unreadable or too large.
    """
    p = Path(path)

    def fail(expected: str) -> InputError:
        return InputError(str(p), field, expected)

    try:
        fh = open(p, "rb")
    except IsADirectoryError:
        raise fail(f"cannot read {what}: it is a directory, expected a file") from None
    except OSError as exc:
        raise fail(f"cannot read {what}: {_reason(exc)}") from None
    with fh:
        try:
            st = os.fstat(fh.fileno())
            if stat.S_ISDIR(st.st_mode):
                raise fail(f"cannot read {what}: it is a directory, expected a file")
            if st.st_size > limit:
                raise fail(f"expected a {what} of at most {_size(limit)}, got {st.st_size} bytes")
            data = fh.read(limit + 1)
        except IsADirectoryError:
            raise fail(f"cannot read {what}: it is a directory, expected a file") from None
        except OSError as exc:
            raise fail(f"cannot read {what}: {_reason(exc)}") from None
    if len(data) > limit:
        raise fail(f"expected a {what} of at most {_size(limit)}, got more")
    return data


def decode_utf8(data: bytes, path: str | os.PathLike, field: str | None = None) -> str:
    """``data`` as UTF-8 text, or InputError(path, field, "expected UTF-8 text ...")."""
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(str(path), field, f"expected UTF-8 text: {exc}") from None


def read_text_capped(path: str | os.PathLike, what: str, field: str | None = None,
                     limit: int = MAX_INPUT_BYTES) -> str:
    """The UTF-8 text of ``path`` (see :func:`read_bytes_capped`); undecodable bytes are an InputError."""
    return decode_utf8(read_bytes_capped(path, what, field, limit), path, field)


def _existing_ancestor(p: Path) -> Path:
    """The nearest of ``p``'s ancestors that exists (as anything); ``.`` at worst."""
    q = p.parent
    while not os.path.lexists(q) and q != q.parent:
        q = q.parent
    return q


def _probe(d: Path) -> None:
    """Create and remove an empty file in the directory ``d``; OSError if that fails."""
    name = d / f".annfw-probe-{os.getpid()}-{os.urandom(4).hex()}"
    fd = os.open(name, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o600)
    os.close(fd)
    os.unlink(name)


def check_output_dir(path: str | os.PathLike, field: str | None = "-o") -> Path:
    """Check, before any work, that ``path`` is or can become a writable directory; nothing is created.

    InputError(path, field, ...) if it is an existing file, sits under a file, or cannot be
    written (permissions, a read-only file system).
    """
    p = Path(path)
    if os.path.lexists(p):
        if not p.is_dir():
            kind = "a broken symbolic link" if p.is_symlink() and not p.exists() else "an existing file"
            raise InputError(str(p), field, f"expected a directory (created if missing), got {kind}")
        where = p
    else:
        where = _existing_ancestor(p)
        if not where.is_dir():
            raise InputError(str(p), field,
                             f"expected a directory (created if missing), but {where} is a file, not a directory")
    try:
        _probe(where)
    except OSError as exc:
        raise InputError(str(p), field, f"cannot write to {where}: {_reason(exc)}") from None
    return p


def check_output_file(path: str | os.PathLike, field: str | None) -> Path:
    """Check, before any work, that the file ``path`` can be written: not a directory, its directory
    writable or creatable (:func:`check_output_dir`)."""
    p = Path(path)
    if p.is_dir():
        raise InputError(str(p), field, "expected a file name to write, got a directory")
    check_output_dir(p.parent if str(p.parent) else Path("."), field)
    return p


def _makedirs(p: Path) -> list[Path]:
    """``mkdir -p p``; the directories it created, outermost first."""
    missing = []
    q = p
    while not os.path.lexists(q) and q != q.parent:
        missing.append(q)
        q = q.parent
    created = []
    try:
        for d in reversed(missing):
            os.mkdir(d)
            created.append(d)
    except OSError:
        _remove_dirs(created)
        raise
    return created


def _remove_dirs(dirs: list[Path]) -> None:
    for d in reversed(dirs):
        try:
            os.rmdir(d)
        except OSError:
            pass


def write_all(fd: int, data: bytes) -> None:
    """``os.write`` until every byte of ``data`` is written (an OSError is raised as it is)."""
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        if n <= 0:   # pragma: no cover - os.write raises rather than returning 0 on a regular file
            raise OSError(errno.EIO, os.strerror(errno.EIO))
        view = view[n:]


def _temp_name(target: Path) -> Path:
    return target.with_name(f".{target.name}.{os.urandom(4).hex()}")


def replace_file(path: str | os.PathLike, data: bytes, *, mode: int = 0o666) -> Path:
    """Write ``data`` to ``path`` atomically: a new temporary file beside it (``.NAME.XXXXXXXX.tmp``,
    created with ``mode & ~umask``), then ``os.replace``.  On an OSError, which is raised as it is,
    the temporary file is removed and ``path`` is unchanged."""
    p = Path(path)
    tmp = Path(f"{_temp_name(p)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), mode)
    try:
        try:
            write_all(fd, data)
        finally:
            os.close(fd)
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return p


def write_files_atomic(out_dir: str | os.PathLike, files: Mapping[str, str | bytes], *,
                       field: str | None = "-o", fsync: bool = False) -> list[Path]:
    """Write ``files`` ({file name: text or bytes}) into ``out_dir`` (created if missing), all or nothing.

    Text is written as UTF-8, byte for byte (no newline translation).  The new files get the
    usual ``0o666 & ~umask`` mode.  With ``fsync``, each file and the directory are synced
    before returning.  Returns the paths written, in the order of ``files``.

    On any OSError the directory is left as it was (the temporary files and the directories
    made here are removed) and an InputError names the file and the reason.
    """
    out = check_output_dir(out_dir, field)
    for name in files:   # a plain file name, or one under sub-directories ("cmake/x.cmake"), made here if missing
        if not name or any(p in ("", ".", "..") for p in name.split("/")) or (os.altsep and os.altsep in name):
            raise ValueError(f"expected a relative file name, got {name!r}")   # a bug of the caller, not input
        if (out / name).is_dir():
            raise InputError(str(out / name), field, "cannot write the file: a directory of that name is in the way")
    blobs = {n: (t.encode("utf-8") if isinstance(t, str) else bytes(t)) for n, t in files.items()}
    temps: list[Path] = []
    created: list[Path] = []
    done = False
    renamed = 0
    current = out
    try:
        created = _makedirs(out)
        pending = []
        for name, data in blobs.items():
            current = out / name
            if "/" in name:
                created += _makedirs(current.parent)
            while True:
                tpath = _temp_name(current)
                try:
                    fd = os.open(tpath, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
                    break
                except FileExistsError:   # pragma: no cover - 32 random bits
                    continue
            temps.append(tpath)           # on the cleanup list before the first byte
            try:
                write_all(fd, data)
                if fsync:
                    os.fsync(fd)
            finally:
                os.close(fd)
            pending.append((tpath, current))
        for tpath, final in pending:
            current = final
            os.replace(tpath, final)
            temps.remove(tpath)
            renamed += 1
        if fsync:
            dfd = os.open(out, os.O_RDONLY)
            try:
                os.fsync(dfd)
            finally:
                os.close(dfd)
        done = True
    except OSError as exc:
        # renames do not allocate space: a failure there (after every file was complete) is rare
        state = "nothing was written" if not renamed else f"{renamed} of {len(blobs)} files were replaced"
        raise InputError(str(current), field, f"cannot write: {_reason(exc)} ({state})") from None
    finally:
        for t in temps:
            try:
                os.unlink(t)
            except OSError:
                pass
        if not done:
            _remove_dirs(created)
    return [out / n for n in blobs]
