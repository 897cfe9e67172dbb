"""Wide tanh networks on the Cortex-M4 (issue 13, "Kernels for any width").

Generates random annfw-mlp/2 tanh networks (default 32-64-64-8 and 64-64-64-8: 32 or 64 static
inputs, two tanh hidden layers, 8 linear outputs), times ``annfw generate``, and runs
``annfw bench --target qemu-m4`` on each: instructions per MAC of the whole step (every output,
every activation), flash per weight (every object the manifest lists, .c and .S), stack.  With
--m0 it also builds the step with -mcpu=cortex-m0 and counts it in unicorn.

    .venv/bin/python benchmarks/wide_layers.py [--arch 32-64-64-8 --arch 64-64-64-8] [--seed 13] [--m0]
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arch", action="append", help="e.g. 32-64-64-8 (repeatable)")
    ap.add_argument("--seed", type=int, default=13)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--m0", action="store_true", help="also count the step on a Cortex-M0 (unicorn)")
    ap.add_argument("--keep", help="directory to keep the generated models and C in")
    args = ap.parse_args(argv)
    archs = args.arch or ["32-64-64-8", "64-64-64-8"]
    annfw = str(ROOT / ".venv" / "bin" / "annfw")
    work = Path(args.keep or tempfile.mkdtemp(prefix="annfw-wide-"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    for a in archs:
        arch = [int(v) for v in a.split("-")]
        name = "wide_" + "_".join(map(str, arch))
        mp = work / f"{name}.json"
        mp.write_text(json.dumps(random_model(arch, args.seed, name)))
        out = work / name
        t0 = time.perf_counter()
        subprocess.run([annfw, "generate", str(mp), "-o", str(out)], check=True, capture_output=True)
        gen_s = time.perf_counter() - t0
        r = subprocess.run([annfw, "bench", str(mp), "--source", str(out), "--target", "qemu-m4", "--json",
                            "--calls", str(args.calls)], capture_output=True, text=True)
        if r.returncode != 0:
            print(r.stdout[-2000:], r.stderr[-2000:], file=sys.stderr)
            return 1
        b = json.loads(r.stdout.strip().splitlines()[-1])["blocks"][name]
        n_mac, n_w = macs(arch), macs(arch)
        row = {"arch": a, "macs": n_mac, "generate_s": round(gen_s, 2),
               "instructions": b["instructions_mean"], "instr_per_mac": round(b["instructions_mean"] / n_mac, 3),
               "flash_bytes": b["flash_bytes"], "flash_per_weight": round((b["flash_bytes"]) / n_w, 3),
               "stack_bytes": b.get("stack_bytes"), "bench": {k: v for k, v in b.items() if k != "functions"}}
        if args.m0:
            from annfw.codegen.targets import m0count
            row["m0"] = m0count.count_step(mp, out, calls=min(args.calls, 50))
            row["m0_instr_per_mac"] = round(row["m0"]["instructions_mean"] / n_mac, 3)
        rows.append(row)
        print(json.dumps(row), flush=True)
    print(f"{'arch':<12} {'gen s':>6} {'instr':>8} {'/MAC':>6} {'flash B':>8} {'B/w':>6} {'stack':>6}"
          + (f" {'M0 /MAC':>8}" if args.m0 else ""))
    for r in rows:
        print(f"{r['arch']:<12} {r['generate_s']:>6} {r['instructions']:>8.0f} {r['instr_per_mac']:>6} "
              f"{r['flash_bytes']:>8} {r['flash_per_weight']:>6} {str(r['stack_bytes']):>6}"
              + (f" {r['m0_instr_per_mac']:>8}" if args.m0 else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
