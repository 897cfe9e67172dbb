"""Cost of generated blocks on the Cortex-M4: flash and RAM from the ELF, instructions per call.

``bench_checks(checks, src_dir, n, seed)`` runs the very checks of ``annfw
verify`` (MlpCheck, PidCheck, the motor blocks, control_step, ... - anything
with ``name`` and ``check(target, manifest, work, n, seed)``), one at a time,
against :class:`UnicornM4Target`: each block's verify runner is built for the
M4 exactly as for ``--target qemu-m4``, then run from reset in unicorn with
semihosting stdio (:func:`annfw.codegen.targets.icount.run_program`) on the block's
recorded vector sets (random, edge, free run, closed loop).  While it runs,
every call of every function of the block's own object files is counted, so
no block needs bench code of its own, and the check still compares every
output with the Python reference (``mismatches``).

Per block:

* ``flash_bytes`` = the block's own objects + the shared objects of the
  manifest (sources no block claims, e.g. ``annfw_tanh.c``) as linked in its
  runner ELF (linker map); the shared part is also reported on its own, and
  ``total_blocks_flash_bytes`` counts it once;
* ``ram_bytes`` = the static data of those objects + ``sizeof`` the struct
  that the cost function takes as its first pointer argument (its state);
* ``instructions_mean`` / ``instructions_max`` / ``instructions_min`` and
  ``stack_bytes`` of the block's cost function, and the same for every
  function of the block under ``functions``.

A check may set ``bench_note`` (with ``{full}``) and ``bench_full_calls``: with fewer calls than
that, the block's figures are a sample of its cases and the note says so (``note``; control_step:
the per-case worst case is ``benchmarks/control_step_cases.py --calls 16000``).

The cost function is the check's ``bench_function`` attribute if it has one;
else ``<block>_step``, ``<block>`` or ``*_<block>`` (``annfw_control_step``);
else the function with the most instructions in total.  The block's own
files are its manifest entry's ``.c`` files, else ``<block>.c``.
"""

from __future__ import annotations

import json
import re
import subprocess
import tempfile
from pathlib import Path

from annfw.errors import BuildError, InputError
from . import icount, qemu_m4


class UnicornM4Target:
    """A verify target that runs runners on the M4 in unicorn and counts instructions per call.

    Set ``block`` to the check's name before running a check (``bench_checks``
    does); builds and runs are recorded under it.
    """

    name = "qemu-m4"

    def __init__(self, float_abi: str = "soft", opt: str = "-O2", core: str = "qemu-m4"):
        from .cores import core_of

        self.core = core_of(core)
        self.name = self.core.target
        self.float_abi = float_abi
        self.opt = opt
        self.block: str | None = None
        self.builds: dict[str, dict] = {}  # block -> sizes, functions
        self.runs: dict[str, icount.ProgramRun] = {}
        self._exe_block: dict[str, str] = {}
        # a variant of the runners (benchmarks/control_step_cases.py --xcp-entries): more sources (names in
        # the generated source directory), defines, and functions counted beside the block's own
        self.extra_sources: list[str] = []
        self.defines: list[str] = []
        self.extra_functions: list[str] = []

    def build_runner(self, sources, include_dirs, work, exe_name):
        from ..verify import read_manifest

        block = self.block or (exe_name[: -len("_runner")] if exe_name.endswith("_runner") else exe_name)
        suffix = "m4" if self.core.target == "qemu-m4" else self.core.target[len("qemu-"):]
        extra = [Path(include_dirs[0]) / s for s in self.extra_sources]
        elf = qemu_m4.build_elf([*sources, *extra], include_dirs, Path(work) / f"{block}-{suffix}", self.float_abi,
                                self.opt, name=exe_name, core=self.core, defines=self.defines)
        manifest = read_manifest(Path(include_dirs[0]))
        blocks = manifest.doc.get("blocks", [])
        entry = next((b for b in blocks if b.get("name") == block), None)
        # every object the manifest lists, C and assembly (annfw_kernels_m4.S, annfw_dot_m4.S)
        srcs = [f["path"] for f in manifest.files
                if f["path"].endswith((".c", ".S")) and f["role"] in ("source", "drive")]
        if entry is not None:
            own = [f for f in entry.get("files", []) if f.endswith(".c")]
        else:  # no manifest entry: the source named after the block
            own = [f for f in srcs if Path(f).stem == block] or [
                f for f in srcs if Path(f).stem.startswith(block) or block.startswith(Path(f).stem)]
        claimed = {f for b in blocks for f in b.get("files", []) if f.endswith(".c")}
        objs = qemu_m4.object_sizes(elf.with_suffix(".map"), core=self.core)
        funcs = qemu_m4.object_functions(elf.with_suffix(".map"))

        def find(table, src):
            stem = Path(src).stem
            return next((v for k, v in table.items() if k.endswith(f"/obj/{stem}.o")), None)

        self.builds[block] = {
            "elf": elf, "block": block, "kind": (entry or {}).get("kind", block),
            "own_files": own, "claimed": sorted(claimed), "sources": srcs, "src_dir": manifest.dir,
            "headers": [f["path"] for f in manifest.files if f["path"].endswith(".h")],
            "sizes": {f: dict(find(objs, f) or {"flash": 0, "ram": 0}) for f in srcs},
            "functions": sorted({fn for f in own for fn in (find(funcs, f) or []) if "." not in fn}
                                | set(self.extra_functions)),
        }
        self._exe_block[str(elf)] = block
        return elf

    def run(self, exe, stdin):
        block = self._exe_block.get(str(exe), self.block)
        info = self.builds.get(block, {"functions": []})
        res = icount.run_program(exe, stdin, info["functions"], core=self.core, profile=True)
        if res.exit_code != 0:
            raise BuildError(f"{Path(exe).name} exited with status {res.exit_code} in unicorn: "
                             f"{res.stderr.decode(errors='replace').strip()}")
        # modelled cycles and the MAC-loop split of every counted function, while the ELF exists
        res.profile = {k: profile_split(Path(exe), v, self.core) for k, v in res.calls.items() if v.counts}
        self.runs[block] = res
        return res.stdout


def _state_type(fn: str, src_dir: Path, headers: list[str]) -> str | None:
    """The struct type of ``fn``'s first pointer parameter, from its prototype in the headers."""
    pat = re.compile(rf"\b{re.escape(fn)}\s*\(\s*(?:const\s+)?(\w+)\s*\*")
    for h in headers:
        try:
            m = pat.search((src_dir / h).read_text(errors="replace"))
        except OSError:
            continue
        if m:
            return m.group(1)
    return None


def _sizeof(type_name: str, src_dir: Path, headers: list[str], float_abi: str, core=None) -> int:
    """sizeof(type_name) on the core (default the M4): compile a probe object that includes the headers, read its symbol size."""
    with tempfile.TemporaryDirectory(prefix="annfw-sizeof-") as tmp:
        probe = Path(tmp) / "probe.c"
        incs = "".join(f'#include "{h}"\n' for h in headers)
        probe.write_text(f"#include <stdint.h>\n{incs}const unsigned char annfw_sizeof_probe[sizeof({type_name})];\n")
        obj = probe.with_suffix(".o")
        cmd = [qemu_m4.CC, *qemu_m4.compile_flags(float_abi, "-O0", strict=False, core=core), f"-I{src_dir}", "-c",
               str(probe), "-o", str(obj)]
        if subprocess.run(cmd, capture_output=True).returncode != 0:
            return 0
        nm = subprocess.run([qemu_m4._tool("nm"), "-S", str(obj)], capture_output=True, text=True)
    for line in nm.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] == "annfw_sizeof_probe":
            return int(parts[1], 16)
    return 0


def _cost_function(name: str, calls: dict, preferred: str | None) -> str | None:
    if preferred in calls:
        return preferred
    for cand in (f"{name}_step", name):
        if cand in calls:
            return cand
    tail = [f for f in calls if f.endswith(f"_{name}")]
    if tail:
        return min(tail, key=len)
    return max(calls, key=lambda k: sum(calls[k].counts), default=None)


def mac_ranges(elf: Path) -> list[tuple[int, int]]:
    """Address ranges [lo, hi) of the looped layers' MAC loops in ``elf``: between the local symbols
    annfw_mac_begin_X and annfw_mac_end_X of annfw_dot_m4.S, and the whole of the C kernels'
    functions annfw_dot_mac_* (annfw_dot.c)."""
    syms = icount.read_elf(elf).symbols
    out = []
    for name, (val, size, _info) in syms.items():
        if name.startswith("annfw_mac_begin_"):
            end = syms.get("annfw_mac_end_" + name[len("annfw_mac_begin_"):])
            if end is not None:
                out.append((val & ~1, end[0] & ~1))
        elif name.startswith("annfw_dot_mac_") and size:
            out.append((val & ~1, (val & ~1) + size))
    return sorted(out)


def profile_split(elf: Path, st: icount.CallStats, core) -> dict:
    """Mean instructions and modelled cycles (annfw.codegen.targets.cycles) per call of ``st``, in
    total and inside the MAC loops (:func:`mac_ranges`)."""
    from .cycles import P_REFILL, BlockCycles

    bc = BlockCycles(elf, qemu_m4._tool("objdump"))
    ranges = mac_ranges(elf)

    def in_mac(a: int) -> bool:
        return any(lo <= a < hi for lo, hi in ranges)

    tot_i = tot_c = mac_i = mac_c = 0
    for key, k in (st.blocks or {}).items():
        n, cyc = bc.block(key)
        cyc_all = cyc * k + P_REFILL * (st.taken or {}).get(key, 0)
        tot_i += n * k
        tot_c += cyc_all
        if ranges and in_mac(key[0]):
            mac_i += n * k
            mac_c += cyc_all
    calls = max(len(st.counts), 1)
    return {"cycles_mean": round(tot_c / calls, 1), "mac_loop_instructions": round(mac_i / calls, 1),
            "mac_loop_cycles": round(mac_c / calls, 1), "other_instructions": round((tot_i - mac_i) / calls, 1),
            "other_cycles": round((tot_c - mac_c) / calls, 1)}


def _mlp_counts(check) -> tuple[int, int] | None:
    """(MACs, hidden activations) of an MLP check's model, from its plan."""
    plan = getattr(check, "plan", None)
    if plan is None or not hasattr(plan, "layers"):
        return None
    macs = sum(len(n.weights) for lp in plan.layers for n in lp.neurons)
    acts = sum(len(lp.neurons) for lp in plan.layers if not lp.is_output and lp.activation != "linear")
    return macs, acts


def bench_checks(checks: list, src_dir: str | Path, n: int = 2000, seed: int = 1, *,
                 float_abi: str = "soft", opt: str = "-O2", core: str = "qemu-m4") -> dict:
    """Bench every check's block on the M4 or ``core`` (a target name; see the module docstring);
    returns the JSON summary."""
    from ..verify import run_checks

    if not checks:
        raise InputError(None, "MODEL", "expected at least one block to bench")
    target = UnicornM4Target(float_abi, opt, core)
    verify_blocks: dict[str, dict] = {}
    mismatches = 0
    for i, check in enumerate(checks):  # one at a time: two checks may share one runner
        target.block = check.name
        v = run_checks([check], Path(src_dir), n, seed + i, target=target)
        verify_blocks.update(v["blocks"])
        mismatches += v["mismatches"]
    builds = target.builds
    claimed = {f for info in builds.values() for f in info["own_files"] + info["claimed"]}
    sources = next(iter(builds.values()))["sources"] if builds else []
    shared_files = [f for f in sources if f not in claimed]
    shared = {"flash": 0, "ram": 0}
    for f in shared_files:  # the largest share any block links of each shared file
        shared["flash"] += max(info["sizes"].get(f, {}).get("flash", 0) for info in builds.values())
        shared["ram"] += max(info["sizes"].get(f, {}).get("ram", 0) for info in builds.values())

    def add(info, files):
        return {k: sum(info["sizes"].get(f, {}).get(k, 0) for f in files) for k in ("flash", "ram")}

    blocks = {}
    own_total = 0
    seen_own: set[str] = set()
    for check in checks:
        name = check.name
        info = builds.get(name)
        if info is None:
            continue
        run = target.runs.get(name)
        calls = {k: v for k, v in (run.calls if run else {}).items() if v.counts}
        main_fn = _cost_function(name, calls, getattr(check, "bench_function", None))
        st = calls.get(main_fn) if main_fn else None
        state_type = getattr(check, "bench_state_type", None) or (
            _state_type(main_fn, info["src_dir"], info["headers"]) if main_fn else None)
        state_bytes = _sizeof(state_type, info["src_dir"], info["headers"], float_abi, target.core) if state_type else 0
        vb = verify_blocks.get(name, {})
        full = getattr(check, "bench_full_calls", None)
        note = getattr(check, "bench_note", None)
        note = note.format(full=full) if note and full and st and len(st.counts) < full else None
        own, sh = add(info, info["own_files"]), add(info, shared_files)
        blocks[name] = {
            "flash_bytes": own["flash"] + sh["flash"],
            "ram_bytes": own["ram"] + sh["ram"] + state_bytes,
            "instructions_mean": round(st.mean, 2) if st else None,
            "instructions_max": st.max if st else None,
            "instructions_min": st.min if st else None,
            "calls": len(st.counts) if st else 0,
            "function": main_fn,
            "stack_bytes": st.stack_max if st else None,
            "kind": info["kind"],
            "own_files": info["own_files"],
            "own_flash_bytes": own["flash"],
            "state_type": state_type,
            "state_bytes": state_bytes,
            "mismatches": vb.get("mismatches"),
            "vectors": vb.get("vectors"),
            "note": note,
            "functions": {k: {"instructions_mean": round(v.mean, 2), "instructions_max": v.max,
                              "calls": len(v.counts), "stack_bytes": v.stack_max}
                          for k, v in sorted(calls.items())},
        }
        prof = getattr(run, "profile", {}).get(main_fn) if run is not None else None
        if prof:
            blocks[name].update(prof)
            counts = _mlp_counts(check)
            if counts:
                macs, acts = counts
                b = blocks[name]
                b.update({"macs": macs, "hidden_activations": acts,
                          "instructions_per_mac": round(b["instructions_mean"] / macs, 3),
                          "cycles_per_mac": round(b["cycles_mean"] / macs, 3),
                          "mac_loop_instructions_per_mac": round(b["mac_loop_instructions"] / macs, 3),
                          "mac_loop_cycles_per_mac": round(b["mac_loop_cycles"] / macs, 3),
                          "other_instructions_per_activation": round(b["other_instructions"] / acts, 1) if acts else None,
                          "other_cycles_per_activation": round(b["other_cycles"] / acts, 1) if acts else None})
        for f in info["own_files"]:  # blocks that share their objects (control/commutation step) count once
            if f not in seen_own:
                seen_own.add(f)
                own_total += info["sizes"].get(f, {}).get("flash", 0)
    return {
        "target": target.core.target,
        "cpu": target.core.cpu,
        "float_abi": float_abi,
        "opt": opt,
        "blocks": blocks,
        "shared": {"files": shared_files, "flash_bytes": shared["flash"], "ram_bytes": shared["ram"]},
        "total_blocks_flash_bytes": own_total + shared["flash"],
        "mismatches": mismatches,
        "units": "instructions are guest instructions per call (unicorn), not cycles; see docs/cortex-m.md",
    }


def print_bench(summary: dict, out) -> None:
    print(f"target: {summary['target']} ({summary.get('cpu', 'cortex-m4')}, float ABI {summary['float_abi']}, {summary['opt']}; "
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
        if b.get("cycles_mean") is not None:
            cyc = f"  modelled cycles: {b['cycles_mean']:.0f}"
            if b.get("macs"):
                cyc += f" ({b['cycles_per_mac']:.3f}/MAC); {b['macs']} MACs, {b['instructions_per_mac']:.3f} instructions/MAC"
            print(f"  {'':<20}{cyc}", file=out)
            if b.get("mac_loop_instructions"):
                per = (f" ({b['mac_loop_instructions_per_mac']:.3f}/MAC, {b['mac_loop_cycles_per_mac']:.3f} cycles/MAC)"
                       if b.get("macs") else "")
                rest = (f" ({b['other_instructions_per_activation']:.1f} instructions, "
                        f"{b['other_cycles_per_activation']:.1f} cycles per activation of {b['hidden_activations']})"
                        if b.get("other_instructions_per_activation") else "")
                print(f"  {'':<20}  MAC loops {b['mac_loop_instructions']:.0f} instructions, {b['mac_loop_cycles']:.0f} "
                      f"cycles{per}; the rest (activations, requantisation, packing, calls) "
                      f"{b['other_instructions']:.0f} instructions, {b['other_cycles']:.0f} cycles{rest}", file=out)
        if b.get("note"):
            print(f"  {'':<20} {b['function']}: {b['note']}", file=out)
    sh = summary["shared"]
    if sh["files"]:
        print(f"  shared ({', '.join(sh['files'])}): flash {sh['flash_bytes']} B, included in every block above, "
              f"counted once in the total {summary['total_blocks_flash_bytes']} B", file=out)
    print("  (instructions counted exactly; cycles from the per-instruction M4 model of "
          "annfw.codegen.targets.cycles, zero-wait memory: an estimate, see docs/cortex-m.md)", file=out)


def dumps_last_line(summary: dict) -> str:
    return json.dumps(summary, sort_keys=True)


def bench_sources(src_dir: str | Path, plans: dict, *, calls: int = 2000, seed: int = 1,
                  float_abi: str = "soft", opt: str = "-O2", core: str = "qemu-m4") -> dict:
    """Bench the MLP blocks of ``src_dir`` given their plans ({name: MlpPlan})."""
    from ..check_mlp2 import mlp_check   # annfw-mlp/1 and /2 models alike

    return bench_checks([mlp_check(p) for p in plans.values()], src_dir, calls, seed,
                        float_abi=float_abi, opt=opt, core=core)
