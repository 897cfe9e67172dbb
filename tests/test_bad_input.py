"""Bad input, never a traceback (issue 11, "Hardening").

Every case is tried as a new user would: the command line, in-process through
``annfw.cli.main`` (or in a subprocess where a resource limit is needed).  Each
must exit 2 (the stated code where another is right) with a message naming the
file and the field, no traceback, and nothing half-written: the directory it
would write to lists the same files, with the same bytes, before and after.

The suite runs as root, where a read-only directory is still writable and
nothing can be mounted: the file-system errors are injected (EROFS and ENOSPC
by patching ``os.open`` / ``os.write`` for the output directory only; EFBIG
with ``RLIMIT_FSIZE`` in a subprocess that ignores SIGXFSZ).
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import pytest

from annfw.cli import main
from annfw.files import MAX_INPUT_BYTES, read_bytes_capped, write_files_atomic
from annfw.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "eps_identifier_5-5-1.json"
BOARD = ROOT / "models" / "eps_rack.toml"
ANN_MODEL = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"
MANIFEST = "annfw-manifest.json"


def run(argv: list, capsys) -> tuple[int, str, str]:
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def snapshot(d: Path) -> dict[str, bytes] | None:
    """Every file under ``d`` (hidden ones too) with its bytes; None if ``d`` does not exist."""
    if not d.exists():
        return None
    if not d.is_dir():
        return {"": d.read_bytes()}
    return {str(p.relative_to(d)): (p.read_bytes() if p.is_file() else b"<dir>") for p in sorted(d.rglob("*"))}


@pytest.fixture(scope="module")
def generated(tmp_path_factory) -> dict[str, Path]:
    """Sources generated once: the identifier's ANN block, the shipped board's firmware."""
    base = tmp_path_factory.mktemp("generated")
    for name, argv in (("model", [MODEL]), ("board", ["--board", BOARD])):
        assert main(["generate", *map(str, argv), "-o", str(base / name)]) == 0
    return {"model": base / "model", "board": base / "board"}


def copy_of(generated, which: str, tmp: Path) -> Path:
    d = tmp / f"src_{which}"
    shutil.copytree(generated[which], d)
    return d


def edit_manifest(d: Path, edit: Callable[[dict], object]) -> Path:
    """``edit`` changes the manifest in place (what it returns is ignored)."""
    doc = json.loads((d / MANIFEST).read_text())
    edit(doc)
    (d / MANIFEST).write_text(json.dumps(doc))
    return d


def ann_board(tmp: Path, model_value: str) -> Path:
    """The shipped board with an ANN controller whose ``model`` field is ``model_value``."""
    text = BOARD.read_text()
    text, n = re.subn(r'kind = "pid"\n(?:.*\n)*?anti_windup = "clamping"\n',
                      f'kind = "ann"\noutput_min = -12.0\noutput_max = 12.0\nmodel = "{model_value}"\n', text)
    assert n == 1
    text = re.sub(r"^pid_k\d = .*\n", "", text, flags=re.M)   # no PID left to calibrate
    p = tmp / "ann_board.toml"
    p.write_text(text)
    return p


# -- the injected file-system errors -------------------------------------------------------------

def _under(path, d: Path) -> bool:
    try:
        return Path(os.path.abspath(os.fsdecode(path))).is_relative_to(d.resolve())
    except (TypeError, ValueError):
        return False


def _fd_path(fd: int) -> str | None:
    try:
        return os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        return None


def inject_erofs(monkeypatch, d: Path) -> None:
    """Creating any file under ``d`` fails as on a read-only mount (EROFS)."""
    real = os.open

    def fake(path, flags, *a, **kw):
        if flags & os.O_CREAT and _under(path, d):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))
        return real(path, flags, *a, **kw)

    monkeypatch.setattr(os, "open", fake)

    real_mkdir = os.mkdir

    def fake_mkdir(path, *a, **kw):
        if _under(path, d):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS), os.fsdecode(path))
        return real_mkdir(path, *a, **kw)

    monkeypatch.setattr(os, "mkdir", fake_mkdir)


def inject_enospc(monkeypatch, d: Path, after_files: int = 2) -> None:
    """The disk under ``d`` fills up in the middle of the third file: half of it is written, then ENOSPC."""
    real = os.write
    seen: list[str] = []

    def fake(fd, data):
        path = _fd_path(fd)
        if path is not None and _under(path, d):
            if path not in seen:
                seen.append(path)
            if len(seen) > after_files:
                real(fd, bytes(data[:max(1, len(data) // 2)]))
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd, data)

    monkeypatch.setattr(os, "write", fake)


# -- the catalogue -------------------------------------------------------------------------------

@dataclass
class Case:
    """One bad input: ``setup(tmp, generated, monkeypatch)`` returns the argv and the directory to watch."""

    id: str
    setup: Callable
    words: tuple[str, ...]          # the message names these (file, field, what was expected)
    code: int = 2
    json_check: Callable[[dict], None] | None = None
    extra: dict = field(default_factory=dict)


def _gen_existing_file(tmp, g, mp):
    f = tmp / "out.c"
    f.write_text("not a directory\n")
    return ["generate", MODEL, "-o", f], f, (str(f), "-o", "got an existing file")


def _gen_under_file(tmp, g, mp):
    f = tmp / "afile"
    f.write_text("x\n")
    return ["generate", MODEL, "-o", f / "sub" / "out"], tmp, (str(f / "sub" / "out"), "-o", f"{f} is a file")


def _gen_read_only(tmp, g, mp):
    out = tmp / "ro"
    out.mkdir()
    (out / "eps_identifier.c").write_text("old\n")
    inject_erofs(mp, out)
    return ["generate", MODEL, "-o", out], out, (str(out), "-o", "Read-only file system")


def _gen_read_only_missing_dir(tmp, g, mp):
    inject_erofs(mp, tmp)
    return ["generate", MODEL, "-o", tmp / "new"], tmp, (str(tmp / "new"), "-o", "Read-only file system")


def _gen_full_disk(tmp, g, mp):
    out = tmp / "full"
    out.mkdir()
    (out / "eps_identifier.c").write_text("old\n")       # an earlier run's file: it must stay as it was
    inject_enospc(mp, out)
    return ["generate", MODEL, "-o", out], out, (str(out), "-o", "No space left on device", "nothing was written")


def _gen_full_disk_board(tmp, g, mp):
    out = tmp / "full_board"
    inject_enospc(mp, tmp, after_files=5)
    return ["generate", "--board", BOARD, "-o", out], tmp, (str(out), "No space left on device")


def _gen_dir_in_the_way(tmp, g, mp):
    out = tmp / "out"
    (out / "eps_identifier.c").mkdir(parents=True)
    return ["generate", MODEL, "-o", out], out, (str(out / "eps_identifier.c"), "a directory of that name")


def _manifest(doc_or_edit):
    def setup(tmp, g, mp):
        d = copy_of(g, "model", tmp)
        if callable(doc_or_edit):
            edit_manifest(d, doc_or_edit)
        else:
            (d / MANIFEST).write_text(doc_or_edit)
        return ["verify", MODEL, "--source", d, "--vectors", 100], d, (str(d / MANIFEST),)
    return setup


def _set(path: list, value):
    def edit(doc):
        o = doc
        for k in path[:-1]:
            o = o[k]
        o[path[-1]] = value
    return edit


def _model_on_board_dir(tmp, g, mp):
    d = copy_of(g, "board", tmp)
    return ["verify", MODEL, "--source", d, "--vectors", 100], d, (str(d / MANIFEST), "blocks", "eps_identifier",
                                                                    "firmware of board eps_rack.toml", "--board BOARD")


def _board_on_model_dir(tmp, g, mp):
    d = copy_of(g, "model", tmp)
    return (["verify", "--board", BOARD, "--source", d, "--vectors", 100], d,
            (str(d / MANIFEST), "blocks", "the block eps_identifier", "annfw verify MODEL --source DIR"))


def _other_model_on_model_dir(tmp, g, mp):
    d = copy_of(g, "model", tmp)
    return (["verify", ANN_MODEL, "--source", d, "--vectors", 100], d,
            (str(d / MANIFEST), "blocks", "eps_controller_refmodel", "annfw generate MODEL -o DIR"))


def _bench_on_board_dir(tmp, g, mp):
    d = copy_of(g, "board", tmp)
    return ["bench", MODEL, "--source", d, "--calls", 10], d, (str(d / MANIFEST), "blocks", "annfw bench --board")


def _edited(strict: bool):
    def setup(tmp, g, mp):
        d = copy_of(g, "model", tmp)
        with open(d / "eps_identifier.c", "a") as fh:
            fh.write("/* a comment: the same code, another sha256 */\n")
        flags = ["--strict-manifest"] if strict else ["--json"]
        return (["verify", MODEL, "--source", d, "--vectors", 200, *flags], d,
                (str(d / MANIFEST), "files", "eps_identifier.c", "differs") if strict
                else ("warning", "eps_identifier.c", "differs from the manifest's sha256"))
    return setup


def _edited_weight(tmp, g, mp):
    """Generated C edited on purpose to a wrong weight: still exit 1 (mismatches), the file listed."""
    d = copy_of(g, "model", tmp)
    f = d / "eps_identifier.c"
    src = f.read_text()
    m = re.search(r"(eps_identifier_layer0\[\d+\]\[\d+\] = \{\n    \{ -?\d+, )(-?\d+)", src)
    f.write_text(src[:m.start(2)] + str(int(m.group(2)) + 1) + src[m.end(2):])
    return ["verify", MODEL, "--source", d, "--vectors", 20000, "--json"], d, ("eps_identifier.c", "differs")


def _board_model(value: str, make=None):
    def setup(tmp, g, mp):
        if make:
            make(tmp)
        b = ann_board(tmp, value)
        return ["generate", "--board", b, "-o", tmp / "out"], tmp, (str(b), "controller.model", repr(value),
                                                                    str(tmp / value) if value else str(tmp))
    return setup


def _big(kind: str, size: int = MAX_INPUT_BYTES + 1):
    def setup(tmp, g, mp):
        p = tmp / ("big.json" if kind == "model" else "big.toml")
        with open(p, "wb") as fh:
            fh.truncate(size)          # sparse: no disk, no memory
        argv = ["generate", p] if kind == "model" else ["generate", "--board", p]
        return [*argv, "-o", tmp / "out"], tmp, (str(p), "at most 16 MiB", str(size))
    return setup


def _dev_zero(tmp, g, mp):
    """A file whose size says 0 but never ends: the read itself is capped."""
    return ["generate", "/dev/zero", "-o", tmp / "out"], tmp, ("/dev/zero", "model file of at most 16 MiB")


def _input_is_dir(kind: str):
    def setup(tmp, g, mp):
        d = tmp / "adir"
        d.mkdir()
        argv = ["generate", d] if kind == "model" else ["generate", "--board", d]
        return [*argv, "-o", tmp / "out"], tmp, (str(d), f"cannot read {kind} file", "directory")
    return setup


def _build_out_file(tmp, g, mp):
    f = tmp / "elf"
    f.write_text("x\n")
    return ["build", MODEL, "--source", g["model"], "-o", f], tmp, (str(f), "-o", "existing file")


def _train_out_file(tmp, g, mp):
    f = tmp / "data"
    f.write_text("x\n")
    return ["train", "data", "--out", f], tmp, (str(f), "--out", "existing file")


def _train_init_missing(tmp, g, mp):
    return (["train", "controller", "--out-dir", tmp / "out", "--init", tmp / "nope.json", "--no-eval"], tmp,
            (str(tmp / "nope.json"), "cannot read model file"))


CASES = [
    # annfw generate -o ...
    Case("generate-o-existing-file", _gen_existing_file, ()),
    Case("generate-o-under-a-file", _gen_under_file, ()),
    Case("generate-o-read-only", _gen_read_only, ()),
    Case("generate-o-read-only-new-dir", _gen_read_only_missing_dir, ()),
    Case("generate-o-full-disk", _gen_full_disk, ()),
    Case("generate-board-o-full-disk", _gen_full_disk_board, ()),
    Case("generate-o-directory-in-the-way", _gen_dir_in_the_way, ()),
    # annfw verify --source DIR whose manifest is valid JSON of the wrong shape
    Case("manifest-list", _manifest("[]"), ("expected a JSON object", "got a list")),
    Case("manifest-null", _manifest("null"), ("expected a JSON object", "got null")),
    Case("manifest-integer", _manifest("3"), ("expected a JSON object", "got an integer")),
    Case("manifest-not-json", _manifest("{ not json"), ("expected valid JSON",)),
    Case("manifest-integer-path", _manifest(_set(["files", 0, "path"], 3)), ("files[0].path", "got an integer")),
    Case("manifest-inputs-list", _manifest(_set(["inputs"], [])), ("inputs", "got a list")),
    Case("manifest-inputs-entry", _manifest(_set(["inputs", "model"], "x")), ("inputs.model", "got a string")),
    Case("manifest-files-object", _manifest(_set(["files"], {})), ("files", "got an object")),
    Case("manifest-file-entry-string", _manifest(_set(["files", 1], "x.c")), ("files[1]", "got a string")),
    Case("manifest-no-role", _manifest(lambda d: d["files"][0].pop("role")), ("files[0].role", "missing")),
    Case("manifest-sha-not-hex", _manifest(_set(["files", 0, "sha256"], "xyz")), ("files[0].sha256", "64")),
    Case("manifest-path-outside", _manifest(_set(["files", 0, "path"], "../x.c")), ("files[0].path", "'../x.c'")),
    Case("manifest-path-absolute", _manifest(_set(["files", 0, "path"], "/etc/passwd")), ("files[0].path",)),
    Case("manifest-blocks-object", _manifest(_set(["blocks"], {})), ("blocks", "got an object")),
    Case("manifest-block-unlisted-file", _manifest(lambda d: d["blocks"][0]["files"].append("nope.c")),
         ("blocks[0].files[2]", "'nope.c'")),
    Case("manifest-no-files-key", _manifest(lambda d: d.pop("files")), ("files", "missing")),
    # a manifest whose file list is empty: was a linker error
    Case("manifest-files-empty", _manifest(_set(["files"], [])), ("files", "empty list")),
    Case("manifest-no-source", _manifest(lambda d: d.update(files=[f for f in d["files"] if f["role"] != "source"],
                                                            blocks=[])), ("files", 'role "source"')),
    # a board's source directory given to a model verify, or the reverse: was a compiler error (exit 3)
    Case("verify-model-on-board-dir", _model_on_board_dir, ()),
    Case("verify-board-on-model-dir", _board_on_model_dir, ()),
    Case("verify-other-model", _other_model_on_model_dir, ()),
    Case("bench-model-on-board-dir", _bench_on_board_dir, ()),
    # per-file sha256: a warning and "edited_files", the comparison's exit code; --strict-manifest: 2
    Case("sha256-edited-warns", _edited(False), (), code=0,
         json_check=lambda doc: doc["edited_files"] == ["eps_identifier.c"] and doc["mismatches"] == 0),
    Case("sha256-edited-strict", _edited(True), ()),
    Case("sha256-edited-weight-exit-1", _edited_weight, (), code=1,
         json_check=lambda doc: doc["edited_files"] == ["eps_identifier.c"] and doc["mismatches"] > 0),
    # a board whose controller.model is missing or a directory
    Case("board-controller-model-missing", _board_model("nope.json"), ("missing",)),
    Case("board-controller-model-directory", _board_model("sub", lambda t: (t / "sub").mkdir()), ("a directory",)),
    Case("board-controller-model-empty", _board_model(""), ("a directory",)),
    # size caps (16 MiB) on board and model files
    Case("board-file-too-large", _big("board", 200 * 2**20), ()),
    Case("board-file-just-too-large", _big("board"), ()),
    Case("model-file-too-large", _big("model"), ()),
    Case("model-file-never-ends", _dev_zero, ()),
    Case("model-file-is-a-directory", _input_is_dir("model"), ()),
    Case("board-file-is-a-directory", _input_is_dir("board"), ()),
    # the other commands that write on the codegen/models side
    Case("build-o-existing-file", _build_out_file, ()),
    Case("train-data-out-existing-file", _train_out_file, ()),
    Case("train-controller-init-missing", _train_init_missing, ()),
]


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input(case: Case, tmp_path, generated, monkeypatch, capsys):
    argv, watch, words = case.setup(tmp_path, generated, monkeypatch)
    before = snapshot(watch)
    code, out, err = run(argv, capsys)
    monkeypatch.undo()
    assert "Traceback" not in err and "Traceback" not in out, err
    assert code == case.code, err
    for w in (*words, *case.words):
        assert w in err, f"{w!r} not in: {err}"
    if case.code == 2:
        assert err.startswith("annfw: error: ") or "\nannfw: error: " in err, err
    after = snapshot(watch)
    assert after == before, f"{watch} changed: {sorted(set(after or {}) ^ set(before or {}))}"
    if case.json_check:
        assert case.json_check(json.loads(out.splitlines()[-1])), out.splitlines()[-1]


def test_efbig_under_a_file_size_limit(tmp_path):
    """RLIMIT_FSIZE: a write past the limit fails with EFBIG (SIGXFSZ ignored); exit 2, nothing left behind,
    also not the directory that generate created, and an existing output directory unchanged."""
    import resource
    import signal

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    old = tmp_path / "old"
    old.mkdir()
    (old / "eps_identifier.c").write_text("old\n")
    for out in (tmp_path / "new" / "dir", old):
        before = snapshot(tmp_path)
        res = subprocess.run([sys.executable, "-m", "annfw", "generate", str(MODEL), "-o", str(out)],
                             capture_output=True, text=True, preexec_fn=limit, timeout=300, cwd=tmp_path)
        assert res.returncode == 2, res.stderr
        assert "Traceback" not in res.stderr
        assert str(out) in res.stderr and "File too large" in res.stderr, res.stderr
        assert snapshot(tmp_path) == before


def test_the_catalogue_names_every_item_of_the_issue():
    ids = {c.id for c in CASES}
    for item in ("generate-o-existing-file", "generate-o-read-only", "generate-o-under-a-file", "generate-o-full-disk",
                 "manifest-list", "manifest-null", "manifest-integer-path", "manifest-inputs-list",
                 "verify-model-on-board-dir", "verify-board-on-model-dir", "manifest-files-empty",
                 "sha256-edited-warns", "sha256-edited-strict", "board-controller-model-missing",
                 "board-controller-model-directory", "board-file-too-large"):
        assert item in ids


# -- annfw.files on its own ----------------------------------------------------------------------

def test_write_files_atomic_replaces_all_or_nothing(tmp_path, monkeypatch):
    d = tmp_path / "d"
    assert write_files_atomic(d, {"a.txt": "A\n", "b.bin": b"\x00\x01"}) == [d / "a.txt", d / "b.bin"]
    assert (d / "a.txt").read_text() == "A\n" and (d / "b.bin").read_bytes() == b"\x00\x01"
    mode = (d / "a.txt").stat().st_mode & 0o777
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask
    inject_enospc(monkeypatch, d, after_files=1)
    with pytest.raises(InputError, match="No space left on device") as ei:
        write_files_atomic(d, {"a.txt": "new A\n", "b.bin": b"new B" * 1000}, fsync=True)
    monkeypatch.undo()
    assert ei.value.file == str(d / "b.bin")
    assert sorted(p.name for p in d.iterdir()) == ["a.txt", "b.bin"]
    assert (d / "a.txt").read_text() == "A\n"
    write_files_atomic(d, {"a.txt": "new A\n"}, fsync=True)
    assert (d / "a.txt").read_text() == "new A\n"


def test_read_bytes_capped(tmp_path):
    p = tmp_path / "f.json"
    p.write_bytes(b"12345")
    assert read_bytes_capped(p, "model file", limit=5) == b"12345"
    with pytest.raises(InputError, match="at most 4 bytes") as ei:
        read_bytes_capped(p, "model file", "controller.model", limit=4)
    assert ei.value.file == str(p) and ei.value.field == "controller.model"
    with pytest.raises(InputError, match="cannot read model file: No such file"):
        read_bytes_capped(tmp_path / "nope", "model file")


def test_train_controller_writes_its_model(tmp_path, capsys):
    """``annfw train controller`` ended in a NameError (annfw.models.items) after training."""
    code, out, err = run(["train", "controller", "--method", "imitation", "--no-eval", "--quiet",
                          "--out-dir", tmp_path], capsys)
    assert code == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["eps_controller_6-10-1.json"]
