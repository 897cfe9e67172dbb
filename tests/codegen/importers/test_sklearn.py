"""scikit-learn: the Python API (annfw.import_sklearn) on estimators fitted here, and .skops files."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

sklearn = pytest.importorskip("sklearn")
from sklearn.neural_network import MLPClassifier, MLPRegressor  # noqa: E402
from sklearn.pipeline import make_pipeline  # noqa: E402
from sklearn.preprocessing import MinMaxScaler, StandardScaler  # noqa: E402

import annfw  # noqa: E402
from annfw.codegen.importers import evaluate, import_file  # noqa: E402
from annfw.errors import InputError  # noqa: E402

from .conftest import FIXTURES, framework_outputs, share_of_span  # noqa: E402

RNG = np.random.default_rng(1)
X = np.c_[RNG.uniform(-2, 2, 300), RNG.uniform(0, 10, 300), RNG.uniform(-50, 50, 300)]
Y = np.c_[np.sin(X[:, 0]), X[:, 1] * X[:, 2] / 50, X[:, 0] * X[:, 1]]


def fit(est, y):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return est.fit(X, y)


@pytest.mark.parametrize("act", ["relu", "tanh", "logistic", "identity"])
@pytest.mark.parametrize("hidden", [(6,), (6, 5), (6, 5, 4)])
@pytest.mark.parametrize("scaler", [None, StandardScaler, lambda: MinMaxScaler((-2, 3))])
def test_regressor_matches_predict(act, hidden, scaler):
    mlp = MLPRegressor(hidden_layer_sizes=hidden, activation=act, max_iter=40, random_state=0)
    est = fit(make_pipeline(scaler(), mlp) if scaler else mlp, Y)
    doc = annfw.import_sklearn(est, calibration=X, name="reg")
    assert doc["name"] == "reg" and doc["outputs"] == ["y0", "y1", "y2"]
    assert share_of_span(evaluate(doc, X), est.predict(X)) <= 1e-9
    if scaler is StandardScaler:
        assert doc["signals"]["x2"]["scaling"]["kind"] == "std"
        assert doc["signals"]["x2"]["scaling"]["mean"] == est[0].mean_[2]


def test_minmax_scaler_gives_the_range_without_calibration():
    est = fit(make_pipeline(MinMaxScaler(), MLPRegressor(hidden_layer_sizes=(5,), max_iter=30, random_state=0)), Y[:, 0])
    doc = annfw.import_sklearn(est, ranges={"y0": (-2, 2)})
    assert doc["signals"]["x1"]["min"] == est[0].data_min_[1] and doc["signals"]["x1"]["max"] == est[0].data_max_[1]
    assert doc["signals"]["x1"]["scaling"] == {"kind": "minmax", "a": 0.0, "b": 1.0}
    assert doc["metadata"]["ranges"]["x1"] == "model scaling"
    assert share_of_span(evaluate(doc, X), est.predict(X)[:, None]) <= 1e-9


def test_classifiers_give_logits_and_predict_proba_through_softmax_or_logistic():
    for y, kind in [(np.digitize(X[:, 0], [-0.5, 0.5]), "softmax"), ((X[:, 1] > 5).astype(int), "logistic"),
                    (np.c_[X[:, 0] > 0, X[:, 1] > 5].astype(int), "logistic")]:
        est = fit(make_pipeline(StandardScaler(), MLPClassifier(hidden_layer_sizes=(7, 5), max_iter=50,
                                                                 random_state=0)), y)
        doc = annfw.import_sklearn(est, calibration=X)
        assert doc["metadata"]["classifier_output"] == kind
        assert doc["layers"][-1]["activation"] == "linear"
        assert share_of_span(framework_outputs(doc, X, kind, "float64"), est.predict_proba(X)) <= 1e-9


def test_names_from_the_options_and_from_feature_names():
    est = fit(MLPRegressor(hidden_layer_sizes=(4,), max_iter=20, random_state=0), Y[:, :2])
    est.feature_names_in_ = np.array(["angle", "speed", "torque"], dtype=object)   # as a DataFrame fit sets it
    cal = {"angle": X[:, 0], "speed": X[:, 1], "torque": X[:, 2]}
    doc = annfw.import_sklearn(est, calibration=cal, output_names="u,v")
    assert list(doc["signals"]) == ["angle", "speed", "torque", "u", "v"]
    est.feature_names_in_ = np.array(["angle", "speed (rpm)", "torque"], dtype=object)   # not C names: x0..
    assert list(annfw.import_sklearn(est, calibration=X)["signals"])[:3] == ["x0", "x1", "x2"]


def test_unsupported_estimators_and_missing_ranges():
    from sklearn.linear_model import LinearRegression
    with pytest.raises(InputError, match="MLPRegressor or MLPClassifier"):
        annfw.import_sklearn(LinearRegression().fit(X, Y))
    with pytest.raises(InputError, match="not fitted"):
        annfw.import_sklearn(MLPRegressor())
    est = fit(MLPRegressor(hidden_layer_sizes=(4,), max_iter=20, random_state=0), Y)
    with pytest.raises(InputError, match=r"no range for input\(s\) x0, x1, x2"):
        annfw.import_sklearn(est)
    with pytest.raises(InputError, match=r"no range for output\(s\) y0, y1, y2"):
        annfw.import_sklearn(est, ranges=["x0=-2:2", "x1=0:10", "x2=-50:50"])
    doc = annfw.import_sklearn(est, ranges=["x0=-2:2", "x1=0:10", "x2=-50:50", "y0=-1:1", "y1=-10:10", "y2=-20:20"])
    assert doc["signals"]["x2"]["min"] == -50.0


def test_skops_files_load_without_pickle_and_refuse_other_types(tmp_path):
    sio = pytest.importorskip("skops.io")
    est = fit(make_pipeline(StandardScaler(), MLPRegressor(hidden_layer_sizes=(4,), max_iter=20, random_state=0)), Y)
    p = tmp_path / "m.skops"
    sio.dump(est, p)
    doc = import_file(p, calibration=X)
    assert share_of_span(evaluate(doc, X), est.predict(X)) <= 1e-9
    from sklearn.ensemble import RandomForestRegressor
    sio.dump(RandomForestRegressor(n_estimators=2).fit(X, Y), tmp_path / "rf.skops")
    with pytest.raises(InputError, match="types annfw does not load"):
        import_file(tmp_path / "rf.skops", calibration=X)
    (tmp_path / "bad.skops").write_bytes(b"\x80\x04pickle")
    with pytest.raises(InputError, match="bad.skops"):
        import_file(tmp_path / "bad.skops")


def test_the_skops_fixtures_are_what_sklearn_predicts():
    """The committed .skops files load in skops too (the fixtures are real)."""
    sio = pytest.importorskip("skops.io")
    from annfw.codegen.importers import read_csv
    p = FIXTURES / "sklearn" / "skl_reg_tanh1"
    est = sio.load(p.with_suffix(".skops"), trusted=sio.get_untrusted_types(file=p.with_suffix(".skops")))
    cal = read_csv(str(p) + ".calibration.csv")
    exp = read_csv(str(p) + ".expected.csv")
    Xc = np.c_[cal["x0"], cal["x1"], cal["x2"]]
    np.testing.assert_array_equal(est.predict(Xc), np.c_[exp["y0"], exp["y1"]])
