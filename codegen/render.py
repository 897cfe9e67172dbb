"""Rendering of firmware_templates/ into C sources, and the generated-file manifest."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jinja2
import numpy as np

from annfw.firmware_templates import TEMPLATE_DIR

from annfw import __version__
from annfw.files import write_files_atomic
from annfw.codegen import fixed
from . import tanh_q30
from .emit_mlp import emit_step
from .plan import MlpPlan

MANIFEST = "annfw-manifest.json"


def environment() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=False,
        lstrip_blocks=False,
    )


def tanh_context() -> dict:
    return {
        "seg_bits": fixed.TANH_SEG_BITS,
        "segments": fixed.TANH_SEGMENTS,
        "a_max": fixed.TANH_A_MAX,
        "table": [[int(v) for v in row] for row in fixed.TANH_TABLE],
        "max_err_lsb": f"{tanh_max_error_lsb():.3f}",
    }


_TANH_ERR: list[float] = []


def tanh_max_error_lsb() -> float:
    """Exhaustive worst-case |tanh_q16_q15 - tanh| in Q15 LSB over every input that reaches the table."""
    if not _TANH_ERR:
        z = np.arange(-fixed.TANH_A_MAX - 2, fixed.TANH_A_MAX + 3, dtype=np.int64)
        err = np.abs(fixed.tanh_q16_q15(z) - np.tanh(z / 2.0**fixed.TANH_IN_FRAC) * 2.0**fixed.TANH_OUT_FRAC)
        _TANH_ERR.append(float(err.max()))
    return _TANH_ERR[0]


def mlp_context(plan: MlpPlan) -> dict:
    m = plan.model
    sigs = [plan.signals[s] for s in m.signals]
    tables, body, result = emit_step(plan)
    arch = "-".join([str(len(m.inputs))] + [str(l.n_out) for l in m.layers])
    return {
        "name": m.name, "NAME": m.name.upper(), "version": __version__, "model_sha256": m.sha256,
        "arch": arch, "sample_time_s": m.sample_time_s, "signals": sigs,
        "step_signals": plan.step_signals, "hist_signals": [s for s in sigs if s.history],
        "output": m.output, "out": plan.output,
        "has_out_hist": plan.output.history > 0, "tables": tables, "body": body, "result": result,
    }


def render_mlp(plan: MlpPlan) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)} of the ANN block and the shared fixed-point files."""
    if plan.model.version >= 2:   # annfw-mlp/2: its own templates (codegen/render_mlp2.py)
        from .render_mlp2 import render_mlp2
        return render_mlp2(plan)
    from .render_mlp2 import dot_files
    env = environment()
    ctx = mlp_context(plan)
    common = {"version": __version__, "tanh": tanh_context()}
    return {
        f"{plan.name}.h": ("header", env.get_template("mlp.h.j2").render(ctx)),
        f"{plan.name}.c": ("source", env.get_template("mlp.c.j2").render(ctx)),
        "annfw_fixed.h": ("header", env.get_template("annfw_fixed.h.j2").render(common)),
        "annfw_tanh.c": ("source", env.get_template("annfw_tanh.c.j2").render(common)),
        "annfw_kernels_m4.S": ("source", (TEMPLATE_DIR / "annfw_kernels_m4.S").read_text()),
        **tanh_q30.files(plan),   # the Q30 tanh of widened layers (--max-error), where used
        **dot_files(plan),
    }


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_sources(out_dir: Path, files: dict[str, tuple[str, str]], inputs: dict[str, dict],
                  blocks: list[dict]) -> Path:
    """Write files plus the manifest into ``out_dir``, all or nothing (annfw.files.write_files_atomic):
    each file goes to a temporary name first and all are renamed into place at the end, so a full
    disk, a read-only file system or an interrupted run leaves the directory as it was (InputError)."""
    out_dir = Path(out_dir)
    manifest = {
        "annfw_version": __version__,
        "inputs": inputs,
        "blocks": blocks,
        "files": [{"path": n, "role": role, "sha256": sha256_text(t)} for n, (role, t) in sorted(files.items())],
    }
    texts = {n: t for n, (_, t) in files.items()}
    texts[MANIFEST] = json.dumps(manifest, indent=2, sort_keys=True) + "\n"
    write_files_atomic(out_dir, texts)
    return out_dir / MANIFEST
