"""The looped layer kernels (annfw_dot.h: annfw_dot_m4.S on DSP cores, annfw_dot.c elsewhere).

Three random tanh networks: the issue's 32-64-64-8 (int32 rows, then int64 rows, tanh in the
kernels, an int64 output through the z kernel); an odd 33-45-23-13 (odd inputs, rows % 4 != 0, a
layer of 22 int32 rows and one int64 row, a looped int32 output of 13 rows); and 16-64-6, whose
output has one int32 row and five int64 rows (a padded group of each, a tail of two z rows).  Each
is verified bit-exact on the host (annfw_dot.c), on qemu-m4 and qemu-m3 (annfw_dot_m4.S with and
without DSP) and on qemu-m0 (annfw_dot_v6m.S), few vectors under QEMU; a one-LSB change of the output or of one weight in
the looped stream is caught (on the M0, in its own stream); `annfw bench` on the M4, M0, M3 and
M33 reports the MAC-loop split and cycles, keeps the stack within 2 B x (the two widest adjacent
layers) + 128 B and the instructions per MAC within the issue's figures (M4 1.3, M0 5).
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from annfw.codegen.targets import qemu_m4

ROOT = Path(__file__).resolve().parents[2]


def random_model(arch: list[int], seed: int, name: str) -> dict:
    """benchmarks/wide_layers.py's networks: Glorot-uniform weights, hidden tanh, linear outputs."""
    rng = np.random.default_rng(seed)
    n_in, *widths = arch
    signals = {f"x{i}": {"min": -1.0, "max": 1.0} for i in range(n_in)}
    signals.update({f"y{j}": {"min": -8.0, "max": 8.0} for j in range(widths[-1])})
    layers, prev = [], n_in
    for li, w in enumerate(widths):
        lim = math.sqrt(6.0 / (prev + w))
        layers.append({"activation": "linear" if li == len(widths) - 1 else "tanh",
                       "weights": np.round(rng.uniform(-lim, lim, (w, prev)), 6).tolist(),
                       "bias": np.round(rng.uniform(-0.1, 0.1, w), 6).tolist()})
        prev = w
    return {"format": "annfw-mlp/2", "name": name, "signals": signals,
            "inputs": [{"signal": f"x{i}", "lag": 0} for i in range(n_in)],
            "outputs": [f"y{j}" for j in range(widths[-1])], "layers": layers, "clamp_outputs": True}


NETS = {"wide": [32, 64, 64, 8], "odd": [33, 45, 23, 13], "tail": [16, 64, 6]}


@pytest.fixture(scope="module")
def nets(tmp_path_factory):
    from annfw.cli import main

    out = {}
    for key, arch in NETS.items():
        d = tmp_path_factory.mktemp(key)
        mp = d / f"{key}.json"
        mp.write_text(json.dumps(random_model(arch, 13, f"{key}_net")))
        assert main(["generate", str(mp), "-o", str(d / "c")]) == 0
        out[key] = (mp, d / "c")
    return out


def _verify(mp, src, *extra) -> dict:
    from annfw.cli import main
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["verify", str(mp), "--source", str(src), "--json", *extra])
    doc = json.loads(buf.getvalue().strip().splitlines()[-1])
    return {"rc": rc, **doc}


def test_plans_exercise_every_kernel(nets):
    from annfw.codegen.emit_mlp import _fused_tanh, _group_counts, looped
    from annfw.codegen.plan import plan_model
    from annfw.models.model_file import load_model

    wide = plan_model(load_model(nets["wide"][0]))
    assert [looped(lp) for lp in wide.layers] == [True, True, True]
    assert [_group_counts(lp) for lp in wide.layers] == [(16, 0), (0, 32), (0, 4)]
    assert [_fused_tanh(lp) for lp in wide.layers] == [True, True, False]
    odd = plan_model(load_model(nets["odd"][0]))
    assert [looped(lp) for lp in odd.layers] == [True, True, True]
    assert [sum(n.acc64 for n in lp.neurons) for lp in odd.layers] == [0, 1, 0]
    assert [_group_counts(lp) for lp in odd.layers] == [(12, 0), (6, 1), (4, 0)]
    tail = plan_model(load_model(nets["tail"][0]))
    assert [_group_counts(lp) for lp in tail.layers] == [(16, 0), (1, 3)]
    src = (nets["odd"][1] / "odd_net.c").read_text()
    assert "annfw_dot32_tanh(" in src and "annfw_dot64_tanh(" in src and "annfw_dot32_z(" in src
    src = (nets["tail"][1] / "tail_net.c").read_text()
    assert "annfw_dot32_z(" in src and re.search(r"annfw_dot64_z\([^;]*, 1, \w+\);", src)


@pytest.mark.parametrize("key", list(NETS))
def test_host_bit_exact(nets, key):
    mp, src = nets[key]
    doc = _verify(mp, src, "--vectors", "3000")
    assert doc["rc"] == 0 and doc["mismatches"] == 0, doc


def _perturbed(src: Path, tmp: Path, edit) -> Path:
    dst = tmp / "perturbed"
    shutil.copytree(src, dst)
    c = next(dst.glob("*_net.c"))
    text = c.read_text()
    new = edit(text)
    assert new != text
    c.write_text(new)
    return dst


def _bump_weight(text: str, v6m: bool) -> str:
    """One LSB more on the first weight of the first looped layer: in the ARMv6-M stream (the table
    under #if ANNFW_DOT_V6M: a word per weight) or in the other (under #else: the lo half of the
    first packed word); the fifth word of the first group either way, after the four biases."""
    start = text.index("#if ANNFW_DOT_V6M") if v6m else text.index("#else")
    m = re.compile(r"(_w0\[\d+\] = \{\n    )(-?\d+), (-?\d+), (-?\d+), (-?\d+), (-?\d+)").search(text, start)
    return text[:m.start(6)] + str(int(m.group(6)) + 1) + text[m.end(6):]


def test_one_lsb_is_caught(nets, tmp_path):
    mp, src = nets["odd"]
    # one LSB of an output
    out1 = _perturbed(src, tmp_path / "a", lambda t: t.replace("out[0] = (int16_t)(", "out[0] = (int16_t)(1 + ", 1))
    doc = _verify(mp, out1, "--vectors", "500")
    assert doc["rc"] == 1 and doc["mismatches"] > 0
    # one LSB of one weight of the first looped layer, in the stream the host compiles
    out2 = _perturbed(src, tmp_path / "b", lambda t: _bump_weight(t, v6m=False))
    doc = _verify(mp, out2, "--vectors", "500")
    assert doc["rc"] == 1 and doc["mismatches"] > 0


needs_arm = pytest.mark.skipif(bool(qemu_m4.missing_tools()), reason="needs arm-none-eabi-gcc and qemu-system-arm")


@needs_arm
@pytest.mark.parametrize("core", ["qemu-m4", "qemu-m3", "qemu-m0"])
@pytest.mark.parametrize("key", list(NETS))
def test_qemu_bit_exact(nets, key, core):
    """annfw_dot_m4.S with DSP (M4), without (M3), annfw_dot_v6m.S on its own stream (M0)."""
    mp, src = nets[key]
    doc = _verify(mp, src, "--vectors", "300", "--target", core)
    assert doc["rc"] == 0 and doc["mismatches"] == 0, doc


@needs_arm
def test_one_lsb_of_the_v6m_stream_is_caught_on_m0(nets, tmp_path):
    """The M0 compiles the ARMv6-M stream: one LSB more on one of its weights is a mismatch there."""
    mp, src = nets["odd"]
    out = _perturbed(src, tmp_path, lambda t: _bump_weight(t, v6m=True))
    doc = _verify(mp, out, "--vectors", "300", "--target", "qemu-m0")
    assert doc["rc"] == 1 and doc["mismatches"] > 0


def _bench(mp, src, core: str) -> tuple[dict, dict]:
    from annfw.cli import main
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["bench", str(mp), "--source", str(src), "--target", core, "--calls", "10", "--json"]) == 0
    summary = json.loads(buf.getvalue().strip().splitlines()[-1])
    return summary, next(iter(summary["blocks"].values()))


# the figures: instructions per MAC of the whole step on the M4 (1.3) and the M0 (5); stack
# <= 2 B x (the two widest adjacent layers) + 128 B on every core
PER_MAC = {"qemu-m4": 1.3, "qemu-m0": 5.0, "qemu-m3": 4.0, "qemu-m33": 1.3}


@needs_arm
@pytest.mark.parametrize("core", list(PER_MAC))
def test_bench_split_and_stack(nets, core):
    mp, src = nets["wide"]
    summary, b = _bench(mp, src, core)
    assert b["mismatches"] == 0 and b["macs"] == 32 * 64 + 64 * 64 + 64 * 8 and b["hidden_activations"] == 128
    assert 0 < b["stack_bytes"] <= 2 * (64 + 64) + 128   # measured (the M0 read 0 B before)
    assert b["instructions_per_mac"] <= PER_MAC[core]
    assert 0 < b["mac_loop_instructions"] < b["instructions_mean"]
    assert b["mac_loop_instructions"] + b["other_instructions"] == pytest.approx(b["instructions_mean"], abs=0.2)
    assert b["mac_loop_cycles"] > b["mac_loop_instructions"] and b["cycles_mean"] > b["instructions_mean"]
    if core == "qemu-m4":
        from annfw.codegen.targets.bench import print_bench
        import io
        text = io.StringIO()
        print_bench(summary, text)
        assert "MAC loops" in text.getvalue() and "modelled cycles" in text.getvalue()


def _tanh_exhaustive(src: Path, tmp: Path, core: str, defines=()) -> tuple[int, int]:
    import struct

    runner = ROOT / "tests" / "codegen" / "c" / "dot_tanh_exhaustive.c"
    elf = qemu_m4.build_elf([runner, *(src / f for f in ("annfw_dot.c", "annfw_dot_m4.S", "annfw_dot_v6m.S",
                                                          "annfw_tanh.c"))],
                            [src], tmp / core, name="dot_tanh", core=core, defines=defines)
    return struct.unpack("<II", qemu_m4.run_elf(elf, b"", 120, core=core))


@needs_arm
@pytest.mark.parametrize("core", ["qemu-m4", "qemu-m3", "qemu-m0"])
def test_kernel_tanh_exhaustive(nets, tmp_path, core):
    """The tanh of annfw_dot32_tanh (SMLAWB on the M4; MUL + ADD asr on the M3; MULS + ASRS with
    no USAT on the M0) equals annfw_tanh_q16_q15 for every z in [-(2^19 + 256), 2^19 + 256]
    (every count of the table and past its saturation) and far values up to 2^29."""
    bad, n = _tanh_exhaustive(nets["wide"][1], tmp_path, core)
    assert n == 4099 * 256 + 15 and bad == 0   # 4099 calls of 256 consecutive z, then the far ones


@needs_arm
def test_kernel_tanh_check_catches_one_lsb(nets, tmp_path):
    bad, _ = _tanh_exhaustive(nets["wide"][1], tmp_path, "qemu-m0", defines=["ANNFW_TEST_FLIP=-300000"])
    assert bad == 1
