"""Keras: the importer reads the files (zip, JSON, h5py) without Keras; models built with Keras itself
are tested where Keras is installed (KERAS_BACKEND=jax)."""

from __future__ import annotations

import json
import os
import sys
import zipfile

import numpy as np
import pytest

from annfw.codegen.importers import evaluate, import_file
from annfw.errors import InputError

from .conftest import FIXTURES, share_of_span

pytest.importorskip("h5py")
RNG = np.random.default_rng(9)
SEQ = FIXTURES / "keras" / "keras_seq_relu_tanh.keras"


def rewrite_config(src, dst, edit):
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for name in z.namelist():
            data = z.read(name)
            if name == "config.json":
                cfg = json.loads(data)
                edit(cfg)
                data = json.dumps(cfg).encode()
            out.writestr(name, data)
    return dst


def test_import_needs_no_keras_or_tensorflow():
    """Importing a .keras file loads neither keras nor tensorflow (a fresh interpreter)."""
    import subprocess
    code = ("import sys\nfrom annfw.codegen.importers import import_file\n"
            f"import_file({str(SEQ)!r}, calibration={str(FIXTURES / 'keras' / 'keras_seq_relu_tanh_keras.calibration.csv')!r})\n"
            "bad = [m for m in sys.modules if m.split('.')[0] in ('keras', 'tensorflow', 'jax', 'torch')]\n"
            "assert not bad, bad\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr


def test_normalization_becomes_the_input_scaling():
    doc = import_file(SEQ, calibration=FIXTURES / "keras" / "keras_seq_relu_tanh_keras.calibration.csv")
    assert all(doc["signals"][f"x{i}"]["scaling"]["kind"] == "std" for i in range(3))
    assert [l["activation"] for l in doc["layers"]] == ["relu", "tanh", "linear"]
    mixed = import_file(FIXTURES / "keras" / "keras_func_mixed.keras",
                        calibration=FIXTURES / "keras" / "keras_func_mixed_keras.calibration.csv")
    assert [l["activation"] for l in mixed["layers"]] == [{"type": "leaky_relu", "alpha": pytest.approx(0.1)},
                                                          "sigmoid", {"type": "clip", "min": 0.0, "max": 6.0}, "linear"]
    assert mixed["signals"]["x1"]["scaling"]["kind"] == "std"     # Rescaling(0.2, offset -1): x_n = (x - 5) / 5
    assert mixed["signals"]["x1"]["scaling"]["mean"] == pytest.approx(5.0)


def test_unsupported_layers_are_named(tmp_path):
    def add_layer(cfg):
        cfg["config"]["layers"].insert(3, {"class_name": "BatchNormalization", "config": {"name": "bn"}})
    with pytest.raises(InputError, match=r"bn, BatchNormalization.*not supported; supported: Dense"):
        import_file(rewrite_config(SEQ, tmp_path / "bn.keras", add_layer), ranges=[])

    def rescale_late(cfg):
        cfg["config"]["layers"].insert(3, {"class_name": "Rescaling", "config": {"name": "late", "scale": 2.0,
                                                                                 "offset": 0.0}})
    with pytest.raises(InputError, match="only before the first Dense"):
        import_file(rewrite_config(SEQ, tmp_path / "late.keras", rescale_late))

    def elu(cfg):
        cfg["config"]["layers"][2]["config"]["activation"] = "elu"
    with pytest.raises(InputError, match="activation 'elu' is not supported"):
        import_file(rewrite_config(SEQ, tmp_path / "elu.keras", elu))

    def softmax(cfg):
        cfg["config"]["layers"][-1]["config"]["activation"] = "softmax"
    doc = import_file(rewrite_config(SEQ, tmp_path / "sm.keras", softmax),
                      calibration=FIXTURES / "keras" / "keras_seq_relu_tanh_keras.calibration.csv")
    assert doc["metadata"]["classifier_output"] == "softmax" and doc["layers"][-1]["activation"] == "linear"
    (tmp_path / "junk.keras").write_bytes(b"nope")
    with pytest.raises(InputError, match="junk.keras"):
        import_file(tmp_path / "junk.keras")


def test_functional_branch_is_rejected(tmp_path):
    def branch(cfg):
        layers = cfg["config"]["layers"]
        # the last Dense takes the input layer instead of the layer before it
        layers[-1]["inbound_nodes"][0]["args"][0]["config"]["keras_history"][0] = "u"
    with pytest.raises(InputError, match="linear chain"):
        import_file(rewrite_config(FIXTURES / "keras" / "keras_func_mixed.keras", tmp_path / "b.keras", branch))


# ----------------------------------------------------------------------------- with Keras itself

@pytest.fixture(scope="module")
def keras():
    os.environ.setdefault("KERAS_BACKEND", "jax")
    return pytest.importorskip("keras")


@pytest.mark.parametrize("suffix", ["keras", "h5"])
def test_models_built_by_keras(keras, tmp_path, suffix):
    L = keras.layers
    keras.utils.set_random_seed(0)
    X = np.c_[RNG.uniform(-1, 1, 200), RNG.uniform(0, 100, 200)].astype(np.float32)
    models = [
        keras.Sequential([keras.Input((2,)), L.Normalization(mean=[0.0, 50.0], variance=[0.3, 800.0]),
                          L.Dense(5, activation="relu6"), L.Dense(4, activation="leaky_relu"),
                          L.Dense(3, activation="hard_tanh"), L.Dense(2, activation="sigmoid")]),
        keras.Sequential([keras.Input((2,)), L.Rescaling(0.01), L.Dense(6, use_bias=False), L.ReLU(negative_slope=0.2),
                          L.Dense(4), L.Activation("tanh"), L.Dropout(0.5), L.Dense(3)]),
    ]
    T = np.c_[np.sin(3 * X[:, 0]), X[:, 1] / 100, X[:, 0] * X[:, 1] / 100]
    for i, model in enumerate(models):
        model.compile(optimizer=keras.optimizers.Adam(0.02), loss="mse")
        model.fit(X, T[:, :model.output_shape[-1]], epochs=60, batch_size=32, verbose=0)
        p = tmp_path / f"m{i}.{suffix}"
        model.save(p)
        doc = import_file(p, calibration=X.astype(np.float64))
        ref = np.asarray(model.predict(X, verbose=0))
        assert share_of_span(evaluate(doc, X, dtype="float32"), ref) <= 1e-6, i


def test_weights_found_by_keras_3_container_names(tmp_path):
    """An older Keras 3 weights file without the layers' names on their vars groups: found by Keras 3's
    own naming (snake_case class names, _1, _2 ... in layer order)."""
    import io

    import h5py
    src = FIXTURES / "keras" / "keras_func_mixed.keras"
    dst = tmp_path / "old.keras"
    with zipfile.ZipFile(src) as z, zipfile.ZipFile(dst, "w") as out:
        for name in z.namelist():
            data = z.read(name)
            if name == "model.weights.h5":
                buf = io.BytesIO(data)
                with h5py.File(buf, "r+") as f:
                    for key in f["layers"]:
                        if "vars" in f["layers"][key] and "name" in f["layers"][key]["vars"].attrs:
                            del f["layers"][key]["vars"].attrs["name"]
                data = buf.getvalue()
            out.writestr(name, data)
    cal = FIXTURES / "keras" / "keras_func_mixed_keras.calibration.csv"
    assert import_file(dst, calibration=cal)["layers"] == import_file(src, calibration=cal)["layers"]
