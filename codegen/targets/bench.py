"""Cost of generated blocks on the Cortex-M4: flash and RAM from the ELF, instructions per call.

``bench_sources(src_dir, plans, ...)`` builds one ELF of every source that
``annfw generate`` listed in ``src_dir``'s manifest plus a stub ``main``, then

* sizes each block from the linker map (:func:`codegen.targets.qemu_m4.object_sizes`):
  ``flash_bytes`` = the block's own object + the shared objects it links
  (the tanh table, ...), ``ram_bytes`` = its static data + one instance of its
  state struct (``sizeof`` taken from a global the stub defines); the shared
  part is also reported on its own so that several models count it once;
* counts the instructions of every call of the block's step function on
  recorded inputs in unicorn (:mod:`codegen.targets.icount`): mean and max,
  and checks each output against the Python reference on the way.

Block kinds plug in through :data:`ADAPTERS` (manifest ``kind`` -> adapter);
the MLP adapter is here.  An adapter gets the machine and returns CallStats.
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import BuildError, InputError
from . import icount, qemu_m4


@dataclass
class BlockBench:
    name: str
    kind: str
    flash_bytes: int
    ram_bytes: int
    stats: icount.CallStats | None
    own_flash: int
    own_ram: int
    state_bytes: int
    stack_bytes: int | None = None
    mismatches: int | None = None

    def as_json(self) -> dict:
        d = {"flash_bytes": self.flash_bytes, "ram_bytes": self.ram_bytes,
             "instructions_mean": round(self.stats.mean, 2) if self.stats else None,
             "instructions_max": self.stats.max if self.stats else None,
             "instructions_min": self.stats.min if self.stats else None,
             "calls": len(self.stats.counts) if self.stats else 0,
             "kind": self.kind, "own_flash_bytes": self.own_flash, "state_bytes": self.state_bytes}
        if self.stack_bytes is not None:
            d["stack_bytes"] = self.stack_bytes
        if self.mismatches is not None:
            d["mismatches_vs_reference"] = self.mismatches
        return d


# --- the MLP adapter ---------------------------------------------------------------

def _s16(v: int) -> int:
    v &= 0xFFFF
    return v - 0x10000 if v & 0x8000 else v


def bench_mlp(machine: icount.M4Machine, plan, state: int, calls: int, seed: int) -> tuple[icount.CallStats, int]:
    """Instructions per ``<name>_step`` over the verify vector sets (random, edge, free run)."""
    from ..reference.mlp import MlpReference
    from ..vectors import mlp_vectors

    name = plan.name
    sigs = list(plan.signals)
    step_sigs = [s.name for s in plan.step_signals]
    has_out_hist = plan.output.history > 0
    ref = MlpReference(plan)
    stats = icount.CallStats(f"{name}_step")
    mismatches = 0
    step_addr = machine.symbol(f"{name}_step")
    reset_addr = machine.symbol(f"{name}_reset_to")
    set_addr = machine.symbol(f"{name}_set_last_output") if has_out_hist else None
    for v in mlp_vectors(plan, calls, seed):
        ys = ref.run(v.inputs, v.init, v.set_value, v.set_mask)
        n_seq, steps = v.shape
        for q in range(n_seq):
            machine.call(reset_addr, state, *[int(v.init[s][q]) for s in sigs])
            for k in range(steps):
                if set_addr is not None and v.set_mask[q, k]:
                    machine.call(set_addr, state, int(v.set_value[q, k]))
                r0, n = machine.call(step_addr, state, *[int(v.inputs[s][q, k]) for s in step_sigs])
                stats.counts.append(n)
                mismatches += _s16(r0) != int(ys[q, k])
    return stats, mismatches


ADAPTERS: dict[str, Callable] = {"mlp": bench_mlp}


def _stub_main(blocks: list[dict], headers: dict[str, str]) -> str:
    lines = ["/* annfw bench stub: links every block; unicorn calls their functions directly. */"]
    for b in blocks:
        h = headers.get(b["name"])
        if h:
            lines.append(f'#include "{h}"')
    for b in blocks:
        if b["name"] in headers:
            lines.append(f"{b['name']}_state_t annfw_bench_state_{b['name']};")
    lines += ["int main(void);", "int main(void)", "{", "    return 0;", "}", ""]
    return "\n".join(lines)


def bench_sources(src_dir: str | Path, plans: dict, *, calls: int = 2000, seed: int = 1,
                  float_abi: str = "soft", opt: str = "-O2", work: str | Path | None = None) -> dict:
    """Bench every block of a generated source directory; returns the JSON summary."""
    from ..verify import read_manifest

    manifest = read_manifest(Path(src_dir))
    blocks = manifest.doc.get("blocks") or []
    if not blocks:
        raise InputError(str(manifest.dir), "blocks", "expected at least one block in the manifest")
    headers = {b["name"]: next((f for f in b.get("files", []) if f.endswith(".h")), None) for b in blocks
               if b.get("kind") in ADAPTERS}
    headers = {k: v for k, v in headers.items() if v}
    tmp = None
    if work is None:
        tmp = tempfile.TemporaryDirectory(prefix="annfw-bench-")
        work = tmp.name
    work = Path(work)
    try:
        work.mkdir(parents=True, exist_ok=True)
        stub = work / "annfw_bench_main.c"
        stub.write_text(_stub_main(blocks, headers))
        keep = []
        for b in blocks:
            n = b["name"]
            keep += [f"{n}_step", f"{n}_reset_to", f"{n}_init"]
            if n in headers:
                keep.append(f"annfw_bench_state_{n}")
            plan = plans.get(n)
            if plan is not None and plan.output.history > 0:
                keep.append(f"{n}_set_last_output")
        elf = qemu_m4.build_elf([*manifest.sources(), stub], [manifest.dir], work / "elf", float_abi, opt,
                                name="annfw_bench", keep=keep)
        objs = qemu_m4.object_sizes(elf.with_suffix(".map"))
        syms = qemu_m4.symbol_sizes(elf)

        def obj_size(src_name: str) -> dict[str, int]:
            stem = Path(src_name).stem
            for path, s in objs.items():
                if path.endswith(f"/obj/{stem}.o"):
                    return s
            return {"flash": 0, "ram": 0}

        block_sources = {f for b in blocks for f in b.get("files", []) if f.endswith(".c")}
        shared_sources = [f["path"] for f in manifest.files if f["role"] == "source"
                          and f["path"] not in block_sources]
        shared = {"flash": 0, "ram": 0}
        for s in shared_sources:
            sz = obj_size(s)
            shared["flash"] += sz["flash"]
            shared["ram"] += sz["ram"]

        results = []
        machine = icount.M4Machine(elf)
        for b in blocks:
            name, kind = b["name"], b.get("kind", "?")
            own = {"flash": 0, "ram": 0}
            for f in b.get("files", []):
                if f.endswith(".c"):
                    sz = obj_size(f)
                    own["flash"] += sz["flash"]
                    own["ram"] += sz["ram"]
            state_sym = syms.get(f"annfw_bench_state_{name}")
            state_bytes = state_sym["size"] if state_sym else 0
            stats = mism = None
            adapter = ADAPTERS.get(kind)
            plan = plans.get(name)
            if adapter is not None and plan is not None:
                state = machine.symbol(f"annfw_bench_state_{name}")
                stats, mism = adapter(machine, plan, state, calls, seed)
            results.append(BlockBench(name, kind, own["flash"] + shared["flash"],
                                      own["ram"] + shared["ram"] + state_bytes, stats,
                                      own["flash"], own["ram"], state_bytes, mismatches=mism))
        whole = qemu_m4.elf_sizes(elf)
    finally:
        if tmp is not None:
            tmp.cleanup()
    return {
        "target": qemu_m4.TARGET,
        "float_abi": float_abi,
        "opt": opt,
        "blocks": {r.name: r.as_json() for r in results},
        "shared": {"files": shared_sources, "flash_bytes": shared["flash"], "ram_bytes": shared["ram"]},
        "total_blocks_flash_bytes": sum(r.own_flash for r in results) + shared["flash"],
        "elf": {"flash_bytes": whole["flash"], "ram_bytes": whole["ram"],
                "note": "whole bench ELF including startup and newlib"},
        "units": "instructions are guest instructions per call (unicorn), not cycles; see docs/cortex-m.md",
    }


def print_bench(summary: dict, out) -> None:
    print(f"target: {summary['target']} (float ABI {summary['float_abi']}, {summary['opt']})", file=out)
    for name, b in summary["blocks"].items():
        ins = ("instructions/call mean {:.1f} max {} (over {} calls)".format(
            b["instructions_mean"], b["instructions_max"], b["calls"]) if b["instructions_mean"] is not None
            else "instructions/call: no bench adapter for this kind")
        extra = ""
        if b.get("mismatches_vs_reference"):
            extra = f"  {b['mismatches_vs_reference']} MISMATCHES vs reference"
        print(f"  {name:<20} flash {b['flash_bytes']:>6} B  ram {b['ram_bytes']:>5} B  {ins}{extra}", file=out)
    sh = summary["shared"]
    if sh["files"]:
        print(f"  shared ({', '.join(sh['files'])}): flash {sh['flash_bytes']} B, counted in every block above, "
              f"once in the total {summary['total_blocks_flash_bytes']} B", file=out)
    print("  (instructions, not cycles: see docs/cortex-m.md)", file=out)


def dumps_last_line(summary: dict) -> str:
    return json.dumps(summary, sort_keys=True)
