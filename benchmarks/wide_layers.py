"""Wide tanh networks on the Cortex-M4 (issue 13, "Kernels for any width").

Generates random annfw-mlp/2 tanh networks (default 32-64-64-8: 32 static inputs, two tanh hidden
layers, 8 linear outputs; Glorot-uniform weights, seed 13) and takes the shipped 6-10-1 controller,
times ``annfw generate``, and runs ``annfw bench --target CORE`` on each core (default all five) in
one run: instructions per MAC of the whole step (every output, every activation), modelled cycles,
the MAC loops per MAC and the rest per hidden activation (bench's split), flash per weight (every
object the manifest lists, .c and .S), stack against 2 B x (the two widest adjacent layers) + 128 B,
mismatches against the Python reference.

    .venv/bin/python benchmarks/wide_layers.py [--arch 32-64-64-8 ...] [--core qemu-m4 ...] [--calls 50]
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def random_model(arch: list[int], seed: int, name: str) -> dict:
    """A random annfw-mlp/2 tanh network: Glorot-uniform weights, small biases, inputs in [-1, 1]."""
    rng = np.random.default_rng(seed)
    n_in, *widths = arch
    ins = [f"x{i}" for i in range(n_in)]
    outs = [f"y{j}" for j in range(widths[-1])]
    signals = {s: {"min": -1.0, "max": 1.0} for s in ins}
    signals.update({s: {"min": -8.0, "max": 8.0} for s in outs})
    layers, prev = [], n_in
    for li, w in enumerate(widths):
        lim = math.sqrt(6.0 / (prev + w))
        layers.append({"activation": "linear" if li == len(widths) - 1 else "tanh",
                       "weights": np.round(rng.uniform(-lim, lim, (w, prev)), 6).tolist(),
                       "bias": np.round(rng.uniform(-0.1, 0.1, w), 6).tolist()})
        prev = w
    return {"format": "annfw-mlp/2", "name": name, "signals": signals,
            "inputs": [{"signal": s, "lag": 0} for s in ins], "outputs": outs,
            "layers": layers, "clamp_outputs": True}


def macs(arch: list[int]) -> int:
    return sum(a * b for a, b in zip(arch, arch[1:]))


def bench(mp: Path, out: Path, core: str, calls: int) -> dict:
    """annfw bench --json of one model on one core: its block's figures."""
    annfw = str(ROOT / ".venv" / "bin" / "annfw")
    r = subprocess.run([annfw, "bench", str(mp), "--source", str(out), "--target", core, "--json",
                        "--calls", str(calls)], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"bench {mp.name} on {core} failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    doc = json.loads(r.stdout.strip().splitlines()[-1])
    return next(iter(doc["blocks"].values()))


CORES = ("qemu-m0", "qemu-m3", "qemu-m4", "qemu-m7", "qemu-m33")
CONTROLLER = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", action="append", help="e.g. 32-64-64-8 (repeatable; default 32-64-64-8)")
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--calls", type=int, default=50)
    ap.add_argument("--core", action="append", choices=CORES, help=f"repeatable; default all five")
    ap.add_argument("--keep", help="directory to keep the generated models and C in")
    args = ap.parse_args(argv)
    archs = args.arch or ["32-64-64-8"]
    cores = args.core or list(CORES)
    annfw = str(ROOT / ".venv" / "bin" / "annfw")
    work = Path(args.keep or tempfile.mkdtemp(prefix="annfw-wide-"))
    work.mkdir(parents=True, exist_ok=True)
    models = []
    for a in archs:
        arch = [int(v) for v in a.split("-")]
        name = "wide_" + "_".join(map(str, arch))
        mp = work / f"{name}.json"
        mp.write_text(json.dumps(random_model(arch, args.seed, name)))
        models.append((a, mp, macs(arch), max(x + y for x, y in zip(arch, arch[1:]))))
    models.append(("6-10-1 (shipped)", CONTROLLER, 6 * 10 + 10, 16))
    rows = []
    for label, mp, n_mac, widest in models:
        out = work / (mp.stem.replace(".", "_") + "_c")
        t0 = time.perf_counter()
        subprocess.run([annfw, "generate", str(mp), "-o", str(out)], check=True, capture_output=True)
        gen_s = time.perf_counter() - t0
        for core in cores:
            b = bench(mp, out, core, args.calls)
            row = {"net": label, "core": core, "macs": n_mac, "generate_s": round(gen_s, 2),
                   "instructions": b["instructions_mean"], "instr_per_mac": round(b["instructions_mean"] / n_mac, 3),
                   "cycles": b.get("cycles_mean"), "mac_loop_instr_per_mac": b.get("mac_loop_instructions_per_mac"),
                   "mac_loop_cycles_per_mac": b.get("mac_loop_cycles_per_mac"),
                   "other_instr_per_activation": b.get("other_instructions_per_activation"),
                   "flash_bytes": b["flash_bytes"], "flash_per_weight": round(b["flash_bytes"] / n_mac, 3),
                   "stack_bytes": b.get("stack_bytes"), "stack_bound": 2 * widest + 128,
                   "mismatches": b.get("mismatches")}
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"{'net':<17} {'core':<9} {'gen s':>5} {'instr':>7} {'/MAC':>6} {'cycles':>7} {'MAC loop /MAC':>13} "
          f"{'cyc/MAC':>7} {'rest/act':>8} {'flash B':>7} {'B/w':>5} {'stack':>5} {'bound':>5} {'mism':>4}")
    for r in rows:
        f = lambda v, fmt: ("-" if v is None else format(v, fmt))  # noqa: E731
        print(f"{r['net']:<17} {r['core']:<9} {r['generate_s']:>5} {r['instructions']:>7.0f} {r['instr_per_mac']:>6.3f} "
              f"{f(r['cycles'], '.0f'):>7} {f(r['mac_loop_instr_per_mac'], '.3f'):>13} "
              f"{f(r['mac_loop_cycles_per_mac'], '.3f'):>7} {f(r['other_instr_per_activation'], '.1f'):>8} "
              f"{r['flash_bytes']:>7} {r['flash_per_weight']:>5.2f} {str(r['stack_bytes']):>5} {r['stack_bound']:>5} "
              f"{str(r['mismatches']):>4}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
