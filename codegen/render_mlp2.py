"""Rendering of annfw-mlp/2 models (firmware_templates/mlp2.*.j2) and of the shared
activation header ``annfw_act.h``.

An annfw-mlp/1 model never comes here: it renders through :func:`annfw.codegen.render.render_mlp`
exactly as before.  Shared files have fixed names and contents that do not depend on the model,
so several models generated into one directory (``annfw generate A B ... -o DIR``) share one copy
of each and link into one firmware.
"""

from __future__ import annotations

import numpy as np

from annfw import __version__
from annfw.codegen import fixed

from .plan import MlpPlan

_ERR: dict[str, float] = {}


def activation_domain() -> np.ndarray:
    """Every Q16 (tanh) or Q15 (sigmoid) input that reaches the table, plus saturation samples."""
    lim = fixed.TANH_A_MAX
    return np.concatenate([np.arange(-lim - 2, lim + 3),
                           [-(2**29), -(2**24), -lim * 3, lim * 3, 2**24, 2**29]]).astype(np.int64)


def sigmoid_max_error_lsb() -> float:
    """Exhaustive worst-case |sigmoid_q15_q15 - sigmoid| in Q15 LSB over its whole input domain."""
    if "sigmoid" not in _ERR:
        z = activation_domain()
        ref = 0.5 * (1.0 + np.tanh(z / 2.0 ** (fixed.SIGMOID_IN_FRAC + 1))) * 2.0**fixed.SIGMOID_OUT_FRAC
        _ERR["sigmoid"] = float(np.abs(fixed.sigmoid_q15_q15(z) - ref).max())
    return _ERR["sigmoid"]


def leaky_max_error_lsb(alpha_q: int, alpha: float | None = None) -> float:
    """Exhaustive worst-case |leaky_q15 - leaky_relu| in LSB of the format over every int16 input,
    against the slope ``alpha`` (default: alpha_q / 2**15, the rounding alone)."""
    a = alpha_q / 2.0**fixed.LEAKY_FRAC if alpha is None else alpha
    x = np.arange(-32768, 32768, dtype=np.int64)
    return float(np.abs(fixed.leaky_q15(x, alpha_q) - np.where(x >= 0, x, a * x)).max())


def act_context() -> dict:
    return {"sigmoid_err_lsb": f"{sigmoid_max_error_lsb():.3f}"}


def act_header() -> dict[str, tuple[str, str]]:
    """annfw_act.h (the same text for every model)."""
    from .render import environment
    text = environment().get_template("annfw_act.h.j2").render({"version": __version__, "act": act_context()})
    return {"annfw_act.h": ("header", text)}


def uses_tanh_table(plan: MlpPlan) -> bool:
    return any(lp.activation in ("tanh", "sigmoid") and not lp.is_output for lp in plan.layers)


_V6M_TANH: dict = {}


def v6m_tanh_context() -> dict:
    """The tanh facts annfw_dot_v6m.S relies on, checked over every count of the table (exhaustive):
    the value of the saturated count, every Horner product within int32 (MULS + ASRS is SMLAWB's
    floor) and the cubic within [0, 32767] before its USAT (so the kernel leaves the USAT out)."""
    if not _V6M_TANH:
        from annfw.errors import BuildError
        a2 = np.arange(fixed.TANH_A_MAX + 1, dtype=np.int64)
        T = fixed.TANH_TABLE
        i, t15 = a2 >> (fixed.TANH_SEG_BITS + 1), a2 & ((1 << (fixed.TANH_SEG_BITS + 1)) - 1)
        v1 = fixed.smlawb(T[i, 3], t15, T[i, 2])
        v2 = fixed.smlawb(v1, t15, T[i, 1])
        y = fixed.smlawb(v2, t15, T[i, 0])
        prods = np.concatenate([T[i, 3] * t15, v1 * t15, v2 * t15])
        if np.abs(prods).max() >= 2**31 or y.min() < 0 or y.max() > 32767:
            raise BuildError("annfw_dot_v6m.S: the tanh table leaves int32 in a product or [0, 32767] before "
                             "its USAT; the ARMv6-M kernel needs both")
        _V6M_TANH.update(sat=int(fixed.tanh_q16_q15(np.array([fixed.TANH_A_MAX + 1]))[0]),
                         y_min=int(y.min()), y_max=int(y.max()))
    return _V6M_TANH


def dot_files(plan: MlpPlan) -> dict[str, tuple[str, str]]:
    """The looped kernels (annfw_dot.h, annfw_dot.c, annfw_dot_m4.S and annfw_dot_v6m.S with the tanh
    table as int32 words) where a layer uses them."""
    from annfw.firmware_templates import TEMPLATE_DIR

    from .emit_mlp import uses_looped
    if not uses_looped(plan):
        return {}
    from .render import environment, tanh_context
    env = environment()
    m4 = env.get_template("annfw_dot_m4.S.j2").render({"version": __version__, "tanh": tanh_context()})
    v6m = env.get_template("annfw_dot_v6m.S.j2").render(
        {"version": __version__, "tanh": {**tanh_context(), **v6m_tanh_context()}})
    return {"annfw_dot.h": ("header", (TEMPLATE_DIR / "annfw_dot.h").read_text()),
            "annfw_dot.c": ("source", (TEMPLATE_DIR / "annfw_dot.c").read_text()),
            "annfw_dot_m4.S": ("source", m4),
            "annfw_dot_v6m.S": ("source", v6m)}


def _macro_check(plan: MlpPlan) -> None:
    """The header's macros must be distinct (signal names differing only in case, or a signal called N)."""
    from annfw.errors import InputError
    NAME = plan.name.upper()
    seen: dict[str, str] = {f"{NAME}_N_IN": "N_IN", f"{NAME}_N_OUT": "N_OUT", f"{NAME}_H": "the include guard"}
    for s in plan.model.signals:
        for suf in ("FRAC", "MIN_Q", "MAX_Q"):
            mac = f"{NAME}_{s.upper()}_{suf}"
            if mac in seen:
                raise InputError(plan.model.path, f"signals.{s}",
                                 f"expected signal names whose header macros differ: {mac} is also that of {seen[mac]}")
            seen[mac] = f"signals.{s}"


def mlp2_context(plan: MlpPlan) -> dict:
    import re

    from .emit_mlp import emit_step_outputs
    m = plan.model
    _macro_check(plan)
    in_exprs = {f"d_{f.name}": f"(int16_t)(annfw_clamp32(in[{k}], {f.lo}, {f.hi}) - ({f.centre}))"
                for k, f in enumerate(plan.in_signals)}
    tables, body, results = emit_step_outputs(plan, in_exprs)
    sigs = [plan.signals[s] for s in m.signals]
    in_idx = {s: k for k, s in enumerate(m.input_signals)}
    out_idx = {s: k for k, s in enumerate(m.output_signals)}
    res_of = dict(zip(m.output_signals, results))
    hist = []
    for f in sigs:
        if not f.history:
            continue
        src = f"in[{in_idx[f.name]}]" if f.name in in_idx else f"out[{out_idx[f.name]}]"
        new = res_of[f.name] if f.name in out_idx else f"d_{f.name}"
        hist.append({"name": f.name, "history": f.history, "lo": f.lo, "hi": f.hi, "centre": f.centre,
                     "init": f.init, "src": src, "new": new})
    text = "\n".join(body) + "\n" + "\n".join(h["new"] for h in hist) + "\n" + "\n".join(results)
    unused = [s for s in m.input_signals if not re.search(rf"\bd_{s}\b", text)]
    arch = "-".join([str(len(m.inputs))] + [str(l.n_out) for l in m.layers])
    return {
        "name": m.name, "NAME": m.name.upper(), "version": __version__, "model_sha256": m.sha256,
        "arch": arch, "sample_time_s": m.sample_time_s, "signals": sigs,
        "in_signals": plan.in_signals, "outputs": plan.outputs,
        "declared": {s: m.signals[s].declared for s in m.signals},
        "static": m.is_static, "hist_signals": hist,
        "fed_back": [plan.signals[s] for s in m.output_signals if plan.signals[s].history],
        "out_index": out_idx, "reset_uses_in": any(h["src"].startswith("in[") for h in hist),
        "reset_uses_out": any(h["src"].startswith("out[") for h in hist),
        "tables": tables, "body": body, "results": results, "unused": unused,
    }


def render_mlp2(plan: MlpPlan) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)} of an annfw-mlp/2 model and the shared files it needs."""
    from .render import environment, tanh_context
    env = environment()
    ctx = mlp2_context(plan)
    common = {"version": __version__, "tanh": tanh_context()}
    files = {
        f"{plan.name}.h": ("header", env.get_template("mlp2.h.j2").render(ctx)),
        f"{plan.name}.c": ("source", env.get_template("mlp2.c.j2").render(ctx)),
        "annfw_fixed.h": ("header", env.get_template("annfw_fixed.h.j2").render(common)),
        **act_header(),
    }
    files.update(dot_files(plan))
    from . import tanh_q30
    files.update(tanh_q30.files(plan))   # the Q30 tanh of widened layers (--max-error), where used
    if uses_tanh_table(plan):
        from annfw.firmware_templates import TEMPLATE_DIR
        files["annfw_tanh.c"] = ("source", env.get_template("annfw_tanh.c.j2").render(common))
        files["annfw_kernels_m4.S"] = ("source", (TEMPLATE_DIR / "annfw_kernels_m4.S").read_text())
    return files
