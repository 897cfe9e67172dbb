"""Cost of generated blocks on the Cortex-M4: flash and RAM from the ELF, instructions per call.

``bench_checks(checks, src_dir, n, seed)`` runs the very checks of ``annfw
verify`` (MlpCheck, PidCheck, ... - anything with ``check(target, manifest,
work, n, seed)``) against :class:`UnicornM4Target`: each block's verify runner
is built for the M4 exactly as for ``--target qemu-m4``, then run from reset
in unicorn with semihosting stdio (:func:`codegen.targets.icount.run_program`)
on the block's recorded vector sets (random, edge, free run, closed loop).
While it runs, every call of every function of the block's own object files
is counted, so no block needs bench code of its own, and the check still
compares every output with the Python reference (``mismatches``).

Per block:

* ``flash_bytes`` = the block's objects + the shared objects of the manifest
  (``annfw_tanh.c``, ...) as linked in the runner ELF (linker map);
  ``ram_bytes`` = their static data + ``sizeof(<name>_state_t)``; the shared
  part is reported on its own as well, so that several models count it once;
* ``instructions_mean`` / ``instructions_max`` of ``<name>_step`` (else the
  block's most-called function), and every function's figures under
  ``functions``.

Naming conventions used: the runner ELF is ``<block>_runner`` (as the checks
name it), its header ``<block>.h``, its state ``<block>_state_t``.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

from ..errors import BuildError, InputError
from . import icount, qemu_m4


class UnicornM4Target:
    """A verify target that runs runners on the M4 in unicorn and counts instructions per call."""

    name = "qemu-m4"

    def __init__(self, float_abi: str = "soft", opt: str = "-O2"):
        self.float_abi = float_abi
        self.opt = opt
        self.builds: dict[str, dict] = {}  # exe name -> sizes, functions
        self.runs: dict[str, icount.ProgramRun] = {}

    def build_runner(self, sources, include_dirs, work, exe_name):
        from ..verify import read_manifest

        elf = qemu_m4.build_elf(sources, include_dirs, Path(work) / f"{exe_name}-m4", self.float_abi, self.opt,
                                name=exe_name)
        manifest = read_manifest(Path(include_dirs[0]))
        blocks = manifest.doc.get("blocks", [])
        block = exe_name[: -len("_runner")] if exe_name.endswith("_runner") else exe_name
        entry = next((b for b in blocks if b.get("name") == block), None)
        if entry is None:  # a runner named otherwise: the longest block name it starts with
            starts = [b for b in blocks if exe_name.startswith(b.get("name", "\0"))]
            entry = max(starts, key=lambda b: len(b["name"]), default=blocks[0] if len(blocks) == 1 else None)
            if entry is not None:
                block = entry["name"]
        block_files = {f for b in blocks for f in b.get("files", [])}
        own = [f for f in (entry or {}).get("files", []) if f.endswith(".c")]
        if entry is None:  # no manifest entry: the source named after the block (<block>.c)
            srcs = [f["path"] for f in manifest.files if f["role"] == "source"]
            own = [f for f in srcs if Path(f).stem == block] or [
                f for f in srcs if Path(f).stem.startswith(block) or block.startswith(Path(f).stem)]
            block_files |= set(own)
        sources_all = [f["path"] for f in manifest.files if f["role"] == "source"]
        objs = qemu_m4.object_sizes(elf.with_suffix(".map"))
        funcs = qemu_m4.object_functions(elf.with_suffix(".map"))

        def find(table, src):
            stem = Path(src).stem
            return next((v for k, v in table.items() if k.endswith(f"/obj/{stem}.o")), None)

        own_funcs = sorted({fn for f in own for fn in (find(funcs, f) or []) if "." not in fn})
        self.builds[exe_name] = {
            "elf": elf, "block": block, "kind": (entry or {}).get("kind", "?"),
            "own_files": own, "sources": sources_all, "manifest_blocks": sorted(block_files),
            "sizes": {f: dict(find(objs, f) or {"flash": 0, "ram": 0}) for f in sources_all},
            "functions": own_funcs,
            "state_bytes": _sizeof_state(block, manifest.dir, Path(work), self.float_abi),
        }
        return elf

    def run(self, exe, stdin):
        info = self.builds.get(Path(exe).stem, {"functions": []})
        res = icount.run_program(exe, stdin, info["functions"])
        if res.exit_code != 0:
            raise BuildError(f"{Path(exe).name} exited with status {res.exit_code} in unicorn: "
                             f"{res.stderr.decode(errors='replace').strip()}")
        self.runs[Path(exe).stem] = res
        return res.stdout


def _sizeof_state(block: str, src_dir: Path, work: Path, float_abi: str) -> int:
    """sizeof(<block>_state_t) for the M4: compile a probe object, read its symbol size."""
    header = src_dir / f"{block}.h"
    if not header.is_file():
        return 0
    probe = work / f"{block}_sizeof_probe.c"
    probe.write_text(f'#include "{block}.h"\nconst unsigned char annfw_sizeof_probe[sizeof({block}_state_t)];\n')
    obj = probe.with_suffix(".o")
    cmd = [qemu_m4.CC, *qemu_m4.compile_flags(float_abi, "-O0", strict=False), f"-I{src_dir}", "-c", str(probe),
           "-o", str(obj)]
    if subprocess.run(cmd, capture_output=True).returncode != 0:
        return 0
    nm = subprocess.run([qemu_m4._tool("nm"), "-S", str(obj)], capture_output=True, text=True)
    for line in nm.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == "annfw_sizeof_probe":
            return int(parts[1], 16)
    return 0


def bench_checks(checks: list, src_dir: str | Path, n: int = 2000, seed: int = 1, *,
                 float_abi: str = "soft", opt: str = "-O2") -> dict:
    """Bench every check's block on the M4 (see the module docstring); returns the JSON summary."""
    from ..verify import run_checks

    if not checks:
        raise InputError(None, "MODEL", "expected at least one block to bench")
    target = UnicornM4Target(float_abi, opt)
    verify = run_checks(checks, Path(src_dir), n, seed, target=target)
    preferred = {c.name: getattr(c, "bench_function", None) for c in checks if hasattr(c, "name")}
    builds = target.builds
    owned = {f for info in builds.values() for f in info["own_files"]}
    owned |= {f for info in builds.values() for f in info["manifest_blocks"] if f.endswith(".c")}
    sources = next(iter(builds.values()))["sources"] if builds else []
    shared_files = [f for f in sources if f not in owned]
    shared = {"flash": 0, "ram": 0}
    for f in shared_files:  # the largest share any block links of each shared file
        shared["flash"] += max(info["sizes"].get(f, {}).get("flash", 0) for info in builds.values())
        shared["ram"] += max(info["sizes"].get(f, {}).get("ram", 0) for info in builds.values())

    def add(info, files):
        return {k: sum(info["sizes"].get(f, {}).get(k, 0) for f in files) for k in ("flash", "ram")}

    blocks = {}
    own_total = 0
    for exe, info in builds.items():
        run = target.runs.get(exe)
        name = info["block"]
        calls = {k: v for k, v in (run.calls if run else {}).items() if v.counts}
        main_fn = preferred.get(name)
        if main_fn not in calls:
            main_fn = f"{name}_step" if f"{name}_step" in calls else max(
                calls, key=lambda k: sum(calls[k].counts), default=None)
        st = calls.get(main_fn) if main_fn else None
        vb = verify["blocks"].get(name, {})
        own, sh = add(info, info["own_files"]), add(info, shared_files)
        blocks[name] = {
            "flash_bytes": own["flash"] + sh["flash"],
            "ram_bytes": own["ram"] + sh["ram"] + info["state_bytes"],
            "instructions_mean": round(st.mean, 2) if st else None,
            "instructions_max": st.max if st else None,
            "instructions_min": st.min if st else None,
            "calls": len(st.counts) if st else 0,
            "function": main_fn,
            "kind": info["kind"],
            "own_flash_bytes": own["flash"],
            "state_bytes": info["state_bytes"],
            "mismatches": vb.get("mismatches"),
            "vectors": vb.get("vectors"),
            "stack_bytes": st.stack_max if st else None,
            "functions": {k: {"instructions_mean": round(v.mean, 2), "instructions_max": v.max, "calls": len(v.counts),
                              "stack_bytes": v.stack_max}
                          for k, v in sorted(calls.items())},
        }
        own_total += own["flash"]
    return {
        "target": qemu_m4.TARGET,
        "float_abi": float_abi,
        "opt": opt,
        "blocks": blocks,
        "shared": {"files": shared_files, "flash_bytes": shared["flash"], "ram_bytes": shared["ram"]},
        "total_blocks_flash_bytes": own_total + shared["flash"],
        "mismatches": verify["mismatches"],
        "units": "instructions are guest instructions per call (unicorn), not cycles; see docs/cortex-m.md",
    }


def print_bench(summary: dict, out) -> None:
    print(f"target: {summary['target']} (float ABI {summary['float_abi']}, {summary['opt']}; "
          f"instructions counted in unicorn)", file=out)
    for name, b in summary["blocks"].items():
        if b["instructions_mean"] is not None:
            ins = (f"{b['function']}: mean {b['instructions_mean']:.1f} max {b['instructions_max']} "
                   f"instructions over {b['calls']} calls")
        else:
            ins = "no calls counted"
        bad = f"  {b['mismatches']} MISMATCHES" if b.get("mismatches") else ""
        stack = f" + stack {b['stack_bytes']} B" if b.get("stack_bytes") is not None else ""
        print(f"  {name:<20} flash {b['flash_bytes']:>6} B  ram {b['ram_bytes']:>5} B{stack}  {ins}{bad}", file=out)
    sh = summary["shared"]
    if sh["files"]:
        print(f"  shared ({', '.join(sh['files'])}): flash {sh['flash_bytes']} B, included in every block above, "
              f"counted once in the total {summary['total_blocks_flash_bytes']} B", file=out)
    print("  (instructions, not cycles: see docs/cortex-m.md)", file=out)


def dumps_last_line(summary: dict) -> str:
    return json.dumps(summary, sort_keys=True)


def bench_sources(src_dir: str | Path, plans: dict, *, calls: int = 2000, seed: int = 1,
                  float_abi: str = "soft", opt: str = "-O2") -> dict:
    """Bench the MLP blocks of ``src_dir`` given their plans ({name: MlpPlan})."""
    from ..verify import MlpCheck

    return bench_checks([MlpCheck(p) for p in plans.values()], src_dir, calls, seed,
                        float_abi=float_abi, opt=opt)


__all__ = ["UnicornM4Target", "bench_checks", "bench_sources", "print_bench", "dumps_last_line"]
