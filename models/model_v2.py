"""The ``annfw-mlp/2`` model file: several outputs, more activations, per-signal scaling,
output ranges from calibration rows (docs/model-format.md, "annfw-mlp/2").

:func:`parse_model_v2` validates a decoded document into the dataclasses of
:mod:`annfw.models.model_file` (``Model.version == 2``); every error names the file, the
field and what was expected (:class:`annfw.errors.InputError`, exit code 2).
:func:`forward` is the float64 network of a model (any version) on physical input rows.

Output ranges: an output signal that declares ``min``/``max`` keeps them, and the
network's float outputs on the calibration (and held-out) rows must stay inside unless
``clamp_outputs`` is true; an output without them takes the range of those float outputs
on the calibration rows, widened by 5 % of their span on each side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from . import model_file as _mf
from .model_file import (
    DEFAULT_SCALING,
    FORMAT2,
    Layer,
    Model,
    Scaling,
    Signal,
    _c_name,
    _check_range,
    _fail,
)

TOP_REQUIRED = ("format", "name", "signals", "inputs", "outputs", "layers")
TOP_OPTIONAL = ("sample_time_s", "description", "metadata", "clamp_outputs", "calibration")
ACT_STRINGS = ("tanh", "sigmoid", "relu", "linear")
ACT_TYPES = ("tanh", "sigmoid", "relu", "linear", "leaky_relu", "clip")
RANGE_MARGIN = 0.05          # an output range from data: widened by 5 % of its span on each side
CAL_AGREE = 1e-3             # calibration.outputs must match the float64 network within 0.1 % of the span
MAX_ROWS = 1_000_000


@dataclass(frozen=True, eq=False)
class Calibration:
    """Rows of network inputs (physical values, one column per entry of ``inputs``) and,
    where the importer gives them, the framework's float outputs on them (one column per output)."""

    inputs: np.ndarray                  # (n, n_inputs)
    outputs: np.ndarray | None          # (n, n_outputs) as given, or None
    float_outputs: np.ndarray           # (n, n_outputs): the float64 network on ``inputs``
    held_inputs: np.ndarray | None = None
    held_outputs: np.ndarray | None = None
    held_float_outputs: np.ndarray | None = None

    def all_float_outputs(self) -> np.ndarray:
        """Calibration and held-out float outputs together."""
        if self.held_float_outputs is None:
            return self.float_outputs
        return np.vstack([self.float_outputs, self.held_float_outputs])


def _jt(v) -> str:
    return {dict: "an object", list: "a list", str: "a string", bool: "true/false", type(None): "null",
            int: "an integer", float: "a number"}.get(type(v), type(v).__name__)


def _number(path, fp, v) -> float:
    return _mf._number(path, fp, v, _jt)


def _check_keys(path, fp, obj, required, optional=()):
    _mf._check_keys(path, fp, obj, required, optional, describe=_jt, top=None)


def _scaling(path, fp, d) -> Scaling:
    if not isinstance(d, dict) or "kind" not in d:
        _fail(path, fp, 'expected an object {"kind": "minmax"|"std"|"none", ...}, got ' + _jt(d))
    kind = d["kind"]
    if kind == "minmax":
        _check_keys(path, fp, d, ("kind",), ("a", "b"))
        a = _number(path, f"{fp}.a", d.get("a", -1.0))
        b = _number(path, f"{fp}.b", d.get("b", 1.0))
        if not a < b:
            _fail(path, fp, f"expected a < b (the normalised range [a, b]), got a={a} b={b}")
        return Scaling("minmax", a, b)
    if kind == "std":
        _check_keys(path, fp, d, ("kind", "mean", "std"))
        mean = _number(path, f"{fp}.mean", d["mean"])
        std = _number(path, f"{fp}.std", d["std"])
        if not std > 0:
            _fail(path, f"{fp}.std", f"expected a positive number, got {std}")
        return Scaling("std", mean=mean, std=std)
    if kind == "none":
        _check_keys(path, fp, d, ("kind",))
        return Scaling("none")
    _fail(path, f"{fp}.kind", f"expected one of minmax, std, none, got {kind!r}")
    raise AssertionError


def _activation(path, fp, a) -> tuple[str, float | None, tuple[float, float] | None]:
    if isinstance(a, str):
        if a not in ACT_STRINGS:
            hint = ' (as an object: {"type": "' + a + '", ...})' if a in ACT_TYPES else ""
            _fail(path, fp, f"expected one of {', '.join(ACT_STRINGS)}, or an object with \"type\" "
                            f"({', '.join(ACT_TYPES)}), got {a!r}{hint}")
        return a, None, None
    if not isinstance(a, dict) or "type" not in a:
        _fail(path, fp, f"expected a string ({', '.join(ACT_STRINGS)}) or an object {{\"type\": ...}}, got {_jt(a)}")
    t = a["type"]
    if t not in ACT_TYPES:
        _fail(path, f"{fp}.type", f"expected one of {', '.join(ACT_TYPES)}, got {t!r}")
    if t == "leaky_relu":
        _check_keys(path, fp, a, ("type", "alpha"))
        alpha = _number(path, f"{fp}.alpha", a["alpha"])
        if not 0.0 <= alpha <= 1.0:
            _fail(path, f"{fp}.alpha", f"expected 0 <= alpha <= 1, got {alpha}")
        return t, alpha, None
    if t == "clip":
        _check_keys(path, fp, a, ("type", "min", "max"))
        lo = _number(path, f"{fp}.min", a["min"])
        hi = _number(path, f"{fp}.max", a["max"])
        if not lo < hi:
            _fail(path, fp, f"expected min < max, got min={lo} max={hi}")
        if max(abs(lo), abs(hi)) > 1e9:
            _fail(path, fp, "expected clip bounds of magnitude at most 1e9")
        return t, None, (lo, hi)
    _check_keys(path, fp, a, ("type",))
    return t, None, None


def _rows(path, fp, v, width: int, what: str) -> np.ndarray:
    if not isinstance(v, list) or not v:
        _fail(path, fp, f"expected a non-empty list of rows of {width} numbers ({what})")
    if len(v) > MAX_ROWS:
        _fail(path, fp, f"expected at most {MAX_ROWS} rows, got {len(v)}")
    for i, row in enumerate(v):
        if not isinstance(row, list) or len(row) != width:
            got = f"{len(row)} numbers" if isinstance(row, list) else _jt(row)
            _fail(path, f"{fp}[{i}]", f"expected a row of {width} numbers ({what}), got {got}")
        for j, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
                _fail(path, f"{fp}[{i}][{j}]", f"expected a finite number, got {x!r}")
    return np.array(v, dtype=np.float64).reshape(len(v), width)


# --- the float64 network --------------------------------------------------------------

def activate(layer: Layer, a: np.ndarray) -> np.ndarray:
    """The layer's activation in float64."""
    act = layer.activation
    if act == "tanh":
        return np.tanh(a)
    if act == "sigmoid":
        return 0.5 * (1.0 + np.tanh(0.5 * a))
    if act == "relu":
        return np.maximum(a, 0.0)
    if act == "leaky_relu":
        return np.where(a >= 0, a, layer.alpha * a)
    if act == "clip":
        return np.clip(a, layer.clip[0], layer.clip[1])
    return a


def forward_normalised(model: Model, a: np.ndarray) -> np.ndarray:
    """The layers on normalised inputs (n, n_inputs) -> normalised outputs (n, n_outputs)."""
    for layer in model.layers:
        a = a @ np.array(layer.weights).T
        if layer.bias is not None:
            a = a + np.array(layer.bias)[None, :]
        a = activate(layer, a)
    return a


def forward(model: Model, x: np.ndarray, signals: dict[str, Signal] | None = None) -> np.ndarray:
    """The float64 network on physical input rows (n, n_inputs): physical outputs (n, n_outputs),
    not clipped to any range."""
    sigs = signals or model.signals
    x = np.asarray(x, dtype=np.float64)
    a = np.stack([sigs[i.signal].normalise(x[:, j]) for j, i in enumerate(model.inputs)], axis=1)
    y = forward_normalised(model, a)
    return np.stack([sigs[s].denormalise(y[:, k]) for k, s in enumerate(model.output_signals)], axis=1)


# --- parsing --------------------------------------------------------------------------

def parse_model_v2(doc: Any, path: str | None = None, sha256: str = "") -> Model:
    """Validate an annfw-mlp/2 document and build a :class:`Model` (version 2)."""
    _check_keys(path, "", doc, TOP_REQUIRED, TOP_OPTIONAL)
    if doc["format"] != FORMAT2:
        _fail(path, "format", f"expected {FORMAT2!r}, got {doc['format']!r}")
    name = _c_name(path, "name", doc["name"])
    description = doc.get("description", "")
    if not isinstance(description, str):
        _fail(path, "description", "expected a string")
    metadata = doc.get("metadata", {})
    if not isinstance(metadata, dict):
        _fail(path, "metadata", "expected an object")
    clamp = doc.get("clamp_outputs", False)
    if not isinstance(clamp, bool):
        _fail(path, "clamp_outputs", f"expected true or false, got {clamp!r}")

    sigs_doc = doc["signals"]
    if not isinstance(sigs_doc, dict) or not sigs_doc:
        _fail(path, "signals", "expected a non-empty object of signals")
    raw: dict[str, tuple[float | None, float | None, str, Scaling]] = {}
    for sname, sdoc in sigs_doc.items():
        fp = f"signals.{sname}"
        _c_name(path, fp, sname)
        _check_keys(path, fp, sdoc, (), ("min", "max", "unit", "scaling"))
        if ("min" in sdoc) != ("max" in sdoc):
            _fail(path, fp, "expected both min and max, or neither (an output's range then comes from the "
                            "calibration rows)")
        lo = hi = None
        if "min" in sdoc:
            lo = _number(path, f"{fp}.min", sdoc["min"])
            hi = _number(path, f"{fp}.max", sdoc["max"])
            _check_range(path, fp, lo, hi)
        unit = sdoc.get("unit", "")
        if not isinstance(unit, str):
            _fail(path, f"{fp}.unit", "expected a string")
        sc = _scaling(path, f"{fp}.scaling", sdoc["scaling"]) if "scaling" in sdoc else DEFAULT_SCALING
        if sc.kind == "minmax" and lo is None:
            _fail(path, fp, "expected min and max: the minmax scaling (the default, eq. (20)) maps [min, max] onto "
                            "[a, b]; give them, or a scaling of kind std or none")
        raw[sname] = (lo, hi, unit, sc)

    out_doc = doc["outputs"]
    if not isinstance(out_doc, list) or not out_doc:
        _fail(path, "outputs", "expected a non-empty list of declared signal names")
    outputs: list[str] = []
    for k, o in enumerate(out_doc):
        if not isinstance(o, str) or o not in raw:
            _fail(path, f"outputs[{k}]", f"expected the name of a declared signal ({', '.join(raw)}), got {o!r}")
        if o in outputs:
            _fail(path, f"outputs[{k}]", f"duplicate output {o!r}")
        outputs.append(o)

    inputs = _mf.parse_inputs(path, doc["inputs"], raw, outputs, check_keys=_check_keys)
    used = {i.signal for i in inputs} | set(outputs)
    for sname in raw:
        if sname not in used:
            _fail(path, f"signals.{sname}", "declared but neither an input nor an output; expected every signal used")
    for sname, (lo, _, _, _) in raw.items():
        if sname not in outputs and lo is None:
            _fail(path, f"signals.{sname}", "expected min and max: an input's range is its saturation range at the C API")

    lagged = any(i.lag > 0 for i in inputs)
    ts = None
    if "sample_time_s" in doc:
        ts = _number(path, "sample_time_s", doc["sample_time_s"])
        if ts <= 0:
            _fail(path, "sample_time_s", f"expected a positive number, got {ts}")
    elif lagged:
        _fail(path, "sample_time_s", "missing required field: an input has a lag above 0, so the model needs its "
                                     "sample period")

    layers_doc = doc["layers"]
    if not isinstance(layers_doc, list) or not layers_doc:
        _fail(path, "layers", "expected a non-empty list of layers")
    layers = []
    n_in = len(inputs)
    for li, ldoc in enumerate(layers_doc):
        fp = f"layers[{li}]"
        _check_keys(path, fp, ldoc, ("activation", "weights"), ("bias",))
        act, alpha, clip = _activation(path, f"{fp}.activation", ldoc["activation"])
        rows, bias = _mf._weights_and_bias(path, fp, li, ldoc["weights"], ldoc.get("bias"), n_in, _jt)
        layers.append(Layer(act, rows, bias, alpha, clip))
        n_in = len(rows)
    if layers[-1].n_out != len(outputs):
        _fail(path, f"layers[{len(layers) - 1}].weights",
              f"expected {len(outputs)} rows (one per output: {', '.join(outputs)}), got {layers[-1].n_out}")

    # signals with what is known so far; an output without a range gets a placeholder (replaced below)
    signals = {s: Signal(s, lo if lo is not None else -1.0, hi if hi is not None else 1.0, unit, sc, lo is not None)
               for s, (lo, hi, unit, sc) in raw.items()}
    model = Model(name, ts, signals, tuple(inputs), outputs[0], tuple(layers), description, dict(metadata), path,
                  sha256, version=2, outputs=tuple(outputs), clamp_outputs=clamp)
    return _resolve_ranges(model, doc.get("calibration"), path)


def _calibration(model: Model, cdoc, path) -> Calibration:
    _check_keys(path, "calibration", cdoc, ("inputs",), ("outputs", "held_out"))
    n_in, n_out = len(model.inputs), len(model.outputs)
    what_in = "one per entry of inputs: " + ", ".join(f"{i.signal}@{i.lag}" for i in model.inputs)
    what_out = "one per output: " + ", ".join(model.outputs)

    def part(fp, d):
        x = _rows(path, f"{fp}.inputs", d["inputs"], n_in, what_in)
        y = _rows(path, f"{fp}.outputs", d["outputs"], n_out, what_out) if d.get("outputs") is not None else None
        if y is not None and y.shape[0] != x.shape[0]:
            _fail(path, f"{fp}.outputs", f"expected {x.shape[0]} rows (one per row of {fp}.inputs), got {y.shape[0]}")
        return x, y

    x, y = part("calibration", cdoc)
    hx = hy = None
    if cdoc.get("held_out") is not None:
        _check_keys(path, "calibration.held_out", cdoc["held_out"], ("inputs",), ("outputs",))
        hx, hy = part("calibration.held_out", cdoc["held_out"])
    return Calibration(x, y, np.empty((0, n_out)), hx, hy)


def _agree(model: Model, path, fp, given: np.ndarray | None, ours: np.ndarray, span: np.ndarray) -> None:
    """The importer's float outputs must be the network's (float32 frameworks: well within 0.1 %)."""
    if given is None:
        return
    tol = CAL_AGREE * np.maximum(span, 1e-12)
    bad = np.abs(given - ours) > tol[None, :]
    if bad.any():
        r, k = map(int, np.argwhere(bad)[0])
        _fail(path, f"{fp}.outputs[{r}][{k}]",
              f"expected the network's float output on that row ({ours[r, k]:.9g} by annfw's float64 evaluation, "
              f"within {CAL_AGREE:.1%} of the output's span), got {given[r, k]:.9g}: the layers, activations or "
              f"scalings do not compute what the framework computed")


def _resolve_ranges(model: Model, cdoc, path) -> Model:
    """Output ranges from the calibration rows, and the checks of declared ones."""
    cal = _calibration(model, cdoc, path) if cdoc is not None else None
    signals = dict(model.signals)
    warnings: list[str] = []
    if cal is None:
        for s in model.outputs:
            if not signals[s].declared:
                _fail(path, f"signals.{s}", "expected min and max, or a \"calibration\" with input rows to take the "
                                            "output range from (docs/model-format.md)")
        return replace(model, signals=signals)
    # inputs outside their declared ranges: the C saturates them, the framework did not
    for j, inp in enumerate(model.inputs):
        sg = signals[inp.signal]
        if not sg.declared:
            continue  # a fed-back output: its range is resolved below
        cols = [cal.inputs[:, j]] + ([cal.held_inputs[:, j]] if cal.held_inputs is not None else [])
        v = np.concatenate(cols)
        if v.min() < sg.min or v.max() > sg.max:
            warnings.append(f"{path}: calibration inputs of {inp.signal}@{inp.lag} reach [{v.min():.6g}, {v.max():.6g}], "
                            f"outside signals.{inp.signal} [{sg.min:g}, {sg.max:g}]: the C saturates them there")
    # the float network needs the output scalings only (denormalisation), not the output ranges,
    # except a minmax output, whose range is declared
    y = forward(model, cal.inputs, signals)
    hy = forward(model, cal.held_inputs, signals) if cal.held_inputs is not None else None
    lo, hi = y.min(axis=0), y.max(axis=0)
    span = hi - lo
    _agree(model, path, "calibration", cal.outputs, y, span)
    if hy is not None:
        _agree(model, path, "calibration.held_out", cal.held_outputs, hy, span)
    for k, s in enumerate(model.outputs):
        sg = signals[s]
        allv = y[:, k] if hy is None else np.concatenate([y[:, k], hy[:, k]])
        if sg.declared:
            if (allv.min() < sg.min or allv.max() > sg.max) and not model.clamp_outputs:
                _fail(path, f"signals.{s}",
                      f"expected a range that holds the network's float outputs on the calibration"
                      f"{' and held-out' if hy is not None else ''} rows: they reach [{allv.min():.6g}, "
                      f"{allv.max():.6g}], outside [{sg.min:g}, {sg.max:g}]; widen it, remove min/max to take it from "
                      f"the data, or set \"clamp_outputs\": true if the clamp is intended")
            continue
        if not span[k] > 0:
            _fail(path, f"signals.{s}", f"expected outputs that vary on the calibration rows to take a range from "
                                        f"(all are {lo[k]:.6g}); give min and max")
        rlo, rhi = lo[k] - RANGE_MARGIN * span[k], hi[k] + RANGE_MARGIN * span[k]
        if max(abs(rlo), abs(rhi)) > 1e9 or rhi - rlo < 1e-9 * max(1.0, abs(rlo), abs(rhi)):
            _fail(path, f"signals.{s}", f"expected float outputs on the calibration rows whose range [{rlo:.6g}, "
                                        f"{rhi:.6g}] (widened 5 %) has a relative width of at least 1e-9 and a "
                                        f"magnitude of at most 1e9; give min and max")
        signals[s] = replace(sg, min=float(rlo), max=float(rhi))
        if hy is not None and (hy[:, k].min() < rlo or hy[:, k].max() > rhi):
            warnings.append(f"{path}: the held-out float outputs of {s} reach [{hy[:, k].min():.6g}, "
                            f"{hy[:, k].max():.6g}], outside the range from the calibration rows [{rlo:.6g}, {rhi:.6g}]: "
                            f"the C clamps them there")
    cal = replace(cal, float_outputs=y, held_float_outputs=hy)
    return replace(model, signals=signals, calibration=cal, warnings=tuple(warnings))


def _signal_json(s: Signal, outputs) -> dict:
    d: dict[str, Any] = {}
    if s.declared:
        d["min"], d["max"] = s.min, s.max
    if s.unit:
        d["unit"] = s.unit
    sc = s.scaling
    if sc != DEFAULT_SCALING:
        if sc.kind == "minmax":
            d["scaling"] = {"kind": "minmax", "a": sc.a, "b": sc.b}
        elif sc.kind == "std":
            d["scaling"] = {"kind": "std", "mean": sc.mean, "std": sc.std}
        else:
            d["scaling"] = {"kind": "none"}
    return d


def _act_json(l: Layer):
    if l.activation == "leaky_relu":
        return {"type": "leaky_relu", "alpha": l.alpha}
    if l.activation == "clip":
        return {"type": "clip", "min": l.clip[0], "max": l.clip[1]}
    return l.activation


def model_to_json_v2(model: Model) -> dict:
    """The annfw-mlp/2 document of ``model`` (an output range taken from data is left out, and so
    is its calibration unless the model has one: it is written back as rows)."""
    doc: dict[str, Any] = {"format": FORMAT2, "name": model.name}
    if model.sample_time_s is not None:
        doc["sample_time_s"] = model.sample_time_s
    if model.description:
        doc["description"] = model.description
    if model.metadata:
        doc["metadata"] = model.metadata
    doc["signals"] = {s.name: _signal_json(s, model.outputs) for s in model.signals.values()}
    doc["inputs"] = [{"signal": i.signal, "lag": i.lag} for i in model.inputs]
    doc["outputs"] = list(model.outputs)
    doc["layers"] = [{"activation": _act_json(l), "weights": [list(r) for r in l.weights],
                      "bias": list(l.bias) if l.bias is not None else None} for l in model.layers]
    if model.clamp_outputs:
        doc["clamp_outputs"] = True
    cal = model.calibration
    if cal is not None:
        c: dict[str, Any] = {"inputs": cal.inputs.tolist()}
        if cal.outputs is not None:
            c["outputs"] = cal.outputs.tolist()
        if cal.held_inputs is not None:
            c["held_out"] = {"inputs": cal.held_inputs.tolist()}
            if cal.held_outputs is not None:
                c["held_out"]["outputs"] = cal.held_outputs.tolist()
        doc["calibration"] = c
    return doc
