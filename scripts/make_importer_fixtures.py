#!/usr/bin/env python3
"""Regenerate tests/fixtures/importers/: small networks trained and saved by the frameworks themselves.

    .venv/bin/python scripts/make_importer_fixtures.py [--only sklearn,onnx,narx,keras,matlab]

Each case is a model file, a calibration CSV (the inputs x0.., an extra column ``t`` that
the importer ignores, and for a NARX the measured outputs) and an expected CSV: the
framework's own inference on those rows (scikit-learn ``predict`` / ``predict_proba`` in
float64, onnxruntime and Keras in float32, Octave for the MATLAB JSON).  ``manifest.json``
lists the cases for tests/codegen/importers/test_fixtures.py.

Needs the ``import`` extra plus skl2onnx; Keras (``pip install keras jax``, run with
KERAS_BACKEND=jax) for the Keras cases and ``octave`` for the MATLAB cases; a part whose
framework is missing is skipped and keeps the files it had.
"""

from __future__ import annotations

import argparse
import copy
import json
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
OUT = ROOT / "tests" / "fixtures" / "importers"
N_ROWS = 160


def inputs(rng, n=N_ROWS) -> np.ndarray:
    """Three inputs on different physical scales."""
    return np.c_[rng.uniform(-2, 2, n), rng.uniform(0, 10, n), rng.uniform(-50, 50, n)]


def targets(X: np.ndarray, m: int) -> np.ndarray:
    cols = [np.sin(1.3 * X[:, 0]) + 0.05 * X[:, 1],
            np.tanh(X[:, 2] / 25) * X[:, 1] / 5,
            0.2 * X[:, 0] * X[:, 1] - 0.01 * X[:, 2]]
    return np.stack(cols[:m], axis=1)


def write_csv(path: Path, cols: dict[str, np.ndarray]) -> None:
    names = list(cols)
    rows = [",".join(names)]
    for k in range(len(cols[names[0]])):
        rows.append(",".join(f"{float(cols[n][k]):.17g}" for n in names))
    path.write_text("\n".join(rows) + "\n")


class Manifest:
    def __init__(self):
        self.path = OUT / "manifest.json"
        self.cases = json.loads(self.path.read_text())["cases"] if self.path.is_file() else []

    def add(self, **case):
        self.cases = [c for c in self.cases if c["id"] != case["id"]] + [case]

    def save(self):
        self.cases.sort(key=lambda c: c["id"])
        self.path.write_text(json.dumps({"cases": self.cases}, indent=1) + "\n")


def save_case(man: Manifest, framework: str, cid: str, model_file: str, X: np.ndarray, expected: np.ndarray,
              *, dtype: str, kind: str = "regressor", hidden: list[int], activations: list[str],
              extra_cal: dict | None = None, options: dict | None = None, evaluate: dict | None = None,
              note: str = "") -> None:
    d = OUT / framework
    d.mkdir(parents=True, exist_ok=True)
    cal = {f"x{i}": X[:, i] for i in range(X.shape[1])}
    cal["t"] = np.arange(len(X)) * 0.01            # an extra column the importer ignores
    cal.update(extra_cal or {})
    write_csv(d / f"{cid}.calibration.csv", cal)
    prefix = "p" if kind != "regressor" else "y"
    write_csv(d / f"{cid}.expected.csv", {f"{prefix}{j}": expected[:, j] for j in range(expected.shape[1])})
    man.add(id=cid, framework=framework, model=f"{framework}/{model_file}", calibration=f"{framework}/{cid}.calibration.csv",
            expected=f"{framework}/{cid}.expected.csv", dtype=dtype, kind=kind, hidden=hidden,
            activations=activations, options=options or {}, evaluate=evaluate or {}, note=note)


# --------------------------------------------------------------------------- scikit-learn

def sklearn_cases():
    from sklearn.neural_network import MLPClassifier, MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import MinMaxScaler, StandardScaler

    rng = np.random.default_rng(11)
    X = inputs(rng, 600)
    Xc = inputs(rng)
    cls3 = np.digitize(targets(X, 1)[:, 0], [-0.4, 0.5])
    cls2 = (targets(X, 2)[:, 1] > 0).astype(int)
    mk = dict(random_state=0, max_iter=3000, tol=1e-7)
    return {
        "skl_reg_tanh1": (make_pipeline(StandardScaler(), MLPRegressor(hidden_layer_sizes=(12,), activation="tanh",
                                                                       solver="lbfgs", **mk)), X, targets(X, 2), Xc,
                          "regressor", [12], ["tanh"]),
        "skl_reg_relu3": (make_pipeline(MinMaxScaler((-1, 1)), MLPRegressor(hidden_layer_sizes=(10, 8, 6),
                                                                            activation="relu", **mk)),
                          X, targets(X, 3), Xc, "regressor", [10, 8, 6], ["relu"] * 3),
        "skl_reg_sigmoid2": (MLPRegressor(hidden_layer_sizes=(8, 6), activation="logistic", solver="lbfgs", **mk),
                             X, targets(X, 2), Xc, "regressor", [8, 6], ["sigmoid"] * 2),
        "skl_clf_softmax": (make_pipeline(StandardScaler(), MLPClassifier(hidden_layer_sizes=(10,), activation="relu",
                                                                          **mk)),
                            X, cls3, Xc, "softmax", [10], ["relu"]),
        "skl_clf_binary": (make_pipeline(StandardScaler(), MLPClassifier(hidden_layer_sizes=(6, 6), activation="tanh",
                                                                         solver="lbfgs", **mk)),
                           X, cls2, Xc, "logistic", [6, 6], ["tanh"] * 2),
    }


def make_sklearn(man: Manifest, fitted: dict) -> None:
    import skops.io as sio
    for cid, (est, X, y, Xc, kind, hidden, acts) in fitted.items():
        d = OUT / "sklearn"
        d.mkdir(parents=True, exist_ok=True)
        small = copy.deepcopy(est)       # the training history is not the model: keep the fixture small
        mlp = small.steps[-1][1] if hasattr(small, "steps") else small
        for attr in ("_optimizer", "loss_curve_", "validation_scores_", "_random_state"):
            if hasattr(mlp, attr):
                delattr(mlp, attr)
        sio.dump(small, d / f"{cid}.skops")
        exp = est.predict(Xc) if kind == "regressor" else est.predict_proba(Xc)
        exp = exp.reshape(len(Xc), -1)
        save_case(man, "sklearn", cid, f"{cid}.skops", Xc, exp, dtype="float64", kind=kind, hidden=hidden,
                  activations=acts, note=f"scikit-learn {__import__('sklearn').__version__}, skops")


# --------------------------------------------------------------------------- a NARX from a static network

NARX_LAGS = "u:0,u:1,y:1,y:2"
NARX_TS = 0.01


def narx_plant(rng, n) -> tuple[np.ndarray, np.ndarray]:
    """A simulated signal pair: u held random levels plus a sine, y a nonlinear second-order plant."""
    k = np.arange(n)
    u = np.repeat(rng.uniform(-2, 2, n // 8 + 1), 8)[:n] + 0.5 * np.sin(0.07 * k + rng.uniform(0, 6))
    y = np.zeros(n)
    for t in range(n):
        y1 = y[t - 1] if t >= 1 else 0.0
        y2 = y[t - 2] if t >= 2 else 0.0
        u1 = u[t - 1] if t >= 1 else 0.0
        y[t] = 1.1 * y1 - 0.35 * y2 + 0.4 * np.tanh(u[t]) + 0.25 * u1
    return u, y


def lagged(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """The features u(k), u(k-1), y(k-1), y(k-2) (--lags u:0,u:1,y:1,y:2); 0 before the first row."""
    def sh(x, lag):
        return np.r_[np.zeros(lag), x[:len(x) - lag]]
    return np.c_[u, sh(u, 1), sh(y, 1), sh(y, 2)]


def make_narx(man: Manifest) -> None:
    """``skl_narx_lags``: an MLPRegressor (StandardScaler per feature) trained as a one-step-ahead NARX
    predictor on lagged columns of a simulated signal, saved as .skops and through skl2onnx as ONNX; the
    calibration CSV is the time series u, y (and t); the expected outputs are predict on its lagged features."""
    from sklearn.neural_network import MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    rng = np.random.default_rng(21)
    u, y = narx_plant(rng, 1200)
    est = make_pipeline(StandardScaler(), MLPRegressor(hidden_layer_sizes=(8,), activation="tanh", solver="lbfgs",
                                                       random_state=0, max_iter=3000, tol=1e-8))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est.fit(lagged(u, y), y)
    uc, yc = narx_plant(rng, N_ROWS)
    Xc = lagged(uc, yc)
    opts = {"lags": NARX_LAGS, "output_names": "y", "sample_time_s": NARX_TS}
    cal = {"u": uc, "y": yc, "t": np.arange(N_ROWS) * NARX_TS}
    common = dict(kind="regressor", hidden=[8], activations=["tanh"], options=opts, evaluate={"feedback": "measured"})
    import skops.io as sio
    d = OUT / "sklearn"
    d.mkdir(parents=True, exist_ok=True)
    small = copy.deepcopy(est)
    mlp = small.steps[-1][1]
    for attr in ("_optimizer", "loss_curve_", "validation_scores_", "_random_state"):
        if hasattr(mlp, attr):
            delattr(mlp, attr)
    sio.dump(small, d / "skl_narx_lags.skops")
    write_csv(d / "skl_narx_lags.calibration.csv", cal)
    write_csv(d / "skl_narx_lags.expected.csv", {"y": est.predict(Xc)})
    man.add(id="skl_narx_lags", framework="sklearn", model="sklearn/skl_narx_lags.skops",
            calibration="sklearn/skl_narx_lags.calibration.csv", expected="sklearn/skl_narx_lags.expected.csv",
            dtype="float64", **common, note=f"scikit-learn {__import__('sklearn').__version__}, skops; "
                                            f"NARX one step ahead, --lags {NARX_LAGS}")
    try:
        import onnx
        import onnxruntime as ort
        from skl2onnx import to_onnx
    except ImportError as exc:
        print(f"onnx_skl_narx_lags skipped: {exc}")
        return
    d = OUT / "onnx"
    d.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = to_onnx(est, Xc[:1].astype(np.float32), target_opset={"": 17, "ai.onnx.ml": 1})
    onnx.save(model, d / "onnx_skl_narx_lags.onnx")
    sess = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    out = sess.run(None, {sess.get_inputs()[0].name: Xc.astype(np.float32)})[0].reshape(-1)
    write_csv(d / "onnx_skl_narx_lags.calibration.csv", cal)
    write_csv(d / "onnx_skl_narx_lags.expected.csv", {"y": out})
    man.add(id="onnx_skl_narx_lags", framework="onnx", model="onnx/onnx_skl_narx_lags.onnx",
            calibration="onnx/onnx_skl_narx_lags.calibration.csv", expected="onnx/onnx_skl_narx_lags.expected.csv",
            dtype="float32", **common, note=f"skl2onnx (opset 17) of skl_narx_lags, onnxruntime {ort.__version__}")


# --------------------------------------------------------------------------- ONNX

def make_onnx(man: Manifest, fitted: dict) -> None:
    import onnx
    import onnxruntime as ort
    from onnx import TensorProto, helper, numpy_helper
    from skl2onnx import to_onnx

    d = OUT / "onnx"
    d.mkdir(parents=True, exist_ok=True)

    def run(model, X):
        s = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
        return s.run(None, {s.get_inputs()[0].name: X.astype(np.float32)})

    # skl2onnx: the regressors and the classifiers (ZipMap on and off), opsets in 11..21
    for cid, opset, zipmap in [("skl_reg_relu3", 15, None), ("skl_reg_tanh1", 17, None),
                               ("skl_clf_softmax", 13, True), ("skl_clf_binary", 21, False)]:
        est, X, y, Xc, kind, hidden, acts = fitted[cid]
        opts = None if zipmap is None else {type(est.steps[-1][1]): {"zipmap": zipmap}}
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model = to_onnx(est, X[:1].astype(np.float32), target_opset={"": opset, "ai.onnx.ml": 1}, options=opts)
        oid = "onnx_" + cid
        onnx.save(model, d / f"{oid}.onnx")
        out = run(model, Xc)
        if kind == "regressor":
            exp = out[0].reshape(len(Xc), -1)
        else:
            probs = out[1]
            exp = np.array([[row[k] for k in sorted(row)] for row in probs]) if zipmap else probs
        save_case(man, "onnx", oid, f"{oid}.onnx", Xc, exp.astype(np.float64), dtype="float32", kind=kind,
                  hidden=hidden, activations=acts,
                  note=f"skl2onnx {__import__('skl2onnx').__version__} opset {opset}, onnxruntime {ort.__version__}")

    # the graph torch.onnx.export writes for nn.Sequential(Linear, Tanh, Linear, ReLU, Linear, Sigmoid, Linear):
    # Gemm(alpha=1, beta=1, transB=1) with the Linear's [out, in] weight, input "input" [batch, n]
    est = fitted["skl_reg_sigmoid2"][0]
    rng = np.random.default_rng(5)
    Xc = fitted["skl_reg_sigmoid2"][3]
    sizes = [3, 10, 8, 6, 2]
    acts = ["Tanh", "Relu", "Sigmoid"]
    # weights of a trained network: scikit-learn fits the same 3-10-8-6-2 shape with each activation in turn
    from sklearn.neural_network import MLPRegressor
    Xt = inputs(rng, 600)
    Yt = targets(Xt, 2)
    Xn = (Xt - Xt.mean(0)) / Xt.std(0)
    ws, bs = [], []
    h = Xn
    warnings.simplefilter("ignore")
    for li, act in enumerate(acts):
        m = MLPRegressor(hidden_layer_sizes=(sizes[li + 1],), activation={"Tanh": "tanh", "Relu": "relu",
                                                                         "Sigmoid": "logistic"}[act],
                         solver="lbfgs", max_iter=400, random_state=li).fit(h, Yt)
        ws.append(m.coefs_[0].T.astype(np.float32))
        bs.append(m.intercepts_[0].astype(np.float32))
        h = {"Tanh": np.tanh, "Relu": lambda z: np.maximum(z, 0), "Sigmoid": lambda z: 1 / (1 + np.exp(-z))}[act](
            h @ m.coefs_[0] + m.intercepts_[0])
    last = np.linalg.lstsq(np.c_[h, np.ones(len(h))], Yt, rcond=None)[0]
    ws.append(last[:-1].T.astype(np.float32))
    bs.append(last[-1].astype(np.float32))
    # fold the input standardisation into the first Linear, as a torch model trained on raw inputs would hold it
    mu, sd = Xt.mean(0), Xt.std(0)
    w0 = ws[0].astype(np.float64) / sd
    bs[0] = (bs[0] - w0 @ mu).astype(np.float32)
    ws[0] = w0.astype(np.float32)
    inits, nodes = [], []
    cur = "input"
    for li in range(4):
        inits += [numpy_helper.from_array(ws[li], f"{2 * li}.weight"), numpy_helper.from_array(bs[li], f"{2 * li}.bias")]
        nodes.append(helper.make_node("Gemm", [cur, f"{2 * li}.weight", f"{2 * li}.bias"], [f"/{2 * li}/Gemm_output_0"],
                                      name=f"/{2 * li}/Gemm", alpha=1.0, beta=1.0, transB=1))
        cur = f"/{2 * li}/Gemm_output_0"
        if li < 3:
            out = "output" if False else f"/{2 * li + 1}/{acts[li]}_output_0"
            nodes.append(helper.make_node(acts[li], [cur], [out], name=f"/{2 * li + 1}/{acts[li]}"))
            cur = out
    nodes[-1].output[0] = "output"
    graph = helper.make_graph(nodes, "main_graph",
                              [helper.make_tensor_value_info("input", TensorProto.FLOAT, ["batch", 3])],
                              [helper.make_tensor_value_info("output", TensorProto.FLOAT, ["batch", 2])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], producer_name="pytorch",
                              producer_version="2.x (hand-built: the graph torch.onnx.export writes)")
    onnx.checker.check_model(model)
    onnx.save(model, d / "onnx_torch_sequential.onnx")
    exp = run(model, Xc)[0]
    save_case(man, "onnx", "onnx_torch_sequential", "onnx_torch_sequential.onnx", Xc, exp.astype(np.float64),
              dtype="float32", hidden=[10, 8, 6], activations=["tanh", "relu", "sigmoid"],
              note="hand-built with onnx.helper in torch.onnx.export's shape (Gemm transB=1), weights fitted "
                   f"layer by layer by scikit-learn; onnxruntime {ort.__version__}")

    # the graph tf2onnx / keras2onnx write for a Keras Dense chain: MatMul + Add, Relu, LeakyRelu,
    # Clip with Constant bounds (ReLU(max_value=6)), Identity, a Flatten and a Reshape with a Constant shape
    if not KERAS_WEIGHTS:
        print("onnx_tf2onnx_dense skipped: it takes the Keras case's weights (--only keras,onnx)")
        return
    z = KERAS_WEIGHTS
    kws = [z[f"k{i}"] for i in range(3)]
    kbs = [z[f"b{i}"] for i in range(3)]
    mean, var = z["mean"], z["var"]
    src_note = "the trained weights of the Keras fixture keras_seq_relu_tanh"
    std = np.maximum(np.sqrt(var), 1e-7).astype(np.float32)
    inits = [numpy_helper.from_array(mean.astype(np.float32), "normalization/mean"),
             numpy_helper.from_array(std, "normalization/std")]
    nodes = [helper.make_node("Flatten", ["dense_input"], ["flat"], name="flatten", axis=1),
             helper.make_node("Sub", ["flat", "normalization/mean"], ["sub"], name="normalization/sub"),
             helper.make_node("Div", ["sub", "normalization/std"], ["norm"], name="normalization/truediv")]
    cur = "norm"
    kacts = [("Relu", {}), ("LeakyRelu", {"alpha": 0.1}), None]
    for li in range(3):
        inits += [numpy_helper.from_array(kws[li].astype(np.float32), f"dense_{li}/kernel"),
                  numpy_helper.from_array(kbs[li].astype(np.float32), f"dense_{li}/bias")]
        nodes += [helper.make_node("MatMul", [cur, f"dense_{li}/kernel"], [f"dense_{li}/MatMul:0"], name=f"dense_{li}/MatMul"),
                  helper.make_node("Add", [f"dense_{li}/MatMul:0", f"dense_{li}/bias"], [f"dense_{li}/BiasAdd:0"],
                                   name=f"dense_{li}/BiasAdd")]
        cur = f"dense_{li}/BiasAdd:0"
        if kacts[li]:
            op, at = kacts[li]
            nodes.append(helper.make_node(op, [cur], [f"{op}_{li}:0"], name=f"dense_{li}/{op}", **at))
            cur = f"{op}_{li}:0"
        if li == 0:   # ReLU(max_value=6) after the first Relu, bounds as Constant nodes
            nodes += [helper.make_node("Constant", [], ["clip_min"], value=numpy_helper.from_array(np.float32(0.0))),
                      helper.make_node("Constant", [], ["clip_max"], value=numpy_helper.from_array(np.float32(6.0))),
                      helper.make_node("Clip", [cur, "clip_min", "clip_max"], ["relu6:0"], name="re_lu/Clip"),
                      helper.make_node("Identity", ["relu6:0"], ["id:0"], name="dropout/Identity")]
            cur = "id:0"
    nodes += [helper.make_node("Constant", [], ["shape"], value=numpy_helper.from_array(np.array([-1, 2], np.int64))),
              helper.make_node("Reshape", [cur, "shape"], ["dense_2"], name="reshape")]
    graph = helper.make_graph(nodes, "tf2onnx", [helper.make_tensor_value_info("dense_input", TensorProto.FLOAT,
                                                                                ["unk__6", 3])],
                              [helper.make_tensor_value_info("dense_2", TensorProto.FLOAT, ["unk__7", 2])], inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="tf2onnx",
                              producer_version="hand-built: the graph tf2onnx writes for a Keras Dense chain")
    onnx.checker.check_model(model)
    onnx.save(model, d / "onnx_tf2onnx_dense.onnx")
    Xc = inputs(np.random.default_rng(7))
    exp = run(model, Xc)[0]
    save_case(man, "onnx", "onnx_tf2onnx_dense", "onnx_tf2onnx_dense.onnx", Xc, exp.astype(np.float64),
              dtype="float32", hidden=[16, 8], activations=["relu+clip(0,6)", "leaky_relu"],
              note=f"hand-built with onnx.helper in tf2onnx's shape (MatMul + Add, Constant Clip bounds and "
                   f"Reshape shape), {src_note}; onnxruntime {ort.__version__}")


# --------------------------------------------------------------------------- TensorFlow: tf.keras 2 and tf2onnx

def tf_part(data_file: str, out_dir: str) -> None:
    """Run in an interpreter with TensorFlow, tf_keras (Keras 2) and tf2onnx (``--tf-python``; it needs
    none of annfw): a tf.keras 2 Sequential and a Functional model trained by fit, saved as legacy
    .h5, and the second converted by tf2onnx."""
    os.environ["TF_USE_LEGACY_KERAS"] = "1"
    import tensorflow as tf
    import tf2onnx
    import tf_keras as keras

    d = json.loads(Path(data_file).read_text())
    X, Y2, Y3, Xc = (np.asarray(d[k], dtype=np.float32) for k in ("X", "Y2", "Y3", "Xc"))
    out = Path(out_dir)
    tf.random.set_seed(4)
    L = keras.layers
    norm = L.Normalization()
    norm.adapt(X)
    seq = keras.Sequential([keras.Input((3,)), norm, L.Dense(16, activation="relu"), L.Dense(8, activation="tanh"),
                            L.Dense(2)])
    inp = keras.Input((3,), name="u")
    h = L.Rescaling(scale=[0.5, 0.2, 0.02], offset=[0.0, -1.0, 0.0])(inp)
    h = L.Dense(12, activation="sigmoid")(h)
    h = L.Dense(8)(h)
    h = L.ReLU(max_value=6.0)(h)
    h = L.Dense(6)(h)
    h = L.LeakyReLU(alpha=0.1)(h)
    func = keras.Model(inp, L.Dense(3)(h))
    info = {"tf": tf.__version__, "tf_keras": keras.__version__, "tf2onnx": tf2onnx.__version__}
    for name, model, Y in (("tfkeras2_seq", seq, Y2), ("tfkeras2_func", func, Y3)):
        model.compile(optimizer=keras.optimizers.Adam(0.01), loss="mse")
        model.fit(X, Y, epochs=150, batch_size=64, verbose=0)
        model.save(out / f"keras_{name}_real.h5")
        np.savetxt(out / f"{name}.predict.csv", model.predict(Xc, verbose=0), delimiter=",")
    spec = (tf.TensorSpec((None, 3), tf.float32, name="input"),)
    onx, _ = tf2onnx.convert.from_keras(func, input_signature=spec, opset=13)
    (out / "onnx_tf2onnx_func.onnx").write_bytes(onx.SerializeToString())
    (out / "tf_versions.json").write_text(json.dumps(info))


def make_tf(man: Manifest, tf_python: str) -> None:
    import tempfile

    import onnxruntime as ort
    rng = np.random.default_rng(8)
    X = inputs(rng, 800)
    Xc = inputs(rng)
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data.json"
        data.write_text(json.dumps({"X": X.tolist(), "Y2": targets(X, 2).tolist(), "Y3": targets(X, 3).tolist(),
                                    "Xc": Xc.tolist()}))
        r = subprocess.run([tf_python, __file__, "--part", "tf", "--data", str(data), "--out", tmp],
                           capture_output=True, text=True, timeout=1800)
        if r.returncode:
            raise SystemExit(f"the TensorFlow part failed:\n{r.stderr[-3000:]}")
        info = json.loads((Path(tmp) / "tf_versions.json").read_text())
        kd, od = OUT / "keras", OUT / "onnx"
        for name, hidden, acts in (("tfkeras2_seq", [16, 8], ["relu", "tanh"]),
                                   ("tfkeras2_func", [12, 8, 6], ["sigmoid", "clip(0,6)", "leaky_relu(0.1)"])):
            shutil.copy(Path(tmp) / f"keras_{name}_real.h5", kd / f"keras_{name}_real.h5")
            exp = np.loadtxt(Path(tmp) / f"{name}.predict.csv", delimiter=",", ndmin=2)
            save_case(man, "keras", f"keras_{name}_real_h5", f"keras_{name}_real.h5", Xc, exp, dtype="float32",
                      hidden=hidden, activations=acts,
                      note=f"tf.keras {info['tf_keras']} (TensorFlow {info['tf']}), trained by fit, legacy .h5")
        shutil.copy(Path(tmp) / "onnx_tf2onnx_func.onnx", od / "onnx_tf2onnx_func.onnx")
        s = ort.InferenceSession(str(od / "onnx_tf2onnx_func.onnx"), providers=["CPUExecutionProvider"])
        exp = s.run(None, {s.get_inputs()[0].name: Xc.astype(np.float32)})[0].astype(np.float64)
        save_case(man, "onnx", "onnx_tf2onnx_func", "onnx_tf2onnx_func.onnx", Xc, exp, dtype="float32",
                  hidden=[12, 8, 6], activations=["sigmoid", "clip(0,6)", "leaky_relu(0.1)"],
                  note=f"tf2onnx {info['tf2onnx']} (opset 13) of keras_tfkeras2_func_real; onnxruntime {ort.__version__}")


# --------------------------------------------------------------------------- main

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", default="sklearn,keras,onnx,narx,matlab,tf")
    ap.add_argument("--tf-python", metavar="PYTHON",
                    help="an interpreter with tensorflow, tf_keras and tf2onnx for the tf part (tf.keras 2 .h5 and "
                         "tf2onnx fixtures; a separate venv: TensorFlow is not an annfw dependency)")
    ap.add_argument("--part", help=argparse.SUPPRESS)
    ap.add_argument("--data", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.part == "tf":
        tf_part(args.data, args.out)
        return 0
    parts = args.only.split(",")
    OUT.mkdir(parents=True, exist_ok=True)
    man = Manifest()
    fitted = None
    if "sklearn" in parts or "onnx" in parts:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fitted = {}
            for cid, (est, X, y, Xc, kind, hidden, acts) in sklearn_cases().items():
                fitted[cid] = (est.fit(X, y), X, y, Xc, kind, hidden, acts)
    if "sklearn" in parts:
        make_sklearn(man, fitted)
    if "keras" in parts:
        try:
            make_keras(man)
        except ImportError as exc:
            print(f"keras cases skipped: {exc}")
    if "onnx" in parts:
        make_onnx(man, fitted)
    if "narx" in parts:
        make_narx(man)
    if "tf" in parts:
        if args.tf_python:
            make_tf(man, args.tf_python)
        else:
            print("tf part skipped: give --tf-python (an interpreter with tensorflow, tf_keras, tf2onnx)")
    if "matlab" in parts:
        if shutil.which("octave-cli") or shutil.which("octave"):
            make_matlab(man)
        else:
            print("matlab cases skipped: no octave")
    man.save()
    print(f"{len(man.cases)} cases in {OUT.relative_to(ROOT)}")
    return 0


KERAS_WEIGHTS: dict = {}


def make_keras(man: Manifest) -> None:
    os.environ.setdefault("KERAS_BACKEND", "jax")
    import h5py
    import keras

    d = OUT / "keras"
    d.mkdir(parents=True, exist_ok=True)
    keras.utils.set_random_seed(3)
    rng = np.random.default_rng(3)
    X = inputs(rng, 800).astype(np.float32)
    Xc = inputs(rng)
    L = keras.layers

    # 1. Sequential: Normalization (adapted), Dense relu, Dense tanh, Dense linear; 3 -> 2
    norm = L.Normalization()
    norm.adapt(X)
    seq = keras.Sequential([keras.Input((3,)), norm, L.Dense(16, activation="relu"), L.Dense(8, activation="tanh"),
                            L.Dense(2)], name="seq_relu_tanh")
    # 2. Functional: Rescaling, Dense + LeakyReLU, Dense sigmoid, Dense + ReLU(max_value=6) + Dropout, Dense; 3 -> 3
    inp = keras.Input((3,), name="u")
    h = L.Rescaling(scale=[0.5, 0.2, 0.02], offset=[0.0, -1.0, 0.0])(inp)
    h = L.Dense(12)(h)
    h = L.LeakyReLU(negative_slope=0.1)(h)
    h = L.Dense(10, activation="sigmoid")(h)
    h = L.Dense(6)(h)
    h = L.ReLU(max_value=6.0)(h)
    h = L.Dropout(0.1)(h)
    out = L.Dense(3)(h)
    func = keras.Model(inp, out, name="func_mixed")
    cases = [("keras_seq_relu_tanh", seq, 2, [16, 8], ["relu", "tanh"]),
             ("keras_func_mixed", func, 3, [12, 10, 6], ["leaky_relu(0.1)", "sigmoid", "clip(0,6)"])]
    for cid, model, m, hidden, acts in cases:
        model.compile(optimizer=keras.optimizers.Adam(0.01), loss="mse")
        model.fit(X, targets(X.astype(np.float64), m).astype(np.float32), epochs=150, batch_size=64, verbose=0)
        model.save(d / f"{cid}.keras")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            model.save(d / f"{cid}.h5")
        exp = np.asarray(model.predict(Xc.astype(np.float32), verbose=0), dtype=np.float64)
        note = f"Keras {keras.__version__} ({keras.backend.backend()} backend), trained by model.fit"
        for suffix in ("keras", "h5"):
            save_case(man, "keras", f"{cid}_{suffix}", f"{cid}.{suffix}", Xc, exp, dtype="float32", hidden=hidden,
                      activations=acts, note=note + f", saved as .{suffix}")
    # the ONNX tf2onnx-style case and the tf.keras 2 .h5 reuse the Sequential's trained weights
    dense = [l for l in seq.layers if isinstance(l, L.Dense)]
    KERAS_WEIGHTS.update({f"k{i}": np.asarray(l.kernel) for i, l in enumerate(dense)})
    KERAS_WEIGHTS.update({f"b{i}": np.asarray(l.bias) for i, l in enumerate(dense)})
    KERAS_WEIGHTS.update(mean=np.asarray(norm.mean).reshape(-1), var=np.asarray(norm.variance).reshape(-1))

    # 3. The legacy .h5 of tf.keras 2 (TensorFlow is not installed here: written with h5py in tf.keras 2.15's
    #    layout, model_config + model_weights/<layer>/<layer>/<var>:0, the Sequential's weights)
    cfg = {"class_name": "Sequential", "config": {"name": "sequential", "layers": [
        {"class_name": "InputLayer", "config": {"batch_input_shape": [None, 3], "dtype": "float32", "sparse": False,
                                                "ragged": False, "name": "input_1"}},
        {"class_name": "Normalization", "config": {"name": "normalization", "trainable": True, "dtype": "float32",
                                                   "batch_input_shape": [None, 3], "axis": [-1], "mean": None,
                                                   "variance": None, "invert": False}},
        {"class_name": "Dense", "config": {"name": "dense", "trainable": True, "dtype": "float32", "units": 16,
                                           "activation": "relu", "use_bias": True}},
        {"class_name": "Dense", "config": {"name": "dense_1", "trainable": True, "dtype": "float32", "units": 8,
                                           "activation": "tanh", "use_bias": True}},
        {"class_name": "Dense", "config": {"name": "dense_2", "trainable": True, "dtype": "float32", "units": 2,
                                           "activation": "linear", "use_bias": True}}]},
        "keras_version": "2.15.0", "backend": "tensorflow"}
    path = d / "keras_tfkeras2_seq.h5"
    with h5py.File(path, "w") as f:
        f.attrs["keras_version"] = "2.15.0"
        f.attrs["backend"] = "tensorflow"
        f.attrs["model_config"] = json.dumps(cfg)
        mw = f.create_group("model_weights")
        names = ["normalization", "dense", "dense_1", "dense_2"]
        mw.attrs["layer_names"] = np.array([n.encode() for n in names])
        mw.attrs["backend"] = b"tensorflow"
        mw.attrs["keras_version"] = b"2.15.0"
        g = mw.create_group("normalization")
        wn = ["normalization/mean:0", "normalization/variance:0", "normalization/count:0"]
        g.attrs["weight_names"] = np.array([w.encode() for w in wn])
        g.create_dataset(wn[0], data=KERAS_WEIGHTS["mean"].astype(np.float32))
        g.create_dataset(wn[1], data=KERAS_WEIGHTS["var"].astype(np.float32))
        g.create_dataset(wn[2], data=np.int64(len(X)))
        for i, n in enumerate(names[1:]):
            g = mw.create_group(n)
            wn = [f"{n}/kernel:0", f"{n}/bias:0"]
            g.attrs["weight_names"] = np.array([w.encode() for w in wn])
            g.create_dataset(wn[0], data=KERAS_WEIGHTS[f"k{i}"].astype(np.float32))
            g.create_dataset(wn[1], data=KERAS_WEIGHTS[f"b{i}"].astype(np.float32))
    exp = np.asarray(seq.predict(Xc.astype(np.float32), verbose=0), dtype=np.float64)
    save_case(man, "keras", "keras_tfkeras2_seq_h5", "keras_tfkeras2_seq.h5", Xc, exp, dtype="float32",
              hidden=[16, 8], activations=["relu", "tanh"],
              note=f"tf.keras 2.15 legacy .h5 layout written with h5py (no TensorFlow here), weights and expected "
                   f"outputs of keras_seq_relu_tanh (Keras {keras.__version__})")


def narx_data(rng, n):
    """Two smooth inputs and a two-output nonlinear plant with memory."""
    def smooth(k):
        e = rng.normal(size=n + 50)
        return np.convolve(e, np.ones(k) / np.sqrt(k), mode="same")[50:]
    x = np.stack([smooth(6), 0.5 * smooth(10) + 1.0])
    y = np.zeros((2, n))
    for t in range(2, n):
        y[0, t] = 0.6 * y[0, t - 1] - 0.15 * y[0, t - 2] + 0.5 * np.tanh(x[0, t - 1]) + 0.2 * x[1, t - 2]
        y[1, t] = 0.5 * y[1, t - 1] + 0.2 * y[0, t - 1] + 0.3 * x[1, t - 1] ** 2 - 0.2 * x[0, t - 2]
    return x, y


def make_matlab(man: Manifest) -> None:
    """Octave trains each network (Octave has no Deep Learning Toolbox: full-batch Adam in
    make_matlab_fixtures.m), builds a struct with the network's fields as fitnet,
    feedforwardnet and narxnet hold them, writes it with the shipped annfw_export_net.m and
    computes its outputs the way sim does (annfw_sim_net.m)."""
    import tempfile
    d = OUT / "matlab"
    d.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(21)
    Xt, Xc = inputs(rng, 400), inputs(rng)
    # fitnet: a fourth input that is constant (removeconstantrows drops it)
    X4t, X4c = np.c_[Xt, np.full(len(Xt), 5.0)], np.c_[Xc, np.full(len(Xc), 5.0)]
    xn, yn = narx_data(rng, 600)
    xc, yc = narx_data(rng, N_ROWS)
    cases = [
        dict(id="matlab_fitnet", kind="fitnet", X=X4t.T.tolist(), T=targets(Xt, 2).T.tolist(), Xcal=X4c.T.tolist(),
             hidden=[12], transfer=["tansig", "purelin"], inproc=["removeconstantrows", "mapminmax"],
             outproc=["removeconstantrows", "mapminmax"], iters=4000, lr=0.01, seed=1),
        dict(id="matlab_feedforwardnet3", kind="feedforwardnet", X=Xt.T.tolist(), T=targets(Xt, 3).T.tolist(),
             Xcal=Xc.T.tolist(), hidden=[8, 6, 5], transfer=["logsig", "poslin", "tansig", "purelin"],
             inproc=["mapstd"], outproc=["mapminmax"], iters=4000, lr=0.01, seed=2),
        dict(id="matlab_narx_open", kind="narx_open", X=xn.tolist(), T=yn.tolist(), Xcal=xc.tolist(), Tcal=yc.tolist(),
             hidden=[10], transfer=["tansig", "purelin"], inproc=["removeconstantrows", "mapminmax"],
             outproc=["removeconstantrows", "mapminmax"], delays=[1, 2], iters=4000, lr=0.01, seed=3,
             sample_time_s=0.01),
    ]
    cases.append(dict(cases[-1], id="matlab_narx_closed", kind="narx_closed"))   # the same training: closeloop
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "cases.json"
        data.write_text(json.dumps(cases))
        octave = shutil.which("octave-cli") or shutil.which("octave")
        code = (f"addpath('{here / 'codegen' / 'importers' / 'matlab'}'); addpath('{d}'); "
                f"make_matlab_fixtures('{data}', '{d}');")
        out = subprocess.run([octave, "--no-gui", "--quiet", "--eval", code], capture_output=True, text=True,
                             timeout=1800)
        print(out.stdout.strip())
        if out.returncode:
            raise SystemExit(f"octave failed:\n{out.stderr}")
    version = subprocess.run([octave, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
    for c in cases:
        cid = c["id"]
        X = np.asarray(c["Xcal"]).T
        from annfw.codegen.importers import read_csv
        exp_cols = read_csv(d / f"{cid}.expected.csv")
        exp = np.stack([exp_cols[k] for k in exp_cols], axis=1)
        extra = {}
        if c["kind"].startswith("narx"):
            extra = {f"y{j}": np.asarray(c["Tcal"])[j] for j in range(2)}
        (d / f"{cid}.expected.csv").unlink()      # save_case writes it again, in the common layout
        save_case(man, "matlab", cid, f"{cid}.json", X, exp, dtype="float64", hidden=c["hidden"],
                  activations=c["transfer"][:-1], extra_cal=extra,
                  evaluate={"feedback": "free" if c["kind"] == "narx_closed" else "measured"}
                  if c["kind"].startswith("narx") else {},
                  note=f"trained and written by {version} (make_matlab_fixtures.m, annfw_export_net.m); expected "
                       f"outputs from annfw_sim_net.m" + ("" if not c["kind"].startswith("narx") else
                                                          ("; free run (closed loop)" if c["kind"] == "narx_closed"
                                                           else "; one step ahead on the measured y (open loop)")))


if __name__ == "__main__":
    sys.exit(main())
