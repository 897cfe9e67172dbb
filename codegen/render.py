"""Rendering of firmware_templates/ into C sources, and the generated-file manifest."""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path

import jinja2
import numpy as np

from firmware_templates import TEMPLATE_DIR

from . import __version__, fixed
from .plan import MlpPlan, Neuron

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
    S = fixed.TANH_SEG_BITS
    _, kB, kC, kD = fixed.TANH_COEF_BITS
    return {
        "seg_bits": S,
        "segments": fixed.TANH_SEGMENTS,
        "a_max": fixed.TANH_A_MAX,
        "coef_bits": list(fixed.TANH_COEF_BITS),
        "s1": S + kD - kC,
        "s2": S + kC - kB,
        "s3": S + kB,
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


def _acc_expr(n: Neuron, inputs: list[str]) -> str:
    t = "int64_t" if n.acc64 else "int32_t"
    terms = []
    if n.bias:
        terms.append(f"INT64_C({n.bias})" if n.acc64 else f"(int32_t){n.bias}")
    for w, x in zip(n.weights, inputs):
        if w:  # int16 x int16 always fits int32: widen the product, not the operands
            terms.append(f"(int64_t)((int32_t){w} * {x})" if n.acc64 else f"(int32_t){w} * {x}")
    return "(" + " + ".join(terms) + ")" if terms else f"({t})0"


def neuron_expr(n: Neuron, inputs: list[str], tanh: bool, force_clamp: bool) -> str:
    """C expression of one neuron, exactly as codegen.reference.mlp computes it."""
    acc = _acc_expr(n, inputs)
    bits = "64" if n.acc64 else "32"
    if n.shift < 0:
        pre = f"annfw_lshift_sat{bits}({acc}, {-n.shift}, {n.out_lo}, {n.out_hi})"
    else:
        shifted = acc if n.shift == 0 else f"annfw_rshift_rnd{bits}({acc}, {n.shift})"
        raw = fixed.shift(np.array([n.acc_lo, n.acc_hi]), n.shift)
        if force_clamp or n.acc64 or raw[0] < n.out_lo or raw[1] > n.out_hi:
            if n.acc64:
                pre = f"(int32_t)annfw_clamp64({shifted}, {n.out_lo}, {n.out_hi})"
            else:
                pre = f"annfw_clamp32({shifted}, {n.out_lo}, {n.out_hi})"
        else:
            pre = shifted
    return f"annfw_tanh_q16_q15({pre})" if tanh else f"(int16_t){pre}"


def mlp_context(plan: MlpPlan) -> dict:
    m = plan.model
    sigs = [plan.signals[s] for s in m.signals]
    layers = []
    inputs = [f"d_{i.signal}" if i.lag == 0 else f"s->{i.signal}_hist[{i.lag - 1}]" for i in m.inputs]
    for li, lp in enumerate(plan.layers):
        tanh = lp.activation == "tanh" and not lp.is_output
        neurons = [{"expr": neuron_expr(n, inputs, tanh, lp.is_output)} for n in lp.neurons]
        layers.append({"n": len(lp.neurons), "activation": lp.activation, "tanh": tanh, "neurons": neurons})
        inputs = [f"v{li}_{j}" for j in range(len(lp.neurons))]
    arch = "-".join([str(len(m.inputs))] + [str(l.n_out) for l in m.layers])
    return {
        "name": m.name, "NAME": m.name.upper(), "version": __version__, "model_sha256": m.sha256,
        "arch": arch, "sample_time_s": m.sample_time_s, "signals": sigs,
        "step_signals": plan.step_signals, "hist_signals": [s for s in sigs if s.history],
        "output": m.output, "out": plan.output,
        "has_out_hist": plan.output.history > 0, "layers": layers,
    }


def render_mlp(plan: MlpPlan) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)} of the ANN block and the shared fixed-point files."""
    env = environment()
    ctx = mlp_context(plan)
    common = {"version": __version__, "tanh": tanh_context()}
    return {
        f"{plan.name}.h": ("header", env.get_template("mlp.h.j2").render(ctx)),
        f"{plan.name}.c": ("source", env.get_template("mlp.c.j2").render(ctx)),
        "annfw_fixed.h": ("header", env.get_template("annfw_fixed.h.j2").render(common)),
        "annfw_tanh.c": ("source", env.get_template("annfw_tanh.c.j2").render(common)),
    }


def sha256_text(text: str) -> str:
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def write_sources(out_dir: Path, files: dict[str, tuple[str, str]], inputs: dict[str, dict],
                  blocks: list[dict]) -> Path:
    """Write files plus the manifest.  Each file goes to a temporary name first and is
    renamed into place, so an interrupted run never leaves a half-written file."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    manifest = {
        "annfw_version": __version__,
        "inputs": inputs,
        "blocks": blocks,
        "files": [{"path": n, "role": role, "sha256": sha256_text(t)} for n, (role, t) in sorted(files.items())],
    }
    all_files = dict(files)
    all_files[MANIFEST] = ("manifest", json.dumps(manifest, indent=2, sort_keys=True) + "\n")
    tmp = []
    try:
        for fname, (_, text) in all_files.items():
            fd, tpath = tempfile.mkstemp(prefix=f".{fname}.", dir=out_dir)
            with os.fdopen(fd, "w", encoding="utf-8", newline="\n") as fh:
                fh.write(text)
            tmp.append((tpath, out_dir / fname))
        for tpath, final in tmp:
            os.replace(tpath, final)
    finally:
        for tpath, _ in tmp:
            if os.path.exists(tpath):
                os.unlink(tpath)
    return out_dir / MANIFEST
