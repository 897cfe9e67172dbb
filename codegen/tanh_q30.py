"""The Q30 tanh of widened layers (``annfw generate --max-error``): its exhaustive error and its
shared files ``annfw_tanh_q30.h`` / ``annfw_tanh_q30.c``.

The files are named by the table's resolution and use names of their own (``annfw_tanh_q30_table``,
``annfw_tanh_q20_q30``), so a model that widens a layer links beside models that use the Q15 table
(``annfw_tanh.c``); their text does not depend on the model, so several models share one copy.
"""

from __future__ import annotations

import numpy as np

from annfw import __version__

from . import fixed
from .plan import MlpPlan

HEADER = "annfw_tanh_q30.h"
SOURCE = "annfw_tanh_q30.c"

_ERR: dict[str, float] = {}


def max_error_lsb(kind: str = "tanh") -> float:
    """Worst-case |C - float64| in LSB of Q30 over every input count of [0, TANHW_A_MAX] (beyond it the
    value is that of TANHW_A_MAX, whose error only shrinks towards 1 ... checked to 2**30 below), by odd
    symmetry every negative input too; sigmoid over the same counts as its Q19 argument."""
    if kind not in _ERR:
        y = fixed.tanhw_values().astype(np.int64)
        z = np.arange(y.size, dtype=np.float64) / 2.0**fixed.TANHW_IN_FRAC
        tq = np.tanh(z) * 2.0**fixed.TANHW_OUT_FRAC
        sat = float(fixed.TANHW_ONE - y[-1])    # the saturated tail: tanh grows to 1 from tanh(A_MAX)
        _ERR["tanh"] = max(float(np.abs(y - tq).max()), abs(sat))
        # sigmoid(x) - 1/2 = tanh(x/2)/2, its value (y + 2**30 + 1) >> 1: sign-symmetric up to the rounding
        s = fixed.sigmoid_from_tanhw(y).astype(np.float64)
        sm = fixed.sigmoid_from_tanhw(-y).astype(np.float64)
        ref = 0.5 * (1.0 + np.tanh(z)) * 2.0**fixed.TANHW_OUT_FRAC
        refm = 0.5 * (1.0 - np.tanh(z)) * 2.0**fixed.TANHW_OUT_FRAC
        _ERR["sigmoid"] = max(float(np.abs(s - ref).max()), float(np.abs(sm - refm).max()), sat / 2 + 0.5)
    return _ERR[kind]


def uses_tanh_q30(plan: MlpPlan) -> bool:
    return any(lp.widened and not lp.is_output for lp in plan.layers)


def context() -> dict:
    d = fixed.TANHW_DEGREE
    return {"seg_bits": fixed.TANHW_SEG_BITS, "segments": fixed.TANHW_SEGMENTS, "a_max": fixed.TANHW_A_MAX,
            "one": fixed.TANHW_ONE, "degree": d, "horner": list(range(d - 1, -1, -1)),
            "table": [[int(v) for v in row] for row in fixed.tanhw_table()],
            "max_err_lsb": f"{max_error_lsb('tanh'):.2f}", "sig_err_lsb": f"{max_error_lsb('sigmoid'):.2f}"}


def files(plan: MlpPlan) -> dict[str, tuple[str, str]]:
    """{file name: (role, text)} of the Q30 tanh, where the plan widens a hidden layer (else none)."""
    if not uses_tanh_q30(plan):
        return {}
    from .render import environment
    env = environment()
    ctx = {"version": __version__, "t": context()}
    return {HEADER: ("header", env.get_template(HEADER + ".j2").render(ctx)),
            SOURCE: ("source", env.get_template(SOURCE + ".j2").render(ctx))}


def table_bytes() -> int:
    """Flash bytes of annfw_tanh_q30_table."""
    return 4 * fixed.TANHW_SEGMENTS * (fixed.TANHW_DEGREE + 1)
