"""``annfw import``: a network trained elsewhere (ONNX, Keras, scikit-learn .skops, MATLAB JSON) -> annfw-mlp/2.

See docs/importing.md.  Nothing is written unless the whole import succeeds; the model
file is written through a temporary file beside it and ``os.replace``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from annfw.errors import InputError

KINDS = ("onnx", "keras", "skops", "matlab")


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}") from None
    if not v > 0 or v != v or v == float("inf"):
        raise argparse.ArgumentTypeError(f"expected a positive number of seconds, got {text!r}")
    return v


def cmd_import(args) -> int:
    from .importers import build_document, read_network, write_document
    from .importers.document import parse_range

    src = Path(args.source)
    out = Path(args.output)
    if out.resolve() == src.resolve():
        raise InputError(str(out), "-o", "expected an output file other than the source")
    if not out.parent.is_dir():
        raise InputError(str(out), "-o", f"the directory {out.parent} does not exist")
    ranges = dict(parse_range(r) for r in (args.range or []))
    net = read_network(src, args.kind)
    doc = build_document(net, name=args.name, calibration=args.calibration, ranges=ranges,
                         input_names=args.input_names, output_names=args.output_names,
                         clamp_outputs=args.clamp_outputs, sample_time_s=args.sample_time, lags=args.lags)
    for note in doc["metadata"].get("notes", []):
        print(f"annfw: note: {note}", file=sys.stderr)
    write_document(doc, out)
    sizes = [len(doc["layers"][0]["weights"][0])] + [len(l["weights"]) for l in doc["layers"]]
    origin = doc["metadata"]["ranges"]
    by = {}
    for s, o in origin.items():
        by.setdefault(o, []).append(s)
    print(f"{out}: annfw-mlp/2 {doc['name']!r} from {net.framework} ({src.name}), "
          f"{'-'.join(map(str, sizes))}, inputs {', '.join(s for s in doc['signals'] if s not in doc['outputs'])}, "
          f"outputs {', '.join(doc['outputs'])}; ranges: "
          + "; ".join(f"{o}: {', '.join(v)}" for o, v in by.items()))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "import", help="turn an ONNX, Keras, scikit-learn (.skops) or MATLAB network into an annfw-mlp/2 model",
        description="Read a trained network and write it as one annfw-mlp/2 model file (docs/importing.md): "
                    "ONNX (.onnx: torch.onnx.export, skl2onnx, tf2onnx/Keras graphs of dense layers), Keras 3 "
                    ".keras and legacy .h5 (read without TensorFlow or Keras), scikit-learn MLPRegressor/"
                    "MLPClassifier .skops files (no pickle), and MATLAB fitnet/feedforwardnet/narxnet exported "
                    "with annfw_export_net.m (.json). Input ranges come from --range, else the calibration CSV "
                    "(observed min/max widened by 5 %% of the span each side), else the model's own scaling; "
                    "output ranges from --range, else the network's float outputs on the calibration rows "
                    "(widened by 5 %%), else the model's output scaling. CSV files have a header row; columns "
                    "are matched by signal name and extra columns are ignored. Exit 0; 2 for bad input "
                    "(a message names the file, the field or node, and what is supported; nothing is written).")
    p.add_argument("source", metavar="SRC", help="the trained network: .onnx, .keras, .h5, .skops or .json (MATLAB)")
    p.add_argument("-o", "--output", metavar="MODEL.json", required=True, help="the annfw-mlp/2 model file to write")
    p.add_argument("--name", help="the model's name, a C identifier (default: from the file)")
    p.add_argument("--calibration", metavar="CSV", help="rows of the inputs (and, for a NARX, the measured outputs) "
                                                        "to take ranges from")
    p.add_argument("--range", metavar="SIGNAL=LO:HI", action="append",
                   help="the range of a signal (repeatable); overrides the calibration and the model's scaling")
    p.add_argument("--input-names", metavar="a,b,...", help="names of the inputs (default x0, x1, ... or the file's)")
    p.add_argument("--output-names", metavar="u,v,...", help="names of the outputs (default y0, y1, ... or the file's)")
    p.add_argument("--lags", metavar="SIGNAL:LAG,...",
                   help="the input columns of a static network as lags of signals, one SIGNAL:LAG per column in "
                        "order (e.g. u:0,u:1,y:1,y:2 for features u(k), u(k-1), y(k-1), y(k-2)); a signal named by "
                        "--output-names is that output fed back (lags >= 1), the others are inputs; needs "
                        "--sample-time")
    p.add_argument("--sample-time", metavar="S", type=_positive_float,
                   help="sample time in seconds of a network with lagged inputs (narxnet), if the file has none")
    p.add_argument("--clamp-outputs", action="store_true",
                   help='write "clamp_outputs": true (outputs may be clamped to their ranges on purpose)')
    p.add_argument("--kind", choices=KINDS, help="the file's kind when its suffix does not tell")
    p.set_defaults(func=cmd_import)
