"""Vectors per second of the Python reference and of the C runner, and the end-to-end verify time.

Usage: python benchmarks/verify_throughput.py [MODEL] [--vectors N] [--repeat R]
Prints medians over R runs taken in this one process (the machines are shared and noisy).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.codegen.cli_codegen import generate_model  # noqa: E402
from annfw.codegen.plan import plan_model  # noqa: E402
from annfw.codegen.reference.mlp import MlpReference  # noqa: E402
from annfw.codegen.verify import HostTarget, MlpCheck, run_checks  # noqa: E402
from annfw.codegen.vectors import encode_mlp, mlp_vectors  # noqa: E402
from annfw.models.model_file import load_model  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", default=str(ROOT / "models" / "eps_identifier_5-5-1.json"))
    ap.add_argument("--vectors", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=5)
    a = ap.parse_args()
    plan = plan_model(load_model(a.model))
    ref = MlpReference(plan)
    sets = mlp_vectors(plan, a.vectors, 1)
    t_ref, t_c, t_all = [], [], []
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src"
        generate_model(a.model, src)
        check = MlpCheck(plan)
        target = HostTarget()
        from annfw.codegen.verify import read_manifest
        man = read_manifest(src)
        exe = target.build_runner([check.runner_source(Path(tmp)), *man.sources()], [src, Path(tmp)], Path(tmp), "r")
        stdin = encode_mlp(plan, sets)
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            for v in sets:
                ref.run(v.inputs, v.init, v.set_value, v.set_mask, want_float=True)
            t_ref.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            target.run(exe, stdin)
            t_c.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            s = run_checks([check], src, a.vectors, 1)
            t_all.append(time.perf_counter() - t0)
            assert s["mismatches"] == 0
    n = a.vectors
    print(f"model {plan.name}: {n} vectors, median of {a.repeat} runs")
    print(f"  Python reference (with float64): {n / statistics.median(t_ref):12.0f} vectors/s")
    print(f"  C runner (host, incl. process):  {n / statistics.median(t_c):12.0f} vectors/s")
    print(f"  annfw verify end to end:         {statistics.median(t_all):8.2f} s  "
          f"(build + vectors + reference + compare; goal 10^6 in < 10 s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
