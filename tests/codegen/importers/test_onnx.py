"""The ONNX importer on graphs built here with onnx.helper, checked against onnxruntime."""

from __future__ import annotations

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
ort = pytest.importorskip("onnxruntime")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from annfw.codegen.importers import build_document, evaluate, import_file  # noqa: E402
from annfw.codegen.importers.onnx_importer import import_onnx  # noqa: E402
from annfw.errors import InputError  # noqa: E402

from .conftest import share_of_span  # noqa: E402

RNG = np.random.default_rng(42)


def f32(a):
    return np.asarray(a, dtype=np.float32)


def model_of(nodes, inits, n_in, n_out, opset=17, out="y", transposed_in=False, extra_outputs=()):
    shape_in = [n_in, "N"] if transposed_in else ["N", n_in]
    g = helper.make_graph(nodes, "g", [helper.make_tensor_value_info("x", TensorProto.FLOAT, shape_in)],
                          [helper.make_tensor_value_info(out, TensorProto.FLOAT, ["N", n_out]), *extra_outputs],
                          [numpy_helper.from_array(v, k) for k, v in inits.items()])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", opset)])
    m.ir_version = 8
    onnx.checker.check_model(m)
    return m


def ort_run(m, X):
    s = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    return s.run(None, {"x": f32(X)})[0]


def check(m, X, tol=1e-6, transposed_in=False):
    net = import_onnx("g.onnx", m)
    doc = build_document(net, calibration=(X.T if transposed_in else X))
    ref = ort_run(m, X)
    got = evaluate(doc, X.T if transposed_in else X, dtype="float32")
    share = share_of_span(got, ref.reshape(got.shape) if ref.shape == got.shape else ref.T)
    assert share <= tol, share
    return doc


@pytest.mark.parametrize("transA,transB", [(0, 0), (0, 1), (1, 0), (1, 1)])
@pytest.mark.parametrize("alpha,beta", [(1.0, 1.0), (0.5, 2.0), (-1.5, 0.0)])
def test_gemm_every_trans_alpha_beta(transA, transB, alpha, beta):
    """Gemm with the layer input as A: transA = 1 needs it as [n, N]; with transB the weight is [out, n]."""
    n, h, m = 3, 5, 2
    W1 = f32(RNG.normal(size=(h, n)))
    b1 = f32(RNG.normal(size=(h,)))
    W2 = f32(RNG.normal(size=(m, h)))
    inits = {"W1": W1 if transB else W1.T.copy(), "b1": b1, "W2": W2.T.copy(), "b2": f32(RNG.normal(size=(1, m)))}
    nodes = []
    src = "x"
    if transA:       # the input arrives transposed: Transpose, then Gemm(transA=1) undoes it
        nodes.append(helper.make_node("Transpose", ["x"], ["xt"], perm=[1, 0]))
        src = "xt"
    nodes += [helper.make_node("Gemm", [src, "W1", "b1"], ["h"], alpha=alpha, beta=beta, transA=transA, transB=transB),
              helper.make_node("Tanh", ["h"], ["a"]),
              helper.make_node("Gemm", ["a", "W2", "b2"], ["y"])]
    X = RNG.uniform(-2, 2, size=(50, n))
    check(model_of(nodes, inits, n, m), X)


def test_gemm_with_the_input_as_b():
    """Y^T = W X^T + c: the network's data is Gemm's B (transB on [N, n]); the output is transposed back."""
    n, h, m = 4, 6, 3
    W1, c1 = f32(RNG.normal(size=(h, n))), f32(RNG.normal(size=(h, 1)))
    W2, c2 = f32(RNG.normal(size=(n, m)).T.copy()), f32(RNG.normal(size=(m, 1)))
    nodes = [helper.make_node("Gemm", ["W1", "x", "c1"], ["h"], transB=1, alpha=0.7),
             helper.make_node("Sigmoid", ["h"], ["a"]),
             helper.make_node("Gemm", ["W2h", "a", "c2"], ["yt"]),
             helper.make_node("Transpose", ["yt"], ["y"], perm=[1, 0])]
    W2h = f32(RNG.normal(size=(m, h)))
    X = RNG.uniform(-1, 1, size=(40, n))
    check(model_of(nodes, {"W1": W1, "c1": c1, "W2h": W2h, "c2": c2}, n, m), X)
    del W2, c2


@pytest.mark.parametrize("opset", [11, 13, 17, 21])
def test_matmul_add_and_every_activation(opset):
    """MatMul + Add, Relu, LeakyRelu, Clip (bounds as Constant nodes), Identity, Cast, Flatten, Reshape."""
    n = 3
    sizes = [n, 7, 6, 5, 4, 2]
    inits = {}
    nodes = [helper.make_node("Cast", ["x"], ["xc"], to=TensorProto.FLOAT),
             helper.make_node("Flatten", ["xc"], ["x0"], axis=1)]
    cur = "x0"
    acts = [("Relu", {}), ("LeakyRelu", {"alpha": 0.05}), ("Clip", {}), ("Identity", {}), None]
    for i in range(5):
        inits[f"W{i}"] = f32(RNG.normal(size=(sizes[i], sizes[i + 1])))
        inits[f"b{i}"] = f32(RNG.normal(size=(sizes[i + 1],)))
        nodes += [helper.make_node("MatMul", [cur, f"W{i}"], [f"m{i}"]),
                  helper.make_node("Add", [f"m{i}", f"b{i}"], [f"z{i}"])]
        cur = f"z{i}"
        if acts[i]:
            op, at = acts[i]
            ins = [cur]
            if op == "Clip":
                nodes += [helper.make_node("Constant", [], ["lo"], value=numpy_helper.from_array(np.float32(-0.5))),
                          helper.make_node("Constant", [], ["hi"], value=numpy_helper.from_array(np.float32(1.5)))]
                ins += ["lo", "hi"]
            nodes.append(helper.make_node(op, ins, [f"a{i}"], **at))
            cur = f"a{i}"
    nodes += [helper.make_node("Constant", [], ["shape"], value=numpy_helper.from_array(np.array([-1, 2], np.int64))),
              helper.make_node("Reshape", [cur, "shape"], ["y"])]
    X = RNG.uniform(-3, 3, size=(80, n))
    doc = check(model_of(nodes, inits, n, 2, opset=opset), X)
    # Identity is no activation: the last two MatMul + Add are one linear layer
    assert [l["activation"] for l in doc["layers"]] == [
        "relu", {"type": "leaky_relu", "alpha": pytest.approx(0.05)}, {"type": "clip", "min": -0.5, "max": 1.5},
        "linear"]


def test_relu_then_clip_is_one_clip_and_an_input_activation_is_a_layer():
    n = 2
    inits = {"W": f32(RNG.normal(size=(n, 3))), "b": f32(RNG.normal(size=(3,))), "lo": f32(0.0), "hi": f32(6.0),
             "W2": f32(RNG.normal(size=(3, 1)))}
    nodes = [helper.make_node("Relu", ["x"], ["r0"]),
             helper.make_node("MatMul", ["r0", "W"], ["m"]), helper.make_node("Add", ["m", "b"], ["z"]),
             helper.make_node("Relu", ["z"], ["r"]), helper.make_node("Clip", ["r", "lo", "hi"], ["c"]),
             helper.make_node("MatMul", ["c", "W2"], ["y"])]
    X = RNG.uniform(-5, 5, size=(60, n))
    doc = check(model_of(nodes, inits, n, 1), X)
    assert [l["activation"] for l in doc["layers"]] == ["relu", {"type": "clip", "min": 0.0, "max": 6.0}, "linear"]


def test_float64_graph_evaluates_in_float64():
    W = RNG.normal(size=(3, 2))
    g = helper.make_graph([helper.make_node("MatMul", ["x", "W"], ["m"]), helper.make_node("Tanh", ["m"], ["y"])],
                          "g", [helper.make_tensor_value_info("x", TensorProto.DOUBLE, ["N", 3])],
                          [helper.make_tensor_value_info("y", TensorProto.DOUBLE, ["N", 2])],
                          [numpy_helper.from_array(W, "W")])
    m = helper.make_model(g, opset_imports=[helper.make_opsetid("", 15)])
    net = import_onnx("g.onnx", m)
    assert net.dtype == "float64"
    X = RNG.normal(size=(30, 3))
    doc = build_document(net, calibration=X)
    s = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
    ref = s.run(None, {"x": X})[0]
    assert share_of_span(evaluate(doc, X), ref) <= 1e-12


def test_unsupported_node_is_named(tmp_path):
    inits = {"W": f32(RNG.normal(size=(3, 2)))}
    nodes = [helper.make_node("MatMul", ["x", "W"], ["m"]), helper.make_node("Elu", ["m"], ["y"], name="elu_1")]
    p = tmp_path / "elu.onnx"
    onnx.save(model_of(nodes, inits, 3, 2), p)
    with pytest.raises(InputError) as e:
        import_file(p, ranges={"x0": (0, 1), "x1": (0, 1), "x2": (0, 1), "y0": (0, 1), "y1": (0, 1)})
    msg = str(e.value)
    assert "elu_1" in msg and "Elu" in msg and "supported: " in msg and "Gemm" in msg


def test_bad_opset_and_two_inputs_and_a_non_constant_weight(tmp_path):
    inits = {"W": f32(RNG.normal(size=(3, 2)))}
    with pytest.raises(InputError, match="opset"):
        import_onnx("g.onnx", model_of([helper.make_node("MatMul", ["x", "W"], ["y"])], inits, 3, 2, opset=9))
    g = helper.make_graph([helper.make_node("MatMul", ["x", "w"], ["y"])], "g",
                          [helper.make_tensor_value_info("x", TensorProto.FLOAT, ["N", 3]),
                           helper.make_tensor_value_info("w", TensorProto.FLOAT, [3, 2])],
                          [helper.make_tensor_value_info("y", TensorProto.FLOAT, ["N", 2])])
    with pytest.raises(InputError, match="one input tensor"):
        import_onnx("g.onnx", helper.make_model(g, opset_imports=[helper.make_opsetid("", 13)]))
    p = tmp_path / "junk.onnx"
    p.write_bytes(b"not a protobuf at all")
    with pytest.raises(InputError, match="junk.onnx"):
        import_file(p)


def test_classifier_head_is_stripped_with_a_message():
    n, k = 3, 4
    inits = {"W": f32(RNG.normal(size=(n, k))), "b": f32(RNG.normal(size=(k,)))}
    nodes = [helper.make_node("MatMul", ["x", "W"], ["m"]), helper.make_node("Add", ["m", "b"], ["logits"]),
             helper.make_node("Softmax", ["logits"], ["y"], axis=1, name="softmax"),
             helper.make_node("ArgMax", ["y"], ["label"], axis=1, name="argmax")]
    m = model_of(nodes, inits, n, k, extra_outputs=[helper.make_tensor_value_info("label", TensorProto.INT64, ["N", 1])])
    net = import_onnx("clf.onnx", m)
    assert net.classifier == "softmax"
    assert "Softmax softmax" in net.notes[-1] and "ArgMax argmax" in net.notes[-1]
    X = RNG.normal(size=(40, n))
    doc = build_document(net, calibration=X)
    z = evaluate(doc, X, dtype="float32")
    p = np.exp(z - z.max(1, keepdims=True))
    p /= p.sum(1, keepdims=True)
    assert share_of_span(p, ort_run(m, X)) <= 1e-6


def test_torch_sequential_export_when_torch_is_installed(tmp_path):
    torch = pytest.importorskip("torch")
    net = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 6), torch.nn.ReLU(),
                              torch.nn.Linear(6, 4), torch.nn.Sigmoid(), torch.nn.Linear(4, 2))
    p = tmp_path / "seq.onnx"
    torch.onnx.export(net, torch.zeros(1, 3), str(p), input_names=["x"], output_names=["y"],
                      dynamic_axes={"x": {0: "N"}, "y": {0: "N"}}, opset_version=17)
    X = RNG.uniform(-2, 2, size=(50, 3))
    doc = import_file(p, calibration=X)
    with torch.no_grad():
        ref = net(torch.tensor(X, dtype=torch.float32)).numpy()
    assert share_of_span(evaluate(doc, X, dtype="float32"), ref) <= 1e-6


def test_skl2onnx_live(tmp_path):
    """scikit-learn estimators converted here by skl2onnx (regressor, multi-class with ZipMap, binary)."""
    pytest.importorskip("skl2onnx")
    import warnings
    from skl2onnx import to_onnx
    from sklearn.neural_network import MLPClassifier, MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import MinMaxScaler, StandardScaler
    X = np.c_[RNG.uniform(-2, 2, 300), RNG.uniform(0, 10, 300)]
    cases = [(make_pipeline(MinMaxScaler(), MLPRegressor(hidden_layer_sizes=(6, 5), activation="tanh", max_iter=200,
                                                           random_state=0)), np.c_[np.sin(X[:, 0]), X[:, 1] / 10], None),
             (make_pipeline(StandardScaler(), MLPClassifier(hidden_layer_sizes=(6,), activation="logistic",
                                                            max_iter=200, random_state=0)),
              np.digitize(X[:, 0], [-0.5, 0.5]), True),
             (MLPClassifier(hidden_layer_sizes=(5,), max_iter=200, random_state=0), (X[:, 1] > 5).astype(int), False)]
    for est, y, zipmap in cases:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            est.fit(X, y)
            mlp = est.steps[-1][1] if hasattr(est, "steps") else est
            opts = None if zipmap is None else {type(mlp): {"zipmap": zipmap}}
            m = to_onnx(est, X[:1].astype(np.float32), target_opset={"": 17, "ai.onnx.ml": 1}, options=opts)
        p = tmp_path / "m.onnx"
        onnx.save(m, p)
        doc = import_file(p, calibration=X)
        s = ort.InferenceSession(m.SerializeToString(), providers=["CPUExecutionProvider"])
        out = s.run(None, {s.get_inputs()[0].name: X.astype(np.float32)})
        z = evaluate(doc, X, dtype="float32")
        if zipmap is None:
            assert share_of_span(z, out[0].reshape(len(X), -1)) <= 1e-6
            continue
        probs = np.array([[r[k] for k in sorted(r)] for r in out[1]]) if zipmap else out[1]
        if z.shape[1] == 1:
            p1 = 1 / (1 + np.exp(-z))
            got = np.concatenate([1 - p1, p1], axis=1)
        else:
            e = np.exp(z - z.max(1, keepdims=True))
            got = e / e.sum(1, keepdims=True)
        assert share_of_span(got, probs) <= 1e-6


def test_weights_through_identity_and_transpose_nodes():
    """Exporters that write Transpose or Identity nodes on the weights (folded as constants)."""
    W = f32(RNG.normal(size=(4, 3)))       # [out, in], as nn.Linear holds it
    b = f32(RNG.normal(size=(4,)))
    nodes = [helper.make_node("Transpose", ["W"], ["Wt"], perm=[1, 0]),
             helper.make_node("Identity", ["b"], ["b2"]),
             helper.make_node("MatMul", ["x", "Wt"], ["m"]), helper.make_node("Add", ["m", "b2"], ["z"]),
             helper.make_node("Tanh", ["z"], ["y"])]
    X = RNG.uniform(-2, 2, size=(30, 3))
    check(model_of(nodes, {"W": W, "b": b}, 3, 4), X)
