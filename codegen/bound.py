"""A proven bound per output on |C - float64| for one step, by interval arithmetic over the plan.

The C and the float64 network see the same saturated inputs and delay-line contents (as ``annfw
verify`` measures), so the first layer's inputs carry no error.  Per neuron, in the LSB of the
neuron's own format (the pre-activation's, then the activation's output):

* the accumulator: ``sum_j |W_j 2^-E - w_j| max|x_j| + |B 2^-E - b|`` (the weights' and bias'
  quantisation over the proven input interval) plus ``sum_j |w_j| e_j`` (the inputs' errors e_j,
  in their own LSB, through the exact weights w_j = w_eff in the input's LSB scale);
* the rounding right shift: 0.5 LSB (round half up), a left shift none;
* the activation: tanh and sigmoid add their exhaustively measured table error (1.5 and 1.25 LSB of
  Q15) and scale the incoming error by their largest slope over the proven interval widened by it;
  relu and linear pass it (1-Lipschitz, and their clamp never binds where the float is inside the
  format); clip adds the rounding of its bounds; leaky_relu adds 0.5 LSB of rounding plus its
  alpha's quantisation times the largest negative input;
* the output: the clamp to its range adds the rounding of the range ends to the LSB (< 1 LSB;
  the float reference is clipped to the declared range, the C to its integer bounds).

Clamps are 1-Lipschitz, so saturated values never add error beyond these terms.
"""

from __future__ import annotations

import math

import numpy as np

from . import fixed
from .plan import LayerPlan, MlpPlan, Neuron

SLACK_REL = 1e-9      # float64 rounding of the reference itself
SLACK_ABS = 1e-6      # LSB


def _table_errors() -> tuple[float, float]:
    from .render import tanh_max_error_lsb
    from .render_mlp2 import sigmoid_max_error_lsb
    return tanh_max_error_lsb(), sigmoid_max_error_lsb()


def _max_slope(kind: str, lo: float, hi: float) -> float:
    """The largest derivative of tanh or sigmoid over [lo, hi] (real units of the argument)."""
    m = 0.0 if lo <= 0.0 <= hi else min(abs(lo), abs(hi))
    if kind == "tanh":
        return 1.0 - math.tanh(m) ** 2
    s = 0.5 * (1.0 + math.tanh(0.5 * m))
    return s * (1.0 - s)


def _neuron_pre_error(n: Neuron, x_lo: list[int], x_hi: list[int], e_in: list[float], local: bool = True) -> float:
    """Error bound of the shifted (pre-activation) value, in its LSB (``local``: with the neuron's own
    quantisation and rounding; without, only the inputs' errors through the exact weights)."""
    E = n.exp
    w = np.array(n.w_eff) if n.w_eff else np.zeros(len(n.weights))
    W = np.array(n.weights, dtype=np.float64)
    xm = np.maximum(np.abs(np.array(x_lo, dtype=np.float64)), np.abs(np.array(x_hi, dtype=np.float64)))
    acc = float(np.sum(np.abs(W * 2.0**-E - w) * xm)) + abs(n.bias * 2.0**-E - n.b_eff) if local else 0.0
    acc += float(np.sum(np.abs(w) * np.array(e_in)))
    tgt = E - n.shift
    return acc * 2.0**tgt + (0.5 if n.shift > 0 and local else 0.0)


def layer_errors(plan: MlpPlan, sources=None) -> list[list[float]]:
    """Per layer, per neuron: the bound on its output's error against float64, in its output's LSB.
    ``sources``: the layers whose own error terms (quantisation, rounding, tables) count; default all
    (:func:`layer_shares` runs one layer at a time)."""
    tanh_err, sig_err = _table_errors()
    x_lo = [plan.signals[i.signal].lo - plan.signals[i.signal].centre for i in plan.model.inputs]
    x_hi = [plan.signals[i.signal].hi - plan.signals[i.signal].centre for i in plan.model.inputs]
    e_in = [0.0] * len(x_lo)
    out: list[list[float]] = []
    for li, lp in enumerate(plan.layers):
        local = sources is None or li in sources
        errs = []
        for n in lp.neurons:
            pre = _neuron_pre_error(n, x_lo, x_hi, e_in, local)
            errs.append(_activation_error(lp, n, pre, tanh_err, sig_err, plan, local))
        out.append(errs)
        x_lo = [n.post_lo for n in lp.neurons]
        x_hi = [n.post_hi for n in lp.neurons]
        e_in = errs
    return out


def _activation_error(lp: LayerPlan, n: Neuron, pre: float, tanh_err: float, sig_err: float, plan: MlpPlan,
                      local: bool = True) -> float:
    act = lp.activation if not lp.is_output else "output"
    tgt = n.exp - n.shift
    if act in ("tanh", "sigmoid"):
        d = pre * 2.0**-tgt                          # in real units of the argument
        lo, hi = n.pre_lo * 2.0**-tgt - d, n.pre_hi * 2.0**-tgt + d
        slope = _max_slope(act, lo, hi)
        if lp.widened:   # the Q30 table (codegen/tanh_q30.py)
            from .tanh_q30 import max_error_lsb
            return (max_error_lsb(act) if local else 0.0) + slope * d * 2.0**fixed.TANHW_OUT_FRAC
        table = tanh_err if act == "tanh" else sig_err
        return (table if local else 0.0) + slope * d * 2.0**fixed.TANH_OUT_FRAC
    if not local:
        return pre
    if act == "clip":
        lo_r, hi_r = plan.model.layers[plan.layers.index(lp)].clip
        q = lp.clip_q
        return pre + max(abs(n.out_lo * 2.0**-q - lo_r), abs(n.out_hi * 2.0**-q - hi_r)) * 2.0**q
    if act == "leaky_relu":
        alpha = plan.model.layers[plan.layers.index(lp)].alpha
        neg = max(0, -n.pre_lo)
        return pre + 0.5 + abs(alpha - lp.alpha_q / 2.0**fixed.LEAKY_FRAC) * neg
    if act == "output":
        return pre  # the range term is per output (error_bounds)
    return pre      # linear, relu


def _range_rounding(plan: MlpPlan) -> list[float]:
    """Per output: the rounding of its range ends to the LSB (the float is clipped to the declared range)."""
    out = []
    for f in plan.outputs:
        sg = plan.model.signals[f.name]
        out.append(max(f.lo - sg.min * 2.0**f.frac, sg.max * 2.0**f.frac - f.hi, 0.0))
    return out


def error_bounds(plan: MlpPlan) -> list[float]:
    """The bound per output (in the model's order) on |C - float64| in LSB of that output, for one step."""
    errs = layer_errors(plan)[-1]
    return [(e + r) * (1 + SLACK_REL) + SLACK_ABS for e, r in zip(errs, _range_rounding(plan))]


def layer_shares(plan: MlpPlan) -> list[list[float]]:
    """Per layer, per output (LSB of that output): the part of the bound that the layer's own error
    terms make, carried to the output with every other layer exact (its weights' and bias'
    quantisation, its rounding shifts, its activation table; the output layer also the rounding of
    the range ends).  The shares add up to at most the bound: the rest, :func:`interaction`, is
    the activations' slope taken over intervals widened by every layer's error at once."""
    n = len(plan.layers)
    rr = _range_rounding(plan)
    shares = []
    for li in range(n):
        last = layer_errors(plan, {li})[-1]
        shares.append([e + (r if li == n - 1 else 0.0) for e, r in zip(last, rr)])
    return shares


def interaction(plan: MlpPlan, shares: list[list[float]] | None = None) -> list[float]:
    """Per output: the bound minus the sum of the layers' shares (>= 0, up to float rounding)."""
    shares = layer_shares(plan) if shares is None else shares
    return [b - sum(s[k] for s in shares) for k, b in enumerate(error_bounds(plan))]
