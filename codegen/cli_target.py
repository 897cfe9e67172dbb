"""``annfw build --target qemu-m4`` and ``annfw bench --target qemu-m4`` (docs/cortex-m.md)."""

from __future__ import annotations

import sys
from pathlib import Path

from annfw.errors import InputError
from annfw.files import check_output_dir, read_bytes_capped

TARGETS = ("qemu-m4", "qemu-m0", "qemu-m3", "qemu-m7", "qemu-m33")   # one per core (targets/cores.py)


def _plans(model_paths: list[str], source=None) -> dict:
    from annfw.models.model_file import load_model

    from .plan import plan_model

    plans = {}
    for p in model_paths or []:
        from .max_error import plan_for_source
        plan = plan_for_source(load_model(p), source)   # as DIR's manifest says (--max-error)
        plans[plan.name] = plan
    return plans


def _board_checks(args) -> list:
    """Every block's verify check of the board's firmware (as ``annfw verify --board``)."""
    from .cli_codegen import load_board_and_model
    from .firmware import firmware_checks, plan_firmware

    if args.model and len(args.model) > 1:
        raise InputError(None, "MODEL", "expected at most one model with --board")
    board = load_board_and_model(args.board, args.model[0] if args.model else None)
    return firmware_checks(plan_firmware(board))


def _checks(args) -> list:
    if getattr(args, "board", None):
        return _board_checks(args)
    from .check_mlp2 import mlp_check   # annfw-mlp/1 and /2 models alike

    plans = _plans(args.model, getattr(args, "source", None))
    if not plans:
        raise InputError(None, "MODEL", "expected a model file, or --board BOARD")
    return [mlp_check(p) for p in plans.values()]


class _Built(Exception):
    """Raised by _BuildOnlyTarget.run: the runner is built, the check stops there."""


class _BuildOnlyTarget:
    name = "qemu-m4"

    def __init__(self, out: Path, float_abi: str, opt: str, core: str = "qemu-m4"):
        self.out, self.float_abi, self.opt, self.core = out, float_abi, opt, core
        self.name = core
        self.elfs: list[Path] = []

    def build_runner(self, sources, include_dirs, work, exe_name):
        from .targets import qemu_m4

        # the runner source lives in the check's temporary directory: keep a copy next to the ELF
        d = self.out / exe_name
        d.mkdir(parents=True, exist_ok=True)
        kept = []
        for src in sources:
            src = Path(src)
            if Path(work) in src.parents:
                dst = d / src.name
                dst.write_bytes(src.read_bytes())
                kept.append(dst)
            else:
                kept.append(src)
        incs = [Path(i) if Path(i) != Path(work) else d for i in include_dirs]
        elf = qemu_m4.build_elf(kept, incs, d, self.float_abi, self.opt, name=exe_name, core=self.core)
        if elf not in self.elfs:  # two checks may share one runner
            self.elfs.append(elf)
        return elf

    def run(self, exe, stdin):
        raise _Built(exe)


def _core(args):
    """The core of ``--target``, with its float ABI checked (the M0 and M3 have no FPU): exit 2."""
    from .targets.cores import core_of

    core = core_of(args.target)
    if args.float_abi not in core.float_abis:
        raise InputError(None, "--float-abi", f"{core.target} ({core.cpu}) has no FPU: only --float-abi soft")
    return core


def cmd_build(args) -> int:
    from .targets import qemu_m4
    from .verify import expect_blocks, read_manifest

    core = _core(args)
    out = check_output_dir(args.output)   # before any work: not a file, not under a file, writable
    manifest = read_manifest(Path(args.source))
    run_data = None
    if args.run not in (None, "-"):   # missing or a directory: exit 2 before the build
        run_data = read_bytes_capped(args.run, "input file", "--run", limit=1 << 30)
    extra = [Path(m) for m in args.main or []]
    for m in extra:
        if not m.is_file():
            raise InputError(str(m), "--main", "expected a C source file: " + ("it is a directory" if m.is_dir()
                                                                                 else "no such file"))
    if args.loop and not extra:
        raise InputError(None, "--loop", "expected --main FILE.c with app_init() and app_step()")
    checks = [] if extra else _checks(args)
    if checks:
        expect_blocks(manifest, checks, bool(args.board), "build")
    out.mkdir(parents=True, exist_ok=True)
    if args.loop:
        extra += [qemu_m4.PORTS_DIR / "loop_400hz.c", *core.firmware_sources()]
    elfs = []
    if extra:
        elfs.append(qemu_m4.build_elf([*manifest.sources(), *extra], [manifest.dir, *map(Path, args.include or [])],
                                      out, args.float_abi, args.opt, name=args.name or extra[0].stem, core=core))
    else:
        import tempfile

        target = _BuildOnlyTarget(out, args.float_abi, args.opt, core.target)
        with tempfile.TemporaryDirectory(prefix="annfw-build-") as tmp:
            for i, check in enumerate(checks):
                try:
                    check.check(target, manifest, Path(tmp), 1, i)
                except _Built:
                    pass
        elfs = target.elfs
    for elf in elfs:
        sz = qemu_m4.elf_sizes(elf)
        print(f"wrote {elf}  (flash {sz['flash']} B, static RAM {sz['ram']} B)",
              file=sys.stderr if args.run is not None else sys.stdout)
    if args.run is not None:
        data = sys.stdin.buffer.read() if args.run == "-" else run_data
        sys.stdout.buffer.write(qemu_m4.run_elf(elfs[0], data, timeout=args.timeout, core=core))
    return 0


def cmd_bench(args) -> int:
    from .targets import bench
    from .model_source import resolve_models
    from .verify import expect_blocks, read_manifest

    resolve_models(args)   # SRC (a trained network) in place of MODEL, with the import options
    core = _core(args)
    checks = _checks(args)
    expect_blocks(read_manifest(Path(args.source)), checks, bool(args.board), "bench")
    summary = bench.bench_checks(checks, args.source, args.calls, args.seed,
                                 float_abi=args.float_abi, opt=args.opt, core=core.target)
    if args.json:
        bench.print_bench(summary, sys.stderr)
        print(bench.dumps_last_line(summary))
    else:
        bench.print_bench(summary, sys.stdout)
    if summary["mismatches"]:
        print(f"annfw: {summary['mismatches']} outputs differ from the Python reference on {'the M4' if core.target == 'qemu-m4' else core.cpu} (unicorn)",
              file=sys.stderr)
        return 1
    return 0


def _common(p) -> None:
    p.add_argument("--target", choices=TARGETS, default="qemu-m4",
                   help="target core (default qemu-m4; qemu-m0 microbit, qemu-m3 mps2-an385, qemu-m7 mps2-an500, "
                        "qemu-m33 mps2-an505: docs/cortex-m.md)")
    p.add_argument("--board", metavar="BOARD",
                   help="board file: every block of the firmware (as annfw verify --board); MODEL then "
                        "replaces the board's ANN controller")
    p.add_argument("--source", metavar="DIR", required=True, help="directory with annfw-manifest.json and the C files")
    p.add_argument("--float-abi", choices=("soft", "hard"), default="soft",
                   help="-mfloat-abi (default soft; the control path needs no FPU either way)")
    p.add_argument("--opt", default="-O2", help="optimisation flag (default -O2)")


def register(sub) -> None:
    b = sub.add_parser(
        "build", help="build generated C into a Cortex-M4 ELF with arm-none-eabi-gcc",
        description="Build the sources of DIR's manifest for the Cortex-M4 (mps2-an386 under QEMU) with "
                    "arm-none-eabi-gcc and strict flags: with MODEL or --board, the verify runner of every block; with "
                    "--main, your own main (a runner or firmware). --run FILE|- runs the first ELF in QEMU with "
                    "FILE as its stdin and copies its stdout. Exit 3 if the build or run fails.")
    b.add_argument("model", metavar="MODEL", nargs="*", help="model file(s) whose verify runner to build")
    _common(b)
    b.add_argument("-o", "--output", metavar="OUT", default="build/qemu-m4", help="output directory")
    b.add_argument("--main", metavar="FILE.c", action="append", help="extra C source(s) with main() to link")
    b.add_argument("--loop", action="store_true",
                   help="link the 400 Hz loop skeleton, SysTick and the UART driver (ports/loop_400hz.c); "
                        "--main then provides app_init() and app_step()")
    b.add_argument("-I", "--include", metavar="DIR", action="append", help="extra include directory")
    b.add_argument("--name", help="ELF name (default: the first --main's stem)")
    b.add_argument("--run", metavar="FILE", help="run the ELF in QEMU with FILE ('-' = stdin) as its stdin")
    b.add_argument("--timeout", type=float, default=600.0, help="QEMU run timeout in seconds (default 600)")
    b.set_defaults(func=cmd_build)

    p = sub.add_parser(
        "bench", help="flash, RAM and instructions per call of every block on the Cortex-M4",
        description="Build DIR's blocks for the Cortex-M4, size each block from the ELF's linker map and count "
                    "the guest instructions of every call of its step function in unicorn over recorded inputs "
                    "(the verify vector sets). Instructions, not cycles: see docs/cortex-m.md. With --json the last "
                    'line is {"target": ..., "blocks": {NAME: {"flash_bytes", "ram_bytes", "instructions_mean", '
                    '"instructions_max", ...}}, ...}. Exit 0; 1 if an output differs from the Python reference; '
                    "2: bad input; 3: a build or run fails.")
    p.add_argument("model", metavar="MODEL", nargs="*", help="model file(s) of the MLP blocks in DIR")
    _common(p)
    p.add_argument("--calls", metavar="N", type=int, default=2000, help="calls per block (default 2000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the recorded inputs (default 1)")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object on the last line")
    from .model_source import add_import_options
    add_import_options(p)
    p.set_defaults(func=cmd_bench)
