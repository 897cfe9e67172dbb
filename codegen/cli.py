"""The ``annfw`` command line.

Each subcommand lives in its own module with ``register(subparsers)``; the module
list below is the one place that names them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from . import __version__
from .errors import AnnfwError

# Modules that add subcommands.  Each defines register(subparsers) and sets
# ``func`` on its parser; func(args) returns the exit code.
SUBCOMMAND_MODULES = [
    "codegen.cli_codegen",
    "codegen.cli_target",
    "codegen.cli_plant",
    "codegen.cli_train",
    "hil.cli",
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
    try:
        return int(args.func(args) or 0)
    except AnnfwError as exc:
        print(f"annfw: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("annfw: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
