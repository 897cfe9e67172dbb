"""MATLAB shallow networks -> :class:`Network`, from the JSON that ``annfw_export_net.m`` writes.

fitnet, feedforwardnet and narxnet (open or closed loop): a chain of layers with
tansig, logsig, poslin, purelin (and satlin, satlins) transfer functions; input and
output processing by removeconstantrows, mapminmax and mapstd.  narxnet's input and
feedback delays become lagged inputs (the external inputs x at their delays, the
outputs y at the feedback delays); open and closed loop give the same document, which
annfw runs in free run (closed loop) or one step ahead with ``NAME_set_last_output``
(open loop).  The layout of the JSON is in docs/importing.md ("annfw-matlab-net/1").
"""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np

from annfw.errors import InputError

from .document import Dense, Network, Scaling

FORMAT = "annfw-matlab-net/1"
TRANSFER = {"tansig": "tanh", "logsig": "sigmoid", "poslin": "relu", "purelin": "linear",
            "satlin": {"type": "clip", "min": 0.0, "max": 1.0}, "satlins": {"type": "clip", "min": -1.0, "max": 1.0}}
PROCESS = ("removeconstantrows", "mapminmax", "mapstd")


def _fail(src, field, expected):
    raise InputError(src, field, expected)


def _list(v):
    """A JSON list, or a scalar written for a one-element vector."""
    if v is None:
        return []
    return v if isinstance(v, list) else [v]


def _vec(src, fp, v, n=None) -> np.ndarray:
    a = np.asarray([np.nan if x is None else x for x in _list(v)], dtype=np.float64).reshape(-1)
    if n is not None and a.size == 1 and n > 1:
        a = np.full(n, a[0])
    if n is not None and a.size != n:
        _fail(src, fp, f"expected {n} numbers, got {a.size}")
    if not np.isfinite(a).all():
        _fail(src, fp, "expected finite numbers")
    return a


def _mat(src, fp, v, rows, cols) -> np.ndarray:
    a = np.asarray(_list(v), dtype=np.float64)
    if a.size != rows * cols:
        _fail(src, fp, f"expected a {rows} x {cols} matrix, got {a.size} numbers")
    a = a.reshape(rows, cols)
    if not np.isfinite(a).all():
        _fail(src, fp, "expected finite numbers")
    return a


def _processing(src, fp, fcns, settings, size) -> tuple[list[int], list[Scaling | None], dict[int, float]]:
    """The rows a processing chain keeps (0-based, in order), the scaling of each original row
    (None where removed) and the constants of the removed rows."""
    fcns = [str(f) for f in _list(fcns)]
    settings = _list(settings)
    if len(settings) != len(fcns):
        _fail(src, f"{fp}.processSettings", f"expected one settings object per process function ({len(fcns)})")
    keep = list(range(size))
    removed: dict[int, float] = {}
    # per original row: x_n = g x + o, and the mapminmax form where that is the whole map
    aff = {r: (1.0, 0.0) for r in keep}
    form: dict[int, Scaling | None] = {r: None for r in keep}
    for k, (f, st) in enumerate(zip(fcns, settings)):
        sfp = f"{fp}.processSettings[{k}]"
        if not isinstance(st, dict):
            _fail(src, sfp, "expected an object")
        if f not in PROCESS:
            _fail(src, f"{fp}.processFcns[{k}]", f"process function {f!r} is not supported; supported: "
                                                 f"{', '.join(PROCESS)}")
        n = len(keep)
        if f == "removeconstantrows":
            kp = [int(i) - 1 for i in _vec(src, f"{sfp}.keep", st.get("keep", []))]
            rm = [int(i) - 1 for i in _vec(src, f"{sfp}.remove", st.get("remove", []))]
            val = _vec(src, f"{sfp}.value", st.get("value", []), len(rm) if rm else 0)
            if sorted(kp + rm) != list(range(n)):
                _fail(src, sfp, f"expected keep and remove to split rows 1..{n}")
            for i, v in zip(rm, val):
                removed[keep[i]] = float(v)
                del aff[keep[i]]
                del form[keep[i]]
            keep = [keep[i] for i in kp]
        elif f == "mapminmax":
            xmin, xmax = _vec(src, f"{sfp}.xmin", st.get("xmin"), n), _vec(src, f"{sfp}.xmax", st.get("xmax"), n)
            ymin, ymax = float(_vec(src, f"{sfp}.ymin", st.get("ymin", -1), 1)[0]), \
                float(_vec(src, f"{sfp}.ymax", st.get("ymax", 1), 1)[0])
            if not ymax > ymin:
                _fail(src, sfp, f"expected ymin < ymax, got {ymin}, {ymax}")
            for i, r in enumerate(keep):
                if not xmax[i] > xmin[i]:
                    _fail(src, f"{sfp}.xmin", f"row {r + 1} has xmin = xmax ({xmin[i]}): a constant row "
                                              f"(put removeconstantrows before mapminmax)")
                g = (ymax - ymin) / (xmax[i] - xmin[i])
                g0, o0 = aff[r]
                aff[r] = (g * g0, g * (o0 - xmin[i]) + ymin)
                form[r] = Scaling("minmax", float(xmin[i]), float(xmax[i]), ymin, ymax) \
                    if (g0, o0) == (1.0, 0.0) and form[r] is None else None
        else:   # mapstd
            xmean, xstd = _vec(src, f"{sfp}.xmean", st.get("xmean"), n), _vec(src, f"{sfp}.xstd", st.get("xstd"), n)
            ymean = float(_vec(src, f"{sfp}.ymean", st.get("ymean", 0), 1)[0])
            ystd = float(_vec(src, f"{sfp}.ystd", st.get("ystd", 1), 1)[0])
            for i, r in enumerate(keep):
                s = xstd[i] if xstd[i] != 0 else 1.0    # mapstd leaves a constant row's spread alone
                g = ystd / s
                g0, o0 = aff[r]
                aff[r] = (g * g0, g * (o0 - xmean[i]) + ymean)
                form[r] = Scaling("std", mean=float(xmean[i] - ymean * s / ystd), std=float(s / ystd)) \
                    if (g0, o0) == (1.0, 0.0) and form[r] is None else None
    scal: list[Scaling | None] = []
    for r in range(size):
        if r in removed:
            scal.append(None)
        elif form.get(r) is not None:
            scal.append(form[r])
        elif aff[r] == (1.0, 0.0):
            scal.append(Scaling())
        else:
            scal.append(Scaling.affine(*aff[r]))
    return keep, scal, removed


def import_matlab_json(path: str | Path) -> Network:
    src = str(path)
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except OSError as exc:
        raise InputError(src, None, f"cannot read: {exc.strerror or exc}") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(src, None, f"expected the JSON that annfw_export_net.m writes: {exc}") from None
    return from_export(doc, src)


def from_export(doc: dict, src: str = "<matlab>") -> Network:
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        _fail(src, "format", f"expected {FORMAT!r} (the JSON annfw_export_net.m writes), got "
                             f"{doc.get('format') if isinstance(doc, dict) else type(doc).__name__!r}")
    try:
        n_inputs, n_layers = int(doc["numInputs"]), int(doc["numLayers"])
        inputs, layers = _list(doc["inputs"]), _list(doc["layers"])
        biases = _list(doc.get("biases"))
        iws, lws, outs = _list(doc.get("inputWeights")), _list(doc.get("layerWeights")), _list(doc.get("outputs"))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(src, str(exc), "missing or malformed field") from None
    if len(inputs) != n_inputs or len(layers) != n_layers or n_layers < 1:
        _fail(src, "inputs/layers", f"expected {n_inputs} inputs and {n_layers} layers")
    sizes = [int(l["size"]) for l in layers]
    L = n_layers
    if len(outs) != 1 or int(outs[0]["layer"]) != L:
        _fail(src, "outputs", f"expected one output, from the last layer ({L}), got "
                              f"{[o.get('layer') for o in outs]}")
    out = outs[0]
    n_out = sizes[-1]
    out_keep, out_scal, out_removed = _processing(src, "outputs[0]", out.get("processFcns"),
                                                  out.get("processSettings"), n_out)
    if out_removed:
        _fail(src, "outputs[0].processSettings", "removeconstantrows removed output rows "
                                                 f"{sorted(r + 1 for r in out_removed)}: constant outputs are not supported")
    # inputs: external ones (x) and open-loop feedback (the outputs, y)
    ext = []          # (input index, first signal number, size, keep, scalings, removed)
    fb_input = None
    n_x = 0
    for j, inp in enumerate(inputs):
        fbo = _list(inp.get("feedbackOutput"))
        if fbo:
            if int(fbo[0]) != L:
                _fail(src, f"inputs[{j}].feedbackOutput", f"expected the output layer {L}, got {fbo[0]}")
            if int(inp["size"]) != n_out:
                _fail(src, f"inputs[{j}].size", f"expected the output's {n_out} elements")
            fb_input = j
            continue
        size = int(inp["size"])
        keep, scal, removed = _processing(src, f"inputs[{j}]", inp.get("processFcns"), inp.get("processSettings"), size)
        ext.append((j, n_x, size, keep, scal, removed))
        n_x += size
    # the chain: layer 1 takes the inputs (and closed-loop feedback), layer i > 1 takes layer i-1 at delay 0
    by_layer = {}
    for w in iws:
        by_layer.setdefault(("iw", int(w["layer"]) - 1, int(w["input"]) - 1), w)
    for w in lws:
        by_layer.setdefault(("lw", int(w["layer"]) - 1, int(w["from"]) - 1), w)
    for (kind, i, frm), w in by_layer.items():
        if kind == "iw" and i != 0:
            _fail(src, "inputWeights", f"layer {i + 1} takes input {frm + 1}: only layer 1 may take inputs")
        if kind == "lw" and not (frm == i - 1 and _list(w["delays"]) in ([0], [0.0])) \
                and not (i == 0 and frm == L - 1):
            _fail(src, "layerWeights", f"layer {i + 1} takes layer {frm + 1} at delays {w['delays']}: expected a "
                                       f"chain (layer i takes layer i-1 at delay 0; narxnet's closed loop: layer 1 "
                                       f"takes the output layer at delays >= 1)")
    cols: list[np.ndarray] = []
    net_inputs: list[tuple[str, int]] = []
    scaling: dict[str, Scaling] = {}
    ranges: dict[str, tuple[float, float]] = {}

    def delays_of(w, fp, feedback):
        d = [int(v) for v in _list(w.get("delays"))]
        if not d or len(set(d)) != len(d) or any(x < 0 for x in d):
            _fail(src, f"{fp}.delays", f"expected distinct delays >= 0, got {w.get('delays')}")
        if feedback and min(d) < 1:
            _fail(src, f"{fp}.delays", f"expected feedback delays >= 1, got {d}")
        return d

    for j, first, size, keep, scal, removed in ext:
        w = by_layer.get(("iw", 0, j))
        if w is None:
            continue
        d = delays_of(w, f"inputWeights[input {j + 1}]", False)
        W = _mat(src, f"inputWeights[input {j + 1}].weights", w["weights"], sizes[0], len(keep) * len(d))
        for r in range(size):
            name = f"x{first + r}"
            if scal[r] is not None:
                scaling[name] = scal[r]
            else:   # a constant row: no weight, a range around its value
                v = removed[r]
                half = 0.05 * max(abs(v), 1.0)
                ranges[name] = (v - half, v + half)
        for bi, lag in enumerate(d):
            block = W[:, bi * len(keep):(bi + 1) * len(keep)]
            for r in range(size):
                net_inputs.append((f"x{first + r}", lag))
                cols.append(block[:, keep.index(r)] if r in keep else np.zeros(sizes[0]))
    if fb_input is not None and ("lw", 0, L - 1) in by_layer:
        _fail(src, "layerWeights", "expected one feedback path: the open-loop feedback input and the closed-loop "
                                   "layer weight are both present")
    fb = by_layer.get(("iw", 0, fb_input)) if fb_input is not None else by_layer.get(("lw", 0, L - 1))
    mode = "none"
    if fb is not None:
        mode = "open" if fb_input is not None else "closed"
        d = delays_of(fb, "feedback weights", True)
        W = _mat(src, "feedback weights", fb["weights"], sizes[0], n_out * len(d))
        if fb_input is not None:   # its processing must be the output's
            inp = inputs[fb_input]
            _, fscal, _ = _processing(src, f"inputs[{fb_input}]", inp.get("processFcns"), inp.get("processSettings"),
                                      n_out)
            for r in range(n_out):
                a, b = fscal[r], out_scal[r]
                if a is None or b is None or a.kind != b.kind or not np.allclose(
                        [a.lo, a.hi, a.a, a.b, a.mean, a.std], [b.lo, b.hi, b.a, b.b, b.mean, b.std], rtol=1e-12):
                    _fail(src, f"inputs[{fb_input}].processSettings", "expected the feedback input's processing "
                                                                      "to be the output's")
        for bi, lag in enumerate(d):
            for r in range(n_out):
                net_inputs.append((f"y{r}", lag))
                cols.append(W[:, bi * n_out + r])
    if not cols:
        _fail(src, "inputWeights", "expected layer 1 to take an input")
    out_mode = str(out.get("feedbackMode", "none"))
    if (mode == "none") != (out_mode in ("none", "")):
        _fail(src, "outputs[0].feedbackMode", f"expected the feedback mode to match the weights ({mode}), got {out_mode!r}")
    for r in range(n_out):
        scaling[f"y{r}"] = out_scal[r]

    dense = []
    for i in range(L):
        tf = str(layers[i].get("transferFcn"))
        if tf not in TRANSFER:
            _fail(src, f"layers[{i}].transferFcn", f"transfer function {tf!r} is not supported; supported: "
                                                   f"{', '.join(TRANSFER)}")
        if i == 0:
            W = np.stack(cols, axis=1)
        else:
            w = by_layer.get(("lw", i, i - 1))
            if w is None:
                _fail(src, "layerWeights", f"expected layer {i + 1} to take layer {i}")
            W = _mat(src, f"layerWeights[{i + 1},{i}].weights", w["weights"], sizes[i], sizes[i - 1])
        bc = _list(doc.get("biasConnect"))
        has_b = bool(bc[i]) if i < len(bc) else True
        b = _vec(src, f"biases[{i}]", biases[i], sizes[i]) if has_b and i < len(biases) and _list(biases[i]) else None
        act = TRANSFER[tf]
        dense.append(Dense(W, b, dict(act) if isinstance(act, dict) else act))
    names = {}
    for key, prefix, count in (("input_names", "x", n_x), ("output_names", "y", n_out)):
        given = _list(doc.get(key))
        if given:
            if len(given) != count:
                _fail(src, key, f"expected {count} names, got {len(given)}")
            names.update({f"{prefix}{i}": str(g) for i, g in enumerate(given)})
    name = re.sub(r"[^A-Za-z0-9_]", "_", str(doc.get("name") or Path(src).stem)).strip("_") or "model"
    if name[0].isdigit():
        name = "m_" + name
    ts = doc.get("sample_time_s")
    notes = []
    if mode != "none":
        notes.append(f"narxnet ({mode} loop): the outputs are fed back at lags {sorted({l for s, l in net_inputs if s.startswith('y')})}; "
                     + ("free run in the C, as the closed loop" if mode == "closed" else
                        "one step ahead with NAME_set_last_output(measured y) before each step, as the open loop"))
    if ranges:
        notes.append("removeconstantrows dropped input(s) " + ", ".join(sorted(ranges)) + ": they get zero weights")
    net = Network("matlab", src, dense, n_x, n_out, inputs=net_inputs, scaling=scaling, dtype="float64",
                  notes=notes, names=names, name=name,
                  sample_time_s=float(ts) if isinstance(ts, (int, float)) and math.isfinite(ts) else None)
    net.ranges = ranges
    return net
