"""Bit-exact checks of the motor-control blocks (issue 3): encoder, six_step, hall.

Each module holds the block's parameter dataclass (derived from board values),
``render(params) -> {file name: (role, text)}`` like :func:`annfw.codegen.render.render_mlp`,
the vector generator and the runner encoding, and a check class with ``.name``
and ``.check(target, manifest, work, n, seed) -> BlockResult`` like
:class:`annfw.codegen.verify.MlpCheck`, for :func:`annfw.codegen.verify.run_checks`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from annfw import __version__
from annfw.errors import BuildError
from ..render import environment, tanh_context


def fixed_header() -> dict[str, tuple[str, str]]:
    """annfw_fixed.h, rendered exactly as render_mlp renders it."""
    common = {"version": __version__, "tanh": tanh_context()}
    return {"annfw_fixed.h": ("header", environment().get_template("annfw_fixed.h.j2").render(common))}


def render_template(name: str, ctx: dict) -> str:
    return environment().get_template(name).render(dict(ctx, version=__version__))


def render_block(block: str, ctx: dict) -> dict[str, tuple[str, str]]:
    """{BLOCK.h: header, BLOCK.c: source} rendered from firmware_templates/BLOCK.{h,c}.j2."""
    return {f"{block}.h": ("header", render_template(f"{block}.h.j2", ctx)),
            f"{block}.c": ("source", render_template(f"{block}.c.j2", ctx))}


def build_and_run(target, manifest, work: Path, runner_template: str, ctx: dict, exe_name: str,
                  stdin: bytes) -> bytes:
    """Render the block's runner into ``work``, build it with every source of the manifest, run it."""
    src = Path(work) / f"{exe_name}.c"
    src.write_text(render_template(runner_template, ctx))
    exe = target.build_runner([src, *manifest.sources()], [manifest.dir, Path(work)], Path(work), exe_name)
    return target.run(exe, stdin)


def first_mismatch(got: dict[str, np.ndarray], want: dict[str, np.ndarray]) -> tuple[int, tuple[int, int] | None]:
    """(number of steps where any field differs, (sequence, step) of the first one)."""
    bad = None
    for k, w in want.items():
        b = got[k] != w
        bad = b if bad is None else (bad | b)
    n = int(bad.sum())
    if not n:
        return 0, None
    q, k = map(int, np.argwhere(bad)[0])
    return n, (q, k)


def check_size(raw: bytes, expected: int, what: str) -> None:
    if len(raw) != expected:
        raise BuildError(f"{what} runner returned {len(raw)} bytes, expected {expected}")


def compare_sets(ref_run, sets, got_all: np.ndarray, fields, res, inputs: dict[str, str]) -> None:
    """Compare every field of every step of ``sets`` (runner records ``got_all``, in order) with
    ``ref_run(vector_set)``; count into ``res`` (a BlockResult) and keep its first mismatch.
    ``inputs`` maps the names reported for a mismatch to the vector sets' attributes.
    ``ref_run`` may keep what it needs from its result (e.g. float twins)."""
    pos, seq_base = 0, 0
    for v in sets:
        n_seq, steps = v.shape
        want = ref_run(v)
        g = got_all[pos:pos + v.steps].reshape(n_seq, steps)
        pos += v.steps
        got = {f: g[f].astype(np.int64) for f in fields}
        nbad, where = first_mismatch(got, {f: want[f] for f in fields})
        res.vectors += v.steps
        res.mismatches += nbad
        if where and res.first_mismatch is None:
            q, k = where
            res.first_mismatch = {
                "sequence": seq_base + q, "kind": v.kind, "step": k,
                "inputs": {nm: int(getattr(v, a)[q, k]) for nm, a in inputs.items()},
                "expected": {f: int(want[f][q, k]) for f in fields},
                "got": {f: int(got[f][q, k]) for f in fields},
            }
        seq_base += n_seq
