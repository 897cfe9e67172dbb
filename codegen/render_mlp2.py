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
