"""The fixed-point plan of an MLP model: Q formats, integer weights, shifts and ranges.

The plan is computed once from a :class:`annfw.models.model_file.Model` by interval
arithmetic over the integer computation itself, and is the single source that
both the Python reference (codegen/reference/mlp.py) and the C templates
(firmware_templates/mlp.*.j2) read.  Rules (docs/fixed-point.md):

* Signals cross the API as int16 in physical units, ``value = q * 2**-frac``
  with the largest ``frac`` such that both range ends fit in [-32767, 32767].
* Inputs are saturated to the quantised declared range and centred
  (``d = q - centre_q``, which always fits int16); eq. (20) is folded into the
  first layer's weights and biases.
* Each neuron has its own weight exponent ``E``: the largest for which every
  integer weight fits int16.  The accumulator is int32 unless the worst-case
  sum of |W|*|x| + |B| + rounding can exceed it, then int64.
* tanh inputs are int32 Q16 (clamped to +/-2**29), tanh outputs int16 Q15; linear hidden outputs are
  int16 with the largest Q format that holds the neuron's proven range; the
  last layer lands directly in the output signal's physical format (a model
  whose last layer is tanh gets an identity linear layer appended, which folds
  the de-normalisation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from annfw.models.model_file import Layer, Model

from . import fixed
from annfw.errors import InputError

FRAC_MIN, FRAC_MAX = -16, 40
Q_MAX = 30  # largest Q format for a linear hidden neuron
INT32_DROP_MAX = 3  # weight bits given up, at most, to keep an accumulator in int32


@dataclass(frozen=True)
class SignalFormat:
    name: str
    frac: int        # value = q * 2**-frac
    lo: int          # quantised saturation bounds
    hi: int
    centre: int      # centring offset subtracted before the network
    init: int        # physical 0 clamped into [lo, hi]
    unit: str
    history: int     # delay-line length

    @property
    def lsb(self) -> float:
        return 2.0 ** -self.frac


@dataclass
class Neuron:
    weights: list[int]       # int16 each
    bias: int                # in the accumulator's scale
    exp: int                 # accumulator real value = acc * 2**-exp
    shift: int               # acc -> next format: rshift_round by shift (>0) or left shift (<0)
    out_lo: int              # clamp after the shift
    out_hi: int
    acc64: bool
    acc_lo: int              # proven accumulator bounds
    acc_hi: int
    pre_lo: int = 0          # proven bounds of the shifted, clamped value
    pre_hi: int = 0
    post_lo: int = 0         # proven bounds after the activation
    post_hi: int = 0


@dataclass
class LayerPlan:
    activation: str          # "tanh" or "linear"
    neurons: list[Neuron]
    in_frac: list[float]     # real value of one input LSB, per input (for docs)
    out_frac: list[int]      # output Q format per neuron (tanh: 15; last layer: output frac)
    is_output: bool = False


@dataclass
class MlpPlan:
    model: Model
    signals: dict[str, SignalFormat]
    layers: list[LayerPlan]
    appended_identity: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def output(self) -> SignalFormat:
        return self.signals[self.model.output]

    @property
    def step_signals(self) -> list[SignalFormat]:
        return [self.signals[s] for s in self.model.step_signals]

    @property
    def acc64_any(self) -> bool:
        return any(n.acc64 for l in self.layers for n in l.neurons)


def signal_format(name: str, lo: float, hi: float, unit: str, history: int, path=None) -> SignalFormat:
    maxabs = max(abs(lo), abs(hi))
    frac = math.floor(math.log2(32767.0 / maxabs))
    frac = max(FRAC_MIN, min(FRAC_MAX, frac))
    while frac > FRAC_MIN and (math.floor(hi * 2.0**frac) > 32767 or math.ceil(lo * 2.0**frac) < -32767):
        frac -= 1
    qlo, qhi = math.ceil(lo * 2.0**frac), math.floor(hi * 2.0**frac)
    if qhi - qlo < 16:
        raise InputError(path, f"signals.{name}", f"expected a range of at least 16 LSB at 2**-{frac}; got [{lo}, {hi}]")
    centre = (qlo + qhi) >> 1
    return SignalFormat(name, frac, qlo, qhi, centre, min(max(0, qlo), qhi), unit, history)


def _weight_exp(row: np.ndarray) -> int:
    m = float(np.max(np.abs(row))) if row.size else 0.0
    if m == 0.0:
        return 15
    e = math.floor(math.log2(32767.0 / m))
    while e > -60 and np.max(np.abs(np.round(row * 2.0**e))) > 32767:
        e -= 1
    return min(e, 62)


def _acc_bounds(W: list[int], B: int, x_lo: list[int], x_hi: list[int]) -> tuple[int, int, int]:
    lo = hi = B
    absum = abs(B)
    for w, a, b in zip(W, x_lo, x_hi):
        p = (w * a, w * b)
        lo += min(p)
        hi += max(p)
        absum += abs(w) * max(abs(a), abs(b))
    return lo, hi, absum


def _tanh_range(lo: int, hi: int) -> tuple[int, int]:
    lim = fixed.TANH_A_MAX + 1
    z = np.arange(max(lo, -lim), min(hi, lim) + 1, dtype=np.int64)
    y = fixed.tanh_q16_q15(z)
    return int(y.min()), int(y.max())


def _neuron(w_eff: np.ndarray, b_eff: float, e: int, x_lo: list[int], x_hi: list[int], activation: str,
            last: bool, out: SignalFormat, path, fp: str) -> Neuron:
    """Integer weights, shift, accumulator type and proven ranges of one neuron at weight exponent e."""
    W = [int(v) for v in np.round(w_eff * 2.0**e)]
    B = int(round(float(b_eff) * 2.0**e))
    acc_lo, acc_hi, absum = _acc_bounds(W, B, x_lo, x_hi)
    tanh = activation == "tanh" and not last
    if tanh:
        tgt, lo_c, hi_c = fixed.TANH_IN_FRAC, -fixed.TANH_Z_LIM, fixed.TANH_Z_LIM
    elif last:
        tgt, lo_c, hi_c = 0, out.lo - out.centre, out.hi - out.centre
    else:
        # linear hidden neuron: largest Q that holds the proven real range
        m = max(abs(acc_lo), abs(acc_hi)) * 2.0**-e
        tgt = Q_MAX if m == 0 else max(-16, min(Q_MAX, math.floor(math.log2(32767.0 / max(m, 1e-300)))))
        lo_c, hi_c = fixed.INT16_MIN, fixed.INT16_MAX
    sh = e - tgt
    rnd = (1 << (sh - 1)) if sh > 0 else 0
    if absum + rnd > 2**62:
        raise InputError(path, fp, "expected weights whose accumulator fits in 62 bits")
    pre = fixed.clamp(fixed.shift(np.array([acc_lo, acc_hi]), sh), lo_c, hi_c)
    if sh < -30:
        raise InputError(path, fp, "expected weights below 2**30 per LSB of the next format")
    # int32 needs every partial sum in range, and a C shift count below 31 either way
    acc64 = absum + rnd > fixed.INT32_MAX or sh > 30
    n = Neuron(W, B, e, sh, lo_c, hi_c, acc64, acc_lo, acc_hi, int(pre[0]), int(pre[1]))
    n.post_lo, n.post_hi = _tanh_range(n.pre_lo, n.pre_hi) if tanh else (n.pre_lo, n.pre_hi)
    return n


def plan_model(model: Model) -> MlpPlan:
    """Compute the fixed-point plan of ``model``."""
    hist = model.history
    sigs = {s.name: signal_format(s.name, s.min, s.max, s.unit, hist[s.name], model.path)
            for s in model.signals.values()}
    out = sigs[model.output]
    out_sig = model.signals[model.output]

    layers_f: list[Layer] = list(model.layers)
    appended = False
    if layers_f[-1].activation != "linear":
        layers_f.append(Layer("linear", ((1.0,),), None))
        appended = True

    # Per model input: integer range (centred) and the real value per LSB, and
    # the real offset per input (centre_q*lsb - real centre) / half_span that folds into biases.
    x_lo, x_hi, scale, offset = [], [], [], []
    for inp in model.inputs:
        f = sigs[inp.signal]
        sg = model.signals[inp.signal]
        x_lo.append(f.lo - f.centre)
        x_hi.append(f.hi - f.centre)
        scale.append(f.lsb / sg.half_span)
        offset.append((f.centre * f.lsb - sg.centre) / sg.half_span)

    plans: list[LayerPlan] = []
    n_layers = len(layers_f)
    for li, layer in enumerate(layers_f):
        last = li == n_layers - 1
        w = np.array(layer.weights, dtype=np.float64)
        b = np.zeros(layer.n_out) if layer.bias is None else np.array(layer.bias, dtype=np.float64)
        sc = np.array(scale)
        w_eff = w * sc[None, :]
        b_eff = b + w @ np.array(offset)
        if last:  # fold de-normalisation into the output layer
            k = out_sig.half_span * 2.0**out.frac
            w_eff = w_eff * k
            b_eff = b_eff * k + out_sig.centre * 2.0**out.frac - out.centre
        neurons, out_fracs = [], []
        for i in range(layer.n_out):
            e_max = _weight_exp(w_eff[i])
            fp = f"layers[{min(li, len(model.layers) - 1)}].weights[{i}]"
            # int32 first: give up at most INT32_DROP_MAX bits of weight precision to keep the
            # accumulator in int32 (one SMLAD per two MACs on the M4); beyond that, int64.
            for e in range(e_max, e_max - INT32_DROP_MAX - 1, -1):
                n = _neuron(w_eff[i], b_eff[i], e, x_lo, x_hi, layer.activation, last, out, model.path, fp)
                if not n.acc64:
                    break
            else:
                n = _neuron(w_eff[i], b_eff[i], e_max, x_lo, x_hi, layer.activation, last, out, model.path, fp)
            if layer.activation == "tanh" and not last:
                out_fracs.append(fixed.TANH_OUT_FRAC)
            else:
                out_fracs.append(0 if last else n.exp - n.shift)
            neurons.append(n)
        plans.append(LayerPlan(layer.activation if not last else "linear", neurons, list(scale), out_fracs, last))
        # next layer's inputs
        x_lo = [n.post_lo for n in neurons]
        x_hi = [n.post_hi for n in neurons]
        scale = [2.0**-q for q in out_fracs]
        offset = [0.0] * len(neurons)
    return MlpPlan(model, sigs, plans, appended)
