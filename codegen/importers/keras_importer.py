"""Keras files -> :class:`Network`, read as files: zip, JSON and HDF5 (h5py), no TensorFlow or Keras.

* Keras 3 ``.keras``: a zip of ``config.json`` and ``model.weights.h5``
  (``layers/<name>/vars/<i>``);
* the legacy ``.h5`` of tf.keras 2 and Keras 3: the ``model_config`` attribute and the
  ``model_weights`` group (``model_weights/<layer>`` with its ``weight_names``).

The model is a Sequential, or a Functional model that is a linear chain.  Dense
layers carry their activation or are followed by Activation, ReLU or LeakyReLU
layers; Normalization and Rescaling before the first Dense become the inputs'
scaling; InputLayer, Dropout, Flatten of an [N, n] input and Identity pass through.
A softmax output activation is stripped (the network computes the logits).
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path

import numpy as np

from annfw.errors import InputError

from .document import Dense, Network, Scaling, compose_activations

PASS_THROUGH = {"InputLayer", "Dropout", "Identity", "Flatten", "GaussianNoise", "GaussianDropout", "AlphaDropout",
                "ActivityRegularization", "SpatialDropout1D"}
SUPPORTED = ("Dense, Activation, ReLU, LeakyReLU, Normalization and Rescaling (before the first Dense), "
             "InputLayer, Dropout, Flatten; activations relu, sigmoid, tanh, linear, leaky_relu, relu6, hard_tanh, "
             "softmax (output only, stripped)")


def _h5py(src):
    try:
        import h5py
    except ImportError:  # pragma: no cover - the import extra brings it
        raise InputError(src, None, "reading Keras files needs h5py: pip install 'annfw[import]'") from None
    return h5py


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.ndarray) and v.shape == ():
        return _text(v.item())
    return str(v)


def import_keras(path: str | Path) -> Network:
    src = str(path)
    p = Path(path)
    h5py = _h5py(src)
    if zipfile.is_zipfile(p):
        with zipfile.ZipFile(p) as z:
            names = z.namelist()
            if "config.json" not in names or "model.weights.h5" not in names:
                raise InputError(src, None, f"expected a Keras 3 .keras zip with config.json and model.weights.h5, "
                                            f"got {', '.join(names)}")
            cfg = json.loads(z.read("config.json"))
            weights_raw = z.read("model.weights.h5")
        with h5py.File(io.BytesIO(weights_raw), "r") as f:
            return _build(src, cfg, _keras3_weights(f), keras_version=3)
    try:
        f = h5py.File(p, "r")
    except OSError as exc:
        raise InputError(src, None, f"expected a Keras .keras zip or a legacy .h5 file: {exc}") from None
    with f:
        if "model_config" not in f.attrs:
            raise InputError(src, "model_config", "expected a legacy Keras .h5 with a model_config attribute (a whole "
                                                  "model saved with model.save, not save_weights)")
        cfg = json.loads(_text(f.attrs["model_config"]))
        if "model_weights" not in f:
            raise InputError(src, "model_weights", "expected the model_weights group")
        return _build(src, cfg, _legacy_weights(f["model_weights"]), keras_version=2)


def _keras3_weights(f) -> dict[str, list[tuple[str, np.ndarray]]]:
    """layer name -> [(variable index, array)] of a Keras 3 model.weights.h5.

    The groups are ``layers/<snake_case class name>[_k]`` in the model's layer order; their
    ``vars`` group names the layer (attribute ``name``).  A group without that attribute
    is keyed ``@<group>`` and found through :func:`_keras3_key`."""
    out: dict[str, list[tuple[str, np.ndarray]]] = {}
    root = f["layers"] if "layers" in f else f
    for key in root:
        g = root[key]
        if "vars" in g:
            v = g["vars"]
            arrays = [(k, np.asarray(v[k])) for k in sorted(v, key=int)]
            out["@" + key] = arrays
            if "name" in v.attrs:
                out[_text(v.attrs["name"])] = arrays
    return out


def _snake(name: str) -> str:
    """keras.src.utils.naming.to_snake_case."""
    import re
    name = re.sub(r"\W+", "", name)
    name = re.sub("(.)([A-Z][a-z]+)", r"\1_\2", name)
    return re.sub("([a-z])([A-Z])", r"\1_\2", name).lower()


def _keras3_keys(layers_cfg, sequential: bool) -> dict[str, str]:
    """layer name -> its group in model.weights.h5 (Keras 3's container naming)."""
    used: dict[str, int] = {}
    keys = {}
    for i, layer in enumerate(layers_cfg):
        if sequential and layer.get("class_name") == "InputLayer":
            continue
        base = _snake(layer.get("class_name", ""))
        if base in used:
            used[base] += 1
            key = f"{base}_{used[base]}"
        else:
            used[base] = 0
            key = base
        keys[(layer.get("config") or {}).get("name", f"#{i}")] = "@" + key
    return keys


def _legacy_weights(mw) -> dict[str, list[tuple[str, np.ndarray]]]:
    out = {}
    names = [_text(n) for n in mw.attrs.get("layer_names", list(mw))]
    for name in names:
        if name not in mw:
            continue
        g = mw[name]
        wn = [_text(w) for w in g.attrs.get("weight_names", [])]
        out[name] = [(w.split("/")[-1].split(":")[0], np.asarray(g[w])) for w in wn]
    return out


def _chain(src, cfg) -> tuple[list[dict], str]:
    """The model's layers in order, checked to be a linear chain."""
    cls = cfg.get("class_name")
    conf = cfg.get("config", {})
    layers = conf.get("layers") if isinstance(conf, dict) else None
    if cls not in ("Sequential", "Functional", "Model") or not isinstance(layers, list):
        raise InputError(src, "config.class_name", f"expected a Sequential or Functional model, got {cls!r}")
    name = conf.get("name") or "model"
    if cls == "Sequential":
        return layers, name
    # Functional: each layer's one inbound node is the layer before it
    prev = None
    for i, layer in enumerate(layers):
        inbound = _inbound(layer)
        lname = layer.get("config", {}).get("name") or layer.get("name")
        if layer.get("class_name") == "InputLayer":
            if i != 0:
                raise InputError(src, f"layers[{i}]", "expected one input (a linear chain of layers)")
        elif inbound != [prev]:
            raise InputError(src, f"layers[{i}] ({lname})", f"expected a linear chain: this layer's input is "
                                                              f"{inbound}, the layer before it is {prev!r}")
        prev = lname
    outs = conf.get("output_layers")
    if outs is not None:
        outs = [o[0] for o in outs] if outs and isinstance(outs[0], list) else [outs[0]]
        if outs != [prev]:
            raise InputError(src, "output_layers", f"expected the last layer {prev!r} as the one output, got {outs}")
    return layers, name


def _inbound(layer) -> list:
    nodes = layer.get("inbound_nodes") or []
    if len(nodes) > 1:
        return ["<shared layer>"]
    if not nodes:
        return []
    node = nodes[0]
    names = []
    if isinstance(node, dict):        # Keras 3: {"args": [keras_tensor...], "kwargs": {}}
        def walk(v):
            if isinstance(v, dict):
                if v.get("class_name") == "__keras_tensor__":
                    names.append(v["config"]["keras_history"][0])
                else:
                    for x in v.values():
                        walk(x)
            elif isinstance(v, list):
                for x in v:
                    walk(x)
        walk(node.get("args", []))
    else:                             # tf.keras 2: [[name, node_index, tensor_index, kwargs], ...]
        names = [n[0] for n in node]
    return names


def _activation_name(act) -> str | None:
    if act is None:
        return "linear"
    if isinstance(act, dict):         # Keras 3 serialised function
        cfg = act.get("config")
        return cfg if isinstance(cfg, str) else act.get("class_name")
    return str(act)


def _activation(src, fp, act, is_last):
    name = _activation_name(act)
    table = {"linear": "linear", "relu": "relu", "sigmoid": "sigmoid", "tanh": "tanh",
             "relu6": {"type": "clip", "min": 0.0, "max": 6.0},
             "hard_tanh": {"type": "clip", "min": -1.0, "max": 1.0},
             "leaky_relu": {"type": "leaky_relu", "alpha": 0.2}}      # Keras 3's default negative slope
    if name in table:
        return table[name], None
    if name == "softmax" and is_last:
        return "linear", "softmax"
    raise InputError(src, fp, f"activation {name!r} is not supported; supported: {SUPPORTED}")


def _vars(weights, lname, src, want: list[str]) -> list[np.ndarray]:
    got = weights.get(lname)
    if got is None and "@keys" in weights:
        got = weights.get(weights["@keys"].get(lname, ""))
    if got is None:
        raise InputError(src, f"weights of {lname}", "missing from the weights file")
    named = {k: v for k, v in got}
    if all(w in named for w in want):
        return [named[w] for w in want]
    arrays = [v for _, v in got]             # Keras 3: vars/0, vars/1, ... in creation order
    if len(arrays) < len(want):
        raise InputError(src, f"weights of {lname}", f"expected {', '.join(want)}, got {len(arrays)} array(s)")
    return arrays[:len(want)]


def _build(src, cfg, weights, keras_version) -> Network:
    layers_cfg, model_name = _chain(src, cfg)
    if keras_version == 3:
        weights = dict(weights)
        weights["@keys"] = _keras3_keys(layers_cfg, cfg.get("class_name") == "Sequential")
    dense: list[Dense] = []
    scaling: list[tuple[float, float]] | None = None     # per feature x_n = g x + o
    n_in = None
    notes: list[str] = []
    classifier = None
    last_dense = max((i for i, l in enumerate(layers_cfg) if l.get("class_name") == "Dense"), default=None)
    if last_dense is None:
        raise InputError(src, "layers", "expected at least one Dense layer")
    input_name = None
    for i, layer in enumerate(layers_cfg):
        cls = layer.get("class_name")
        conf = layer.get("config", {}) or {}
        lname = conf.get("name", f"#{i}")
        fp = f"layers[{i}] ({lname}, {cls})"
        shape = conf.get("batch_shape") or conf.get("batch_input_shape")
        if shape is not None and n_in is None:
            if len(shape) != 2 or shape[1] is None:
                raise InputError(src, fp, f"expected an input of shape [N, n], got {shape}")
            n_in = int(shape[1])
            if cls == "InputLayer":
                input_name = lname
        if n_in is None and layer.get("build_config", {}).get("input_shape"):
            bs = layer["build_config"]["input_shape"]
            if len(bs) == 2 and bs[1] is not None:
                n_in = int(bs[1])
        after_last = i > last_dense
        if cls in PASS_THROUGH:
            continue
        if cls in ("Normalization", "Rescaling"):
            if dense:
                raise InputError(src, fp, "expected Normalization and Rescaling only before the first Dense layer "
                                          "(they become the inputs' scaling)")
            g, o = _scaling_layer(src, fp, cls, conf, weights, lname, n_in)
            if scaling is None:
                scaling = list(zip(g, o))
            else:
                scaling = [(gg * g2, o2 * gg + oo) for (g2, o2), gg, oo in zip(scaling, g, o)]
            if n_in is None:
                n_in = len(g)
            continue
        if cls == "Dense":
            use_bias = conf.get("use_bias", True)
            want = ["kernel", "bias"] if use_bias else ["kernel"]
            arrs = _vars(weights, lname, src, want)
            k = np.asarray(arrs[0], dtype=np.float64)
            if k.ndim != 2:
                raise InputError(src, fp, f"expected a 2-D kernel, got shape {list(k.shape)}")
            b = np.asarray(arrs[1], dtype=np.float64) if use_bias else None
            if n_in is None:
                n_in = k.shape[0]
            act, cl = _activation(src, f"{fp}.activation", conf.get("activation"), i == last_dense)
            if cl:
                classifier = cl
                notes.append(f"stripped the output activation softmax of {lname}: the network computes the logits")
            dense.append(Dense(k.T, b, act))
            continue
        if cls in ("Activation", "ReLU", "LeakyReLU"):
            if not dense:
                raise InputError(src, fp, "expected an activation layer after a Dense layer")
            prev = dense[-1].activation
            if cls == "Activation":
                act, cl = _activation(src, f"{fp}.activation", conf.get("activation"), after_last or i == len(layers_cfg) - 1)
                if cl:
                    classifier = cl
                    notes.append(f"stripped the output activation softmax ({lname}): the network computes the logits")
            elif cls == "LeakyReLU":
                alpha = conf.get("negative_slope", conf.get("alpha", 0.3))
                act = {"type": "leaky_relu", "alpha": float(alpha)}
            else:
                act = _relu_layer(src, fp, conf)
            merged = compose_activations(prev, act)
            if merged is None:
                raise InputError(src, fp, f"{act!r} after {prev!r} on one Dense layer is not supported "
                                          f"(one activation per Dense; relu and clips combine)")
            dense[-1].activation = merged
            continue
        raise InputError(src, fp, f"layer {cls} is not supported; supported: {SUPPORTED}")
    if n_in is None:
        raise InputError(src, "layers", "cannot tell the number of inputs")
    sc = {}
    if scaling is not None:
        if len(scaling) != n_in:
            raise InputError(src, "Normalization/Rescaling", f"expected {n_in} features, got {len(scaling)}")
        for j, (g, o) in enumerate(scaling):
            sc[f"x{j}"] = Scaling.affine(g, o)
    import re
    name = re.sub(r"[^A-Za-z0-9_]", "_", model_name) or "model"
    if name[0].isdigit():
        name = "m_" + name
    del input_name
    try:
        return Network("keras", src, dense, n_in, dense[-1].weights.shape[0], scaling=sc, dtype="float32",
                       notes=notes, classifier=classifier, name=name)
    except ValueError as exc:
        raise InputError(src, "layers", f"the Dense layers do not chain: {exc}") from None


def _relu_layer(src, fp, conf):
    mx = conf.get("max_value")
    slope = float(conf.get("negative_slope", 0.0) or 0.0)
    thr = float(conf.get("threshold", 0.0) or 0.0)
    if thr != 0.0:
        raise InputError(src, fp, f"ReLU(threshold={thr}) is not supported (threshold 0 only)")
    if mx is None:
        return "relu" if slope == 0 else {"type": "leaky_relu", "alpha": slope}
    if slope != 0:
        raise InputError(src, fp, "ReLU with both max_value and negative_slope is not supported")
    return {"type": "clip", "min": 0.0, "max": float(mx)}


def _scaling_layer(src, fp, cls, conf, weights, lname, n_in):
    """Per-feature (gain, offset) of a Normalization or Rescaling layer."""
    if cls == "Rescaling":
        scale = np.atleast_1d(np.asarray(conf.get("scale", 1.0), dtype=np.float64)).reshape(-1)
        offset = np.atleast_1d(np.asarray(conf.get("offset", 0.0), dtype=np.float64)).reshape(-1)
        n = max(len(scale), len(offset), n_in or 1)
        if len(scale) not in (1, n) or len(offset) not in (1, n):
            raise InputError(src, fp, f"expected a scale and offset per feature ({n}) or one for all")
        return np.broadcast_to(scale, (n,)), np.broadcast_to(offset, (n,))
    if conf.get("invert"):
        raise InputError(src, fp, "Normalization(invert=True) is not supported")
    axis = conf.get("axis", -1)
    if axis not in (-1, [-1], (-1,), 1, [1]):
        raise InputError(src, fp, f"expected Normalization over the last axis, got axis={axis}")
    if conf.get("mean") is not None and conf.get("variance") is not None:
        mean = np.asarray(conf["mean"], dtype=np.float64).reshape(-1)
        var = np.asarray(conf["variance"], dtype=np.float64).reshape(-1)
    else:
        mean, var = (np.asarray(a, dtype=np.float64).reshape(-1)
                     for a in _vars(weights, lname, src, ["mean", "variance"]))
    std = np.maximum(np.sqrt(var.astype(np.float32)).astype(np.float64), 1e-7)   # Keras: max(sqrt(var), epsilon)
    n = max(len(mean), n_in or 1)
    mean, std = np.broadcast_to(mean, (n,)), np.broadcast_to(std, (n,))
    return 1.0 / std, -mean / std
