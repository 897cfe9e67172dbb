"""The annfw model file (``annfw-mlp/1`` and ``annfw-mlp/2``): loading and validation.

See docs/model-format.md.  ``annfw-mlp/2`` (several outputs, more activations, per-signal
scaling, output ranges from calibration rows) is parsed by :mod:`annfw.models.model_v2`
into the same dataclasses; a /1 file loads exactly as before.  Every error names the file, the JSON path of the
field and what was expected, and is an :class:`annfw.errors.InputError`
(exit code 2 on the command line).
"""

from __future__ import annotations

import hashlib
import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from annfw.errors import InputError
from annfw.files import read_bytes_capped

FORMAT = "annfw-mlp/1"
FORMAT2 = "annfw-mlp/2"
ACTIVATIONS = ("tanh", "linear")
C_IDENT = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
C_KEYWORDS = frozenset(
    "auto break case char const continue default do double else enum extern float for goto if "
    "inline int long register restrict return short signed sizeof static struct switch typedef "
    "union unsigned void volatile while _Bool _Complex _Imaginary".split()
)
TOP_REQUIRED = ("format", "name", "sample_time_s", "signals", "inputs", "output", "layers")
TOP_OPTIONAL = ("description", "metadata")


@dataclass(frozen=True)
class Scaling:
    """How a signal enters (or leaves) the network: ``x_n = (x - norm_centre) / norm_scale``.

    ``minmax`` (eq. (20) of 001, MATLAB mapminmax with ymin = a, ymax = b) maps the signal's
    [min, max] onto [a, b]; ``std`` is (x - mean) / std (StandardScaler, mapstd); ``none`` is x.
    annfw-mlp/1 signals are all ``minmax`` with a = -1, b = 1.
    """

    kind: str = "minmax"
    a: float = -1.0
    b: float = 1.0
    mean: float = 0.0
    std: float = 1.0


DEFAULT_SCALING = Scaling()


@dataclass(frozen=True)
class Signal:
    name: str
    min: float
    max: float
    unit: str = ""
    scaling: Scaling = DEFAULT_SCALING
    declared: bool = True     # False: an annfw-mlp/2 output range taken from the calibration rows

    @property
    def centre(self) -> float:
        return (self.max + self.min) / 2.0

    @property
    def half_span(self) -> float:
        return (self.max - self.min) / 2.0

    @property
    def norm_centre(self) -> float:
        """The physical value that the scaling maps to 0 (the centre for eq. (20))."""
        sc = self.scaling
        if sc.kind == "minmax":   # a = -1, b = 1: exactly (max + min) / 2
            return (self.min * sc.b - self.max * sc.a) / (sc.b - sc.a)
        return sc.mean if sc.kind == "std" else 0.0

    @property
    def norm_scale(self) -> float:
        """Physical units per normalised unit (the half span for eq. (20))."""
        sc = self.scaling
        if sc.kind == "minmax":   # a = -1, b = 1: exactly (max - min) / 2
            return (self.max - self.min) / (sc.b - sc.a)
        return sc.std if sc.kind == "std" else 1.0

    def normalise(self, x):
        """Eq. (20) of 001 with a = -1, b = 1 (annfw-mlp/1); the signal's scaling (annfw-mlp/2)."""
        if self.scaling == DEFAULT_SCALING:
            return (x - self.centre) / self.half_span
        return (x - self.norm_centre) / self.norm_scale

    def denormalise(self, xn):
        if self.scaling == DEFAULT_SCALING:
            return xn * self.half_span + self.centre
        return xn * self.norm_scale + self.norm_centre


@dataclass(frozen=True)
class Input:
    signal: str
    lag: int


@dataclass(frozen=True)
class Layer:
    activation: str          # tanh, linear; annfw-mlp/2 also sigmoid, relu, leaky_relu, clip
    weights: tuple[tuple[float, ...], ...]  # [neuron][input]
    bias: tuple[float, ...] | None
    alpha: float | None = None                  # leaky_relu: the slope below 0
    clip: tuple[float, float] | None = None     # clip: (min, max)

    @property
    def n_out(self) -> int:
        return len(self.weights)

    @property
    def n_in(self) -> int:
        return len(self.weights[0])


@dataclass(frozen=True)
class Model:
    name: str
    sample_time_s: float
    signals: dict[str, Signal]
    inputs: tuple[Input, ...]
    output: str
    layers: tuple[Layer, ...]
    description: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)
    path: str | None = None
    sha256: str = ""
    # annfw-mlp/2 (model_v2.py); a /1 model keeps the defaults
    version: int = 1
    outputs: tuple[str, ...] = ()
    clamp_outputs: bool = False
    calibration: Any = field(default=None, compare=False, repr=False)   # model_v2.Calibration
    warnings: tuple[str, ...] = field(default=(), compare=False)

    @property
    def format(self) -> str:
        return FORMAT if self.version == 1 else FORMAT2

    @property
    def output_signals(self) -> tuple[str, ...]:
        """The signals the network computes, in order (a /1 model: its one output)."""
        return self.outputs if self.version >= 2 else (self.output,)

    @property
    def input_signals(self) -> list[str]:
        """An annfw-mlp/2 step's in[] (NAME_N_IN): the signals that are not outputs, in the order
        of their first appearance in ``inputs``.  (A /1 step takes every non-output signal.)"""
        if self.version == 1:
            return self.step_signals
        seen: list[str] = []
        for i in self.inputs:
            if i.signal not in self.output_signals and i.signal not in seen:
                seen.append(i.signal)
        return seen

    @property
    def is_static(self) -> bool:
        """No input at a lag above 0: no state (annfw-mlp/2: NAME_eval)."""
        return all(i.lag == 0 for i in self.inputs)

    @property
    def step_signals(self) -> list[str]:
        """Arguments of NAME_step, in declared order: every signal but the output."""
        return [s for s in self.signals if s != self.output]

    def max_lag(self, signal: str) -> int:
        lags = [i.lag for i in self.inputs if i.signal == signal]
        return max(lags) if lags else 0

    @property
    def history(self) -> dict[str, int]:
        """Delay-line length per signal (0 = no delay line)."""
        return {s: self.max_lag(s) for s in self.signals}


def _fail(path, field_path, expected):
    raise InputError(path, field_path, expected)


def _type_name(v) -> str:
    return type(v).__name__


# The parsing helpers of annfw-mlp/1 and annfw-mlp/2 (models/model_v2.py).  ``describe`` names the
# type of a wrong value in a message; ``top`` is the field named when the whole document is no object.

def _number(path, fp, v, describe=_type_name) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        _fail(path, fp, f"expected a number, got {describe(v)}")
    if not math.isfinite(v):
        _fail(path, fp, f"expected a finite number, got {v!r}")
    return float(v)


def _check_keys(path, fp, obj, required, optional=(), describe=_type_name, top="$"):
    if not isinstance(obj, dict):
        _fail(path, fp or top, f"expected an object, got {describe(obj)}")
    for k in required:
        if k not in obj:
            _fail(path, f"{fp}.{k}" if fp else k, "missing required field")
    for k in obj:
        if k not in required and k not in optional:
            allowed = ", ".join(list(required) + list(optional))
            _fail(path, f"{fp}.{k}" if fp else k, f"unknown field (allowed: {allowed})")


def _c_name(path, fp, v) -> str:
    if not isinstance(v, str) or not C_IDENT.match(v) or v in C_KEYWORDS:
        _fail(path, fp, f"expected a C identifier (letters, digits, _; not a keyword), got {v!r}")
    return v


def _check_range(path, fp, lo, hi):
    if not lo < hi:
        _fail(path, fp, f"expected min < max, got min={lo} max={hi}")
    if max(abs(lo), abs(hi)) > 1e9 or hi - lo < 1e-9 * max(1.0, abs(lo), abs(hi)):
        _fail(path, fp, "expected a range between 1e-9 relative width and 1e9 magnitude")


def parse_inputs(path, in_doc: Any, signals, outputs, check_keys=None) -> list[Input]:
    """The ``inputs`` list of a model file (annfw-mlp/1 and /2): each a declared signal at a lag
    0..64, no duplicate, an output only at lag >= 1.  ``check_keys``: the format's own key check."""
    check_keys = check_keys or _check_keys
    if not isinstance(in_doc, list) or not in_doc:
        _fail(path, "inputs", "expected a non-empty list of {signal, lag}")
    inputs: list[Input] = []
    seen = set()
    for i, idoc in enumerate(in_doc):
        fp = f"inputs[{i}]"
        check_keys(path, fp, idoc, ("signal", "lag"))
        s = idoc["signal"]
        if not isinstance(s, str) or s not in signals:
            _fail(path, f"{fp}.signal", f"expected a declared signal ({', '.join(signals)}), got {s!r}")
        lag = idoc["lag"]
        if isinstance(lag, bool) or not isinstance(lag, int):
            _fail(path, f"{fp}.lag", f"expected an integer, got {lag!r}")
        if lag < 0:
            _fail(path, f"{fp}.lag", f"expected lag >= 0, got {lag}")
        if lag > 64:
            _fail(path, f"{fp}.lag", f"expected lag <= 64, got {lag}")
        if s in outputs and lag == 0:
            _fail(path, f"{fp}.lag", f"the output signal {s!r} cannot be its own input at lag 0; expected lag >= 1")
        if (s, lag) in seen:
            _fail(path, fp, f"duplicate input {s} at lag {lag}")
        seen.add((s, lag))
        inputs.append(Input(s, lag))
    return inputs


def _weights_and_bias(path, fp, li, w, b, n_in, describe=_type_name):
    """Layer ``li``'s weight rows (one per neuron, ``n_in`` numbers each) and its bias (null or one
    number per neuron)."""
    if not isinstance(w, list) or not w:
        _fail(path, f"{fp}.weights", "expected a non-empty list of rows (one per neuron)")
    if len(w) > 256:
        _fail(path, f"{fp}.weights", f"expected at most 256 neurons, got {len(w)}")
    rows = []
    for ri, row in enumerate(w):
        rfp = f"{fp}.weights[{ri}]"
        if not isinstance(row, list):
            _fail(path, rfp, "expected a list of numbers (one per layer input)")
        if len(row) != n_in:
            what = "model inputs" if li == 0 else f"neurons of layers[{li - 1}]"
            _fail(path, rfp, f"expected {n_in} numbers (one per {what}), got {len(row)}")
        rows.append(tuple(_number(path, f"{rfp}[{ci}]", v, describe) for ci, v in enumerate(row)))
    bias = None
    if b is not None:
        if not isinstance(b, list) or len(b) != len(rows):
            _fail(path, f"{fp}.bias", f"expected null or a list of {len(rows)} numbers (one per neuron)")
        bias = tuple(_number(path, f"{fp}.bias[{bi}]", v, describe) for bi, v in enumerate(b))
    return tuple(rows), bias


def parse_model(doc: Any, path: str | None = None, sha256: str = "") -> Model:
    """Validate a decoded JSON document and build a :class:`Model`."""
    if isinstance(doc, dict) and doc.get("format") == FORMAT2:
        from .model_v2 import parse_model_v2
        return parse_model_v2(doc, path, sha256)
    _check_keys(path, "", doc, TOP_REQUIRED, TOP_OPTIONAL)
    if doc["format"] != FORMAT:
        _fail(path, "format", f"expected {FORMAT!r} or {FORMAT2!r}, got {doc['format']!r}")
    name = _c_name(path, "name", doc["name"])
    ts = _number(path, "sample_time_s", doc["sample_time_s"])
    if ts <= 0:
        _fail(path, "sample_time_s", f"expected a positive number, got {ts}")
    description = doc.get("description", "")
    if not isinstance(description, str):
        _fail(path, "description", "expected a string")
    metadata = doc.get("metadata", {})
    if not isinstance(metadata, dict):
        _fail(path, "metadata", "expected an object")

    sigs_doc = doc["signals"]
    if not isinstance(sigs_doc, dict) or not sigs_doc:
        _fail(path, "signals", "expected a non-empty object of signals")
    signals: dict[str, Signal] = {}
    for sname, sdoc in sigs_doc.items():
        fp = f"signals.{sname}"
        _c_name(path, fp, sname)
        _check_keys(path, fp, sdoc, ("min", "max"), ("unit",))
        lo = _number(path, f"{fp}.min", sdoc["min"])
        hi = _number(path, f"{fp}.max", sdoc["max"])
        _check_range(path, fp, lo, hi)
        unit = sdoc.get("unit", "")
        if not isinstance(unit, str):
            _fail(path, f"{fp}.unit", "expected a string")
        signals[sname] = Signal(sname, lo, hi, unit)

    output = doc["output"]
    if not isinstance(output, str) or output not in signals:
        _fail(path, "output", f"expected the name of a declared signal ({', '.join(signals)}), got {output!r}")

    inputs = parse_inputs(path, doc["inputs"], signals, (output,))

    layers_doc = doc["layers"]
    if not isinstance(layers_doc, list) or not layers_doc:
        _fail(path, "layers", "expected a non-empty list of layers")
    layers = []
    n_in = len(inputs)
    for li, ldoc in enumerate(layers_doc):
        fp = f"layers[{li}]"
        _check_keys(path, fp, ldoc, ("activation", "weights", "bias"))
        act = ldoc["activation"]
        if act not in ACTIVATIONS:
            _fail(path, f"{fp}.activation", f"expected one of {', '.join(ACTIVATIONS)}, got {act!r}")
        rows, bias = _weights_and_bias(path, fp, li, ldoc["weights"], ldoc["bias"], n_in)
        layers.append(Layer(act, rows, bias))
        n_in = len(rows)
    if layers[-1].n_out != 1:
        _fail(path, f"layers[{len(layers) - 1}].weights", f"expected 1 row (the output {output!r}), got {layers[-1].n_out}")

    return Model(name, ts, signals, tuple(inputs), output, tuple(layers), description, dict(metadata), path, sha256)


def load_model(path: str | Path) -> Model:
    """Read and validate a model file."""
    p = Path(path)
    raw = read_bytes_capped(p, "model file")   # missing, a directory, unreadable, over 16 MiB: InputError
    try:
        doc = json.loads(raw.decode("utf-8"), parse_constant=_reject_constant)
    except _NonFinite as exc:
        raise InputError(str(p), None, f"expected finite numbers, got {exc.args[0]}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(str(p), None, f"expected valid JSON: {exc}") from None
    except RecursionError:
        raise InputError(str(p), None, "expected valid JSON: nested too deeply") from None
    return parse_model(doc, str(p), hashlib.sha256(raw).hexdigest())


class _NonFinite(ValueError):
    pass


def _reject_constant(name: str):
    raise _NonFinite(name)


def model_to_json(model: Model) -> dict:
    """The model as a JSON document (inverse of parse_model)."""
    if model.version >= 2:
        from .model_v2 import model_to_json_v2
        return model_to_json_v2(model)
    doc: dict[str, Any] = {"format": FORMAT, "name": model.name, "sample_time_s": model.sample_time_s}
    if model.description:
        doc["description"] = model.description
    if model.metadata:
        doc["metadata"] = model.metadata
    doc["signals"] = {
        s.name: ({"min": s.min, "max": s.max, "unit": s.unit} if s.unit else {"min": s.min, "max": s.max})
        for s in model.signals.values()
    }
    doc["inputs"] = [{"signal": i.signal, "lag": i.lag} for i in model.inputs]
    doc["output"] = model.output
    doc["layers"] = [
        {"activation": l.activation, "weights": [list(r) for r in l.weights],
         "bias": list(l.bias) if l.bias is not None else None}
        for l in model.layers
    ]
    return doc
