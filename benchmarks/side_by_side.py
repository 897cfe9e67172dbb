"""annfw, emlearn (hard float) and CMSIS-NN s16 measured side by side on one Cortex-M4 harness.

Run:  .venv/bin/python benchmarks/side_by_side.py --cmsis-nn /tmp/cmsis-nn [--arch 6-10-1 ...]
                                                 [--n 500] [--seed 610] [--json]

Issue 13, "Measured side by side".  For each network (default 6-10-1, 16-32-32-4 and
64-64-64-8; hidden layers tanh, output linear) the same random weights (fixed seed, rounded to
4 decimals so that emlearn's ``%f`` printing loses nothing) go to three tools, all compiled in
this run with ``arm-none-eabi-gcc -mcpu=cortex-m4 -mthumb -mfloat-abi=hard -O2`` and counted on
the same inputs by the harness of ``benchmarks/emlearn_compare.py``: ``icount.M4Machine``
(unicorn, QEMU's Thumb-2 translator; its counts agree with ``qemu-system-arm -icount`` to
0.1 instruction, tests/codegen/test_icount.py) calls one inference function per input and
counts every instruction issued, callees (libm's tanhf) included.

* annfw: ``annfw.codegen.cli_codegen.generate_model`` on an annfw-mlp/2 file (scaling ``none``,
  inputs [-1, 1], outputs [-R, R]); the call is ``NAME_eval(in, out)``, int16 in and out;
  every source of the manifest (.c and .S) is linked.
* emlearn (``eml_net``, float, newlib's ``tanhf``): ``emlnet_regress(x, n, y, m)``.
* CMSIS-NN s16 (built from ``--cmsis-nn DIR``, a checkout of github.com/ARM-software/CMSIS-NN;
  none of its code is in this repository): TFLite's int16x8 scheme, int16 activations
  (zero point 0), int8 weights (per-tensor symmetric, scale max|W|/127), int64 bias at scale
  s_in*s_w, one per-tensor multiplier/shift per layer (``arm_fully_connected_s16``), hidden
  pre-activations at 2^-12 (Q3.12, what ``arm_nn_activation_s16(..., 0, ARM_TANH)`` takes),
  tanh out at 2^-15, the output at R/32768.  A small glue function written here
  (``cmsis_net_eval(in, out)``) calls the layers on two static buffers; its cost is counted.

Inputs: uniform in [-1, 1] (and a few corners), quantised to annfw's input format (Q1.14); the
very same real values go to every tool (exactly representable in all three).  R is the power
of two >= max_j (|W_last[j]|_1 + |b_j|), so no output can clip.

Figures per tool: instructions per inference (mean, max), per MAC; cycles per inference from a
simple per-instruction M4 cycle model (below); flash = the ELF with the network minus the same
ELF without it (every object the inference needs: code, weights, tanh tables, libm's tanhf,
CMSIS-NN's sigmoid table); max |y - y_float64| in output units and as a share of the span 2R.

MAC vs activations: every tool is also built with the hidden activations removed (annfw: the
same model with ``linear`` hidden layers; emlearn: ``identity``; CMSIS-NN: the glue without the
``arm_nn_activation_s16`` calls); "MAC part" is that build's count, "activations" the
difference.  For annfw the linear variant is planned anew (other Q formats), so the split is
an estimate; the per-function attribution printed with --json (instructions inside each
function symbol) is exact where the kernels are functions (annfw_dot*, arm_nn_vec_mat_mult*,
tanhf).

Cycles: the per-instruction Cortex-M4 model of annfw.codegen.targets.cycles (the one ``annfw
bench`` reports; zero-wait memory, no flash wait states, Cortex-M4 TRM timings: 1 per
instruction, single LDR/STR 2 but N in a row N + 1, LDRD/STRD 3, LDM/STM/PUSH/POP and the VFP
multiple transfers 1 + N, VLDR/VSTR 2, the VMLA/VFMA family 3, VDIV/VSQRT 14, SDIV/UDIV 12, + 2
refill cycles for every taken branch; IT counts 1, skipped conditional instructions their full
cost), applied to the blocks unicorn executed.  Measured on the chip (DWT->CYCCNT) is what
decides; this is an estimate of the mix.
"""

from __future__ import annotations

import argparse
import bisect
import importlib
import json
import math
import re
import struct
import subprocess
import sys
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annfw.codegen.targets import icount, qemu_m4  # noqa: E402
from annfw.codegen.targets.bench import mac_ranges  # noqa: E402
from annfw.codegen.targets.cycles import P_REFILL, BlockCycles  # noqa: E402

FLOAT_ABI = "hard"
OPT = "-O2"
IN_FRAC = 14
DEFAULT_ARCHS = ["6-10-1", "16-32-32-4", "64-64-64-8"]
CMSIS_SOURCES = [
    "Source/FullyConnectedFunctions/arm_fully_connected_s16.c",
    "Source/NNSupportFunctions/arm_nn_vec_mat_mult_t_s16.c",
    "Source/ActivationFunctions/arm_nn_activation_s16.c",
    "Source/NNSupportFunctions/arm_nntables.c",
]


def ensure_emlearn():
    try:
        return importlib.import_module("emlearn.net")
    except ImportError:
        print("[side_by_side] installing emlearn (benchmark-only dependency)", file=sys.stderr)
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "emlearn"], check=True)
        return importlib.import_module("emlearn.net")


# --- the networks ----------------------------------------------------------------------------

def random_network(arch: list[int], seed: int):
    """Layers [(W, b)], W one row per neuron.  For 6-10-1 and seed 610 this is exactly the
    network of benchmarks/emlearn_compare.py (same draws in the same order)."""
    rng = np.random.default_rng(seed)
    layers = []
    for li, (n_in, n_out) in enumerate(zip(arch, arch[1:])):
        last = li == len(arch) - 2
        if not last:
            w = np.round(rng.normal(0, 1 / np.sqrt(n_in), (n_out, n_in)) * 1.5, 4)
            b = np.round(rng.uniform(-0.5, 0.5, n_out), 4)
        else:
            w = np.round(rng.normal(0, 1 / np.sqrt(n_in), (n_out, n_in)), 4)
            b = np.round(rng.uniform(-0.1, 0.1, n_out), 4)
        layers.append((w, b))
    w, b = layers[-1]
    r = float(2.0 ** np.ceil(np.log2(np.max(np.abs(w).sum(axis=1) + np.abs(b)))))
    return layers, r


def forward64(layers, x: np.ndarray, linear_hidden: bool = False) -> np.ndarray:
    h = x
    for li, (w, b) in enumerate(layers):
        h = h @ w.T + b
        if li < len(layers) - 1 and not linear_hidden:
            h = np.tanh(h)
    return h


def macs(arch: list[int]) -> int:
    return sum(a * b for a, b in zip(arch, arch[1:]))


def linear_bound(layers) -> float:
    """Power of two >= every output of the network with linear hidden layers on [-1, 1]^n."""
    lo = -np.ones(layers[0][0].shape[1])
    hi = np.ones_like(lo)
    for w, b in layers:
        wp, wn = np.clip(w, 0, None), np.clip(w, None, 0)
        lo, hi = wp @ lo + wn @ hi + b, wp @ hi + wn @ lo + b
    return float(2.0 ** np.ceil(np.log2(max(np.max(np.abs(lo)), np.max(np.abs(hi))))))


def annfw_doc(name: str, layers, r: float, linear_hidden: bool) -> dict:
    n_in = layers[0][0].shape[1]
    n_out = layers[-1][0].shape[0]
    none = {"kind": "none"}
    signals = {f"x{i}": {"min": -1.0, "max": 1.0, "scaling": none} for i in range(n_in)}
    signals.update({f"y{j}": {"min": -r, "max": r, "scaling": none} for j in range(n_out)})
    return {
        "format": "annfw-mlp/2", "name": name,
        "description": "random tanh network for benchmarks/side_by_side.py",
        "signals": signals,
        "inputs": [{"signal": f"x{i}", "lag": 0} for i in range(n_in)],
        "outputs": [f"y{j}" for j in range(n_out)],
        "layers": [{"activation": "linear" if (li == len(layers) - 1 or linear_hidden) else "tanh",
                    "weights": w.tolist(), "bias": b.tolist()} for li, (w, b) in enumerate(layers)],
        "clamp_outputs": True,
    }


# --- CMSIS-NN s16 --------------------------------------------------------------------------

def quantize_multiplier(m: float) -> tuple[int, int]:
    """TFLite QuantizeMultiplier: m = q * 2^(shift - 31), q in [2^30, 2^31)."""
    if m == 0:
        return 0, 0
    frac, shift = math.frexp(m)
    q = int(round(frac * (1 << 31)))
    if q == 1 << 31:
        q //= 2
        shift += 1
    return q, shift


def cmsis_c(layers, r: float, with_act: bool) -> tuple[str, dict]:
    """The glue C for CMSIS-NN s16 and the scales it uses."""
    n = len(layers)
    s_in = 2.0 ** -IN_FRAC
    out = ["#include <stdint.h>", '#include "arm_nnfunctions.h"', ""]
    width = max(max(w.shape[0] for w, _ in layers), layers[0][0].shape[1])
    scales = []
    calls = []
    for li, (w, b) in enumerate(layers):
        last = li == n - 1
        s_w = float(np.max(np.abs(w))) / 127.0
        s_out = r / 32768.0 if last else 2.0 ** -12
        wq = np.clip(np.round(w / s_w), -127, 127).astype(int)
        bq = np.round(b / (s_in * s_w)).astype(np.int64)
        mult, shift = quantize_multiplier(s_in * s_w / s_out)
        rows, cols = w.shape
        out.append(f"static const int8_t w{li}[{rows * cols}] = {{{', '.join(map(str, wq.ravel()))}}};")
        out.append(f"static const int64_t b{li}[{rows}] = {{{', '.join(f'{v}LL' for v in bq)}}};")
        out.append(f"static const cmsis_nn_dims in_dims{li} = {{1, 1, 1, {cols}}};")
        out.append(f"static const cmsis_nn_dims w_dims{li} = {{{cols}, 1, 1, {rows}}};")
        out.append(f"static const cmsis_nn_dims b_dims{li} = {{1, 1, 1, {rows}}};")
        out.append(f"static const cmsis_nn_dims out_dims{li} = {{1, 1, 1, {rows}}};")
        out.append(f"static const cmsis_nn_fc_params fc{li} = {{0, 0, 0, {{-32768, 32767}}}};")
        out.append(f"static const cmsis_nn_per_tensor_quant_params qp{li} = {{{mult}, {shift}}};")
        src = "in" if li == 0 else f"buf[{(li - 1) % 2}]"
        dst = "out" if last else f"buf[{li % 2}]"
        calls.append(f"    (void)arm_fully_connected_s16(&ctx, &fc{li}, &qp{li}, &in_dims{li}, {src}, &w_dims{li}, "
                     f"w{li}, &b_dims{li}, b{li}, &out_dims{li}, {dst});")
        if not last and with_act:
            calls.append(f"    (void)arm_nn_activation_s16({dst}, {dst}, {rows}, 0, ARM_TANH);")
        scales.append({"s_w": s_w, "s_out": s_out, "multiplier": mult, "shift": shift})
        s_in = 2.0 ** -15  # tanh's output
    out += ["", f"static int16_t buf[2][{width}];", "",
            "void cmsis_net_eval(const int16_t *in, int16_t *out);",
            "void cmsis_net_eval(const int16_t *in, int16_t *out)", "{",
            "    const cmsis_nn_context ctx = {0, 0};", *calls, "}", ""]
    return "\n".join(out), {"layers": scales, "out_lsb": r / 32768.0}


class Profiler:
    """Counts executed unicorn blocks and taken exits on an M4Machine; turns them into
    instructions/cycles per function symbol (cycles: annfw.codegen.targets.cycles, the model
    ``annfw bench`` uses)."""

    def __init__(self, m: icount.M4Machine, elf: Path):
        import unicorn as uc_mod

        self.m = m
        self.bc = BlockCycles(elf, qemu_m4._tool("objdump"))
        funcs = sorted((v & ~1, s, name) for name, (v, s, info) in m.image.symbols.items()
                       if (info & 0xF) == 2 and s)
        self.f_lo = [f[0] for f in funcs]
        self.funcs = funcs
        self.blocks: Counter = Counter()
        self.taken: Counter = Counter()
        self.prev = None
        self.mac = mac_ranges(elf)   # annfw's MAC loops (annfw_mac_begin_*..annfw_mac_end_*), [] for others
        m.uc.hook_add(uc_mod.UC_HOOK_BLOCK, self._on_block)

    def _on_block(self, uc, address, size, _user):
        if self.prev is not None and address != self.prev[0] + self.prev[1]:
            self.taken[self.prev] += 1
        self.prev = (address, size)
        if address != icount.RETURN_ADDR:
            self.blocks[(address, size)] += 1

    def start(self):
        self.prev = None

    def stop(self):
        if self.prev is not None and self.prev[0] != icount.RETURN_ADDR:
            self.taken[self.prev] += 1  # the final return
        self.prev = None

    def func_of(self, addr: int) -> str:
        i = bisect.bisect_right(self.f_lo, addr) - 1
        if i >= 0 and addr < self.funcs[i][0] + self.funcs[i][1]:
            return self.funcs[i][2]
        return "?"

    def _block(self, key):
        n, cyc = self.bc.block(key)
        return n, cyc, self.func_of(key[0])

    def summary(self, calls: int) -> dict:
        per_fn: dict[str, list[float]] = {}
        tot_i = tot_c = mac_i = mac_c = 0
        for key, k in self.blocks.items():
            n, cyc, fn = self._block(key)
            cyc_all = cyc * k + P_REFILL * self.taken.get(key, 0)
            e = per_fn.setdefault(fn, [0, 0])
            e[0] += n * k
            e[1] += cyc_all
            tot_i += n * k
            tot_c += cyc_all
            if any(lo <= key[0] < hi for lo, hi in self.mac):
                mac_i += n * k
                mac_c += cyc_all
        return {"instructions": tot_i / calls, "cycles": tot_c / calls,
                "mac_loop": ({"instructions": mac_i / calls, "cycles": mac_c / calls} if self.mac else None),
                "functions": {f: {"instructions": round(v[0] / calls, 1), "cycles": round(v[1] / calls, 1)}
                              for f, v in sorted(per_fn.items(), key=lambda kv: -kv[1][0])}}


# --- builds and runs -----------------------------------------------------------------------

def stub(decl: str, use: str) -> str:
    return f"""#include <stdint.h>
{decl}
volatile int annfw_bench_sink;
int main(void);
int main(void)
{{
{use}
    return 0;
}}
"""


def build_annfw(tmp: Path, name: str, layers, r: float, linear_hidden: bool):
    from annfw.codegen.cli_codegen import generate_model
    from annfw.codegen.verify import read_manifest

    mp = tmp / f"{name}.json"
    mp.write_text(json.dumps(annfw_doc(name, layers, r, linear_hidden)))
    gen = tmp / f"gen_{name}"
    generate_model(str(mp), str(gen))
    n_in, n_out = layers[0][0].shape[1], layers[-1][0].shape[0]
    main = tmp / f"{name}_main.c"
    main.write_text(stub(f'#include "{name}.h"\nint16_t annfw_in[{n_in}];\nint16_t annfw_out[{n_out}];',
                         f"    {name}_eval(annfw_in, annfw_out);\n    annfw_bench_sink = annfw_out[0];"))
    manifest = read_manifest(gen)
    elf = qemu_m4.build_elf([main, *manifest.sources()], [gen], tmp / f"b_{name}", FLOAT_ABI, OPT, name=name,
                            keep=[f"{name}_eval", "annfw_in", "annfw_out"])
    header = (gen / f"{name}.h").read_text()
    fracs = [int(re.search(rf"#define {name.upper()}_Y{j}_FRAC (-?\d+)", header).group(1)) for j in range(n_out)]
    return elf, fracs


def build_emlearn(tmp: Path, name: str, layers, linear_hidden: bool):
    eml_net = ensure_emlearn()
    import emlearn

    acts = ["identity" if (li == len(layers) - 1 or linear_hidden) else "tanh" for li in range(len(layers))]
    code = eml_net.c_generate_net_loadable(acts, [w.T.copy() for w, _ in layers], [b.copy() for _, b in layers],
                                           "emlnet")
    src = tmp / f"{name}.c"
    src.write_text(code)
    n_in, n_out = layers[0][0].shape[1], layers[-1][0].shape[0]
    main = tmp / f"{name}_main.c"
    main.write_text(stub("int32_t emlnet_regress(const float *f, int32_t n, float *out, int32_t m);\n"
                         f"float annfw_in[{n_in}];\nfloat annfw_out[{n_out}];",
                         f"    annfw_bench_sink = (int)emlnet_regress(annfw_in, {n_in}, annfw_out, {n_out});"))
    d = Path(emlearn.__file__).parent
    return qemu_m4.build_elf([main], [d], tmp / f"b_{name}", FLOAT_ABI, OPT, name=name, relaxed_sources=[src],
                             keep=["emlnet_regress", "annfw_in", "annfw_out"], extra_cflags=[f"-I{d}"])


def build_cmsis(tmp: Path, name: str, layers, r: float, cmsis: Path, with_act: bool):
    code, info = cmsis_c(layers, r, with_act)
    src = tmp / f"{name}.c"
    src.write_text(code)
    n_in, n_out = layers[0][0].shape[1], layers[-1][0].shape[0]
    main = tmp / f"{name}_main.c"
    main.write_text(stub("void cmsis_net_eval(const int16_t *in, int16_t *out);\n"
                         f"int16_t annfw_in[{n_in}];\nint16_t annfw_out[{n_out}];",
                         "    cmsis_net_eval(annfw_in, annfw_out);\n    annfw_bench_sink = annfw_out[0];"))
    inc = cmsis / "Include"
    elf = qemu_m4.build_elf([main], [inc], tmp / f"b_{name}", FLOAT_ABI, OPT, name=name,
                            relaxed_sources=[src, *[cmsis / s for s in CMSIS_SOURCES]],
                            keep=["cmsis_net_eval", "annfw_in", "annfw_out"], extra_cflags=[f"-I{inc}"])
    return elf, info


def run_int16(elf: Path, fn: str, q_in: np.ndarray, n_out: int, profile: bool):
    m = icount.M4Machine(elf)
    prof = Profiler(m, elf) if profile else None
    a_in, a_out = m.symbol("annfw_in"), m.symbol("annfw_out")
    counts, outs = [], []
    for row in q_in:
        m.write(a_in, struct.pack(f"<{len(row)}h", *[int(v) for v in row]))
        if prof:
            prof.start()
        _, n = m.call(fn, a_in, a_out)
        if prof:
            prof.stop()
        counts.append(n)
        outs.append(struct.unpack(f"<{n_out}h", m.read(a_out, 2 * n_out)))
    return np.array(counts), np.array(outs, dtype=float), (prof.summary(len(q_in)) if prof else None)


def run_float(elf: Path, x: np.ndarray, n_out: int, profile: bool):
    m = icount.M4Machine(elf)
    prof = Profiler(m, elf) if profile else None
    a_in, a_out = m.symbol("annfw_in"), m.symbol("annfw_out")
    counts, outs = [], []
    for row in x:
        m.write(a_in, struct.pack(f"<{len(row)}f", *row))
        if prof:
            prof.start()
        _, n = m.call("emlnet_regress", a_in, len(row), a_out, n_out)
        if prof:
            prof.stop()
        counts.append(n)
        outs.append(struct.unpack(f"<{n_out}f", m.read(a_out, 4 * n_out)))
    return np.array(counts), np.array(outs, dtype=float), (prof.summary(len(x)) if prof else None)


def measure(arch: list[int], seed: int, n: int, cmsis: Path | None, tmp: Path, base_flash: int) -> dict:
    layers, r = random_network(arch, seed)
    tag = "n" + "_".join(map(str, arch))
    n_in, n_out = arch[0], arch[-1]
    rng = np.random.default_rng(seed + 1)
    x_real = rng.uniform(-1, 1, (n, n_in))
    for k in range(min(8, n)):
        x_real[k] = [(-1) ** ((k >> (i % 3)) & 1) for i in range(n_in)]
    if n > 8:
        x_real[8] = 0.0
    q_in = np.clip(np.round(x_real * 2 ** IN_FRAC), -(2 ** IN_FRAC), 2 ** IN_FRAC).astype(np.int64)
    x = q_in * 2.0 ** -IN_FRAC
    y64 = forward64(layers, x)
    span = 2 * r
    res = {}

    def record(tool, elf, counts, out, prof, lin_counts):
        err = float(np.max(np.abs(out - y64)))
        mean = float(np.mean(counts))
        res[tool] = {
            "instructions_mean": mean, "instructions_max": int(np.max(counts)),
            "instructions_per_mac": mean / macs(arch),
            "cycles_model": prof["cycles"], "cycles_per_mac": prof["cycles"] / macs(arch),
            "mac_part_instructions": float(np.mean(lin_counts)),
            "activation_instructions": mean - float(np.mean(lin_counts)),
            "flash_bytes": qemu_m4.elf_sizes(elf)["flash"] - base_flash,
            "max_abs_error": err, "max_error_share_of_span": err / span,
            "mac_loop": prof["mac_loop"],   # annfw: inside its MAC loops, exact (bench's split)
            "functions": prof["functions"],
        }

    elf, fracs = build_annfw(tmp, f"a_{tag}", layers, r, False)
    lin_r = linear_bound(layers)
    elf_l, _ = build_annfw(tmp, f"al_{tag}", layers, lin_r, True)
    c, o, p = run_int16(elf, f"a_{tag}_eval", q_in, n_out, True)
    cl, _, _ = run_int16(elf_l, f"al_{tag}_eval", q_in, n_out, False)
    record("annfw", elf, c, o * np.array([2.0 ** -f for f in fracs]), p, cl)

    elf = build_emlearn(tmp, f"e_{tag}", layers, False)
    elf_l = build_emlearn(tmp, f"el_{tag}", layers, True)
    c, o, p = run_float(elf, x, n_out, True)
    cl, _, _ = run_float(elf_l, x, n_out, False)
    record("emlearn float", elf, c, o, p, cl)

    if cmsis is not None:
        elf, info = build_cmsis(tmp, f"c_{tag}", layers, r, cmsis, True)
        elf_l, _ = build_cmsis(tmp, f"cl_{tag}", layers, r, cmsis, False)
        c, o, p = run_int16(elf, "cmsis_net_eval", q_in, n_out, True)
        cl, _, _ = run_int16(elf_l, "cmsis_net_eval", q_in, n_out, False)
        record("CMSIS-NN s16", elf, c, o * info["out_lsb"], p, cl)
    return {"arch": "-".join(map(str, arch)), "macs": macs(arch), "output_span": span, "results": res}


def git_head(d: Path) -> str | None:
    for args in (["git", "-C", str(d), "rev-parse", "HEAD"],):
        r = subprocess.run(args, capture_output=True, text=True)
        if r.returncode == 0:
            return r.stdout.strip()
    f = d / "COMMIT"
    return f.read_text().strip() if f.is_file() else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--arch", action="append", help="e.g. 16-32-32-4 (repeatable; default the three of the issue)")
    ap.add_argument("--n", type=int, default=500, help="inferences per network and tool (default 500)")
    ap.add_argument("--seed", type=int, default=610, help="seed of the networks and inputs (default 610)")
    ap.add_argument("--cmsis-nn", type=Path, help="a checkout of github.com/ARM-software/CMSIS-NN (its root)")
    ap.add_argument("--json", action="store_true", help="print a JSON summary as the last line")
    args = ap.parse_args(argv)
    for a in args.arch or []:
        if not re.fullmatch(r"[1-9]\d*(-[1-9]\d*){2,}", a):
            print(f"--arch {a!r}: expected widths joined by '-' (inputs, at least one tanh hidden layer, outputs), each >= 1, e.g. 16-32-32-4",
                  file=sys.stderr)
            return 2
    if args.n < 1:
        print(f"--n {args.n}: expected at least 1 inference", file=sys.stderr)
        return 2
    if not qemu_m4.toolchain_available():
        print("needs arm-none-eabi-gcc", file=sys.stderr)
        return 3
    cmsis = args.cmsis_nn.resolve() if args.cmsis_nn else None
    if cmsis is not None and not (cmsis / "Include" / "arm_nnfunctions.h").is_file():
        print(f"--cmsis-nn {cmsis}: no Include/arm_nnfunctions.h", file=sys.stderr)
        return 2
    archs = [[int(v) for v in a.split("-")] for a in (args.arch or DEFAULT_ARCHS)]
    annfw_rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                               capture_output=True, text=True).stdout.strip()
    cmsis_rev = git_head(cmsis) if cmsis else None
    nets = []
    with tempfile.TemporaryDirectory(prefix="annfw-sbs-") as tmp:
        tmp = Path(tmp)
        base_src = tmp / "base.c"
        base_src.write_text(stub("", "    annfw_bench_sink = 1;"))
        base_flash = qemu_m4.elf_sizes(qemu_m4.build_elf([base_src], [], tmp / "b_base", FLOAT_ABI, OPT,
                                                         name="base"))["flash"]
        for arch in archs:
            nets.append(measure(arch, args.seed, args.n, cmsis, tmp, base_flash))
            print(f"[side_by_side] {nets[-1]['arch']} done", file=sys.stderr, flush=True)

    print(f"Cortex-M4, arm-none-eabi-gcc {OPT} -mfloat-abi={FLOAT_ABI}, one harness (unicorn), seed {args.seed}, "
          f"{args.n} inferences; annfw at {annfw_rev}"
          + (f", CMSIS-NN at {cmsis_rev}" if cmsis else ", no --cmsis-nn"))
    hdr = (f"{'network':<11} {'tool':<14} {'instr':>8} {'max':>7} {'/MAC':>6} {'MAC part':>9} {'act':>7} "
           f"{'cycles*':>8} {'cyc/MAC':>7} {'flash B':>8} {'max|err|':>9} {'of span':>8}")
    print(hdr)
    for net in nets:
        for tool, v in net["results"].items():
            print(f"{net['arch']:<11} {tool:<14} {v['instructions_mean']:>8.1f} {v['instructions_max']:>7} "
                  f"{v['instructions_per_mac']:>6.2f} {v['mac_part_instructions']:>9.1f} "
                  f"{v['activation_instructions']:>7.1f} {v['cycles_model']:>8.0f} {v['cycles_per_mac']:>7.2f} "
                  f"{v['flash_bytes']:>8} {v['max_abs_error']:>9.2e} {v['max_error_share_of_span']:>8.1e}")
    print("instr = instructions per inference (mean), counted; MAC part = the build without hidden activations, "
          "act = the difference;\n*cycles from the per-instruction model of annfw.codegen.targets.cycles (zero-wait "
          "memory), not measured; flash = ELF with the network minus ELF without it")
    for net in nets:
        ml = net["results"]["annfw"].get("mac_loop")
        if ml:
            print(f"annfw {net['arch']}: MAC loops (exact, annfw_mac_begin_*..annfw_mac_end_*) {ml['instructions']:.0f} "
                  f"instructions ({ml['instructions'] / net['macs']:.3f}/MAC), {ml['cycles']:.0f} cycles; the rest "
                  f"{net['results']['annfw']['instructions_mean'] - ml['instructions']:.0f} instructions")
    if args.json:
        print(json.dumps({"target": "qemu-m4", "seed": args.seed, "n": args.n, "annfw": annfw_rev,
                          "cmsis_nn": cmsis_rev, "networks": nets}, sort_keys=True))
    return 0


if __name__ == "__main__":
    sys.exit(main())
