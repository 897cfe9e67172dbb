"""``annfw run MODEL --source DIR --data IN.csv -o OUT.csv [--target host|qemu-m4]``: the generated C
on every row of a CSV file, in physical units (docs/importing.md, codegen/run_data.py)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from annfw.errors import InputError


def cmd_run(args) -> int:
    from annfw.files import check_output_file
    from annfw.models.model_file import load_model

    from .model_source import resolve_models
    from .plan import plan_model
    from .run_data import open_source, quantise, read_data, reference, run_c, write_csv
    from .targets import get_target

    out = check_output_file(args.output, "-o")
    if Path(args.data).resolve() == out.resolve():
        raise InputError(str(out), "-o", "expected an output file other than --data")
    resolve_models(args)
    from .max_error import plan_for_source
    plan = plan_for_source(load_model(args.model), args.source)   # as DIR's manifest says (--max-error)
    manifest, check = open_source(plan, args.source, "run")
    ins = list(plan.model.input_signals)
    outs = list(plan.model.output_signals)
    cols = read_data(args.data, ins)
    q_in, in_share = quantise(plan, ins, cols)
    target = get_target(args.target)
    yq = run_c(plan, manifest, check, target, q_in)
    ys, clamped = reference(plan, q_in)
    mism = int((yq != ys).any(axis=1).sum())
    lsb = [plan.signals[o].lsb for o in outs]
    write_csv(out, outs, yq * lsb)
    n = yq.shape[0]
    dynamic = any(i.lag for i in plan.model.inputs)
    summary = {"model": plan.name, "target": target.name, "rows": n, "output": str(out),
               "dynamic": dynamic, "inputs_clamped_share": in_share,
               "outputs": {o: {"clamped_share": clamped[j], "lsb": lsb[j]} for j, o in enumerate(outs)},
               "mismatches_vs_reference": mism}
    msg = sys.stderr if args.json else sys.stdout
    print(f"wrote {out}: {n} rows of {', '.join(outs)} ({plan.name} on {target.name}, "
          f"{'consecutive samples from NAME_init, free run' if dynamic else 'one call per row'})", file=msg)
    for s, sh in in_share.items():
        if sh:
            print(f"  input {s}: {100 * sh:.2f} % of rows outside its range, saturated by the C", file=msg)
    for j, o in enumerate(outs):
        print(f"  output {o}: clamped to its range on {100 * clamped[j]:.2f} % of rows", file=msg)
    if mism:
        print(f"annfw: warning: the C differs from the Python reference on {mism} rows; `annfw verify` it",
              file=sys.stderr)
    if args.json:
        print(json.dumps(summary, sort_keys=True))
    return 0


def register(sub) -> None:
    from .model_source import add_import_options
    from .targets import TARGET_NAMES
    p = sub.add_parser(
        "run", help="run generated C on every row of a CSV file (physical units in and out)",
        description="Compile DIR's C (as `annfw generate` wrote it for MODEL) into a runner and run it on every "
                    "row of IN.csv: input columns named by signal, in physical units (extra columns ignored), "
                    "rounded to each input's format and saturated by the C to its range. Writes OUT.csv with a "
                    "header and one column per output signal, in physical units. A static model makes one call "
                    "per row; a model with lagged inputs takes the rows as consecutive samples from NAME_init "
                    "(fed-back outputs in free run). Reports the share of rows whose inputs or outputs were "
                    "clamped. MODEL may be a trained network (SRC), imported with the options below. "
                    "Exit 0: done; 2: bad input (file, field and expectation named; nothing written); "
                    "3: the C does not build or the runner fails.")
    p.add_argument("model", metavar="MODEL", help="the annfw-mlp/1 or /2 model file, or SRC (.onnx, .keras, .h5, .skops, "
                                                  "MATLAB .json)")
    p.add_argument("--source", metavar="DIR", required=True, help="directory with annfw-manifest.json and the C files")
    p.add_argument("--data", metavar="IN.csv", required=True, help="rows of the inputs, a header row naming them")
    p.add_argument("-o", "--output", metavar="OUT.csv", required=True, help="the CSV file of the outputs to write")
    p.add_argument("--target", choices=TARGET_NAMES, default="host",
                   help="where the C runs: host compiler, or qemu-m4 (Cortex-M4 in QEMU)")
    p.add_argument("--json", action="store_true", help="print a summary as one JSON object on the last line")
    add_import_options(p)
    p.set_defaults(func=cmd_run)


def verify_against(args, model_paths: list[str], summary: dict) -> bool:
    """``annfw verify MODEL --source DIR --against SRC --data IN.csv``: the framework of SRC and the C
    on the same rows (codegen/run_data.py); adds ``summary["against"]``, prints it, True if within the bound."""
    from annfw.models.model_file import load_model

    from .model_source import import_document
    from .plan import plan_model
    from .run_data import against, open_source, print_against
    from .targets import get_target

    if len(model_paths) != 1 or getattr(args, "board", None):
        raise InputError(None, "--against", f"expected one annfw-mlp/2 model (or SRC) and no --board, got "
                                            f"{len(model_paths)} model{'s' if len(model_paths) != 1 else ''}")
    from .max_error import plan_for_source
    plan = plan_for_source(load_model(model_paths[0]), args.source)
    if plan.model.version < 2:
        raise InputError(plan.model.path, "format", "expected an annfw-mlp/2 model for --against (SRC imports as "
                                                    "annfw-mlp/2), got annfw-mlp/1")
    manifest, check = open_source(plan, args.source, "verify")
    doc = import_document(args.against, args, calibration_default=args.data)
    target = get_target(args.target if not str(args.target).startswith("host") else "host")
    res = against(plan, manifest, check, target, args.against, doc, args.data)
    summary["against"] = res
    print_against(res, out=sys.stderr if args.json else sys.stdout)
    if not res["passed"]:
        print("annfw: error: the C differs from the framework's outputs by more than the bound "
              "(a C generated from another model?)", file=sys.stderr)
    if args.json:
        print(json.dumps(summary, sort_keys=True, default=float))
    return res["passed"]
