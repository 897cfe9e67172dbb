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
    w_eff: tuple[float, ...] = ()   # the exact (float64) weights and bias the integers approximate,
    b_eff: float = 0.0              # in the accumulator's real scale (codegen/bound.py)


@dataclass
class LayerPlan:
    activation: str          # "tanh" or "linear"; annfw-mlp/2 also sigmoid, relu, leaky_relu, clip
    neurons: list[Neuron]
    in_frac: list[float]     # real value of one input LSB, per input (for docs)
    out_frac: list[int]      # output Q format per neuron (tanh, sigmoid: 15; last layer: output frac)
    is_output: bool = False
    alpha_q: int | None = None   # leaky_relu: the slope as a Q15 multiplier (fixed.leaky_alpha_q)
    clip_q: int | None = None    # clip: the layer's output Q format (every neuron), bounds out_lo/out_hi
    widened: bool = False        # widened (--max-error): int32 weights, int64 accumulators, and for a hidden
                                 # tanh/sigmoid layer the Q30 table (int32 Q20/Q19 in, int32 Q30 out)
    widened_in: bool = False     # its inputs are the int32 outputs of a widened layer (int32 weights too)


@dataclass
class MlpPlan:
    model: Model
    signals: dict[str, SignalFormat]
    layers: list[LayerPlan]
    appended_identity: bool = False
    notes: list[str] = field(default_factory=list)
    widened: tuple[int, ...] = ()    # the layers widened (plan_model's ``widen``; --max-error)
    budget: dict[str, float] = field(default_factory=dict)   # --max-error per output (physical units)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def output(self) -> SignalFormat:
        return self.signals[self.model.output]

    @property
    def outputs(self) -> list[SignalFormat]:
        """Every output's format, in the model's order (a /1 model: its one output)."""
        return [self.signals[s] for s in self.model.output_signals]

    @property
    def in_signals(self) -> list[SignalFormat]:
        """An annfw-mlp/2 step's in[] (Model.input_signals)."""
        return [self.signals[s] for s in self.model.input_signals]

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


def _weight_exp(row: np.ndarray, wmax: int = 32767) -> int:
    m = float(np.max(np.abs(row))) if row.size else 0.0
    if m == 0.0:
        return 15 if wmax == 32767 else 31
    e = math.floor(math.log2(wmax / m))
    while e > -60 and np.max(np.abs(np.round(row * 2.0**e))) > wmax:
        e -= 1
    return min(e, 62)


WIDE_ACTIVATIONS = ("tanh", "sigmoid")   # hidden activations with a widened (Q30) form


def widenable(model: Model, li: int) -> bool:
    """Whether layer li of the plan (the appended identity is the last) can be widened: a hidden tanh or
    sigmoid layer (the Q30 table, int32 weights), or the output layer (int32 weights)."""
    n = len(model.layers) + (1 if model.layers[-1].activation != "linear" else 0)
    return li == n - 1 or (0 <= li < n - 1 and model.layers[li].activation in WIDE_ACTIVATIONS)


def _tanhw_range(lo: int, hi: int, sigmoid: bool = False) -> tuple[int, int]:
    """(min, max) of tanh_q20_q30 (or sigmoid_q19_q30) over [lo, hi]: every count evaluated, by
    segment, the full segments' extremes computed once (fixed.tanhw_extremes)."""
    lim = fixed.TANHW_A_MAX + 1
    lo, hi = max(lo, -lim), min(hi, lim)
    ys = []
    for a, b, neg in ((max(lo, 0), hi, False), (max(-hi, 1), -lo, True)):   # [0, hi] and the mirror of [lo, -1]
        if a > b:
            continue
        mn, mx = fixed.tanhw_extremes(a, b)
        ys += [-mx, -mn] if neg else [mn, mx]
    if sigmoid:
        ys = [int(fixed.sigmoid_from_tanhw(v)) for v in ys]
    return int(min(ys)), int(max(ys))


def _acc_bounds(W: list[int], B: int, x_lo: list[int], x_hi: list[int]) -> tuple[int, int, int]:
    lo = hi = B
    absum = abs(B)
    for w, a, b in zip(W, x_lo, x_hi):
        p = (w * a, w * b)
        lo += min(p)
        hi += max(p)
        absum += abs(w) * max(abs(a), abs(b))
    return lo, hi, absum


_TABLES: dict[str, np.ndarray] = {}


def _table_range(name: str, f, lo: int, hi: int) -> tuple[int, int]:
    """(min, max) of the integer activation ``f`` over [lo, hi].  Outside
    [-(TANH_A_MAX + 1), TANH_A_MAX + 1] it saturates, so the interval is clipped to that domain;
    ``f`` is evaluated once over the whole domain and each neuron takes the min and max of its
    slice (the same integers as evaluating ``f`` over the interval, ~1000 times faster).  End points
    alone are not enough: the fitted cubic segments are not monotone to the LSB."""
    lim = fixed.TANH_A_MAX + 1
    y = _TABLES.get(name)
    if y is None:
        y = _TABLES[name] = np.asarray(f(np.arange(-lim, lim + 1, dtype=np.int64)))
    a, b = min(max(lo, -lim), lim), max(min(hi, lim), -lim)
    if b < a:
        a, b = b, a
    seg = y[a + lim:b + lim + 1]
    return int(seg.min()), int(seg.max())


def _tanh_range(lo: int, hi: int) -> tuple[int, int]:
    return _table_range("tanh", fixed.tanh_q16_q15, lo, hi)


def _q_holding(m: float) -> int:
    """The largest Q format (at most Q_MAX, at least -16) in which the real magnitude m fits int16."""
    return Q_MAX if m == 0 else max(-16, min(Q_MAX, math.floor(math.log2(32767.0 / max(m, 1e-300)))))


def _clip_format(lo: float, hi: float) -> tuple[int, int, int]:
    """(Q, lo_q, hi_q) of a clip layer: the largest Q holding both bounds, the bounds rounded to it."""
    q = _q_holding(max(abs(lo), abs(hi)))
    while q > -16 and max(abs(round(lo * 2.0**q)), abs(round(hi * 2.0**q))) > 32767:
        q -= 1
    return q, int(round(lo * 2.0**q)), int(round(hi * 2.0**q))


def _post_range(activation: str, lo: int, hi: int, alpha_q: int | None, wide: bool = False) -> tuple[int, int]:
    if wide:
        return _tanhw_range(lo, hi, activation == "sigmoid")
    if activation == "tanh":
        return _tanh_range(lo, hi)
    if activation == "sigmoid":
        return _table_range("sigmoid", fixed.sigmoid_q15_q15, lo, hi)
    if activation == "leaky_relu":
        return int(fixed.leaky_q15(lo, alpha_q)), int(fixed.leaky_q15(hi, alpha_q))   # monotone (alpha >= 0)
    return lo, hi


def _neuron(w_eff: np.ndarray, b_eff: float, e: int, x_lo: list[int], x_hi: list[int], activation: str,
            last: bool, out: SignalFormat, path, fp: str, clip: tuple[int, int, int] | None = None,
            alpha_q: int | None = None, wide: bool = False, wide_in: bool = False) -> Neuron:
    """Integer weights, shift, accumulator type and proven ranges of one neuron at weight exponent e."""
    W = [int(v) for v in np.round(w_eff * 2.0**e)]
    B = int(round(float(b_eff) * 2.0**e))
    acc_lo, acc_hi, absum = _acc_bounds(W, B, x_lo, x_hi)
    tanh = activation == "tanh" and not last
    wide_act = wide and not last
    if wide_act:
        tgt = fixed.TANHW_IN_FRAC if activation == "tanh" else fixed.SIGMOIDW_IN_FRAC
        lo_c, hi_c = -fixed.TANHW_Z_LIM, fixed.TANHW_Z_LIM
    elif tanh:
        tgt, lo_c, hi_c = fixed.TANH_IN_FRAC, -fixed.TANH_Z_LIM, fixed.TANH_Z_LIM
    elif last:
        tgt, lo_c, hi_c = 0, out.lo - out.centre, out.hi - out.centre
    elif activation == "sigmoid":
        tgt, lo_c, hi_c = fixed.SIGMOID_IN_FRAC, -fixed.TANH_Z_LIM, fixed.TANH_Z_LIM
    elif activation == "clip":
        tgt, lo_c, hi_c = clip
    elif activation == "relu":
        # the largest Q that holds the positive part; the negative part clamps to 0
        tgt, lo_c, hi_c = _q_holding(max(acc_hi, 0) * 2.0**-e), 0, fixed.INT16_MAX
    else:
        # linear (and leaky_relu) hidden neuron: largest Q that holds the proven real range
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
    # (int32 weights or inputs: always int64, so no int16-only path ever sees them)
    acc64 = absum + rnd > fixed.INT32_MAX or sh > 30 or wide or wide_in
    n = Neuron(W, B, e, sh, lo_c, hi_c, acc64, acc_lo, acc_hi, int(pre[0]), int(pre[1]))
    n.w_eff, n.b_eff = tuple(float(v) for v in w_eff), float(b_eff)
    if wide_act:
        n.post_lo, n.post_hi = _post_range(activation, n.pre_lo, n.pre_hi, alpha_q, True)
    elif tanh:
        n.post_lo, n.post_hi = _tanh_range(n.pre_lo, n.pre_hi)
    elif not last and activation != "linear":
        n.post_lo, n.post_hi = _post_range(activation, n.pre_lo, n.pre_hi, alpha_q)
    else:
        n.post_lo, n.post_hi = n.pre_lo, n.pre_hi
    return n


def plan_model(model: Model, widen=()) -> MlpPlan:
    """Compute the fixed-point plan of ``model``; ``widen``: the indices of the layers to widen
    (:func:`widenable`; ``annfw generate --max-error``, codegen/max_error.py), none by default."""
    widen = tuple(sorted(set(int(i) for i in widen)))
    hist = model.history
    sigs = {s.name: signal_format(s.name, s.min, s.max, s.unit, hist[s.name], model.path)
            for s in model.signals.values()}
    outs = [sigs[s] for s in model.output_signals]
    out_sigs = [model.signals[s] for s in model.output_signals]

    layers_f: list[Layer] = list(model.layers)
    appended = False
    if layers_f[-1].activation != "linear":
        n_out = len(outs)
        layers_f.append(Layer("linear", tuple(tuple(1.0 if j == i else 0.0 for j in range(n_out))
                                              for i in range(n_out)), None))
        appended = True

    # Per model input: integer range (centred) and the real value per LSB, and
    # the real offset per input (centre_q*lsb - real centre) / half_span that folds into biases.
    x_lo, x_hi, scale, offset = [], [], [], []
    for inp in model.inputs:
        f = sigs[inp.signal]
        sg = model.signals[inp.signal]
        x_lo.append(f.lo - f.centre)
        x_hi.append(f.hi - f.centre)
        scale.append(f.lsb / sg.norm_scale)
        offset.append((f.centre * f.lsb - sg.norm_centre) / sg.norm_scale)

    plans: list[LayerPlan] = []
    n_layers = len(layers_f)
    for li, layer in enumerate(layers_f):
        last = li == n_layers - 1
        w = np.array(layer.weights, dtype=np.float64)
        b = np.zeros(layer.n_out) if layer.bias is None else np.array(layer.bias, dtype=np.float64)
        sc = np.array(scale)
        w_eff = w * sc[None, :]
        b_eff = b + w @ np.array(offset)
        if last:  # fold de-normalisation into the output layer, per output
            k = np.array([sg.norm_scale * 2.0**f.frac for sg, f in zip(out_sigs, outs)])
            c = np.array([sg.norm_centre * 2.0**f.frac for sg, f in zip(out_sigs, outs)])
            cq = np.array([float(f.centre) for f in outs])
            w_eff = w_eff * k[:, None]
            b_eff = b_eff * k + c - cq     # the /1 order of operations, element by element
        act = layer.activation if not last else "linear"
        clip = _clip_format(*layer.clip) if act == "clip" else None
        alpha_q = fixed.leaky_alpha_q(layer.alpha) if act == "leaky_relu" else None
        wide = li in widen
        if wide and not widenable(model, li):
            raise InputError(model.path, f"layers[{li}]", "expected a hidden tanh or sigmoid layer, or the output "
                                                          "layer, to widen")
        wide_in = li - 1 in widen and li > 0
        wx = dict(wide=wide, wide_in=wide_in)
        neurons, out_fracs = [], []
        for i in range(layer.n_out):
            # int32 weights where widened, and where the inputs are a widened layer's int32 values (the
            # products are int64 either way: one SMLAL on the M4, int16 weights would only lose bits)
            e_max = _weight_exp(w_eff[i], fixed.INT32_MAX if wide or wide_in else 32767)
            fp = f"layers[{min(li, len(model.layers) - 1)}].weights[{i}]"
            out = outs[i] if last else outs[0]
            # a bias (or an output centre) far larger than the weights: lower E until the accumulator fits
            # (only where the weights' E alone would not fit at all, so no plan that fitted changes)
            while True:
                try:
                    _neuron(w_eff[i], b_eff[i], e_max, x_lo, x_hi, layer.activation, last, out, model.path, fp,
                            clip, alpha_q, **wx)
                    break
                except InputError as exc:
                    if "62 bits" not in exc.expected or e_max <= -60:
                        raise
                    e_max -= 1
            # int32 first: give up at most INT32_DROP_MAX bits of weight precision to keep the
            # accumulator in int32 (one SMLAD per two MACs on the M4); beyond that, int64.
            for e in range(e_max, e_max - INT32_DROP_MAX - 1, -1):
                n = _neuron(w_eff[i], b_eff[i], e, x_lo, x_hi, layer.activation, last, out, model.path, fp,
                            clip, alpha_q, **wx)
                if not n.acc64:
                    break
            else:
                n = _neuron(w_eff[i], b_eff[i], e_max, x_lo, x_hi, layer.activation, last, out, model.path, fp,
                            clip, alpha_q, **wx)
            if wide and not last:
                out_fracs.append(fixed.TANHW_OUT_FRAC)
            elif layer.activation in ("tanh", "sigmoid") and not last:
                out_fracs.append(fixed.TANH_OUT_FRAC)
            else:
                out_fracs.append(0 if last else n.exp - n.shift)
            neurons.append(n)
        plans.append(LayerPlan(act, neurons, list(scale), out_fracs, last, alpha_q,
                               clip[0] if clip is not None else None, wide, wide_in))
        # next layer's inputs
        x_lo = [n.post_lo for n in neurons]
        x_hi = [n.post_hi for n in neurons]
        scale = [2.0**-q for q in out_fracs]
        offset = [0.0] * len(neurons)
    return MlpPlan(model, sigs, plans, appended, widened=widen)
