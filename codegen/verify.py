"""``annfw verify``: build the C a manifest lists, drive it with vectors, compare every bit.

A *check* knows one block: how to build its runner, which vectors to send,
and what the Python reference says.  A *target* knows how to build and run a
runner (the host compiler here; QEMU targets plug in the same way).
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol

import numpy as np

from . import build
from annfw.errors import InputError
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


@dataclass
class Manifest:
    dir: Path
    doc: dict
    files: list[dict] = field(default_factory=list)

    def sources(self) -> list[Path]:
        return [self.dir / f["path"] for f in self.files if f["role"] == "source"]

    def input_sha(self, kind: str) -> str | None:
        return (self.doc.get("inputs", {}).get(kind) or {}).get("sha256")


def read_manifest(src_dir: Path) -> Manifest:
    src_dir = Path(src_dir)
    mpath = src_dir / MANIFEST
    if not src_dir.is_dir():
        raise InputError(str(src_dir), None, "expected a directory of generated sources")
    if not mpath.is_file():
        raise InputError(str(mpath), None, "missing manifest: expected the annfw-manifest.json that `annfw generate` writes")
    try:
        doc = json.loads(mpath.read_text(encoding="utf-8"))
        files = doc["files"]
        assert isinstance(files, list) and all(isinstance(f, dict) and "path" in f and "role" in f for f in files)
    except (ValueError, KeyError, AssertionError):
        raise InputError(str(mpath), "files", "expected a JSON object with a list of {path, role, sha256}") from None
    for f in files:
        p = Path(f["path"])
        if p.is_absolute() or ".." in p.parts:
            raise InputError(str(mpath), "files", f"expected a relative path inside the directory, got {f['path']!r}")
        if not (src_dir / p).is_file():
            raise InputError(str(src_dir / p), None, "listed in the manifest but missing")
    return Manifest(src_dir, doc, files)


class MlpCheck:
    """Bit-exact check of the ANN block against annfw.codegen.reference.mlp."""

    def __init__(self, plan: MlpPlan):
        self.plan = plan
        self.name = plan.name
        self.ref = MlpReference(plan)

    def runner_source(self, work: Path) -> Path:
        from .render import mlp_context
        from annfw import __version__
        ctx = mlp_context(self.plan)
        ctx["version"] = __version__
        text = environment().get_template("runners/mlp_runner.c.j2").render(ctx)
        p = work / f"{self.name}_runner.c"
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


def run_checks(checks: list, src_dir: Path, n: int, seed: int, target: Target | None = None,
               expected_sha: dict[str, str] | None = None) -> dict:
    """Verify every check against the sources in ``src_dir``; returns the summary dict."""
    target = target or HostTarget()
    manifest = read_manifest(src_dir)
    for kind, sha in (expected_sha or {}).items():
        have = manifest.input_sha(kind)
        if have and have != sha:
            print(f"annfw: warning: {src_dir} was generated from a {kind} file with SHA-256 {have[:12]}..., "
                  f"not the given one ({sha[:12]}...); checking it against the given one", file=sys.stderr)
    results = []
    with tempfile.TemporaryDirectory(prefix="annfw-verify-") as tmp:
        for i, c in enumerate(checks):
            results.append(c.check(target, manifest, Path(tmp), n, seed + i))
    return summarise(results, target.name)
