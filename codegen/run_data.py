"""Generated C on rows of a CSV file (``annfw run``) and against the framework that trained it
(``annfw verify --against SRC --data IN.csv``).

The C runs in the /2 runner of ``annfw verify`` (firmware_templates/runners/mlp2_runner.c.j2) on the
host or the Cortex-M4 under QEMU.  Inputs are physical values, rounded to each input's format and
saturated by the C to its range; outputs come back in physical units.  The share of rows whose
input or output the C clamped is reported, so clipping is never silent.

The bound of ``--against``, per output, in physical units (docs/importing.md):

    |C - framework| <= proven + input_handling + framework_float

* ``proven``: the manifest's ``error_bound_lsb`` (codegen/bound.py) times the output's LSB, a proof of
  |C - float64 of the network on the inputs the C sees (rounded, saturated)|, outputs clipped to range;
* ``input_handling``: max |float64(inputs as the C sees them, outputs clipped) - float64(the raw inputs)|
  of the network imported from SRC (the rounding of the inputs to their LSB, their saturation, the
  outputs' clamp), computed, not estimated;
* ``framework_float``: max |float64 - framework| of the network imported from SRC on the same rows
  (the framework's float32 arithmetic), measured.

When MODEL and SRC are the same network the inequality holds by the triangle inequality; a C made
from another network differs from the framework by that network's difference, which none of the
terms contains, so it fails (exit 1).
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

from annfw.errors import BuildError, InputError

from .plan import MlpPlan

NETWORK_TOLERANCE = 1e-6     # of the span: |float64 of MODEL - float64 of SRC| for "the same network"


# --------------------------------------------------------------------------- data

def read_data(path: str | os.PathLike, signals: list[str], option: str = "--data") -> dict[str, np.ndarray]:
    """The CSV's columns named by ``signals`` (physical units): missing columns and cells that are not
    finite numbers are InputErrors naming them (the row counts data rows from 1, after the header)."""
    from .importers.document import read_csv
    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), option, "no such file" if not p.exists() else "expected a CSV file, got a directory")
    cols = read_csv(p, option)
    missing = [s for s in signals if s not in cols]
    if missing:
        raise InputError(str(p), option, f"missing column{'s' if len(missing) > 1 else ''} {', '.join(missing)} "
                                         f"(the model's inputs are {', '.join(signals)}; columns: {', '.join(cols)})")
    text_rows = None
    for s in signals:
        bad = np.flatnonzero(~np.isfinite(cols[s]))
        if bad.size:
            if text_rows is None:
                import csv
                text_rows = [r for r in csv.reader(p.read_text(encoding="utf-8-sig").splitlines())
                             if r and any(c.strip() for c in r)]
            header = [h.strip() for h in text_rows[0]]
            cell = text_rows[1 + bad[0]][header.index(s)]
            raise InputError(str(p), f"row {bad[0] + 1}, column {s}", f"expected a finite number, got {cell!r}")
    return {s: cols[s] for s in signals}


def quantise(plan: MlpPlan, names: list[str], cols: dict[str, np.ndarray]) -> tuple[dict[str, np.ndarray], dict]:
    """Physical columns -> int16 (round to the signal's LSB); and per signal the share of rows the C
    saturates to its range."""
    q, share = {}, {}
    for s in names:
        f = plan.signals[s]
        v = np.clip(np.rint(cols[s] * 2.0**f.frac), -32768, 32767).astype(np.int64)
        q[s] = v
        share[s] = float(np.mean((v < f.lo) | (v > f.hi))) if v.size else 0.0
    return q, share


# --------------------------------------------------------------------------- the C

def open_source(plan: MlpPlan, source: str | os.PathLike, command: str):
    """DIR's manifest, holding the model's block (InputError otherwise); a warning if it was generated
    from another model file."""
    from .check_mlp2 import Mlp2Check
    from .verify import MlpCheck, expect_blocks, read_manifest
    manifest = read_manifest(Path(source))
    # annfw-mlp/1: the /1 C API (NAME_step(&s, in0, ...) -> y, NAME_set_last_output) in verify's /1 runner
    check = Mlp2Check(plan) if plan.model.version >= 2 else MlpCheck(plan)
    expect_blocks(manifest, [check], False, command)
    keys = [f"model:{plan.name}"] + (["model"] if len(manifest.blocks) == 1 else [])
    have = next((manifest.input_sha(k) for k in keys if manifest.input_sha(k)), None)
    if have and plan.model.sha256 and have != plan.model.sha256:
        print(f"annfw: warning: {source} was generated from a model file with SHA-256 {have[:12]}..., "
              f"not the given one ({plan.model.sha256[:12]}...)", file=sys.stderr)
    return manifest, check


def run_c(plan: MlpPlan, manifest, check, target, q_in: dict[str, np.ndarray],
          set_values: np.ndarray | None = None) -> np.ndarray:
    """The C's outputs (n, outputs) as int16 values on the rows ``q_in`` (int16 inputs), one sequence
    from NAME_init's state; ``set_values[k]`` (int16), when given, goes to set_last_outputs before step
    k >= 1 (teacher forcing)."""
    from .check_mlp2 import encode_mlp2
    from .vectors import MlpVectors, encode_mlp
    v1 = plan.model.version < 2
    ins = plan.step_signals if v1 else plan.in_signals
    outs = plan.outputs
    n = len(next(iter(q_in.values()))) if q_in else 0
    mask = np.zeros((1, n), dtype=bool)
    val = np.zeros((1, n, len(outs)), dtype=np.int64)
    if set_values is not None and n > 1:
        mask[0, 1:] = True
        val[0, 1:] = set_values[:-1]
    init = {s.name: np.array([s.init]) for s in (plan.signals.values() if v1 else ins + outs)}
    v = MlpVectors("data", init, {s.name: q_in[s.name][None, :] for s in ins}, mask, val[:, :, 0] if v1 else val)
    with tempfile.TemporaryDirectory(prefix="annfw-run-") as tmp:
        work = Path(tmp)
        exe = target.build_runner([check.runner_source(work), *manifest.sources()], [manifest.dir, work], work,
                                  f"{plan.name}_runner")
        raw = target.run(exe, encode_mlp(plan, [v]) if v1 else encode_mlp2(plan, [v]))
    got = np.frombuffer(raw, dtype="<i2").astype(np.int64)
    if got.size != n * len(outs):
        raise BuildError(f"runner returned {got.size} outputs, expected {n * len(outs)}")
    return got.reshape(n, len(outs))


def reference(plan: MlpPlan, q_in: dict[str, np.ndarray], set_values: np.ndarray | None = None,
              want_float: bool = False):
    """The Python reference's int16 outputs (n, outputs), and per output the share of rows its range clamped;
    with ``want_float`` also the float64 network on the same saturated inputs (outputs clipped to range)."""
    from .reference.mlp import MlpReference
    ref = MlpReference(plan)
    ref.count_clamps = True
    ref.reset_counts()
    n = len(next(iter(q_in.values())))
    n_out = len(plan.outputs)
    v1 = plan.model.version < 2
    if not any(i.lag for i in plan.model.inputs):
        r = ref.run({s: v[:, None] for s, v in q_in.items()}, want_float=want_float)     # static: one batch
        ys, yf = (r[0][:, 0], r[1][:, 0]) if want_float else (r[:, 0], None)
    else:
        mask = None
        sv = None
        if set_values is not None:
            mask = np.zeros((1, n), dtype=bool)
            mask[0, 1:] = True
            sv = np.zeros((1, n, n_out), dtype=np.int64)
            sv[0, 1:] = set_values[:-1]
            if v1:
                sv = sv[:, :, 0]
        r = ref.run({s: v[None, :] for s, v in q_in.items()}, None, sv, mask, want_float=want_float)
        ys, yf = (r[0][0], r[1][0]) if want_float else (r[0], None)
    if v1:       # /1: one output, (n,) -> (n, 1)
        ys = ys.reshape(n, 1)
        yf = None if yf is None else yf.reshape(n, 1)
    clamped = np.broadcast_to(np.asarray(ref.clamped, dtype=float), (n_out,)) / max(n, 1)
    return (ys, [float(c) for c in clamped], yf) if want_float else (ys, [float(c) for c in clamped])


def _fmt(v: float) -> str:
    return repr(float(v))


def write_csv(path: str | os.PathLike, names: list[str], values: np.ndarray) -> Path:
    from annfw.files import write_files_atomic
    p = Path(path)
    lines = [",".join(names)] + [",".join(_fmt(x) for x in row) for row in values]
    write_files_atomic(p.parent if str(p.parent) else Path("."), {p.name: "\n".join(lines) + "\n"}, field="-o")
    return p


# --------------------------------------------------------------------------- the framework

def _probabilities(src: Path, sess, X) -> tuple[np.ndarray, list]:
    """An ONNX classifier's probabilities (rows, classes) and the class labels: the output named like
    probabilities (skl2onnx: a tensor, or ZipMap's list of {label: p}), else its only float output."""
    outs = sess.get_outputs()
    floats = [i for i, o in enumerate(outs) if "float" in o.type or "double" in o.type]
    pick = next((i for i in floats if "prob" in outs[i].name.lower()), floats[0] if len(floats) == 1 else None)
    if pick is None:
        raise InputError(str(src), "--against", f"a classifier with no probability output (outputs: "
                                                f"{', '.join(o.name + ' ' + o.type for o in outs)})")
    y = sess.run([outs[pick].name], {sess.get_inputs()[0].name: X})[0]
    if isinstance(y, list):    # ZipMap: one {label: probability} per row, labels in the model's order
        labels = list(y[0]) if y else []
        return np.array([[float(r[k]) for k in labels] for r in y], dtype=np.float64).reshape(len(y), -1), labels
    y = np.asarray(y, dtype=np.float64).reshape(X.shape[0], -1)
    return y, list(range(y.shape[1]))


_LOADED: dict = {}


def _loaded(p: Path, load):
    """The framework's model of ``p``, loaded once per file version (the closed loop calls it per row)."""
    st = p.stat()
    key = (str(p.resolve()), st.st_mtime_ns, st.st_size)
    if key not in _LOADED:
        _LOADED.clear()
        _LOADED[key] = load()
    return _LOADED[key]


def framework_outputs(src: str | os.PathLike, doc: dict, X: np.ndarray) -> tuple[np.ndarray, str, list | None]:
    """The framework's own outputs on X (rows, the network's inputs in the document's order):
    onnxruntime for .onnx, Keras for .keras/.h5, scikit-learn for .skops.  (outputs, framework, labels):
    ``labels`` is None when the outputs are the network's (a regressor, scikit-learn's logits), else the
    class labels of the probabilities of an ONNX or Keras classifier whose head the import stripped."""
    from .importers import SUFFIXES
    p = Path(src)
    kind = SUFFIXES.get(p.suffix.lower())
    classifier = any("classifier head" in n or "logits" in n for n in doc.get("metadata", {}).get("notes", []))
    if kind == "onnx":
        try:
            import onnxruntime as ort
        except ImportError:
            raise InputError(str(p), "--against", "needs the package onnxruntime to run the ONNX model "
                                                  "(pip install onnxruntime)") from None
        sess = _loaded(p, lambda: ort.InferenceSession(str(p), providers=["CPUExecutionProvider"]))
        inp = sess.get_inputs()[0]
        dt = np.float64 if "double" in inp.type else np.float32
        if classifier:
            y, labels = _probabilities(p, sess, X.astype(dt))
            return y, f"onnxruntime {ort.__version__}", labels
        y = sess.run(None, {inp.name: X.astype(dt)})[0]
        return np.asarray(y, dtype=np.float64).reshape(X.shape[0], -1), f"onnxruntime {ort.__version__}", None
    if kind == "keras":
        import importlib.util
        if importlib.util.find_spec("tensorflow") is None:
            os.environ.setdefault("KERAS_BACKEND", "jax")
        try:
            import keras
        except Exception as exc:   # ImportError, or a backend that fails to load
            raise InputError(str(p), "--against", f"needs the package keras (with a backend: pip install keras jax) "
                                                  f"to run {p.name}: {type(exc).__name__}: {exc}") from None
        try:
            model = _loaded(p, lambda: keras.saving.load_model(str(p), compile=False))
        except Exception as exc:
            raise InputError(str(p), "--against", f"Keras {keras.__version__} cannot load the file: "
                                                  f"{type(exc).__name__}: {exc}") from None
        y = np.asarray(model.predict(X.astype(np.float32), verbose=0), dtype=np.float64).reshape(X.shape[0], -1)
        return y, f"keras {keras.__version__} ({keras.backend.backend()})", \
            list(range(y.shape[1])) if classifier else None
    if kind == "skops":
        try:
            import skops.io as sio
            import sklearn
        except ImportError as exc:
            raise InputError(str(p), "--against", f"needs the packages skops and scikit-learn to run {p.name}: "
                                                  f"{exc}") from None
        est = _loaded(p, lambda: sio.load(p, trusted=sio.get_untrusted_types(file=p)))
        import warnings
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            if classifier or hasattr(est, "predict_proba"):
                y = _sklearn_logits(est, X)
            else:
                y = est.predict(X)
        return np.asarray(y, dtype=np.float64).reshape(X.shape[0], -1), f"scikit-learn {sklearn.__version__}", None
    raise InputError(str(p), "--against", f"no framework runtime for {p.suffix or 'this file'} here: --against runs "
                                          f"onnxruntime (.onnx), Keras (.keras, .h5) or scikit-learn (.skops); a "
                                          f"MATLAB network runs in MATLAB (sim)")


def _sklearn_logits(est, X):
    """A fitted MLPClassifier's (or Pipeline's) logits, by scikit-learn's own forward pass without
    its output activation."""
    steps = est.steps if hasattr(est, "steps") else [("mlp", est)]
    for _, t in steps[:-1]:
        X = t.transform(X)
    mlp = steps[-1][1]
    saved = mlp.out_activation_
    try:
        mlp.out_activation_ = "identity"
        return mlp._forward_pass_fast(X)
    finally:
        mlp.out_activation_ = saved


# --------------------------------------------------------------------------- --against

def lagged_rows(doc: dict, series: dict[str, np.ndarray]) -> np.ndarray:
    """The network's input rows of a document with lags: column c at row k is the physical value of its
    signal at row k - lag, NAME_init's value (0 clamped into the signal's range) before the first row."""
    n = len(next(iter(series.values())))
    X = np.empty((n, len(doc["inputs"])))
    for c, i in enumerate(doc["inputs"]):
        sd = doc["signals"][i["signal"]]
        lag = min(i["lag"], n)
        X[:lag, c] = min(max(0.0, sd["min"]), sd["max"])
        X[lag:, c] = series[i["signal"]][:n - lag]
    return X


def _framework_closed_loop(src, doc: dict, cols: dict, fed: list[str], n: int):
    """The framework row by row, its own previous outputs as the fed-back columns (closed loop)."""
    outs = list(doc["outputs"])
    past = {o: np.zeros(n) for o in fed}
    y = None
    framework = labels = None
    for k in range(n):
        window = {s: v[:k + 1] for s, v in cols.items()}
        window.update({o: past[o][:k + 1] for o in fed})
        yk, framework, labels = framework_outputs(src, doc, lagged_rows(doc, window)[k:k + 1])
        if y is None:
            y = np.empty((n, yk.shape[1]))
        y[k] = yk[0]
        for o in fed:
            past[o][k] = yk[0, outs.index(o)]
    return (y if y is not None else np.zeros((0, len(outs)))), framework, labels


def _same_signals(plan: MlpPlan, doc: dict, src) -> None:
    m = plan.model
    ins = [s for s in doc["signals"] if s not in doc["outputs"]]
    if list(doc["outputs"]) != list(m.output_signals) or ins != list(m.input_signals) or \
            [(i["signal"], i["lag"]) for i in doc["inputs"]] != [(i.signal, i.lag) for i in m.inputs]:
        raise InputError(str(src), "--against", f"expected a network with MODEL's inputs {', '.join(m.input_signals)} "
                                                f"and outputs {', '.join(m.output_signals)}, got inputs {', '.join(ins)} "
                                                f"and outputs {', '.join(doc['outputs'])} (name them with "
                                                f"--input-names / --output-names)")


def against(plan: MlpPlan, manifest, check, target, src: str | os.PathLike, doc: dict, data_path) -> dict:
    """Run the framework of SRC and the C on the rows of ``data_path``; per output the error in physical
    units and as a share of the span, the bound (module docstring) and the clamped share."""
    from .bound import error_bounds
    from .importers.document import evaluate
    _same_signals(plan, doc, src)
    m = plan.model
    ins = list(m.input_signals)
    outs = list(m.output_signals)
    fed = [o for o in outs if any(i.signal == o for i in m.inputs)]
    from .importers.document import read_csv
    measured = bool(fed) and all(o in read_csv(data_path, "--data") for o in fed)
    cols = read_data(data_path, ins + (fed if measured else []))
    q_in, in_share = quantise(plan, ins, cols)
    n = len(cols[ins[0]])
    # the framework: its inputs are the document's input columns in order; a network with lags (a static
    # network imported with --lags) gets at row k each signal's value at row k - lag (NAME_init's value,
    # 0 clamped into the range, before the first row); the fed-back outputs teacher-forced (lagged_rows)
    fb: dict[str, np.ndarray] = {}
    if not any(i["lag"] for i in doc["inputs"]):
        X = np.stack([cols[i["signal"]] for i in doc["inputs"]], axis=1)
        y_fw, framework, labels = framework_outputs(src, doc, X)
    elif measured:        # one step ahead on the CSV's measured outputs
        fb = {o: cols[o] for o in fed}
        y_fw, framework, labels = framework_outputs(src, doc, lagged_rows(doc, {**cols, **fb}))
    else:                 # closed loop: the framework's own previous outputs, one row at a time
        y_fw, framework, labels = _framework_closed_loop(src, doc, cols, fed, n)
        fb = {o: y_fw[:, outs.index(o)] for o in fed}
    if labels is not None and fed:
        raise InputError(str(src), "--against", "a classifier with fed-back outputs: expected a regressor")
    head = doc.get("metadata", {}).get("classifier_output") if labels is not None else None
    if labels is not None and head not in ("softmax", "logistic"):
        raise InputError(str(src), "--against", f"a classifier whose stripped head is {head!r}: expected softmax or "
                                                f"logistic (metadata.classifier_output) to apply to the C's logits")
    if head is None and y_fw.shape[1] != len(outs):
        raise InputError(str(src), "--against", f"the framework gives {y_fw.shape[1]} outputs, MODEL has {len(outs)}")
    set_q = None
    if fed:   # teacher forcing: before step k >= 1, set_last_outputs gets the fed-back values of row k - 1
        set_q = np.stack([np.clip(np.rint((fb[o] if o in fb else y_fw[:, j]) * 2.0**plan.signals[o].frac),
                                  -32768, 32767) for j, o in enumerate(outs)], axis=1).astype(np.int64)
    yq = run_c(plan, manifest, check, target, q_in, set_q)
    ys, clamped, yf = reference(plan, q_in, set_q, want_float=True)
    mism = int(np.any(yq != ys, axis=1).sum())
    lsb = np.array([plan.signals[o].lsb for o in outs])
    y_c = yq * lsb[None, :]
    # the float64 of SRC's network: on the raw rows, and on the inputs the C sees with its output clamp
    raw = {**cols, **fb}
    y64 = evaluate(doc, raw, dtype="float64", saturate=False, feedback="measured" if fed else None)
    seen = {s: np.clip(q_in[s], plan.signals[s].lo, plan.signals[s].hi) * plan.signals[s].lsb for s in ins}
    for j, o in enumerate(outs):      # the fed-back values as set_last_outputs gives them to the C
        if o in fb:
            seen[o] = np.clip(set_q[:, j], plan.signals[o].lo, plan.signals[o].hi) * plan.signals[o].lsb
    d2 = dict(doc, signals={k: dict(v, **({"min": m.signals[k].min, "max": m.signals[k].max})) for k, v in doc["signals"].items()},
              clamp_outputs=False)
    y64c = evaluate(d2, seen, dtype="float64", saturate=True, feedback="measured" if fed else None)
    for j, o in enumerate(outs):
        y64c[:, j] = np.clip(y64c[:, j], m.signals[o].min, m.signals[o].max)
    blk = next((b for b in manifest.blocks if b["name"] == plan.name), {})
    bl = blk.get("error_bound_lsb") or {}
    computed = error_bounds(plan)
    res = {"source": str(src), "framework": framework, "data": str(data_path), "rows": n, "mismatches": mism,
           "inputs_clamped_share": {s: in_share[s] for s in ins}, "outputs": {}}
    if fed:
        res["teacher_forcing"] = {"outputs": fed, "from": "measured" if measured else "framework"}
    ok = True
    if head:
        return _against_classifier(res, head, labels, outs, y_c, y64, y64c, yf, y_fw, lsb, bl, computed, clamped,
                                   mism, src)
    for j, o in enumerate(outs):
        err = float(np.max(np.abs(y_c[:, j] - y_fw[:, j]))) if n else 0.0
        span = float(np.max(y_fw[:, j]) - np.min(y_fw[:, j])) if n else 0.0
        proven = float(bl.get(o, computed[j])) * lsb[j]
        handling = float(np.max(np.abs(y64c[:, j] - y64[:, j]))) if n else 0.0
        ffloat = float(np.max(np.abs(y64[:, j] - y_fw[:, j]))) if n else 0.0
        bound = proven + handling + ffloat
        # MODEL's float64 network against SRC's, on the inputs the C sees: 0 for the same network (a float32
        # source's weights are exact in float64); a C made for another network fails here however loose the bound
        netdiff = float(np.max(np.abs(yf[:, j] - y64c[:, j]))) if n else 0.0
        nettol = max(NETWORK_TOLERANCE * span, 1e-12)
        res["outputs"][o] = {
            "max_abs_error": err, "span": span, "share_of_span": err / span if span > 0 else None,
            "bound": bound, "bound_share_of_span": bound / span if span > 0 else None,
            "bound_terms": {"proven": proven, "input_handling": handling, "framework_float": ffloat},
            "clamped_share": clamped[j], "within_bound": err <= bound,
            "network_difference": netdiff, "network_tolerance": nettol, "same_network": netdiff <= nettol,
        }
        ok &= err <= bound and netdiff <= nettol
    res["passed"] = bool(ok and mism == 0)
    return res


def apply_head(head: str, z: np.ndarray, classes: int) -> np.ndarray:
    """The stripped classifier head in float64 on logits z (rows, logits): softmax, or the logistic
    (one logit and two classes: [1 - p, p], p(class 1) = logistic(z))."""
    z = np.asarray(z, dtype=np.float64)
    if head == "softmax":
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)
    p = 1.0 / (1.0 + np.exp(-z))
    return np.concatenate([1.0 - p, p], axis=1) if z.shape[1] == 1 and classes == 2 else p


def head_bound(head: str, b: np.ndarray, classes: int) -> np.ndarray:
    """Per class, a bound on |head(z) - head(z')| given |z_j - z'_j| <= b_j for every logit.

    By the mean value theorem on the segment z -> z', |dp_i| <= sum_j |dp_i/dz_j| b_j at some point.
    Logistic: dp/dz = p (1 - p) <= 1/4, so b/4 (p0 = 1 - p1 has the same).  Softmax: dp_i/dz_j =
    p_i (delta_ij - p_j), so sum_j |dp_i/dz_j| b_j = p_i (1 - p_i) b_i + p_i sum_{j != i} p_j b_j
    <= p_i (1 - p_i) (b_i + max_{j != i} b_j) <= (b_i + max_{j != i} b_j) / 4, which is at most
    0.5 max_j b_j and 0.5 sum_j b_j.
    """
    b = np.asarray(b, dtype=np.float64)
    if head == "logistic":
        return np.full(classes, b[0] / 4) if b.size == 1 and classes == 2 else b / 4
    if b.size == 1:
        return np.zeros(1)     # softmax of one logit is 1
    return np.array([(b[i] + np.delete(b, i).max()) / 4 for i in range(b.size)])


def _against_classifier(res, head, labels, outs, y_c, y64, y64c, yf, y_fw, lsb, bl, computed, clamped, mism, src):
    """``against`` for an ONNX or Keras classifier whose head the import stripped: the head applied in
    float64 to the C's logits (physical units) against the framework's probabilities, per class.
    bound = head_bound(proven + input_handling per logit) + framework_float, the last measured as
    |head(float64 logits of SRC's network on the raw rows) - framework|.  The span is 1 (probabilities)."""
    n = y_c.shape[0]
    k = y_fw.shape[1]
    p_c = apply_head(head, y_c, k)
    p64 = apply_head(head, y64, k)
    if p_c.shape[1] != k:
        raise InputError(str(src), "--against", f"the framework gives {k} probabilities, {head} of MODEL's "
                                                f"{len(outs)} logits gives {p_c.shape[1]}")
    logit_b, logit = np.zeros(len(outs)), {}
    ok = True
    for j, o in enumerate(outs):
        proven = float(bl.get(o, computed[j])) * lsb[j]
        handling = float(np.max(np.abs(y64c[:, j] - y64[:, j]))) if n else 0.0
        logit_b[j] = proven + handling
        span = float(np.max(y64[:, j]) - np.min(y64[:, j])) if n else 0.0
        netdiff = float(np.max(np.abs(yf[:, j] - y64c[:, j]))) if n else 0.0
        nettol = max(NETWORK_TOLERANCE * span, 1e-12)
        logit[o] = {"bound": logit_b[j], "proven": proven, "input_handling": handling, "span": span,
                    "network_difference": netdiff, "network_tolerance": nettol, "same_network": netdiff <= nettol,
                    "clamped_share": clamped[j]}
        ok &= netdiff <= nettol
    hb = head_bound(head, logit_b, k)
    same = all(v["same_network"] for v in logit.values())
    worst = max(logit.values(), key=lambda v: v["network_difference"] / (v["span"] or 1.0))
    for i, lab in enumerate(labels):
        err = float(np.max(np.abs(p_c[:, i] - y_fw[:, i]))) if n else 0.0
        ffloat = float(np.max(np.abs(p64[:, i] - y_fw[:, i]))) if n else 0.0
        bound = float(hb[i]) + ffloat
        res["outputs"][f"p{lab}"] = {
            "max_abs_error": err, "span": 1.0, "share_of_span": err, "bound": bound, "bound_share_of_span": bound,
            "bound_terms": {"head_of_logit_bounds": float(hb[i]), "framework_float": ffloat},
            "clamped_share": max(v["clamped_share"] for v in logit.values()), "within_bound": err <= bound,
            "network_difference": worst["network_difference"], "network_tolerance": worst["network_tolerance"],
            "same_network": same,
        }
        ok &= err <= bound
    res["head"] = {"type": head, "labels": [lab.item() if hasattr(lab, "item") else lab for lab in labels],
                   "logits": logit}
    res["passed"] = bool(ok and mism == 0)
    return res


def print_against(res: dict, out=sys.stdout) -> None:
    print(f"against {res['source']} ({res['framework']}) on {res['rows']} rows of {res['data']}:", file=out)
    tf = res.get("teacher_forcing")
    if tf:
        print(f"  teacher-forced: {', '.join(tf['outputs'])} fed back from "
              f"{'the CSV (measured), one step ahead' if tf['from'] == 'measured' else 'the framework (its previous output, closed loop)'}",
              file=out)
    for s, sh in res["inputs_clamped_share"].items():
        if sh:
            print(f"  input {s}: {100 * sh:.2f} % of rows outside its range, saturated by the C", file=out)
    for o, r in res["outputs"].items():
        share = "" if r["share_of_span"] is None else f" = {100 * r['share_of_span']:.4f} % of span {r['span']:.6g}"
        bshare = "" if r["bound_share_of_span"] is None else f" ({100 * r['bound_share_of_span']:.4f} %)"
        flag = "" if r["within_bound"] else "  EXCEEDS THE BOUND"
        if not r["same_network"]:
            d = r["network_difference"]
            rel = " (in the logits)" if "head" in res else f" ({100 * d / r['span']:.4f} % of span)" if r["span"] else ""
            flag += f"  MODEL'S NETWORK DIFFERS FROM SRC'S by {d:.6g}{rel}"
        print(f"  {o:<18} max |C - framework| {r['max_abs_error']:.6g}{share}; bound {r['bound']:.6g}{bshare}; "
              f"clamped {100 * r['clamped_share']:.2f} % of rows{flag}", file=out)
    if res["mismatches"]:
        print(f"  {res['mismatches']} rows where the C differs from the Python reference", file=out)


def fmt_share(x: float | None) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{100 * x:.4f} %"
