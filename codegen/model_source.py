"""A model argument that is a trained network (SRC): imported on the fly into an annfw-mlp/2 file.

``generate``, ``verify``, ``bench`` and ``run`` take SRC (``.onnx``, ``.keras``, ``.h5``, ``.skops``,
or a MATLAB ``.json`` written by ``annfw_export_net.m``) wherever they take MODEL, with the options of
``annfw import`` (``--name``, ``--calibration``, ``--range``, ``--input-names``, ``--output-names``,
``--lags``, ``--sample-time``).
The document is written to a temporary directory that lives as long as the process; the import is
deterministic, so ``generate SRC`` and ``verify SRC`` see the same document (the same SHA-256).
A board's ``controller.model`` stays an annfw JSON file: import first.
"""

from __future__ import annotations

import atexit
import json
import shutil
import tempfile
from pathlib import Path

from annfw.errors import InputError

IMPORT_OPTIONS = ("name", "calibration", "range", "input_names", "output_names", "lags", "sample_time")
_SUFFIXES = (".onnx", ".keras", ".h5", ".hdf5", ".skops")
_tmp: Path | None = None


def add_import_options(p, name: bool = True) -> None:
    """The options of ``annfw import`` that apply to SRC given in place of MODEL."""
    g = p.add_argument_group("a trained network (SRC) in place of MODEL: the options of `annfw import`")
    if name:
        g.add_argument("--name", help="the imported model's name, a C identifier (default: from the file)")
    g.add_argument("--calibration", metavar="CSV", help="rows of the inputs to take the ranges of SRC from")
    g.add_argument("--range", metavar="SIGNAL=LO:HI", action="append", help="the range of a signal (repeatable)")
    g.add_argument("--input-names", metavar="a,b,...", help="names of SRC's inputs")
    g.add_argument("--output-names", metavar="u,v,...", help="names of SRC's outputs")
    g.add_argument("--lags", metavar="SIGNAL:LAG,...",
                   help="SRC's input columns as lags of signals, one per column (e.g. u:0,u:1,y:1,y:2; an output "
                        "named there is fed back): a static network as a NARX")
    g.add_argument("--sample-time", metavar="S", type=float, help="sample time in seconds of a network with lags")


def is_source(path: str | Path) -> bool:
    """A trained network to import (not an annfw model file)."""
    p = Path(path)
    suf = p.suffix.lower()
    if suf in _SUFFIXES:
        return True
    if suf == ".json" and p.is_file():
        try:
            with open(p, "rb") as fh:
                head = fh.read(4096).decode("utf-8", "replace")
            if '"annfw-matlab-net/' in head:
                return True
            doc = json.loads(p.read_text(encoding="utf-8"))
            return isinstance(doc, dict) and str(doc.get("format", "")).startswith("annfw-matlab-net/")
        except (OSError, ValueError):
            return False
    return False


def import_options(args, calibration_default=None) -> dict:
    """build_document's keyword arguments from the parsed command line."""
    from .importers.document import parse_range
    return {"name": getattr(args, "name", None),
            "calibration": getattr(args, "calibration", None) or calibration_default,
            "ranges": dict(parse_range(r) for r in (getattr(args, "range", None) or [])),
            "input_names": getattr(args, "input_names", None),
            "output_names": getattr(args, "output_names", None),
            "lags": getattr(args, "lags", None),
            "sample_time_s": getattr(args, "sample_time", None)}


def import_document(src: str | Path, args, calibration_default=None) -> dict:
    from .importers import import_file
    return import_file(src, **import_options(args, calibration_default))


def _tempdir() -> Path:
    global _tmp
    if _tmp is None:
        _tmp = Path(tempfile.mkdtemp(prefix="annfw-import-"))
        atexit.register(shutil.rmtree, _tmp, True)
    return _tmp


def materialise(path: str, args) -> str:
    """``path`` itself for an annfw model file; for SRC the path of its imported annfw-mlp/2 file."""
    if not is_source(path):
        return path
    from .importers import write_document
    doc = import_document(path, args)
    for note in doc["metadata"].get("notes", []):
        import sys
        print(f"annfw: note: {Path(path).name}: {note}", file=sys.stderr)
    d = _tempdir() / f"{len(list(_tempdir().iterdir()))}"
    d.mkdir()
    out = d / f"{Path(path).name}.json"
    write_document(doc, out)
    return str(out)


def resolve_models(args, attr: str = "model") -> None:
    """Replace every SRC among ``args.<attr>`` by its imported model file (in place).  The import
    options without any SRC are an error (exit 2): they would be silently ignored."""
    models = getattr(args, attr, None)
    if models is None:
        models = []
    single = isinstance(models, str)
    items = [models] if single else list(models)
    any_src = any(is_source(m) for m in items)
    given = [o for o in IMPORT_OPTIONS if o != "name" and getattr(args, o, None)]
    if given and not any_src and not getattr(args, "against", None):
        opt = "--" + given[0].replace("_", "-")
        raise InputError(None, opt, "applies to a trained network (SRC: .onnx, .keras, .h5, .skops, MATLAB .json) "
                                    "given in place of MODEL; every model given is an annfw model file")
    if sum(is_source(m) for m in items) > 1 and getattr(args, "name", None):
        raise InputError(None, "--name", "expected at most one SRC with --name (two models of one name)")
    out = [materialise(m, args) for m in items]
    setattr(args, attr, out[0] if single else out)
