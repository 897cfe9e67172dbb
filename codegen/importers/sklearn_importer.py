"""scikit-learn MLPRegressor / MLPClassifier (and a scaler before them) -> :class:`Network`.

Through the Python API (:func:`from_estimator`, ``annfw.import_sklearn``) or from a
``.skops`` file (:func:`import_skops`; skops' own format, loaded with an explicit list
of trusted types: no file is ever unpickled).  A Pipeline of StandardScaler or
MinMaxScaler followed by the MLP folds the scaler into the inputs' scaling.  A
classifier is imported up to its logits: the output activation (logistic or softmax)
is stripped and named in the document's metadata.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from annfw.errors import InputError

from .document import Dense, Network, Scaling

ACTIVATIONS = {"identity": "linear", "logistic": "sigmoid", "tanh": "tanh", "relu": "relu"}
# the types a .skops file may hold for annfw to load it
TRUSTED = [
    "sklearn.neural_network._multilayer_perceptron.MLPRegressor",
    "sklearn.neural_network._multilayer_perceptron.MLPClassifier",
    "sklearn.pipeline.Pipeline",
    "sklearn.preprocessing._data.StandardScaler",
    "sklearn.preprocessing._data.MinMaxScaler",
    "sklearn.preprocessing._label.LabelBinarizer",
    "sklearn.neural_network._stochastic_optimizers.AdamOptimizer",
    "sklearn.neural_network._stochastic_optimizers.SGDOptimizer",
    "numpy.random._mt19937.MT19937",
    "numpy.random.mtrand.RandomState",
    "numpy.random._generator.Generator",
    "numpy.random._pcg64.PCG64",
    "builtins.slice",
    "numpy.float64", "numpy.int64", "numpy.dtype", "numpy.ndarray",
]


def _fail(src, field, expected):
    raise InputError(src, field, expected)


def _scaler(step, src, fp, n) -> list[Scaling]:
    name = type(step).__name__
    if name == "StandardScaler":
        mean = np.zeros(n) if getattr(step, "mean_", None) is None else np.asarray(step.mean_, dtype=np.float64)
        std = np.ones(n) if getattr(step, "scale_", None) is None else np.asarray(step.scale_, dtype=np.float64)
        return [Scaling("std", mean=float(m), std=float(s)) for m, s in zip(mean, std)]
    if name == "MinMaxScaler":
        if getattr(step, "clip", False):
            _fail(src, fp, "MinMaxScaler(clip=True) is not supported (annfw saturates inputs to their ranges instead)")
        a, b = (float(v) for v in step.feature_range)
        out = []
        for lo, hi, g, o in zip(step.data_min_, step.data_max_, step.scale_, step.min_):
            lo, hi = float(lo), float(hi)
            if hi > lo:
                out.append(Scaling("minmax", lo, hi, a, b))
            else:                     # a constant feature: sklearn's scale is (b - a) / 1
                out.append(Scaling.affine(float(g), float(o)))
        return out
    _fail(src, fp, f"expected StandardScaler or MinMaxScaler before the MLP, got {name}")


def from_estimator(est, source: str | None = None) -> Network:
    """An MLPRegressor or MLPClassifier, alone or as the last step of a Pipeline of scalers."""
    src = source or f"<{type(est).__name__}>"
    steps = [("", est)]
    if type(est).__name__ == "Pipeline":
        steps = list(est.steps)
        if not steps:
            _fail(src, "steps", "expected scalers and then an MLP")
    mlp_name, mlp = steps[-1]
    kind = type(mlp).__name__
    if kind not in ("MLPRegressor", "MLPClassifier"):
        _fail(src, f"steps[{len(steps) - 1}]" if len(steps) > 1 else None,
              f"expected an MLPRegressor or MLPClassifier (alone or last in a Pipeline), got {kind}")
    if not hasattr(mlp, "coefs_"):
        _fail(src, None, f"the {kind} is not fitted")
    act = ACTIVATIONS.get(mlp.activation)
    if act is None:
        _fail(src, "activation", f"expected one of {', '.join(ACTIVATIONS)}, got {mlp.activation!r}")
    coefs = [np.asarray(w, dtype=np.float64) for w in mlp.coefs_]
    inter = [np.asarray(b, dtype=np.float64) for b in mlp.intercepts_]
    n_in = coefs[0].shape[0]
    layers = [Dense(w.T, b, act) for w, b in zip(coefs, inter)]
    notes = []
    classifier = None
    out_act = mlp.out_activation_
    if kind == "MLPClassifier":
        classifier = "softmax" if out_act == "softmax" else "logistic"
        layers[-1].activation = "linear"
        notes.append(f"stripped the output activation ({out_act}): the network computes the logits; "
                     f"predict_proba is {classifier} of the outputs")
    else:
        layers[-1].activation = ACTIVATIONS[out_act]
    if getattr(mlp, "loss", "squared_error") == "poisson":
        _fail(src, "loss", "MLPRegressor(loss='poisson') predicts exp of the last layer: not supported")

    scaling: dict[str, Scaling] = {}
    for si, (sname, step) in enumerate(steps[:-1]):
        if step in (None, "passthrough"):
            continue
        per = _scaler(step, src, f"steps[{si}] ({sname})", n_in)
        for i, sc in enumerate(per):
            key = f"x{i}"
            prev = scaling.get(key)
            if prev is None:
                scaling[key] = sc
            else:   # two scalers: the second applied after the first
                g, o = _affine(sc)
                scaling[key] = prev.then_affine(g, o)
    names = {}
    feat = getattr(steps[0][1], "feature_names_in_", None)
    if feat is not None:
        from .document import C_IDENT, C_KEYWORDS
        fn = [str(f) for f in feat]
        if all(C_IDENT.match(f) and f not in C_KEYWORDS for f in fn):
            names = {f"x{i}": f for i, f in enumerate(fn)}
    n_out = layers[-1].weights.shape[0]
    net = Network("scikit-learn", src, layers, n_in, n_out, scaling=scaling, dtype="float64", notes=notes,
                  classifier=classifier, names=names,
                  name=_ident(Path(source).stem) if source else kind.lower())
    return net


def _affine(sc: Scaling) -> tuple[float, float]:
    """The scaling as x_n = g x + o."""
    if sc.kind == "std":
        return 1.0 / sc.std, -sc.mean / sc.std
    if sc.kind == "minmax":
        g = (sc.b - sc.a) / (sc.hi - sc.lo)
        return g, sc.a - g * sc.lo
    return 1.0, 0.0


def _ident(stem: str) -> str:
    import re
    s = re.sub(r"[^A-Za-z0-9_]", "_", stem) or "model"
    return s if not s[0].isdigit() else "m_" + s


def import_skops(path: str | Path) -> Network:
    """A .skops file of an MLP (or a Pipeline of scalers and an MLP), loaded without pickle."""
    try:
        import skops.io as sio
    except ImportError:  # pragma: no cover - the import extra brings it
        raise InputError(str(path), None, "reading .skops needs skops and scikit-learn: pip install 'annfw[import]'") \
            from None
    p = Path(path)
    if not p.is_file():
        raise InputError(str(p), None, "no such file")
    try:
        untrusted = sio.get_untrusted_types(file=p)
    except Exception as exc:  # noqa: BLE001 - a bad file
        raise InputError(str(p), None, f"expected a skops file: {exc}") from None
    other = [t for t in untrusted if t not in TRUSTED]
    if other:
        raise InputError(str(p), None, f"the file holds types annfw does not load: {', '.join(other)} "
                                       f"(expected an MLPRegressor/MLPClassifier, optionally after scalers in a Pipeline)")
    try:
        est = sio.load(p, trusted=[t for t in untrusted if t in TRUSTED])
    except Exception as exc:  # noqa: BLE001
        raise InputError(str(p), None, f"cannot load the skops file: {exc}") from None
    return from_estimator(est, str(p))


def predict_logits(est, X) -> np.ndarray:
    """The estimator's own last-layer pre-activation (for checks): sklearn's forward pass."""
    mlp = est.steps[-1][1] if type(est).__name__ == "Pipeline" else est
    Xt = np.asarray(X, dtype=np.float64)
    if type(est).__name__ == "Pipeline":
        for _, step in est.steps[:-1]:
            if step not in (None, "passthrough"):
                Xt = step.transform(Xt)
    h = Xt
    fn = {"identity": lambda z: z, "logistic": lambda z: 1 / (1 + np.exp(-z)), "tanh": np.tanh,
          "relu": lambda z: np.maximum(z, 0)}[mlp.activation]
    for i, (w, b) in enumerate(zip(mlp.coefs_, mlp.intercepts_)):
        h = h @ w + b
        if i < len(mlp.coefs_) - 1:
            h = fn(h)
    return h


__all__ = ["from_estimator", "import_skops", "predict_logits"]
