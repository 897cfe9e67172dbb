"""annfw.codegen.importers: trained networks from other frameworks -> one annfw-mlp/2 document.

One converter per framework, each reading its files without running the framework
(``docs/importing.md``):

* ONNX (``.onnx``): :mod:`.onnx_importer`, with the ``onnx`` package;
* Keras (``.keras``, legacy ``.h5``): :mod:`.keras_importer`, zip + JSON + h5py, no TensorFlow or Keras;
* scikit-learn (an estimator, ``.skops``): :mod:`.sklearn_importer`;
* MATLAB shallow networks (``.json`` written by ``annfw_export_net.m``): :mod:`.matlab_importer`.

Each gives a :class:`~.document.Network`; :func:`~.document.build_document` names the
signals, settles the ranges and writes the document, and :func:`~.document.evaluate`
is a float64 / float32 reference of it.  The framework packages are imported only
when a file of theirs is read.
"""

from __future__ import annotations

import os
from pathlib import Path

from annfw.errors import InputError

from .document import (FORMAT, Dense, Network, Scaling, build_document, document_text, evaluate, parse_range,
                       read_csv, validate_document, write_document)

SUFFIXES = {".onnx": "onnx", ".keras": "keras", ".h5": "keras", ".hdf5": "keras", ".skops": "skops",
            ".json": "matlab"}
MATLAB_DIR = Path(__file__).resolve().parent / "matlab"


def read_network(path: str | os.PathLike, kind: str | None = None) -> Network:
    """The network in a file, by its suffix (or ``kind``: onnx, keras, skops, matlab)."""
    p = Path(path)
    kind = kind or SUFFIXES.get(p.suffix.lower())
    if kind is None:
        raise InputError(str(p), None, f"expected a file ending in {', '.join(SUFFIXES)}, got {p.suffix or 'no suffix'!r}")
    if not p.is_file():
        raise InputError(str(p), None, "no such file")
    if kind == "onnx":
        from .onnx_importer import import_onnx
        return import_onnx(p)
    if kind == "keras":
        from .keras_importer import import_keras
        return import_keras(p)
    if kind == "skops":
        from .sklearn_importer import import_skops
        return import_skops(p)
    if kind == "matlab":
        from .matlab_importer import import_matlab_json
        return import_matlab_json(p)
    raise InputError(str(p), None, f"unknown kind {kind!r}")


def import_file(path: str | os.PathLike, *, kind: str | None = None, **options) -> dict:
    """The annfw-mlp/2 document of a file; options as :func:`build_document`
    (name, calibration, ranges, input_names, output_names, clamp_outputs, sample_time_s)."""
    return build_document(read_network(path, kind), **options)


def import_sklearn(estimator, **options) -> dict:
    """The annfw-mlp/2 document of a fitted MLPRegressor / MLPClassifier (or a Pipeline of
    StandardScaler/MinMaxScaler and one); ``calibration`` may be the X array."""
    from .sklearn_importer import from_estimator
    return build_document(from_estimator(estimator), **options)


__all__ = ["FORMAT", "Dense", "Network", "Scaling", "build_document", "document_text", "evaluate", "import_file",
           "import_sklearn", "parse_range", "read_csv", "read_network", "validate_document", "write_document",
           "MATLAB_DIR"]
