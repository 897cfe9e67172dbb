"""The one document every importer writes: ``annfw-mlp/2``, and a float reference of it.

Every importer (ONNX, Keras, scikit-learn, MATLAB) turns its framework's file into a
:class:`Network` -- dense layers ``W x + b`` with their activations, the input and
output scaling the framework applied, and the framework's own input ranges where it
had them.  :func:`build_document` then names the signals, settles the ranges (options,
calibration CSV, the model's own scaling) and writes the document; :func:`evaluate`
runs a document in float64 or float32 with numpy, independent of the model loader.

The document (``docs/importing.md``)::

    {"format": "annfw-mlp/2", "name": C identifier,
     "signals": {NAME: {"min": lo, "max": hi, "unit": "", "scaling": {...}}},
     "inputs": [{"signal": NAME, "lag": 0}, ...], "outputs": ["y0", ...],
     "layers": [{"activation": ..., "weights": [[out x in]], "bias": [...] | null}],
     "sample_time_s": only when some input has lag > 0, "clamp_outputs": false}

Scaling: ``{"kind": "minmax", "a": a, "b": b}`` maps the signal's [min, max] onto
[a, b]; ``{"kind": "std", "mean": m, "std": s}`` is (x - m) / s; ``{"kind": "none"}``.
An output is the inverse of its scaling applied to the last layer's neuron.
"""

from __future__ import annotations

import csv
import json
import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from annfw.errors import InputError
from annfw.files import replace_file

FORMAT = "annfw-mlp/2"
ACTIVATION_NAMES = ("tanh", "sigmoid", "relu", "linear")
ACTIVATION_TYPES = ("leaky_relu", "clip")
WIDEN = 0.05        # calibration ranges are widened by 5 % of the span on each side
MAX_LAG = 64
C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary".split()
)


# --------------------------------------------------------------------------- the network

@dataclass
class Dense:
    """One layer: ``activation(weights @ x + bias)``; weights are (out, in)."""

    weights: np.ndarray
    bias: np.ndarray | None
    activation: str | dict = "linear"

    def __post_init__(self):
        self.weights = np.asarray(self.weights, dtype=np.float64)
        if self.weights.ndim != 2:
            raise ValueError(f"weights must be 2-D, got shape {self.weights.shape}")
        if self.bias is not None:
            self.bias = np.asarray(self.bias, dtype=np.float64).reshape(-1)
            if self.bias.shape[0] != self.weights.shape[0]:
                raise ValueError("bias length differs from the number of neurons")


@dataclass
class Scaling:
    """How a signal is scaled into the network (and out of it, for an output).

    kind "minmax": [lo, hi] -> [a, b] (MATLAB mapminmax, MinMaxScaler), with the
    range it was fitted on; "std": (x - mean) / std; "none".
    """

    kind: str = "none"
    lo: float = -1.0
    hi: float = 1.0
    a: float = -1.0
    b: float = 1.0
    mean: float = 0.0
    std: float = 1.0

    @classmethod
    def affine(cls, gain: float, offset: float) -> "Scaling":
        """x_n = gain * x + offset as a "std" scaling."""
        if gain == 0 or not math.isfinite(gain) or not math.isfinite(offset):
            raise ValueError(f"a scaling with gain {gain} and offset {offset} is not invertible")
        return cls("std", mean=-offset / gain, std=1.0 / gain)

    def then_affine(self, gain: float, offset: float) -> "Scaling":
        """This scaling followed by x_n -> gain * x_n + offset."""
        if self.kind == "none":
            return Scaling.affine(gain, offset)
        if self.kind == "minmax":
            return Scaling("minmax", self.lo, self.hi, self.a * gain + offset, self.b * gain + offset)
        # (x - m) / s * g + o = (x - (m - o s / g)) / (s / g)
        return Scaling("std", mean=self.mean - offset * self.std / gain, std=self.std / gain)

    def own_range(self) -> tuple[float, float] | None:
        return (self.lo, self.hi) if self.kind == "minmax" else None

    def to_json(self, lo: float, hi: float) -> dict:
        if self.kind == "none":
            return {"kind": "none"}
        if self.kind == "std":
            return {"kind": "std", "mean": float(self.mean), "std": float(self.std)}
        if (lo, hi) == (self.lo, self.hi):
            a, b = self.a, self.b
        else:  # the same map on another range: move a and b with it
            k = (self.b - self.a) / (self.hi - self.lo)
            a, b = self.a + k * (lo - self.lo), self.a + k * (hi - self.lo)
        return {"kind": "minmax", "a": float(a), "b": float(b)}


@dataclass
class Network:
    """What an importer read, before the signals are named and the ranges settled.

    ``inputs`` are the network's input columns in order, as (signal, lag) with the
    provisional names x0..x{n-1} (external inputs) and y0..y{m-1} (outputs, lag >= 1:
    NARX feedback).
    """

    framework: str
    source: str
    layers: list[Dense]
    n_inputs: int
    n_outputs: int
    inputs: list[tuple[str, int]] | None = None
    scaling: dict[str, Scaling] = field(default_factory=dict)
    dtype: str = "float64"
    notes: list[str] = field(default_factory=list)
    classifier: str | None = None        # "logistic" or "softmax": the stripped output activation
    names: dict[str, str] = field(default_factory=dict)     # x0 -> a name the file gave
    units: dict[str, str] = field(default_factory=dict)
    name: str | None = None
    sample_time_s: float | None = None
    description: str = ""
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)   # the file's own, beside the scaling's

    def __post_init__(self):
        if self.inputs is None:
            self.inputs = [(f"x{i}", 0) for i in range(self.n_inputs)]
        n = len(self.inputs)
        for i, layer in enumerate(self.layers):
            if layer.weights.shape[1] != n:
                raise ValueError(f"layer {i} takes {layer.weights.shape[1]} inputs, expected {n}")
            n = layer.weights.shape[0]
        if n != self.n_outputs:
            raise ValueError(f"the last layer has {n} neurons, expected {self.n_outputs} outputs")

    @property
    def input_signals(self) -> list[str]:
        return [f"x{i}" for i in range(self.n_inputs)]

    @property
    def output_signals(self) -> list[str]:
        return [f"y{i}" for i in range(self.n_outputs)]


def compose_activations(first, then):
    """One activation equal to ``then(first(z))`` where there is one, else None.

    linear is the identity; relu and clips compose into a clip (Relu then Clip(0, 6), as
    tf2onnx writes Keras' ReLU(max_value=6))."""
    if first == "linear":
        return then
    if then == "linear":
        return first

    def bounds(a):
        if a == "relu":
            return 0.0, math.inf
        if isinstance(a, dict) and a.get("type") == "clip":
            return float(a["min"]), float(a["max"])
        return None

    b1, b2 = bounds(first), bounds(then)
    if b1 is None or b2 is None:
        return None
    lo, hi = max(b1[0], b2[0]), min(b1[1], b2[1])
    if not lo < hi:
        return None
    if hi == math.inf:
        return "relu" if lo == 0.0 else None
    return {"type": "clip", "min": lo, "max": hi}


# --------------------------------------------------------------------------- data files

def read_csv(path: str | os.PathLike, option: str = "--calibration") -> dict[str, np.ndarray]:
    """A CSV file with a header row, as column name -> float64 values."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise InputError(str(p), option, f"cannot read the CSV file: {exc.strerror or exc}") from None
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if not rows:
        raise InputError(str(p), option, "expected a header row and at least one data row, got an empty file")
    header = [h.strip() for h in rows[0]]
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise InputError(str(p), "header", f"duplicate column names {', '.join(dup)}")
    if len(rows) < 2:
        raise InputError(str(p), option, "expected at least one data row after the header")
    cols: dict[str, list[float]] = {h: [] for h in header}
    for ri, row in enumerate(rows[1:], start=2):
        if len(row) != len(header):
            raise InputError(str(p), f"line {ri}", f"expected {len(header)} columns, got {len(row)}")
        for h, cell in zip(header, row):
            try:
                v = float(cell)
            except ValueError:
                cols[h].append(math.nan)   # a text column is fine while nothing reads it
                continue
            cols[h].append(v)
    return {h: np.asarray(v, dtype=np.float64) for h, v in cols.items()}


def _columns(data, names: Sequence[str], source: str, option: str) -> dict[str, np.ndarray]:
    """Calibration data as name -> column: a CSV path, a mapping, or a 2-D array (columns = names)."""
    if isinstance(data, (str, os.PathLike)):
        return read_csv(data, option)
    if isinstance(data, Mapping):
        return {k: np.asarray(v, dtype=np.float64).reshape(-1) for k, v in data.items()}
    arr = np.asarray(data, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2 or arr.shape[1] != len(names):
        raise InputError(source, option, f"expected an array with {len(names)} columns ({', '.join(names)}), "
                                         f"got shape {arr.shape}")
    return {n: arr[:, i] for i, n in enumerate(names)}


def _need(cols: dict[str, np.ndarray], names: Sequence[str], where: str, option: str) -> None:
    missing = [n for n in names if n not in cols]
    if missing:
        raise InputError(where, option, f"missing column(s) {', '.join(missing)} (columns: {', '.join(cols) or 'none'})")
    for n in names:
        bad = ~np.isfinite(cols[n])
        if bad.any():
            raise InputError(where, f"column {n}", f"expected finite numbers, got {int(bad.sum())} other value(s)")


# --------------------------------------------------------------------------- options

def parse_range(text: str) -> tuple[str, tuple[float, float]]:
    """``SIGNAL=LO:HI`` -> (SIGNAL, (LO, HI))."""
    m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*=\s*([^:]+):(.+)", text)
    if not m:
        raise InputError(None, "--range", f"expected SIGNAL=LO:HI, got {text!r}")
    try:
        lo, hi = float(m.group(2)), float(m.group(3))
    except ValueError:
        raise InputError(None, "--range", f"expected numbers in SIGNAL=LO:HI, got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
        raise InputError(None, "--range", f"expected finite LO < HI, got {text!r}")
    return m.group(1), (lo, hi)


def _check_name(value: str, option: str) -> str:
    if not isinstance(value, str) or not C_IDENT.match(value) or value in C_KEYWORDS:
        raise InputError(None, option, f"expected a C identifier (letters, digits, _; not a keyword), got {value!r}")
    return value


def _names(given, default: list[str], option: str) -> list[str]:
    if given is None:
        return default
    if isinstance(given, str):
        given = [g.strip() for g in given.split(",")]
    given = list(given)
    if len(given) != len(default):
        raise InputError(None, option, f"expected {len(default)} names, got {len(given)} ({', '.join(map(str, given))})")
    return [_check_name(g, option) for g in given]


def _widen(lo: float, hi: float) -> tuple[float, float]:
    span = hi - lo
    if span <= 0:
        span = max(abs(lo), 1.0)   # a constant column: 5 % of its size (or of 1) each side
    return lo - WIDEN * span, hi + WIDEN * span


def parse_lags(text) -> list[tuple[str, int]]:
    """``--lags u:0,u:1,y:1,y:2`` (or a list of (signal, lag)) -> [(signal, lag), ...], one per network input."""
    items = text
    if isinstance(text, str):
        items = []
        for part in text.split(","):
            m = re.fullmatch(r"\s*([A-Za-z_][A-Za-z0-9_]*)\s*:\s*(\d+)\s*", part)
            if not m:
                raise InputError(None, "--lags", f"expected SIGNAL:LAG,... (e.g. u:0,u:1,y:1,y:2), got {part.strip()!r}")
            items.append((m.group(1), int(m.group(2))))
    out = []
    for sig, lag in items:
        out.append((_check_name(sig, "--lags"), int(lag)))
    if len(set(out)) != len(out):
        dup = sorted({f"{a}:{b}" for a, b in out if out.count((a, b)) > 1})
        raise InputError(None, "--lags", f"each SIGNAL:LAG once, {', '.join(dup)} repeats")
    return out


def _affine(sc: Scaling) -> tuple[float, float]:
    """x_n = g x + o of a scaling."""
    if sc.kind == "std":
        return 1.0 / sc.std, -sc.mean / sc.std
    if sc.kind == "minmax":
        g = (sc.b - sc.a) / (sc.hi - sc.lo)
        return g, sc.a - g * sc.lo
    return 1.0, 0.0


def apply_lags(net: Network, lags, out_names: list[str]) -> Network:
    """A static network whose input columns are lags of signals (``--lags``: one SIGNAL:LAG per column, in
    order) as a network with lagged inputs: the signals among ``out_names`` are fed-back outputs (lag >= 1),
    the others external inputs in the order of their first appearance.  The framework's per-column scaling
    (a StandardScaler's mean and std per feature) becomes one scaling per signal: an external signal keeps
    its first column's, a fed-back output its own output scaling, and every other column's difference is
    folded into the first layer (W[:, c] and b; the same function of the physical value)."""
    entries = parse_lags(lags)
    if any(lag for _, lag in net.inputs):
        raise InputError(net.source, "--lags", "the network already has lagged inputs (a NARX); --lags maps the "
                                               "columns of a static network")
    if len(entries) != len(net.inputs):
        raise InputError(net.source, "--lags", f"expected one SIGNAL:LAG per network input ({len(net.inputs)}), "
                                               f"got {len(entries)}")
    ext: list[str] = []
    for sig, lag in entries:
        if sig in out_names:
            if lag < 1:
                raise InputError(None, "--lags", f"{sig} is an output: fed back at lags >= 1, got {sig}:{lag}")
        elif sig not in ext:
            ext.append(sig)
    ident = {sig: f"x{i}" for i, sig in enumerate(ext)}
    ident.update({o: f"y{j}" for j, o in enumerate(out_names)})
    cols = [c for c, _ in net.inputs]
    inputs = [(ident[sig], lag) for sig, lag in entries]
    w0 = net.layers[0].weights.copy()
    b0 = np.zeros(w0.shape[0]) if net.layers[0].bias is None else net.layers[0].bias.copy()
    scaling: dict[str, Scaling] = {k: v for k, v in net.scaling.items() if k.startswith("y")}
    folded = False
    for c, (pid, _) in enumerate(inputs):
        sc_c = net.scaling.get(cols[c], Scaling())
        ref = scaling.setdefault(pid, sc_c) if pid.startswith("x") else scaling.get(pid, Scaling())
        if ref == sc_c:
            continue
        (g_c, o_c), (g, o) = _affine(sc_c), _affine(ref)
        # x_n(c) = g_c x + o_c = (g_c / g) (g x + o) + (o_c - g_c o / g)
        b0 = b0 + w0[:, c] * (o_c - g_c * o / g)
        w0[:, c] = w0[:, c] * (g_c / g)
        folded = True
    layers = [Dense(w0, b0 if (folded or net.layers[0].bias is not None) else None, net.layers[0].activation),
              *net.layers[1:]]
    notes = list(net.notes) + [f"--lags: input columns as {', '.join(f'{s}:{l}' for s, l in entries)}"
                               + (" (per-column scaling folded into the first layer)" if folded else "")]
    return Network(net.framework, net.source, layers, len(ext), net.n_outputs, inputs, scaling, net.dtype, notes,
                   net.classifier, {**{k: v for k, v in net.names.items() if k.startswith("y")},
                                    **{ident[s]: s for s in ext}, **{f"y{j}": o for j, o in enumerate(out_names)}},
                   {}, net.name, net.sample_time_s, net.description, {})


# --------------------------------------------------------------------------- the document

def build_document(net: Network, *, name: str | None = None, calibration=None,
                   ranges: Mapping[str, tuple[float, float]] | Sequence[str] | None = None,
                   input_names=None, output_names=None, clamp_outputs: bool = False,
                   sample_time_s: float | None = None, units: Mapping[str, str] | None = None,
                   lags=None) -> dict:
    """The annfw-mlp/2 document of an imported network.

    Ranges, per signal: ``ranges`` (``--range``) first, then the calibration data
    (inputs: observed min/max; outputs: the network's float outputs on those rows,
    and the measured column too where the output is fed back), widened by 5 % of the
    span each side, then the model's own scaling (mapminmax, MinMaxScaler).  A signal
    with none of them is an error naming it.  ``lags`` (``--lags u:0,u:1,y:1,y:2``) declares the input
    columns of a static network as lags of signals (:func:`apply_lags`).
    """
    src = net.source
    if lags:
        if input_names is not None:
            raise InputError(None, "--lags", "names the inputs itself: give no --input-names with it")
        out_names0 = _names(output_names, [net.names.get(s, s) for s in net.output_signals], "--output-names")
        net = apply_lags(net, lags, out_names0)
    in_int, out_int = net.input_signals, net.output_signals
    in_names = _names(input_names, [net.names.get(s, s) for s in in_int], "--input-names")
    out_names = _names(output_names, [net.names.get(s, s) for s in out_int], "--output-names")
    rename = dict(zip(in_int + out_int, in_names + out_names))
    if len(set(rename.values())) != len(rename):
        dup = sorted({v for v in rename.values() if list(rename.values()).count(v) > 1})
        raise InputError(None, "--input-names/--output-names", f"signal names must differ, {', '.join(dup)} repeats")
    model_name = _check_name(name or net.name or "model", "--name")

    if ranges is None:
        ranges = {}
    elif not isinstance(ranges, Mapping):
        ranges = dict(parse_range(r) for r in ranges)
    unknown = [s for s in ranges if s not in rename.values()]
    if unknown:
        raise InputError(None, "--range", f"no signal {', '.join(unknown)} (signals: {', '.join(rename.values())})")
    for s, (lo, hi) in ranges.items():
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise InputError(None, "--range", f"expected finite LO < HI for {s}, got {lo}:{hi}")

    inputs = [(rename[s], lag) for s, lag in net.inputs]
    lagged = any(lag > 0 for _, lag in inputs)
    fed_back = sorted({s for s, lag in inputs if s in out_names}, key=out_names.index)
    for s, lag in inputs:
        if lag > MAX_LAG:
            raise InputError(src, "inputs", f"expected lags <= {MAX_LAG}, got {s} at lag {lag}")

    cal = None
    cal_where = str(calibration) if isinstance(calibration, (str, os.PathLike)) else "calibration data"
    if calibration is not None:
        cal = _columns(calibration, in_names, cal_where, "--calibration")
        _need(cal, in_names, cal_where, "--calibration")
        n_rows = {len(cal[s]) for s in in_names}
        if len(n_rows) != 1:
            raise InputError(cal_where, "--calibration", "expected columns of one length")

    scal = {rename[k]: v for k, v in net.scaling.items()}
    layers = [Dense(l.weights.copy(), None if l.bias is None else l.bias.copy(), l.activation) for l in net.layers]
    for k, sc in list(scal.items()):
        if sc.kind == "std" and sc.std < 0:
            # a negative gain (Rescaling with a negative scale): std > 0 and the sign into the weights
            scal[k] = Scaling("std", mean=sc.mean, std=-sc.std)
            if k in in_names:
                for c, (sig, _) in enumerate(inputs):
                    if sig == k:
                        layers[0].weights[:, c] *= -1
            elif layers[-1].activation == "linear":
                j = out_names.index(k)
                layers[-1].weights[j] *= -1
                if layers[-1].bias is not None:
                    layers[-1].bias[j] *= -1
            else:
                raise InputError(src, f"signals.{k}.scaling", "a negative output gain after a non-linear last "
                                                              "layer is not supported")
    own = {rename[k]: v for k, v in net.ranges.items()}
    for k, sc in scal.items():
        if sc.own_range() and k not in own:
            own[k] = sc.own_range()
    final: dict[str, tuple[float, float]] = {}
    origin: dict[str, str] = {}
    missing = []
    for s in in_names:
        if s in ranges:
            final[s], origin[s] = tuple(map(float, ranges[s])), "--range"
        elif cal is not None:
            final[s], origin[s] = _widen(float(cal[s].min()), float(cal[s].max())), "calibration"
        elif s in own:
            final[s], origin[s] = own[s], "model scaling"
        else:
            missing.append(s)
    if missing:
        raise InputError(src, "signals", f"no range for input(s) {', '.join(missing)}: the model's own scaling gives "
                                         f"none; give --calibration CSV or --range {missing[0]}=LO:HI")

    def make_doc(out_ranges):
        signals = {}
        for s in in_names + out_names:
            lo, hi = out_ranges[s] if s in out_ranges else final.get(s, (-1.0, 1.0))
            sc = scal.get(s, Scaling())
            unit = (units or {}).get(s, net.units.get(s, ""))
            signals[s] = {"min": float(lo), "max": float(hi), "unit": unit, "scaling": sc.to_json(lo, hi)}
        doc: dict[str, Any] = {"format": FORMAT, "name": model_name}
        if net.description:
            doc["description"] = net.description
        meta: dict[str, Any] = {"importer": f"annfw.codegen.importers ({net.framework})",
                                "source": os.path.basename(src) if src else "", "source_dtype": net.dtype}
        if net.classifier:
            meta["classifier_output"] = net.classifier
        if net.notes:
            meta["notes"] = list(net.notes)
        meta["ranges"] = dict(origin)
        doc["metadata"] = meta
        if lagged:
            ts = sample_time_s if sample_time_s is not None else net.sample_time_s
            if ts is None:
                raise InputError(src, "sample_time_s", "the network has lagged inputs: give the sample time "
                                                       "(--sample-time SECONDS)")
            if not (isinstance(ts, (int, float)) and math.isfinite(ts) and ts > 0):
                raise InputError(src, "sample_time_s", f"expected a positive number, got {ts!r}")
            doc["sample_time_s"] = float(ts)
        doc["signals"] = signals
        doc["inputs"] = [{"signal": s, "lag": int(lag)} for s, lag in inputs]
        doc["outputs"] = list(out_names)
        doc["layers"] = [{"activation": l.activation, "weights": l.weights.tolist(),
                          "bias": None if l.bias is None else l.bias.tolist()} for l in layers]
        doc["clamp_outputs"] = bool(clamp_outputs)
        return doc

    out_final: dict[str, tuple[float, float]] = {}
    missing = []
    y = None
    if cal is not None:
        if fed_back:
            _need(cal, fed_back, cal_where, "--calibration (the fed-back outputs, for the one-step-ahead run)")
        y = evaluate(make_doc({}), cal, dtype=net.dtype, saturate=False, feedback="measured")
    for j, s in enumerate(out_names):
        if s in ranges:
            out_final[s], origin[s] = tuple(map(float, ranges[s])), "--range"
        elif y is not None:
            col = y[:, j]
            if s in fed_back:
                col = np.concatenate([col, cal[s]])
            col = col[np.isfinite(col)]
            if not len(col):
                raise InputError(cal_where, "--calibration", f"the network's output {s} is not finite on any row")
            out_final[s], origin[s] = _widen(float(col.min()), float(col.max())), "calibration outputs"
        elif s in own:
            out_final[s], origin[s] = own[s], "model scaling"
        else:
            missing.append(s)
    if missing:
        raise InputError(src, "signals", f"no range for output(s) {', '.join(missing)}: give --calibration CSV "
                                         f"(the network's outputs on its rows) or --range {missing[0]}=LO:HI")
    doc = make_doc(out_final)
    validate_document(doc, src)
    return doc


def validate_document(doc: dict, where: str | None = None) -> None:
    """Structural checks of an annfw-mlp/2 document (the importers' own guard)."""
    def fail(fp, expected):
        raise InputError(where, fp, expected)

    if doc.get("format") != FORMAT:
        fail("format", f"expected {FORMAT!r}")
    sigs = doc["signals"]
    for s, sd in sigs.items():
        if not C_IDENT.match(s) or s in C_KEYWORDS:
            fail(f"signals.{s}", "expected a C identifier")
        if not (math.isfinite(sd["min"]) and math.isfinite(sd["max"]) and sd["min"] < sd["max"]):
            fail(f"signals.{s}", f"expected finite min < max, got {sd['min']}:{sd['max']}")
        sc = sd["scaling"]
        if sc["kind"] == "minmax" and not (math.isfinite(sc["a"]) and math.isfinite(sc["b"]) and sc["a"] < sc["b"]):
            fail(f"signals.{s}.scaling", f"expected finite a < b, got a={sc['a']} b={sc['b']}")
        if sc["kind"] == "std" and not (math.isfinite(sc["mean"]) and math.isfinite(sc["std"]) and sc["std"] > 0):
            fail(f"signals.{s}.scaling", f"expected a finite mean and a positive std, got std={sc['std']}")
    n = len(doc["inputs"])
    for i, layer in enumerate(doc["layers"]):
        w = np.asarray(layer["weights"], dtype=np.float64)
        if w.ndim != 2 or w.shape[1] != n:
            fail(f"layers[{i}].weights", f"expected rows of {n} numbers")
        if not np.isfinite(w).all():
            fail(f"layers[{i}].weights", "expected finite numbers")
        if layer["bias"] is not None and (len(layer["bias"]) != w.shape[0] or not np.isfinite(layer["bias"]).all()):
            fail(f"layers[{i}].bias", f"expected null or {w.shape[0]} finite numbers")
        act = layer["activation"]
        _activation(act, f"layers[{i}].activation", where)
        if isinstance(act, dict) and act.get("type") == "leaky_relu" and not 0.0 <= act["alpha"] <= 1.0:
            fail(f"layers[{i}].activation.alpha", f"expected a leaky_relu slope from 0 to 1, got {act['alpha']}")
        n = w.shape[0]
    if n != len(doc["outputs"]):
        fail(f"layers[{len(doc['layers']) - 1}].weights", f"expected one neuron per output ({len(doc['outputs'])}), got {n}")


# --------------------------------------------------------------------------- evaluation

def _activation(act, fp="activation", where=None):
    """The numpy function of an activation (a name or an object)."""
    if isinstance(act, str):
        if act == "tanh":
            return np.tanh
        if act == "sigmoid":
            return lambda z: 1.0 / (1.0 + np.exp(-z))
        if act == "relu":
            return lambda z: np.maximum(z, 0)
        if act == "linear":
            return lambda z: z
    elif isinstance(act, dict):
        kind = act.get("type")
        if kind == "leaky_relu" and set(act) == {"type", "alpha"}:
            a = act["alpha"]
            return lambda z: np.where(z >= 0, z, z * np.asarray(a, dtype=z.dtype))
        if kind == "clip" and set(act) == {"type", "min", "max"} and act["min"] < act["max"]:
            lo, hi = act["min"], act["max"]
            return lambda z: np.clip(z, np.asarray(lo, dtype=z.dtype), np.asarray(hi, dtype=z.dtype))
    raise InputError(where, fp, f"expected one of {', '.join(ACTIVATION_NAMES)}, {{\"type\": \"leaky_relu\", \"alpha\": a}} "
                                f"or {{\"type\": \"clip\", \"min\": a, \"max\": b}} (min < max), got {act!r}")


def _scale_in(sd: dict, x: np.ndarray, dt) -> np.ndarray:
    sc = sd["scaling"]
    if sc["kind"] == "none":
        return x
    if sc["kind"] == "std":
        return (x - dt.type(sc["mean"])) / dt.type(sc["std"])
    lo, hi, a, b = (dt.type(sd[k]) if k in sd else dt.type(sc[k]) for k in ("min", "max", "a", "b"))
    return a + (b - a) * (x - lo) / (hi - lo)


def _scale_out(sd: dict, yn: np.ndarray, dt) -> np.ndarray:
    sc = sd["scaling"]
    if sc["kind"] == "none":
        return yn
    if sc["kind"] == "std":
        return yn * dt.type(sc["std"]) + dt.type(sc["mean"])
    lo, hi, a, b = (dt.type(sd[k]) if k in sd else dt.type(sc[k]) for k in ("min", "max", "a", "b"))
    return lo + (yn - a) * (hi - lo) / (b - a)


def evaluate(doc: dict, data, *, dtype: str = "float64", saturate: bool = True, feedback: str | None = None) -> np.ndarray:
    """The document's outputs on ``data``, in float64 or float32, as an (N, outputs) array.

    ``data`` is a mapping signal -> column (a time series when some input has a lag;
    extra columns are ignored), a CSV path, or a 2-D array whose columns are the
    non-output signals in declared order (NAME_step's arguments).  An input at lag l
    reads row k - l; before the first row it reads the signal's initial value (0
    clamped into its range, as NAME_init).  Outputs fed back at lags >= 1 are the
    model's own outputs (``feedback="free"``, as the C runs) or the measured columns
    of ``data`` (``"measured"``: one step ahead); by default "measured" when every
    fed-back output has a column.  ``saturate`` clamps every input into its range
    (the C does); ``clamp_outputs`` is applied when the document sets it.
    """
    dt = np.dtype(dtype)
    sigs = doc["signals"]
    outs = list(doc["outputs"])
    step_sigs = [s for s in sigs if s not in outs]
    cols = _columns(data, step_sigs, "data", "data")
    _need(cols, step_sigs, "data", "data")
    n = len(cols[step_sigs[0]]) if step_sigs else len(next(iter(cols.values())))
    fed = sorted({i["signal"] for i in doc["inputs"] if i["signal"] in outs})
    if feedback is None:
        feedback = "measured" if all(s in cols for s in fed) else "free"
    if feedback == "measured":
        _need(cols, fed, "data", "data (the fed-back outputs)")

    layers = [(np.asarray(l["weights"], dtype=dt), None if l["bias"] is None else np.asarray(l["bias"], dtype=dt),
               _activation(l["activation"])) for l in doc["layers"]]

    def init(s):
        return dt.type(min(max(0.0, sigs[s]["min"]), sigs[s]["max"]))

    def sat(s, x):
        return np.clip(x, dt.type(sigs[s]["min"]), dt.type(sigs[s]["max"])) if saturate else x

    def forward(xn):            # xn: (rows, inputs)
        h = xn
        for w, b, f in layers:
            h = h @ w.T
            if b is not None:
                h = h + b
            h = f(h)
        return h

    def finish(h):
        y = np.empty_like(h)
        for j, s in enumerate(outs):
            y[:, j] = _scale_out(sigs[s], h[:, j], dt)
            if doc.get("clamp_outputs"):
                y[:, j] = np.clip(y[:, j], dt.type(sigs[s]["min"]), dt.type(sigs[s]["max"]))
        return y

    def shifted(s, lag, series):
        x = np.empty(n, dtype=dt)
        x[:lag] = init(s)
        x[lag:] = series[:n - lag] if lag else series
        return _scale_in(sigs[s], sat(s, x), dt)

    series = {s: np.asarray(c, dtype=dt) for s, c in cols.items()}
    if not fed or feedback == "measured":
        xn = np.stack([shifted(i["signal"], i["lag"], series[i["signal"]]) for i in doc["inputs"]], axis=1) \
            if n else np.zeros((0, len(doc["inputs"])), dtype=dt)
        return finish(forward(xn))
    if feedback != "free":
        raise ValueError(f"feedback must be 'free' or 'measured', got {feedback!r}")
    # free run: the outputs fed back are the model's own
    y = np.empty((n, len(outs)), dtype=dt)
    past = {s: np.empty(n, dtype=dt) for s in fed}
    for k in range(n):
        row = np.empty((1, len(doc["inputs"])), dtype=dt)
        for c, i in enumerate(doc["inputs"]):
            s, lag = i["signal"], i["lag"]
            if k - lag < 0:
                v = init(s)
            elif s in past:
                v = past[s][k - lag]
            else:
                v = series[s][k - lag]
            row[0, c] = _scale_in(sigs[s], sat(s, np.asarray([v], dtype=dt)), dt)[0]
        y[k] = finish(forward(row))[0]
        for s in fed:
            past[s][k] = y[k, outs.index(s)]
    return y


# --------------------------------------------------------------------------- writing

def _dump(v, indent: int = 0) -> str:
    """JSON with every list of numbers on one line."""
    pad = " " * indent
    if isinstance(v, dict):
        if not v:
            return "{}"
        items = [f'{pad}  {json.dumps(k)}: {_dump(x, indent + 2)}' for k, x in v.items()]
        return "{\n" + ",\n".join(items) + "\n" + pad + "}"
    if isinstance(v, list):
        if all(not isinstance(x, (dict, list)) for x in v):
            return json.dumps(v, allow_nan=False)
        if all(isinstance(x, list) and all(not isinstance(y, (dict, list)) for y in x) for x in v) \
                or all(isinstance(x, dict) and all(not isinstance(y, (dict, list)) for y in x.values()) for x in v):
            return "[\n" + ",\n".join(f"{pad}  {json.dumps(x, allow_nan=False)}" for x in v) + "\n" + pad + "]"
        return "[\n" + ",\n".join(f"{pad}  {_dump(x, indent + 2)}" for x in v) + "\n" + pad + "]"
    return json.dumps(v, allow_nan=False)


def document_text(doc: dict) -> str:
    return _dump(doc) + "\n"


def write_document(doc: dict, path: str | os.PathLike) -> Path:
    """Write the document atomically: a temporary file beside it, then os.replace."""
    p = Path(path)
    text = document_text(doc)
    try:
        return replace_file(p, text.encode("utf-8"), mode=0o600)
    except OSError as exc:
        raise InputError(str(p), "-o", f"cannot write there: {exc.strerror or exc}") from None
