"""The ``annfw`` command line.

Each subcommand lives in its own module with ``register(subparsers)``; the module
list below is the one place that names them.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading

from annfw import __version__
from annfw.errors import AnnfwError, Terminated

EXIT_CODES = """\
exit codes (every command):
  0    done (verify: every output bit matches)
  1    mismatches: the C and the Python reference differ (verify, hil pil)
  2    bad input: a file, field or argument, named in the message; nothing is written
       (also an output that fails mid-run, e.g. hil --record on a full disk: the CSV ends
       at its last full row and the sidecar says "failed")
  3    the C does not build, or a built runner fails
  4    the link failed: the target stopped answering, exited, or the error rate was too high
  130  interrupted (Ctrl-C); a recording is closed and marked "interrupted"
  143  terminated (SIGTERM): the same, the recording's reason "SIGTERM"
"""

# Modules that add subcommands.  Each defines register(subparsers) and sets
# ``func`` on its parser; func(args) returns the exit code.
SUBCOMMAND_MODULES = [
    "annfw.codegen.cli_codegen",   # generate, verify
    "annfw.codegen.cli_target",    # build, bench
    "annfw.codegen.cli_import",    # import (ONNX, Keras, scikit-learn, MATLAB -> annfw-mlp/2)
    "annfw.codegen.cli_run",       # run (the C on the rows of a CSV file)
    "annfw.codegen.inspect",       # inspect (per layer: formats, accumulators, MACs, flash, share of the bound)
    "annfw.models.cli_plant",      # plant
    "annfw.models.cli_train",      # train
    "annfw.hil.cli_sim",           # sim (the firmware's reference on the plant)
    "annfw.hil.cli",               # hil
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="annfw",
        description=(
            "Turn trained neural-network weights into bit-exact fixed-point C for "
            "microcontrollers, verify it against the Python reference, and run it "
            "in a hardware-in-the-loop harness."
        ),
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=EXIT_CODES,
    )
    parser.add_argument("--version", action="version", version=f"annfw {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits 2 on bad arguments already
        return int(exc.code or 0)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    old = _catch_sigterm()
    try:
        return int(args.func(args) or 0)
    except AnnfwError as exc:
        print(f"annfw: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except Terminated:
        print("annfw: terminated (SIGTERM)", file=sys.stderr)
        return Terminated.exit_code
    except KeyboardInterrupt:
        print("annfw: interrupted", file=sys.stderr)
        return 130
    finally:
        if old is not None:
            signal.signal(signal.SIGTERM, old)


def _catch_sigterm():
    """SIGTERM raises :class:`Terminated` in the main thread, so that a session ends as on Ctrl-C
    (its recording closed, "interrupted"); returns the previous handler (None: not installed)."""
    if threading.current_thread() is not threading.main_thread():
        return None

    def handler(signum, frame):
        raise Terminated()

    try:
        return signal.signal(signal.SIGTERM, handler)
    except (ValueError, OSError):  # pragma: no cover - not the main thread of the interpreter
        return None


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
