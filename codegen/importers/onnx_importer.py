"""ONNX graphs of dense networks -> :class:`Network` (the ``onnx`` package, no runtime).

Accepted: the chain of nodes that torch.onnx.export writes for an ``nn.Sequential`` of
``Linear`` layers and activations, skl2onnx for MLPRegressor and MLPClassifier,
tf2onnx and Keras: Gemm (any transA, transB, alpha, beta), MatMul + Add; Tanh,
Sigmoid, Relu, Clip, LeakyRelu, Identity; Cast to a float type, Constant, Transpose
of a matrix, and Reshape or Flatten that keep an [N, n] tensor; default-domain opsets
11 to 21.  A classifier head after the chain (Softmax, ArgMax, ZipMap, the label
lookup and Cast skl2onnx writes) is stripped with a note; the network then computes
the logits.  Anything else is an InputError naming the node.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from annfw.errors import InputError

from .document import Dense, Network, Scaling, compose_activations

OPSETS = (11, 21)
CHAIN_OPS = ("Scaler", "Gemm", "MatMul", "Add", "Sub", "Mul", "Div", "Tanh", "Sigmoid", "Relu", "Clip", "LeakyRelu", "Identity", "Cast",
             "Reshape", "Flatten", "Transpose")
SUPPORTED = ("Scaler (ai.onnx.ml), Gemm (any transA/transB/alpha/beta), MatMul + Add, Sub/Mul/Div by a "
             "per-feature constant, Tanh, Sigmoid, Relu, Clip, LeakyRelu, "
             "Identity, Cast (to float), Constant, Transpose [1, 0], Reshape/Flatten of an [N, n] tensor; "
             "a classifier head (Softmax, ArgMax, ZipMap, label Cast) after the last layer is stripped")
# what a classifier head may hold once the chain ends
HEAD_OPS = {"Softmax", "LogSoftmax", "ArgMax", "ZipMap", "Cast", "ArrayFeatureExtractor", "Concat", "Sub",
            "Reshape", "Identity", "Flatten", "Squeeze", "Unsqueeze", "Gather", "Shape", "Constant", "Sigmoid",
            "Mul", "Add", "Div", "Normalizer", "Greater", "Where", "Max", "ReduceMax", "Exp", "ReduceSum",
            "LabelEncoder", "Transpose"}
HEAD_MARKS = {"Softmax", "LogSoftmax", "ArgMax", "ZipMap", "ArrayFeatureExtractor"}
FLOAT_TYPES = {1, 10, 11, 16}   # FLOAT, FLOAT16, DOUBLE, BFLOAT16


def _fail(path, node, expected):
    raise InputError(path, node, expected)


def _node_name(node, i) -> str:
    return f"node {node.name or '#' + str(i)} ({node.op_type})"


def load_onnx(path: str | Path):
    try:
        import onnx
    except ImportError:  # pragma: no cover - the import extra brings it
        raise InputError(str(path), None, "reading ONNX needs the onnx package: pip install 'annfw[import]'") from None
    try:
        return onnx.load(str(path))
    except FileNotFoundError:
        raise InputError(str(path), None, "no such file") from None
    except Exception as exc:  # noqa: BLE001 - any decode error of a bad file
        raise InputError(str(path), None, f"expected an ONNX model: {exc}") from None


def import_onnx(path: str | Path, model=None) -> Network:
    """Read an ONNX file (or an already loaded ``onnx.ModelProto``) into a :class:`Network`."""
    import onnx
    from onnx import numpy_helper

    src = str(path)
    model = model if model is not None else load_onnx(path)
    opset_notes = []
    for op in model.opset_import:
        if op.domain in ("", "ai.onnx"):
            if op.version < OPSETS[0]:
                _fail(src, "opset_import", f"expected a default-domain opset from {OPSETS[0]} to {OPSETS[1]}, "
                                           f"got {op.version}")
            if op.version > OPSETS[1]:
                opset_notes.append(f"opset {op.version} is newer than the {OPSETS[0]}-{OPSETS[1]} annfw is tested on; "
                                   f"the ops it reads have the same float semantics there")
    g = model.graph
    consts: dict[str, np.ndarray] = {t.name: numpy_helper.to_array(t) for t in g.initializer}
    for n in g.node:                       # Constant nodes: Clip bounds, Reshape shapes, weights
        if n.op_type == "Constant":
            attrs = {a.name: a for a in n.attribute}
            if "value" in attrs:
                consts[n.output[0]] = numpy_helper.to_array(attrs["value"].t)
            elif "value_float" in attrs:
                consts[n.output[0]] = np.asarray(attrs["value_float"].f, dtype=np.float32)
            elif "value_floats" in attrs:
                consts[n.output[0]] = np.asarray(list(attrs["value_floats"].floats), dtype=np.float32)
            elif "value_int" in attrs:
                consts[n.output[0]] = np.asarray(attrs["value_int"].i, dtype=np.int64)
            elif "value_ints" in attrs:
                consts[n.output[0]] = np.asarray(list(attrs["value_ints"].ints), dtype=np.int64)
    folded = _fold_constants(g, consts)
    data_inputs = [i for i in g.input if i.name not in consts]
    if len(data_inputs) != 1:
        _fail(src, "graph.input", f"expected one input tensor [N, n], got {len(data_inputs)} "
                                  f"({', '.join(i.name for i in data_inputs)})")
    x = data_inputs[0]
    tt = x.type.tensor_type
    dims = [d.dim_value if d.HasField("dim_value") else None for d in tt.shape.dim]
    if len(dims) != 2 or dims[1] is None:
        _fail(src, f"graph.input {x.name}", f"expected a tensor [N, n] with a fixed n, got shape {dims}")
    if tt.elem_type not in FLOAT_TYPES:
        _fail(src, f"graph.input {x.name}", f"expected a float tensor, got element type "
                                           f"{onnx.TensorProto.DataType.Name(tt.elem_type)}")
    n_in = dims[1]
    dtype = "float64" if tt.elem_type == 11 else "float32"

    consumers: dict[str, list[int]] = {}
    for i, n in enumerate(g.node):
        for name in n.input:
            if name:
                consumers.setdefault(name, []).append(i)
    outputs = {o.name for o in g.output}

    def const(node, i, k, what):
        name = node.input[k] if k < len(node.input) else ""
        if not name:
            return None
        if name in consts:
            return consts[name]
        # an Identity of a constant
        _fail(src, _node_name(node, i), f"expected {what} ({name}) to be an initializer or Constant; supported: {SUPPORTED}")

    # The chain: an affine map pending since the last activation, A (k x n0) and c (k).
    layers: list[Dense] = []
    width = n_in
    A = np.eye(width)
    c = np.zeros(width)
    pending = False          # a weight or bias since the last activation
    transposed = False       # the flowing tensor is [n, N]
    cur = x.name
    chain: set[int] = set()
    last_act_node = None
    scaling: dict = {}
    notes: list[str] = list(opset_notes)
    act_names = {"Tanh": "tanh", "Sigmoid": "sigmoid", "Relu": "relu"}

    def finish(activation):
        nonlocal A, c, pending, width
        layers.append(Dense(A.copy(), c.copy(), activation))
        width = A.shape[0]
        A, c, pending = np.eye(width), np.zeros(width), False

    def bias_vec(b, node, i, out):
        b = np.asarray(b, dtype=np.float64)
        if transposed:
            ok = b.size == 1 or b.shape in ((out, 1), (1, 1))
        else:
            ok = b.size == 1 or b.shape in ((out,), (1, out))
        if not ok:
            _fail(src, _node_name(node, i), f"expected a constant broadcast over the batch (one value per feature, {out}), "
                                            f"got shape {list(b.shape)}")
        return np.broadcast_to(b.reshape(-1), (out,)).astype(np.float64)

    while True:
        users = consumers.get(cur, [])
        if len(users) != 1:
            break
        i = users[0]
        node = g.node[i]
        op = node.op_type
        if op not in CHAIN_OPS or node.domain not in (("ai.onnx.ml",) if op == "Scaler" else ("", "ai.onnx")):
            break
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        data_pos = [k for k, nm in enumerate(node.input) if nm == cur]
        if len(data_pos) != 1:
            _fail(src, _node_name(node, i), f"expected the layer input once among its inputs; supported: {SUPPORTED}")
        k = data_pos[0]
        if op in ("Gemm", "MatMul") and not layers and pending and not scaling:
            # per-feature scaling before the first layer (skl2onnx's Scaler or Mul + Add, a Sub + Div
            # normalisation) becomes the inputs' scaling, as the framework applied it
            if np.count_nonzero(A - np.diag(np.diag(A))) == 0 and np.all(np.diag(A) != 0):
                scaling = {f"x{j}": Scaling.affine(float(A[j, j]), float(c[j])) for j in range(n_in)}
                A, c, pending = np.eye(n_in), np.zeros(n_in), False
        if op == "Gemm":
            alpha, beta = float(attrs.get("alpha", 1.0)), float(attrs.get("beta", 1.0))
            ta, tb = int(attrs.get("transA", 0)), int(attrs.get("transB", 0))
            if k == 0:       # data is A: A' must be [N, n]
                if transposed != bool(ta):
                    _fail(src, _node_name(node, i), "expected the layer input as [N, n] after transA")
                B = const(node, i, 1, "B")
                if B is not None and B.dtype != np.float64:
                    dtype = "float32"
                B = np.asarray(B, dtype=np.float64)
                Bp = B.T if tb else B                     # [n, out]
                W = alpha * Bp.T
                transposed = False
            elif k == 1:     # data is B: B' must be [n, N]; Y = alpha A' B' is [out, N]
                if transposed == bool(tb):
                    _fail(src, _node_name(node, i), "expected the layer input as [n, N] after transB")
                Am = const(node, i, 0, "A")
                if Am is not None and Am.dtype != np.float64:
                    dtype = "float32"
                Am = np.asarray(Am, dtype=np.float64)
                W = alpha * (Am.T if ta else Am)          # [out, n]
                transposed = True
            else:
                _fail(src, _node_name(node, i), "expected the layer input as A or B")
            if W.ndim != 2 or W.shape[1] != A.shape[0]:
                _fail(src, _node_name(node, i), f"expected weights for {A.shape[0]} inputs, got shape {list(W.shape)}")
            C = const(node, i, 2, "C")
            b = np.zeros(W.shape[0]) if C is None else beta * bias_vec(C, node, i, W.shape[0])
            A, c = W @ A, W @ c + b
            pending = True
        elif op == "MatMul":
            M = const(node, i, 1 - k, "the weight matrix")
            if M is not None and M.dtype != np.float64:
                dtype = "float32"
            M = np.asarray(M, dtype=np.float64)
            if M.ndim != 2:
                _fail(src, _node_name(node, i), f"expected a 2-D weight matrix, got shape {list(M.shape)}")
            if k == 0 and not transposed:
                W = M.T
            elif k == 1 and transposed:
                W = M
            else:
                _fail(src, _node_name(node, i), "expected x @ W on [N, n] (or W @ x on [n, N])")
            if W.shape[1] != A.shape[0]:
                _fail(src, _node_name(node, i), f"expected weights for {A.shape[0]} inputs, got shape {list(M.shape)}")
            A, c = W @ A, W @ c
            pending = True
        elif op == "Scaler":     # ai.onnx.ml Scaler (skl2onnx's StandardScaler): (x - offset) * scale
            off = np.asarray(attrs.get("offset", [0.0]), dtype=np.float64).reshape(-1)
            scl = np.asarray(attrs.get("scale", [1.0]), dtype=np.float64).reshape(-1)
            w = A.shape[0]
            if transposed or off.size not in (1, w) or scl.size not in (1, w):
                _fail(src, _node_name(node, i), f"expected a Scaler of {w} features on [N, {w}]")
            off, scl = np.broadcast_to(off, (w,)), np.broadcast_to(scl, (w,))
            A, c = scl[:, None] * A, scl * (c - off)
            pending = True
            dtype = "float32"
        elif op == "Add":
            b = const(node, i, 1 - k, "the bias")
            c = c + bias_vec(b, node, i, A.shape[0])
            pending = True
        elif op == "Sub":        # x - b, or b - x
            b = bias_vec(const(node, i, 1 - k, "the constant"), node, i, A.shape[0])
            A, c = (A, c - b) if k == 0 else (-A, b - c)
            pending = True
        elif op in ("Mul", "Div"):   # a per-feature scale (skl2onnx's MinMaxScaler, a normalisation)
            if op == "Div" and k != 0:
                _fail(src, _node_name(node, i), "expected x / constant (a constant divided by the layer input is "
                                                "not affine)")
            gain = bias_vec(const(node, i, 1 - k, "the scale"), node, i, A.shape[0])
            if op == "Div":
                gain = 1.0 / gain
            A, c = gain[:, None] * A, gain * c
            pending = True
        elif op in act_names or op in ("Clip", "LeakyRelu"):
            if op == "Clip":
                lo = attrs.get("min") if len(node.input) < 2 else const(node, i, 1, "the Clip minimum")
                hi = attrs.get("max") if len(node.input) < 3 else const(node, i, 2, "the Clip maximum")
                lo = None if lo is None else float(np.asarray(lo).reshape(-1)[0])
                hi = None if hi is None else float(np.asarray(hi).reshape(-1)[0])
                if lo is not None and hi is not None and np.isfinite(lo) and np.isfinite(hi):
                    if not lo < hi:
                        _fail(src, _node_name(node, i), f"expected Clip min < max, got {lo}, {hi}")
                    act = {"type": "clip", "min": lo, "max": hi}
                elif lo == 0.0 and (hi is None or hi == np.inf):
                    act = "relu"
                else:
                    _fail(src, _node_name(node, i), f"expected Clip with finite min and max, or min 0 and no max "
                                                    f"(relu), got min {lo} max {hi}")
            elif op == "LeakyRelu":
                act = {"type": "leaky_relu", "alpha": float(attrs.get("alpha", 0.01))}
            else:
                act = act_names[op]
            merged = compose_activations(layers[-1].activation, act) if layers and not pending else None
            if merged is not None:
                layers[-1].activation = merged      # e.g. Relu then Clip(0, 6): one clip
            else:
                finish(act)
            last_act_node = i
        elif op == "Identity":
            pass
        elif op == "Cast":
            if int(attrs.get("to", 0)) not in FLOAT_TYPES:
                break          # the label Cast of a classifier head
            if int(attrs["to"]) != 11:
                dtype = "float32"
        elif op == "Transpose":
            perm = list(attrs.get("perm", [1, 0]))
            if perm != [1, 0]:
                _fail(src, _node_name(node, i), f"expected perm [1, 0] of a matrix, got {perm}")
            transposed = not transposed
        elif op == "Flatten":
            if transposed or int(attrs.get("axis", 1)) != 1:
                _fail(src, _node_name(node, i), "expected Flatten(axis=1) of an [N, n] tensor")
        elif op == "Reshape":
            shape = const(node, i, 1, "the shape")
            shape = [int(v) for v in np.asarray(shape).reshape(-1)]
            width_now = A.shape[0]
            ok = not transposed and ((len(shape) == 2 and ((shape[0] in (-1, 0) and shape[1] == width_now)
                                                          or shape == [0, -1]))
                                     or (width_now == 1 and shape == [-1]))
            if not ok and shape == [-1, 1] and node.output[0] in outputs and not consumers.get(node.output[0]):
                # skl2onnx's multi-output MLPRegressor: the [N, m] outputs flattened row by row to [N m, 1]
                ok = True
                notes.append(f"the graph's last node {node.name or 'Reshape'} flattens the {width_now} outputs row by "
                             f"row to [N*{width_now}, 1] (as skl2onnx writes a multi-output MLPRegressor); "
                             f"annfw keeps them as {width_now} outputs")
            if not ok:
                _fail(src, _node_name(node, i), f"expected a Reshape of [N, {width_now}] to [N, {width_now}] "
                                                f"(shape [-1, {width_now}]), got shape {shape}")
        chain.add(i)
        if len(node.output) != 1:
            _fail(src, _node_name(node, i), "expected one output")
        cur = node.output[0]

    if transposed:
        _fail(src, "graph", f"expected the network's output as [N, m], the chain ends on a transposed tensor at {cur}")

    # What follows the chain: nothing, or a classifier head.
    rest = [(i, n) for i, n in enumerate(g.node) if i not in chain and n.op_type != "Constant" and i not in folded]
    classifier = None
    if rest:
        ops = {n.op_type for _, n in rest}
        bad = [(i, n) for i, n in rest if n.op_type not in HEAD_OPS]
        if bad or not (ops & HEAD_MARKS):
            i, n = bad[0] if bad else rest[0]
            _fail(src, _node_name(n, i), f"op {n.op_type} is not supported; supported: {SUPPORTED}")
        stripped = [n for _, n in rest]
        if last_act_node is not None and g.node[last_act_node].op_type == "Sigmoid" \
                and g.node[last_act_node].output[0] == cur and not pending:
            # a binary classifier: the logistic is the head's, the logit is the network's output
            layers[-1].activation = "linear"
            stripped.insert(0, g.node[last_act_node])
            classifier = "logistic"
        else:
            classifier = "softmax" if "Softmax" in ops or "LogSoftmax" in ops else "logistic" if "Sigmoid" in ops else None
        notes.append("stripped the classifier head: " + ", ".join(
            f"{n.op_type}{' ' + n.name if n.name else ''}" for n in stripped) + "; the network computes the logits")
    elif cur not in outputs:
        _fail(src, "graph.output", f"expected the last node's output {cur} among the graph outputs")
    if pending or not layers:
        finish("linear")
    n_out = layers[-1].weights.shape[0]
    return Network("onnx", src, layers, n_in, n_out, scaling=scaling, dtype=dtype, notes=notes, classifier=classifier,
                   name=_c_name(Path(src).stem))


def _fold_constants(g, consts: dict) -> set[int]:
    """Nodes on constants only (an Identity, Transpose, Cast, Reshape, Squeeze or Unsqueeze of a weight, as
    some exporters write them): their outputs join ``consts``; returns their indices."""
    import onnx
    from onnx import helper

    done: set[int] = set()
    for i, n in enumerate(g.node):
        if n.op_type == "Constant" or not n.input or not all(x in consts or not x for x in n.input):
            continue
        a = {x.name: helper.get_attribute_value(x) for x in n.attribute}
        v = consts[n.input[0]]
        try:
            if n.op_type == "Identity":
                out = v
            elif n.op_type == "Transpose":
                out = np.transpose(v, a.get("perm"))
            elif n.op_type == "Cast":
                out = v.astype(onnx.helper.tensor_dtype_to_np_dtype(int(a["to"])))
            elif n.op_type == "Reshape":
                shape = [int(x) for x in consts[n.input[1]].reshape(-1)]
                shape = [v.shape[k] if d == 0 else d for k, d in enumerate(shape)]
                out = v.reshape(shape)
            elif n.op_type in ("Squeeze", "Unsqueeze"):
                axes = a.get("axes")
                if axes is None and len(n.input) > 1 and n.input[1]:
                    axes = [int(x) for x in consts[n.input[1]].reshape(-1)]
                if n.op_type == "Squeeze":
                    out = np.squeeze(v, axis=tuple(axes) if axes is not None else None)
                else:
                    out = v
                    for ax in sorted(axes or []):
                        out = np.expand_dims(out, ax)
            else:
                continue
        except (ValueError, KeyError, TypeError, IndexError):
            continue
        consts[n.output[0]] = np.asarray(out)
        done.add(i)
    return done


def _c_name(stem: str) -> str:
    import re
    s = re.sub(r"[^A-Za-z0-9_]", "_", stem) or "model"
    return s if not s[0].isdigit() else "m_" + s
