"""annfw fixed-point C vs emlearn float C for the same random 6-10-1 tanh network on the Cortex-M4.

Run:  .venv/bin/python benchmarks/emlearn_compare.py [--json] [--n 2000] [--seed 610]

Benchmark-only dependency: ``emlearn`` (pip).  It is installed into the running
interpreter on first use (``pip install emlearn``) when missing; scripts/bootstrap.sh
installs it too.  Needs arm-none-eabi-gcc + newlib and the unicorn package.

Both networks have the same weights (rounded to 4 decimals so that emlearn's
``%f`` printing loses nothing), the same inputs, the same compiler
(arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -O2) and the same
harness: unicorn runs one call per inference on the ELF and counts every
instruction issued (libm's tanhf included for emlearn).  emlearn is compiled
without -Werror (its own warnings are allowed); annfw's C with the strict flags.

* inputs: 6 values in [-1, 1], quantised to annfw's input format (the exact
  same real values go to emlearn as float);
* network: y = W2 tanh(W1 x + b1) + b2; annfw declares the output range
  [-R, R] with R the power of two >= |W2|_1 + |b2| (never clips) and holds the
  last layer as W2/R, b2/R (exact), since it scales by R;
* flash: the ELF's flash with the network minus the flash of the same ELF
  without it (startup, newlib and the stub main cancel out); both builds
  reference the network from a stub main only;
* error: max |y - y_float64| over the inputs, also as a fraction of the
  declared output span 2R.

Instructions are not cycles: see docs/cortex-m.md.
"""

from __future__ import annotations

import argparse
import importlib
import json
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.codegen.targets import icount, qemu_m4  # noqa: E402

N_IN, N_HID = 6, 10
FLOAT_ABI = "hard"
OPT = "-O2"


def ensure_emlearn():
    try:
        return importlib.import_module("emlearn.net")
    except ImportError:
        print("[emlearn_compare] installing emlearn (benchmark-only dependency)", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "emlearn"], check=True)
        return importlib.import_module("emlearn.net")


def random_network(seed: int):
    rng = np.random.default_rng(seed)
    w1 = np.round(rng.normal(0, 1 / np.sqrt(N_IN), (N_HID, N_IN)) * 1.5, 4)
    b1 = np.round(rng.uniform(-0.5, 0.5, N_HID), 4)
    w2 = np.round(rng.normal(0, 1 / np.sqrt(N_HID), (1, N_HID)), 4)
    b2 = np.round(rng.uniform(-0.1, 0.1, 1), 4)
    r = float(2.0 ** np.ceil(np.log2(np.abs(w2).sum() + abs(b2[0]))))
    return w1, b1, w2, b2, r


def annfw_model_doc(w1, b1, w2, b2, r) -> dict:
    signals = {f"u{i}": {"min": -1.0, "max": 1.0, "unit": ""} for i in range(N_IN)}
    signals["y"] = {"min": -r, "max": r, "unit": ""}
    return {
        "format": "annfw-mlp/1",
        "name": "net6101",
        "sample_time_s": 0.0025,
        "description": "random 6-10-1 tanh network for benchmarks/emlearn_compare.py",
        "signals": signals,
        "inputs": [{"signal": f"u{i}", "lag": 0} for i in range(N_IN)],
        "output": "y",
        "layers": [
            {"activation": "tanh", "weights": w1.tolist(), "bias": b1.tolist()},
            # annfw scales the last layer's output by the output's half span r (a power of
            # two, so w2 / r is exact): the network computes y = w2 tanh(w1 x + b1) + b2
            {"activation": "linear", "weights": (w2 / r).tolist(), "bias": (b2 / r).tolist()},
        ],
    }


def stub(body_decl: str, body_use: str) -> str:
    return f"""#include <stdint.h>
{body_decl}
volatile int annfw_bench_sink;
int main(void);
int main(void)
{{
{body_use}
    return 0;
}}
"""


def flash_of(elf: Path) -> int:
    return qemu_m4.elf_sizes(elf)["flash"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=2000, help="inferences (default 2000)")
    ap.add_argument("--seed", type=int, default=610, help="seed of the network and inputs")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)
    if qemu_m4.missing_tools() and not qemu_m4.toolchain_available():
        print("needs arm-none-eabi-gcc", file=sys.stderr)
        return 3
    eml_net = ensure_emlearn()
    import emlearn

    from annfw.codegen.cli_codegen import generate_model
    from annfw.codegen.plan import plan_model
    from annfw.models.model_file import load_model

    w1, b1, w2, b2, r = random_network(args.seed)
    rng = np.random.default_rng(args.seed + 1)
    x_real = rng.uniform(-1, 1, (args.n, N_IN))
    # a few corners and the centre
    x_real[:8] = np.array([[(-1) ** ((k >> i) & 1) for i in range(N_IN)] for k in range(8)], dtype=float)
    x_real[8] = 0.0

    with tempfile.TemporaryDirectory(prefix="annfw-emlearn-") as tmp:
        tmp = Path(tmp)
        model_path = tmp / "net6101.json"
        model_path.write_text(json.dumps(annfw_model_doc(w1, b1, w2, b2, r), indent=1))
        gen = tmp / "gen"
        generate_model(str(model_path), str(gen))
        plan = plan_model(load_model(str(model_path)))
        fmt = [plan.signals[f"u{i}"] for i in range(N_IN)]
        q_in = np.stack([np.clip(np.round(x_real[:, i] * 2.0 ** f.frac), f.lo, f.hi) for i, f in enumerate(fmt)],
                        axis=1).astype(np.int64)
        x = q_in * np.array([2.0 ** -f.frac for f in fmt])  # the exact inputs both networks get
        y64 = (w2 @ np.tanh(w1 @ x.T + b1[:, None]) + b2[:, None])[0]
        out_lsb = plan.output.lsb

        # --- builds ------------------------------------------------------------
        base_src = tmp / "base.c"
        base_src.write_text(stub("", "    annfw_bench_sink = 1;"))
        base = qemu_m4.build_elf([base_src], [], tmp / "b_base", FLOAT_ABI, OPT, name="base")

        annfw_main = tmp / "annfw_main.c"
        annfw_main.write_text(stub('#include "net6101.h"\nnet6101_state_t annfw_state;',
                                   "    net6101_init(&annfw_state);\n"
                                   "    annfw_bench_sink = net6101_step(&annfw_state"
                                   + ", 0" * N_IN + ");"))
        from annfw.codegen.verify import read_manifest

        manifest = read_manifest(gen)
        annfw_elf = qemu_m4.build_elf([annfw_main, *manifest.sources()], [gen], tmp / "b_annfw", FLOAT_ABI, OPT,
                                      name="annfw_net", keep=["net6101_step", "annfw_state"],
                                      # mlp.c.j2 leaves `s` unused in the step of a model without
                                      # delay lines (reported to the lead): a warning, not an error, here
                                      extra_cflags=["-Wno-error=unused-parameter"])

        eml_c = tmp / "eml_net6101.c"
        code = eml_net.c_generate_net_loadable(["tanh", "identity"], [w1.T.copy(), w2.T.copy()],
                                               [b1.copy(), b2.copy()], "emlnet")
        eml_c.write_text(code)
        eml_main = tmp / "eml_main.c"
        eml_main.write_text(stub("float emlnet_regress1(const float *features, int32_t n_features);\n"
                                 "float annfw_in[6];",
                                 "    annfw_bench_sink = (int)emlnet_regress1(annfw_in, 6);"))
        eml_dir = Path(emlearn.__file__).parent
        eml_elf = qemu_m4.build_elf([eml_main], [eml_dir], tmp / "b_eml", FLOAT_ABI, OPT, name="emlearn_net",
                                    relaxed_sources=[eml_c], keep=["emlnet_regress1", "annfw_in"],
                                    extra_cflags=[f"-I{eml_dir}"])

        # --- runs --------------------------------------------------------------
        m = icount.M4Machine(annfw_elf)
        st = m.symbol("annfw_state")
        a_counts, a_out = [], []
        for row in q_in:
            m.call("net6101_init", st)
            ret, n = m.call("net6101_step", st, *[int(v) for v in row])
            a_counts.append(n)
            ret &= 0xFFFF
            a_out.append((ret - 0x10000 if ret & 0x8000 else ret) * out_lsb)
        me = icount.M4Machine(eml_elf)
        buf = me.symbol("annfw_in")
        e_counts, e_out = [], []
        for row in x:
            me.write(buf, struct.pack("<6f", *row))
            _, n = me.call("emlnet_regress1", buf, N_IN)
            e_counts.append(n)
            e_out.append(struct.unpack("<f", struct.pack("<I", me.reg("s0")))[0])

        base_flash = flash_of(base)
        span = 2 * r
        res = {}
        for name, elf, counts, out in (("annfw fixed-point", annfw_elf, a_counts, a_out),
                                       ("emlearn float", eml_elf, e_counts, e_out)):
            err = float(np.max(np.abs(np.array(out) - y64)))
            res[name] = {
                "instructions_mean": float(np.mean(counts)), "instructions_max": int(np.max(counts)),
                "flash_bytes": flash_of(elf) - base_flash,
                "max_abs_error_vs_float64": err, "max_error_fraction_of_span": err / span,
            }

    print(f"6-10-1 tanh network (seed {args.seed}), {args.n} inferences, Cortex-M4 "
          f"arm-none-eabi-gcc {OPT} -mfloat-abi={FLOAT_ABI}, counted in unicorn; output span [-{r}, {r}]")
    print(f"{'':<20} {'instr/inference':>16} {'max':>6} {'flash B':>8} {'max |err| vs f64':>17} {'of span':>9}")
    for name, v in res.items():
        print(f"{name:<20} {v['instructions_mean']:>16.1f} {v['instructions_max']:>6} {v['flash_bytes']:>8} "
              f"{v['max_abs_error_vs_float64']:>17.3g} {v['max_error_fraction_of_span']:>9.2g}")
    print("(instructions, not cycles; flash = ELF with the network minus ELF without it)")
    if args.json:
        print(json.dumps({"target": "qemu-m4", "network": "6-10-1 tanh", "seed": args.seed, "n": args.n,
                          "output_span": 2 * r, "results": res}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
