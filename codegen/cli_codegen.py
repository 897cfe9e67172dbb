"""``annfw generate`` and ``annfw verify``: a MODEL alone (the ANN block), or a whole board (docs/board-config.md)."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from annfw.models.board import Board, attach_model, load_board
from annfw.models.model_file import load_model

from annfw.errors import InputError
from annfw.files import check_output_dir
from .integration import integration_files
from .max_error import plan_for_source
from .plan import plan_model
from .render import render_mlp, write_sources
from .targets import TARGET_NAMES, get_target
from .check_mlp2 import mlp_check
from .verify import MlpCheck, run_checks  # noqa: F401  (MlpCheck: the board's checks, tests)


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v <= 0:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {v}")
    return v


def _plan(model, max_error: list[str] | None):
    """The model's plan: the default formats, or widened where ``--max-error`` needs it (codegen/max_error.py)."""
    from .max_error import parse_max_error, plan_for_budget
    outs = set(model.output_signals)
    items = [t for t in max_error or [] if "=" not in t or t.rpartition("=")[0] in outs]
    return plan_for_budget(model, parse_max_error(items, model))[0] if items else plan_model(model)


def generate_model(model_path: str, out_dir: str, max_error: list[str] | None = None) -> Path:
    from .check_mlp2 import mlp_block, plan_warnings
    model = load_model(model_path)
    plan = _plan(model, max_error)
    for w in plan_warnings(plan):
        print(f"annfw: warning: {w}", file=sys.stderr)
    files = render_mlp(plan)
    files.update(integration_files(plan.name, files, [plan]))   # CMake, Make, example (docs/integration.md)
    inputs = {"model": {"path": Path(model_path).name, "sha256": model.sha256}}
    blocks = [mlp_block(plan)]
    return write_sources(Path(out_dir), files, inputs, blocks)


def load_board_and_model(board_path: str, model_path: str | None = None, warn=True) -> Board:
    """The board, with MODEL (if given) replacing its controller; warnings go to stderr."""
    board = load_board(board_path)
    if model_path:
        board = attach_model(board, load_model(model_path))
    if warn:
        for w in board.warnings:
            print(f"annfw: warning: {w}", file=sys.stderr)
    return board


def board_inputs(board: Board) -> dict:
    inputs = {"board": {"path": Path(board.path).name, "sha256": board.sha256}}
    m = board.controller.model
    if m is not None:
        inputs["model"] = {"path": Path(m.path).name, "sha256": m.sha256}
    return inputs


def generate_board(board_path: str, out_dir: str, model_path: str | None = None, board: Board | None = None) -> Path:
    """The whole firmware source set of a board (docs/board-config.md, docs/porting.md)."""
    from .firmware import manifest_blocks, plan_firmware, render_firmware
    board = board or load_board_and_model(board_path, model_path)
    fw = plan_firmware(board)
    files = render_firmware(fw)
    files.update(integration_files(board.name, files, fw=fw))
    return write_sources(Path(out_dir), files, board_inputs(board), manifest_blocks(fw))


def split_models(model_paths: list[str], board: bool) -> tuple[str | None, list[str]]:
    """(the board's controller, the other models) of ``annfw generate A B ... [--board BOARD]``:
    with --board an annfw-mlp/1 model replaces the board's controller (at most one) and every
    annfw-mlp/2 model is a block of its own; without, every model is a block."""
    if not board:
        return None, list(model_paths)
    ctrl = [p for p in model_paths if load_model(p).version == 1]
    if len(ctrl) > 1:
        raise InputError(None, "MODEL", f"expected at most one annfw-mlp/1 model with --board (the controller that "
                                        f"replaces the board's), got {len(ctrl)}: {', '.join(map(str, ctrl))}")
    return (ctrl[0] if ctrl else None), [p for p in model_paths if p not in ctrl]


def generate_set(model_paths: list[str], out_dir: str, board_path: str | None = None,
                 max_error: list[str] | None = None) -> Path:
    """Several models (and a board's firmware) into one directory with one manifest: each shared file
    (annfw_fixed.h, annfw_act.h, annfw_tanh.c, annfw_kernels_m4.S, ...) once, so they link into one firmware."""
    from .check_mlp2 import mlp_block, plan_warnings
    ctrl, extra = split_models(model_paths, bool(board_path))
    files: dict[str, tuple[str, str]] = {}
    blocks: list[dict] = []
    inputs: dict[str, dict] = {}
    owner: dict[str, str] = {}
    plans, fw = [], None
    if board_path:
        from .firmware import manifest_blocks, plan_firmware, render_firmware
        board = load_board_and_model(board_path, ctrl)
        fw = plan_firmware(board)
        files.update(render_firmware(fw))
        owner.update({n: f"the board {Path(board_path).name}" for n in files})
        blocks += manifest_blocks(fw)
        inputs.update(board_inputs(board))
    names = {b["name"] for b in blocks}
    for mp in extra:
        model = load_model(mp)
        if model.name in names:
            raise InputError(mp, "name", f"expected a name of its own: {model.name!r} is already a block of this "
                                         f"directory (another model or the board's)")
        names.add(model.name)
        plan = _plan(model, max_error)
        plans.append(plan)
        for w in plan_warnings(plan):
            print(f"annfw: warning: {w}", file=sys.stderr)
        for fname, (role, text) in render_mlp(plan).items():
            if fname in files and files[fname][1] != text:
                raise InputError(mp, "name", f"expected file names of its own: {fname} is also written by "
                                             f"{owner.get(fname, 'another block')}, with other contents")
            files.setdefault(fname, (role, text))
            owner.setdefault(fname, str(mp))
        blocks.append(mlp_block(plan))
        inputs[f"model:{model.name}"] = {"path": Path(mp).name, "sha256": model.sha256}
    # the library is named after the board, else after the first model
    files.update(integration_files(fw.board.name if fw is not None else plans[0].name, files, plans, fw))
    return write_sources(Path(out_dir), files, inputs, blocks)


def cmd_generate(args) -> int:
    from .model_source import resolve_models
    check_output_dir(args.output)   # before any work: not a file, not under a file, writable
    resolve_models(args)            # SRC (a trained network) in place of MODEL: imported (codegen/model_source.py)
    models = list(args.model or [])
    ctrl, extra = split_models(models, bool(args.board)) if models else (None, [])
    if args.max_error:   # --max-error: every named output must be one of a model's (codegen/max_error.py)
        from .max_error import check_max_error
        check_max_error(args.max_error, [load_model(p) for p in extra], bool(ctrl or (args.board and not extra)))
    if args.board and not extra:
        manifest = generate_board(args.board, args.output, ctrl)
    elif args.board or len(models) > 1:
        manifest = generate_set(models, args.output, args.board, args.max_error)
    elif models:
        manifest = generate_model(models[0], args.output, args.max_error)
    else:
        raise InputError(None, "MODEL", "expected a model file, or --board BOARD")
    doc = json.loads(manifest.read_text())
    for f in doc["files"]:
        print(f"wrote {Path(args.output) / f['path']}  ({f['role']})")
    print(f"wrote {manifest}")
    for b in doc["blocks"]:
        if "error_bound_lsb" in b:
            figs = ", ".join(f"{o} {v:.2f} LSB" for o, v in b["error_bound_lsb"].items())
            print(f"{b['name']}: proven |C - float64| per step: {figs}")
    if args.max_error or args.report:   # what --max-error widened and its cost; the per-layer table
        from .max_error import generate_report
        generate_report(extra if (args.board or len(models) > 1) else models, args.max_error, args.report)
    return 0


def print_summary(summary: dict, out=sys.stdout) -> None:
    print(f"target: {summary['target']}", file=out)
    for name, b in summary["blocks"].items():
        status = "OK" if b["mismatches"] == 0 else "MISMATCH"
        print(f"  {name:<20} {b['vectors']:>9} vectors  {b['mismatches']:>7} mismatches  "
              f"max error vs float64 {b['max_abs_error_vs_float']:.3g} ({b['max_lsb_error_vs_float']:.2f} LSB)  {status}",
              file=out)
        fm = b["first_mismatch"]
        if fm:
            what = f" output {fm['output']}" if "output" in fm else ""
            print(f"    first mismatch: sequence {fm['sequence']} step {fm['step']}{what} inputs {fm['inputs']} "
                  f"expected {fm['expected']} got {fm['got']}", file=out)
        for o, ob in (b.get("outputs") or {}).items():   # ANN blocks: per output (codegen/check_mlp2.py)
            over = "  EXCEEDS THE BOUND" if ob["max_lsb_error_vs_float"] > ob["bound_lsb"] else ""
            print(f"    {o:<18} max error {ob['max_lsb_error_vs_float']:.2f} LSB (proven bound {ob['bound_lsb']:.2f})"
                  f"  clamped {100 * ob['clamped_share']:.2f} % of steps{over}", file=out)
    verdict = "bit-exact" if summary["mismatches"] == 0 else f"{summary['mismatches']} mismatches"
    print(f"total: {summary['vectors']} vectors, {verdict}", file=out)


def cmd_verify(args) -> int:
    if getattr(args, "sanitize", False):   # --sanitize: the host build with ASan and UBSan (docs/sanitizers.md)
        from .targets import sanitized
        args.target = sanitized(args.target)
    from .model_source import resolve_models
    if args.against and not args.data:
        raise InputError(None, "--against", "expected --data IN.csv: the rows to run the framework and the C on")
    if args.data and not args.against:
        raise InputError(None, "--data", "applies with --against SRC")
    resolve_models(args)            # SRC in place of MODEL: imported with the import options
    models = list(args.model or [])
    ctrl, extra = split_models(models, bool(args.board)) if models else (None, [])
    checks, expected = [], {}
    for mp in extra:   # the models of ``annfw generate A B ...``: one check each
        model = load_model(mp)
        checks.append(mlp_check(plan_for_source(model, args.source)))   # as generated (--max-error)
        expected[f"model:{model.name}" if args.board or len(models) > 1 else "model"] = model.sha256
    if args.board:
        from .firmware import firmware_checks, plan_firmware
        board = load_board_and_model(args.board, ctrl)
        fw = plan_firmware(board)
        expected["board"] = board.sha256
        if board.controller.model is not None:
            expected["model"] = board.controller.model.sha256
        summary = run_checks(firmware_checks(fw) + checks, Path(args.source), args.vectors, args.seed,
                             target=get_target(args.target), expected_sha=expected, expect_board=True,
                             strict_manifest=args.strict_manifest)
    else:
        if not models:
            raise InputError(None, "MODEL", "expected a model file, or --board BOARD")
        summary = run_checks(checks, Path(args.source), args.vectors, args.seed,
                             target=get_target(args.target), expected_sha=expected,
                             expect_board=False, strict_manifest=args.strict_manifest)
    if args.json and not args.against:
        print_summary(summary, out=sys.stderr)
        print(json.dumps(summary, sort_keys=True))
    elif not args.json:
        print_summary(summary)
    else:
        print_summary(summary, out=sys.stderr)
    exceeded = any(b.get("bound_exceeded") for b in summary["blocks"].values())
    if exceeded:
        print("annfw: error: a measured error against float64 exceeds the proven bound", file=sys.stderr)
    if args.against:   # the framework of SRC on --data's rows (codegen/run_data.py)
        from .cli_run import verify_against
        if not verify_against(args, extra, summary):
            exceeded = True
    return 0 if summary["mismatches"] == 0 and not exceeded else 1


def register(sub) -> None:
    g = sub.add_parser(
        "generate", help="write fixed-point C sources for a model, or the whole firmware of a board",
        description="Write NAME.h, NAME.c, the shared fixed-point files and annfw-manifest.json for MODEL into DIR. "
                    "With --board BOARD: the whole firmware source set of the drive (encoder, six_step, hall, the "
                    "controller, the composed control_step/commutation_step and the HAL header); the controller "
                    "comes from the board, or MODEL replaces it (it must fit the board's roles and sample time). "
                    "The output is byte-identical for the same input.")
    g.add_argument("model", metavar="MODEL", nargs="*",
                   help="model files (annfw-mlp/1 or /2 JSON, see docs/model-format.md), several into one directory "
                        "with one manifest and each shared file once; with --board: an annfw-mlp/1 model replaces "
                        "the board's ANN controller, annfw-mlp/2 models are blocks beside the firmware")
    g.add_argument("--board", metavar="BOARD", help="board file (annfw-board/1 TOML, see docs/board-config.md)")
    g.add_argument("-o", "--output", metavar="DIR", required=True, help="output directory (created if missing)")
    g.add_argument("--max-error", metavar="OUTPUT=VALUE", action="append",
                   help="a budget for the proven |C - float64| of OUTPUT in its physical units (repeatable; a bare "
                        "VALUE: every output): the plan widens formats (int32 weights, the Q30 tanh table) only "
                        "where the proven bound exceeds it, and reports what it widened and what that costs; exit 2 "
                        "when widening cannot meet it. Default: today's formats (docs/fixed-point.md)")
    g.add_argument("--report", action="store_true",
                   help="print the per-layer table of `annfw inspect` for each model generated")
    from .model_source import add_import_options  # SRC in place of MODEL
    add_import_options(g)
    g.set_defaults(func=cmd_generate)

    v = sub.add_parser(
        "verify", help="prove generated C bit-exact against the Python reference",
        description="Build the C files listed in DIR's manifest into a test runner, drive it with random, edge-case "
                    "and free-run vectors, and compare every output bit with the Python reference. Also measures the "
                    "error against float64 on the same saturated inputs. Exit 0: bit-exact; 1: mismatches; "
                    "2: bad input; 3: the C does not build or the runner fails.")
    v.add_argument("model", metavar="MODEL", nargs="*",
                   help="model files the sources must implement (as given to `annfw generate`)")
    v.add_argument("--board", metavar="BOARD",
                   help="board file: verify every block of the firmware (encoder, six_step, hall, pid or the ANN, "
                        "control_step, commutation_step); --vectors counts steps per block")
    v.add_argument("--source", metavar="DIR", required=True, help="directory with annfw-manifest.json and the C files")
    v.add_argument("--vectors", metavar="N", type=_positive_int, default=100000, help="steps per block (default 100000)")
    v.add_argument("--seed", metavar="S", type=int, default=1, help="random seed of the vectors (default 1)")
    v.add_argument("--json", action="store_true", help="print the summary as one JSON object on the last line")
    v.add_argument("--strict-manifest", action="store_true",
                   help="exit 2 if a file's sha256 differs from the manifest's (edited since generate); without it "
                        "such files are listed in a warning and under \"edited_files\" of --json, and verified as they are")
    v.add_argument("--target", choices=TARGET_NAMES, default="host",
                   help="where the runner runs: host compiler, or qemu-m4 (Cortex-M4 in QEMU, docs/cortex-m.md)")
    v.add_argument("--sanitize", action="store_true",
                   help="build the host runners with AddressSanitizer and UBSan (clang, or $CC); a sanitizer report "
                        "exits 3; not with --target qemu-* (docs/sanitizers.md)")
    v.add_argument("--against", metavar="SRC",
                   help="also run the framework that trained the model (onnxruntime for .onnx, Keras for .keras/.h5, "
                        "scikit-learn for .skops) and the C on --data's rows: per output max |C - framework| in "
                        "physical units and as a share of the span; exit 1 above the bound (docs/importing.md)")
    v.add_argument("--data", metavar="IN.csv", help="with --against: rows of the inputs, a header row naming them")
    add_import_options(v)
    v.set_defaults(func=cmd_verify)
