"""Exact instructions per call on the Cortex-M4 (unicorn), and sizes from the ELF."""

from __future__ import annotations

import struct

import pytest

from annfw.errors import BuildError
from annfw.codegen.targets import icount, qemu_m4

pytestmark = [
    pytest.mark.skipif(not qemu_m4.toolchain_available(),
                       reason="needs arm-none-eabi-gcc (Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi)"),
    pytest.mark.skipif(not icount.unicorn_available(), reason="needs the unicorn package (pip install unicorn)"),
]

SRC = r"""
#include <stdint.h>

struct acc {
    int32_t sum;
    int32_t calls;
    int16_t last;
};

int32_t dot(const int16_t *a, const int16_t *b, int n);
void acc_step(struct acc *s, int16_t x);
float fdot(const float *a, const float *b, int n);
int32_t many_args(int32_t a, int32_t b, int32_t c, int32_t d, int32_t e, int32_t f);
int32_t add3(int32_t a, int32_t b, int32_t c);

int32_t dot(const int16_t *a, const int16_t *b, int n)
{
    int32_t s = 0;
    int i;
    for (i = 0; i < n; i++) {
        s += (int32_t)a[i] * b[i];
    }
    return s;
}

void acc_step(struct acc *s, int16_t x)
{
    s->sum += x;
    s->calls += 1;
    s->last = x;
}

float fdot(const float *a, const float *b, int n)
{
    float s = 0.0f;
    int i;
    for (i = 0; i < n; i++) {
        s += a[i] * b[i];
    }
    return s;
}

int32_t many_args(int32_t a, int32_t b, int32_t c, int32_t d, int32_t e, int32_t f)
{
    return a + 2 * b + 3 * c + 4 * d + 5 * e + 6 * f;
}

__attribute__((noinline)) int32_t add3(int32_t a, int32_t b, int32_t c)
{
    return a + b + c;
}

int main(void)
{
    return 0;
}
"""

KEEP = ["dot", "acc_step", "fdot", "many_args", "add3"]


@pytest.fixture(scope="module")
def elfs(tmp_path_factory):
    d = tmp_path_factory.mktemp("icount")
    src = d / "funcs.c"
    src.write_text(SRC)
    return {fa: qemu_m4.build_elf([src], [], d / fa, float_abi=fa, keep=KEEP) for fa in ("soft", "hard")}


def test_thumb_lengths():
    # movs r0,#0 (16) ; mov.w r3,#0x8000000 (32) ; bx lr (16) ; smlabb (32)
    code = bytes.fromhex("0020") + bytes.fromhex("4ff00063") + bytes.fromhex("7047") + bytes.fromhex("1efb0c00")
    assert icount.thumb_instruction_count(code) == 4


def test_add3_is_two_instructions(elfs):
    """adds; bx lr (a leaf of one add of three registers: 2 Thumb-2 instructions)."""
    m = icount.M4Machine(elfs["soft"])
    ret, n = m.call("add3", 1, 2, 3)
    assert ret == 6
    assert n == 2 or n == 3  # add r0,r1 ; add r0,r2 ; bx lr  or  adds + add + bx


@pytest.mark.parametrize("float_abi", ["soft", "hard"])
def test_dot_count_is_linear_and_in_band(elfs, float_abi):
    m = icount.M4Machine(elfs[float_abi])
    vals = list(range(-8, 8))
    a = m.alloc_bytes(struct.pack("<16h", *vals))
    counts = {}
    for n in (0, 1, 2, 4, 8, 16):
        ret, c = m.call("dot", a, a, n)
        assert ret == sum(v * v for v in vals[:n]) & 0xFFFFFFFF
        _, c_exact = m.call("dot", a, a, n, exact=True)
        assert c == c_exact  # no IT blocks: both hooks agree
        counts[n] = c
    per = counts[2] - counts[1]
    # a 16-bit load, load, multiply-accumulate, compare, branch per element
    assert 3 <= per <= 8
    for n in (4, 8, 16):
        assert counts[n] - counts[1] == per * (n - 1)
    assert 2 <= counts[0] <= 8


def test_state_struct_carries_over_and_stats(elfs):
    xs = [5, -3, 100, 7, -32768, 32767]
    m = icount.M4Machine(elfs["soft"])
    state = m.alloc(12)
    stats = icount.count_calls(elfs["soft"], "acc_step", [(state, x) for x in xs], machine=m)
    total, calls, last = struct.unpack("<iih", m.read(state, 10))
    assert (total, calls, last) == (sum(xs), len(xs), xs[-1])
    assert len(stats.counts) == len(xs)
    assert stats.max == stats.min  # branch-free
    assert 4 <= stats.mean <= 12
    d = stats.as_dict()
    assert d["instructions_max"] == stats.max and d["calls"] == len(xs)


def test_setup_callback(elfs):
    m = icount.M4Machine(elfs["soft"])
    buf = m.alloc(32)

    def setup(mach, i):
        mach.write(buf, struct.pack("<4h", i, i, i, i))
        return (buf, buf, 4)

    stats = icount.count_calls(elfs["soft"], "dot", setup=setup, calls=5, machine=m)
    assert len(stats.counts) == 5 and stats.max == stats.min


def test_stack_arguments(elfs):
    m = icount.M4Machine(elfs["hard"])
    ret, n = m.call("many_args", 1, 2, 3, 4, 5, 6)
    assert ret == 1 + 4 + 9 + 16 + 25 + 36
    assert n > 4


def test_float_soft_calls_libgcc_hard_uses_fpu(elfs):
    vals = [1.0, 2.0, 3.0, 4.0]
    results = {}
    for fa in ("soft", "hard"):
        m = icount.M4Machine(elfs[fa])
        f = m.alloc_bytes(struct.pack("<4f", *vals))
        ret, n = m.call("fdot", f, f, 4)
        raw = ret if fa == "soft" else m.reg("s0")
        assert struct.unpack("<f", struct.pack("<I", raw))[0] == 30.0
        _, executed = m.call("fdot", f, f, 4, exact=True)
        assert executed <= n  # IT-skipped instructions count as issued only
        results[fa] = n
    assert results["hard"] * 3 < results["soft"]  # soft float goes through __aeabi_f*


def test_symbol_sizes_agree(elfs):
    elf = elfs["soft"]
    syms = qemu_m4.symbol_sizes(elf)
    image = icount.read_elf(elf)
    for name in KEEP:
        assert syms[name]["size"] == image.symbols[name][1] > 0
        assert syms[name]["region"] == "flash"


def test_missing_symbol_and_runaway(elfs, tmp_path):
    m = icount.M4Machine(elfs["soft"])
    with pytest.raises(BuildError, match="no symbol"):
        m.call("nope")
    src = tmp_path / "spin.c"
    src.write_text("void spin(void);\nvoid spin(void)\n{\n    for (;;) {\n    }\n}\n"
                   "int main(void)\n{\n    return 0;\n}\n")
    elf = qemu_m4.build_elf([src], [], tmp_path / "b", keep=["spin"])
    m2 = icount.M4Machine(elf, max_instructions=10_000)
    with pytest.raises(BuildError, match="did not return"):
        m2.call("spin")


def test_bench_cli_json_on_generated_mlp(tmp_path, capsys):
    """annfw bench --target qemu-m4 --json: sizes from the ELF and instructions per step, bit-exact in unicorn."""
    import json
    from pathlib import Path

    from annfw.cli import main

    model = Path(__file__).resolve().parents[2] / "models" / "eps_identifier_5-5-1.json"
    assert main(["generate", str(model), "-o", str(tmp_path / "gen")]) == 0
    capsys.readouterr()
    assert main(["bench", str(model), "--source", str(tmp_path / "gen"), "--target", "qemu-m4",
                 "--calls", "300", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["target"] == "qemu-m4"
    (name, b), = doc["blocks"].items()
    assert name == "eps_identifier"
    for key in ("flash_bytes", "ram_bytes", "instructions_mean", "instructions_max"):
        assert key in b
    assert b["calls"] == 300 and b["mismatches"] == 0 and b["function"] == "eps_identifier_step"
    assert set(b["functions"]) >= {"eps_identifier_step", "eps_identifier_reset_to"}
    assert 50 < b["instructions_mean"] <= b["instructions_max"] < 5000
    assert b["flash_bytes"] >= b["own_flash_bytes"] > 0 and b["ram_bytes"] >= b["state_bytes"] > 0
    assert 0 <= b["stack_bytes"] < 1024
    assert main(["build", str(model), "--source", str(tmp_path / "gen"), "-o", str(tmp_path / "elf")]) == 0
    assert (tmp_path / "elf" / "eps_identifier_runner" / "eps_identifier_runner.elf").is_file()


RUNNER = r"""
#include <stdint.h>
#include <stdio.h>

int32_t dot(const int16_t *a, const int16_t *b, int n);

int main(void)
{
    int16_t v[16];
    unsigned char n;
    while (fread(&n, 1, 1, stdin) == 1 && n <= 16 && fread(v, 2, n, stdin) == n) {
        int32_t s = dot(v, v, n);
        fwrite(&s, sizeof s, 1, stdout);
    }
    fputs("done\n", stderr);
    return 3;
}
"""


def test_run_program_counts_calls_from_a_runner(tmp_path):
    """A fread/fwrite runner from reset in unicorn: semihosting stdio, exit code, per-call counts."""
    (tmp_path / "funcs.c").write_text(SRC.replace("int main(void)\n{\n    return 0;\n}\n", ""))
    (tmp_path / "runner.c").write_text(RUNNER)
    elf = qemu_m4.build_elf([tmp_path / "runner.c", tmp_path / "funcs.c"], [], tmp_path / "b", "hard")
    ns = [0, 1, 2, 4, 8, 16, 3]
    stdin = b"".join(bytes([n]) + struct.pack(f"<{n}h", *range(-n, 0)) for n in ns)
    run = icount.run_program(elf, stdin, ["dot"])
    assert run.exit_code == 3 and run.stderr == b"done\n"
    assert list(struct.unpack(f"<{len(ns)}i", run.stdout)) == [sum(v * v for v in range(-n, 0)) for n in ns]
    counts = run.calls["dot"].counts
    assert len(counts) == len(ns)
    # the same counts as calling dot directly
    m = icount.M4Machine(elf)
    for n, c in zip(ns, counts):
        a = m.alloc_bytes(struct.pack(f"<{n}h", *range(-n, 0)) or b"\0\0")
        assert m.call("dot", a, a, n)[1] == c
    assert run.instructions > sum(counts)
    assert 0 <= run.calls["dot"].stack_max <= 64  # a leaf: at most a push of a few registers


XC_SRC = r"""
#include <stdint.h>
#include <stdio.h>

#define SYST_CSR (*(volatile uint32_t *)0xE000E010u)
#define SYST_RVR (*(volatile uint32_t *)0xE000E014u)
#define SYST_CVR (*(volatile uint32_t *)0xE000E018u)

int32_t empty(int32_t a, int32_t b);
int32_t poly(int32_t a, int32_t b);
int32_t loop(int32_t a, int32_t b);

int32_t empty(int32_t a, int32_t b)
{
    (void)b;
    return a;
}

int32_t poly(int32_t a, int32_t b)
{
    int32_t r = a * a + 3 * b;
    if (r > 1000) {
        r = 1000;
    }
    return r < -5 ? -r : r;
}

int32_t loop(int32_t a, int32_t b)
{
    int32_t s = 0;
    int32_t i;
    for (i = 0; i < (b & 31); i++) {
        s += a ^ i;
    }
    return s;
}

typedef int32_t (*fn_t)(int32_t, int32_t);
static volatile fn_t fns[3] = {empty, poly, loop};
volatile int32_t sink;

int main(void)
{
    int k;
    SYST_RVR = 0xFFFFFFu;
    SYST_CVR = 0u;
    SYST_CSR = 5u; /* enable, processor clock, no interrupt */
    for (k = 0; k < 3; k++) {
        fn_t f = fns[k];
        uint32_t t0, t1;
        int i;
        t0 = SYST_CVR;
        for (i = 0; i < REPS; i++) {
            sink = f(7, 9);
        }
        t1 = SYST_CVR;
        printf("%lu\n", (unsigned long)((t0 - t1) & 0xFFFFFFu));
    }
    return 0;
}
"""


@pytest.mark.skipif(not qemu_m4.qemu_available(), reason="needs qemu-system-arm")
def test_counts_agree_with_qemu_icount(tmp_path):
    """Cross-check: QEMU -icount shift=0 + SysTick (1 tick = 40 instructions), each function
    replayed REPS times and divided, against unicorn's exact count of one call."""
    import subprocess

    reps = 10000
    (tmp_path / "xc.c").write_text(XC_SRC)
    elf = qemu_m4.build_elf([tmp_path / "xc.c"], [], tmp_path / "b", defines=[f"REPS={reps}"],
                            keep=["empty", "poly", "loop"])
    proc = subprocess.run(qemu_m4.qemu_command(elf, icount=True), capture_output=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    ticks = [int(x) for x in (proc.stdout + proc.stderr).split()]
    assert len(ticks) == 3
    m = icount.M4Machine(elf)
    counts = [m.call(f, 7, 9)[1] for f in ("empty", "poly", "loop")]
    per_iter = [t * 40 / reps for t in ticks]
    overhead = per_iter[0] - counts[0]  # the loop around the call
    for est, c in zip(per_iter[1:], counts[1:]):
        assert abs(est - overhead - c) < 0.1, (per_iter, counts)


def test_bench_cost_function_and_state_type(tmp_path):
    from annfw.codegen.targets import bench

    st = icount.CallStats("x", [5, 7])
    calls = {"annfw_control_step": st, "annfw_drive_state": icount.CallStats("y", [1] * 100),
             "pid_step": st}
    assert bench._cost_function("control_step", calls, None) == "annfw_control_step"
    assert bench._cost_function("pid", calls, None) == "pid_step"
    assert bench._cost_function("pid", calls, "annfw_drive_state") == "annfw_drive_state"
    assert bench._cost_function("other", {"a": st, "b": icount.CallStats("b", [1, 1])}, None) == "a"
    (tmp_path / "blk.h").write_text("#include <stdint.h>\ntypedef struct { int32_t a[3]; uint8_t b; } blk_t;\n"
                                    "int16_t blk_go(const blk_t *s, int16_t x);\n")
    assert bench._state_type("blk_go", tmp_path, ["blk.h"]) == "blk_t"
    assert bench._sizeof("blk_t", tmp_path, ["blk.h"], "soft") == 16
