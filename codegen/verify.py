"""``annfw verify``: build the C a manifest lists, drive it with vectors, compare every bit.

A *check* knows one block: how to build its runner, which vectors to send,
and what the Python reference says.  A *target* knows how to build and run a
runner (the host compiler here; QEMU targets plug in the same way).
"""

from __future__ import annotations

import hashlib
import json
import re
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from . import build
from annfw.errors import InputError
from annfw.files import read_text_capped
from .plan import MlpPlan
from .reference.mlp import MlpReference
from .render import MANIFEST, environment
from .vectors import encode_mlp, mlp_vectors


@dataclass
class BlockResult:
    name: str
    vectors: int = 0
    mismatches: int = 0
    first_mismatch: dict | None = None
    max_abs_error_vs_float: float = 0.0
    max_lsb_error_vs_float: float = 0.0
    seconds: float = 0.0

    def as_json(self) -> dict:
        return {
            "vectors": self.vectors, "mismatches": self.mismatches, "first_mismatch": self.first_mismatch,
            "max_abs_error_vs_float": self.max_abs_error_vs_float,
            "max_lsb_error_vs_float": self.max_lsb_error_vs_float,
        }


class Target(Protocol):
    name: str

    def build_runner(self, sources: list[Path], include_dirs: list[Path], work: Path, exe_name: str) -> Path: ...

    def run(self, exe: Path, stdin: bytes) -> bytes: ...


class HostTarget:
    """Build with the host C compiler and run as a process."""

    name = "host"

    def build_runner(self, sources, include_dirs, work, exe_name):
        return build.compile_exe(sources, include_dirs, work / exe_name)

    def run(self, exe, stdin):
        return build.run_exe(exe, stdin)


_SHA256 = re.compile(r"[0-9a-f]{64}")
# block kinds only a board's firmware has
_BOARD_KINDS = {"encoder", "six_step", "hall", "pid", "control_step", "commutation_step"}


@dataclass
class Manifest:
    """A source directory's ``annfw-manifest.json``, its shape checked by :func:`read_manifest`."""

    dir: Path
    doc: dict
    files: list[dict] = field(default_factory=list)
    path: Path | None = None
    _edited: list[str] | None = field(default=None, repr=False)

    def sources(self) -> list[Path]:
        return [self.dir / f["path"] for f in self.files if f["role"] == "source"]

    def input_sha(self, kind: str) -> str | None:
        return (self.doc.get("inputs", {}).get(kind) or {}).get("sha256")

    @property
    def blocks(self) -> list[dict]:
        return self.doc.get("blocks", [])

    def is_board(self) -> bool:
        """The firmware of a board (``annfw generate --board``), not one model's ANN block."""
        return "board" in self.doc.get("inputs", {}) or any(b["kind"] in _BOARD_KINDS for b in self.blocks)

    def describe(self) -> str:
        """What the directory holds, in words, for messages."""
        inputs = self.doc.get("inputs", {})
        names = ", ".join(b["name"] for b in self.blocks) or "none"
        model = (inputs.get("model") or {}).get("path")
        if self.is_board():
            board = (inputs.get("board") or {}).get("path")
            with_model = f" with the ANN controller of {model}" if model else ""
            return f"the firmware of {f'board {board}' if board else 'a board'}{with_model} (blocks {names})"
        if self.blocks:
            src = f" generated from {model}" if model else ""
            return f"the block{'s' if len(self.blocks) > 1 else ''} {names}{src}"
        return "no blocks (its manifest lists none)"

    def edited_files(self) -> list[str]:
        """The listed files whose SHA-256 differs from the manifest's (edited since ``annfw generate``)."""
        if self._edited is None:
            edited = []
            for f in self.files:
                p = self.dir / f["path"]
                try:
                    with open(p, "rb") as fh:
                        digest = hashlib.file_digest(fh, "sha256").hexdigest()
                except OSError as exc:
                    raise InputError(str(p), None, f"cannot read a file the manifest lists: {exc.strerror}") from None
                if digest != f["sha256"]:
                    edited.append(f["path"])
            self._edited = edited
        return self._edited


def _jtype(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "true/false", type(None): "null",
            int: "an integer", float: "a number"}.get(type(v), type(v).__name__)


def read_manifest(src_dir: Path) -> Manifest:
    """Read and check DIR/annfw-manifest.json: its shape, and that every file it lists is there.

    Every error is an InputError naming the manifest (or the missing file) and the field.
    """
    src_dir = Path(src_dir)
    mpath = src_dir / MANIFEST
    if not src_dir.is_dir():
        raise InputError(str(src_dir), None, "expected a directory of generated sources")
    if not mpath.is_file():
        raise InputError(str(mpath), None, "missing manifest: expected the annfw-manifest.json that `annfw generate` writes")
    text = read_text_capped(mpath, "manifest")
    try:
        doc = json.loads(text)
    except ValueError as exc:
        raise InputError(str(mpath), None, f"expected valid JSON: {exc}") from None
    except RecursionError:
        raise InputError(str(mpath), None, "expected valid JSON: nested too deeply") from None

    def bad(fp: str | None, expected: str) -> InputError:
        return InputError(str(mpath), fp, expected)

    def string(v, fp: str, what: str = "a string") -> str:
        if not isinstance(v, str) or not v:
            raise bad(fp, f"expected {what}, got {_jtype(v)}" + (f" {v!r}" if isinstance(v, (int, float)) else ""))
        return v

    def sha(v, fp: str) -> str:
        if not isinstance(v, str) or not _SHA256.fullmatch(v):
            raise bad(fp, f"expected a SHA-256 as 64 lowercase hex digits, got {v!r}" if isinstance(v, str)
                      else f"expected a SHA-256 as 64 lowercase hex digits, got {_jtype(v)}")
        return v

    def entry(v, fp: str, keys: tuple[str, ...]) -> None:
        """An object with every one of ``keys`` (an entry of "files" or "blocks")."""
        if not isinstance(v, dict):
            raise bad(fp, f"expected an object {{{', '.join(keys)}}}, got {_jtype(v)}")
        for k in keys:
            if k not in v:
                raise bad(f"{fp}.{k}", "missing required field")

    if not isinstance(doc, dict):
        raise bad(None, f"expected a JSON object (the manifest `annfw generate` writes), got {_jtype(doc)}")
    if "annfw_version" in doc:
        string(doc["annfw_version"], "annfw_version")
    inputs = doc.get("inputs", {})
    if not isinstance(inputs, dict):
        raise bad("inputs", f"expected an object {{kind: {{path, sha256}}}}, got {_jtype(inputs)}")
    for kind, ent in inputs.items():
        if not isinstance(ent, dict):
            raise bad(f"inputs.{kind}", f"expected an object {{path, sha256}}, got {_jtype(ent)}")
        if "path" in ent:
            string(ent["path"], f"inputs.{kind}.path")
        if "sha256" in ent:
            sha(ent["sha256"], f"inputs.{kind}.sha256")

    if "files" not in doc:
        raise bad("files", "missing required field: expected a list of {path, role, sha256}")
    files = doc["files"]
    if not isinstance(files, list):
        raise bad("files", f"expected a list of {{path, role, sha256}}, got {_jtype(files)}")
    seen: set[str] = set()
    for i, f in enumerate(files):
        fp = f"files[{i}]"
        entry(f, fp, ("path", "role", "sha256"))
        path = string(f["path"], f"{fp}.path", "a relative file path")
        p = Path(path)
        if p.is_absolute() or ".." in p.parts or "\\" in path or p.as_posix() != path:
            raise bad(f"{fp}.path", f"expected a relative path inside the directory, got {path!r}")
        if path in seen:
            raise bad(f"{fp}.path", f"listed twice: {path!r}")
        seen.add(path)
        string(f["role"], f"{fp}.role")
        sha(f["sha256"], f"{fp}.sha256")
    if not files:
        raise bad("files", "expected at least one generated file, got an empty list")
    if not any(f["role"] == "source" for f in files):
        raise bad("files", 'expected at least one C source (role "source"), got none')

    blocks = doc.get("blocks", [])
    if not isinstance(blocks, list):
        raise bad("blocks", f"expected a list of {{name, kind, files}}, got {_jtype(blocks)}")
    for i, b in enumerate(blocks):
        fp = f"blocks[{i}]"
        entry(b, fp, ("name", "kind", "files"))
        string(b["name"], f"{fp}.name")
        string(b["kind"], f"{fp}.kind")
        if not isinstance(b["files"], list):
            raise bad(f"{fp}.files", f"expected a list of file names, got {_jtype(b['files'])}")
        for j, name in enumerate(b["files"]):
            if name not in seen:
                raise bad(f"{fp}.files[{j}]", f"expected one of the paths under \"files\", got {name!r}")

    for f in files:
        p = src_dir / f["path"]
        if not p.is_file():
            why = "a directory, not a file" if p.is_dir() else "missing"
            raise InputError(str(p), None, f"listed in {mpath} but {why}")
    return Manifest(src_dir, doc, files, mpath)


def expect_blocks(manifest: Manifest, checks: list, board: bool, command: str = "verify") -> None:
    """Before any build: the directory holds every block the checks need, else a message of what it holds.

    ``board`` says which command line is asking: ``--board BOARD`` (the firmware) or MODEL alone;
    ``command`` (verify, build, bench) is the one the advice names.
    """
    have = {b["name"] for b in manifest.blocks}
    missing = [c.name for c in checks if c.name not in have]
    if not missing:
        return
    holds = f"{manifest.dir} holds {manifest.describe()}"
    if board and not manifest.is_board():
        advice = (f"use `annfw {command} MODEL --source DIR` for it, or write the board's firmware there "
                  "with `annfw generate --board BOARD -o DIR`")
    elif not board and manifest.is_board():
        advice = (f"use `annfw {command} --board BOARD --source DIR` for a board's firmware "
                  "(and MODEL if it replaced the board's controller)")
    else:
        advice = ("write the sources of these inputs there with "
                  f"`annfw generate {'[MODEL] --board BOARD' if board else 'MODEL'} -o DIR`")
    want = "the board's firmware" if board else "the model's ANN block"
    raise InputError(str(manifest.path or manifest.dir / MANIFEST), "blocks",
                     f"expected {want} (block{'s' if len(missing) > 1 else ''} {', '.join(missing)}), "
                     f"but {holds}: {advice}")


class MlpCheck:
    """Bit-exact check of the ANN block against annfw.codegen.reference.mlp."""

    runner_template = "runners/mlp_runner.c.j2"

    def __init__(self, plan: MlpPlan):
        self.plan = plan
        self.name = plan.name
        self.ref = MlpReference(plan)

    def runner_context(self) -> dict:
        from .render import mlp_context
        return mlp_context(self.plan)

    def runner_source(self, work: Path) -> Path:
        from annfw import __version__
        ctx = self.runner_context()
        ctx["version"] = __version__
        text = environment().get_template(self.runner_template).render(ctx)
        p = Path(work) / f"{self.name}_runner.c"
        p.write_text(text)
        return p

    def check(self, target: Target, manifest: Manifest, work: Path, n: int, seed: int,
              progress: Callable[[str], None] | None = None) -> BlockResult:
        t0 = time.perf_counter()
        res = BlockResult(self.name)
        exe = target.build_runner([self.runner_source(work), *manifest.sources()], [manifest.dir, work], work,
                                  f"{self.name}_runner")
        sets = mlp_vectors(self.plan, n, seed)
        raw = target.run(exe, encode_mlp(self.plan, sets))
        got_all = np.frombuffer(raw, dtype="<i2").astype(np.int64)
        expected_total = sum(v.steps for v in sets)
        if got_all.size != expected_total:
            from annfw.errors import BuildError
            raise BuildError(f"runner returned {got_all.size} outputs, expected {expected_total}")
        out = self.plan.output
        pos = 0
        seq_base = 0
        for v in sets:
            ys, yf = self.ref.run(v.inputs, v.init, v.set_value, v.set_mask, want_float=True)
            n_seq, steps = v.shape
            got = got_all[pos:pos + v.steps].reshape(n_seq, steps)
            pos += v.steps
            res.vectors += v.steps
            bad = got != ys
            nbad = int(bad.sum())
            if nbad and res.first_mismatch is None:
                q, k = map(int, np.argwhere(bad)[0])
                res.first_mismatch = {
                    "sequence": seq_base + q, "kind": v.kind, "step": k,
                    "inputs": {s: int(a[q, k]) for s, a in v.inputs.items()},
                    "set_last_output": int(v.set_value[q, k]) if v.set_mask[q, k] else None,
                    "expected": int(ys[q, k]), "got": int(got[q, k]),
                }
            res.mismatches += nbad
            err = np.abs(ys * out.lsb - yf)
            res.max_abs_error_vs_float = max(res.max_abs_error_vs_float, float(err.max()))
            seq_base += n_seq
        res.max_lsb_error_vs_float = res.max_abs_error_vs_float / out.lsb
        res.seconds = time.perf_counter() - t0
        return res


def summarise(results: list[BlockResult], target: str) -> dict:
    tot = {
        "target": target,
        "vectors": sum(r.vectors for r in results),
        "mismatches": sum(r.mismatches for r in results),
        "first_mismatch": next((dict(r.first_mismatch, block=r.name) for r in results if r.first_mismatch), None),
        "max_abs_error_vs_float": max((r.max_abs_error_vs_float for r in results), default=0.0),
        "max_lsb_error_vs_float": max((r.max_lsb_error_vs_float for r in results), default=0.0),
        "blocks": {r.name: r.as_json() for r in results},
    }
    return tot


def check_edited(manifest: Manifest, strict: bool = False) -> list[str]:
    """The files edited since ``annfw generate`` (their SHA-256 is not the manifest's), with a warning
    on stderr; under ``strict`` (``--strict-manifest``) an InputError instead."""
    edited = manifest.edited_files()
    n = len(edited)
    differ = f"{n} file{'s' if n > 1 else ''} {'differ' if n > 1 else 'differs'} from the manifest's sha256"
    if edited and strict:
        raise InputError(str(manifest.path), "files", f"expected every file to match its sha256, but {differ} "
                         f"(edited since `annfw generate`): {', '.join(edited)}")
    if edited:
        print(f"annfw: warning: {manifest.dir}: {differ} (edited since `annfw generate`): {', '.join(edited)}; "
              f"verifying {'them' if n > 1 else 'it'} as {'they are' if n > 1 else 'it is'} "
              f"(--strict-manifest refuses)", file=sys.stderr)
    return edited


def run_checks(checks: list, src_dir: Path, n: int, seed: int, target: Target | None = None,
               expected_sha: dict[str, str] | None = None, *, expect_board: bool | None = None,
               strict_manifest: bool = False) -> dict:
    """Verify every check against the sources in ``src_dir``; returns the summary dict.

    ``expect_board`` (True: ``--board``, False: MODEL alone; None: no check) first checks that the
    directory holds every check's block (:func:`expect_blocks`).  Files edited since ``annfw
    generate`` are listed under ``"edited_files"`` (a warning; an InputError under ``strict_manifest``).
    """
    target = target or HostTarget()
    manifest = read_manifest(src_dir)
    if expect_board is not None:
        expect_blocks(manifest, checks, expect_board)
    edited = check_edited(manifest, strict_manifest)
    for kind, sha in (expected_sha or {}).items():
        have = manifest.input_sha(kind)
        if have and have != sha:
            print(f"annfw: warning: {src_dir} was generated from a {kind} file with SHA-256 {have[:12]}..., "
                  f"not the given one ({sha[:12]}...); checking it against the given one", file=sys.stderr)
    results = []
    with tempfile.TemporaryDirectory(prefix="annfw-verify-") as tmp:
        for i, c in enumerate(checks):
            results.append(c.check(target, manifest, Path(tmp), n, seed + i))
    summary = summarise(results, target.name)
    summary["edited_files"] = edited
    return summary
