"""Five cores (docs/cortex-m.md): qemu-m0 (microbit), qemu-m3 (mps2-an385), qemu-m4 (mps2-an386),
qemu-m7 (mps2-an500), qemu-m33 (mps2-an505, Secure).

Per core: the shipped 5-5-1 identifier verified bit-exact under QEMU, its bench in unicorn
(bit-exact, instructions per call), the ACLE macros of the core's flags; the board verified on
the M0 (the tight one: 16 KiB of SRAM, raw semihosting stdio) and the M33 (its own memory map);
and one short PIL session of ``annfw hil --sim --target`` on every core (each UART is emulated).
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from annfw.codegen.targets import QEMU_TARGETS, TARGET_NAMES, get_target, qemu_m4
from annfw.codegen.targets.cores import CORES, core_of

pytestmark = pytest.mark.skipif(
    bool(qemu_m4.missing_tools()),
    reason=f"the Cortex-M targets need {', '.join(qemu_m4.missing_tools())} "
    "(Debian: gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)",
)

ROOT = Path(__file__).resolve().parents[2]
MODEL = ROOT / "models" / "eps_identifier_5-5-1.json"
BOARD = ROOT / "models" / "eps_rack.toml"
CORE_NAMES = ("qemu-m0", "qemu-m3", "qemu-m4", "qemu-m7", "qemu-m33")


@pytest.fixture(scope="module")
def identifier(tmp_path_factory):
    from annfw.cli import main

    out = tmp_path_factory.mktemp("id551")
    assert main(["generate", str(MODEL), "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def rack(tmp_path_factory):
    from annfw.cli import main

    out = tmp_path_factory.mktemp("rack")
    assert main(["generate", "--board", str(BOARD), "-o", str(out)]) == 0
    return out


def test_names_and_table():
    assert set(CORE_NAMES) == set(QEMU_TARGETS) == set(CORES)
    assert set(CORE_NAMES) <= set(TARGET_NAMES) and "qemu-m4-hard" in TARGET_NAMES
    assert core_of("qemu-m4-hard") is CORES["qemu-m4"]
    machines = {c.target: c.machine for c in CORES.values()}
    assert machines == {"qemu-m0": "microbit", "qemu-m3": "mps2-an385", "qemu-m4": "mps2-an386",
                        "qemu-m7": "mps2-an500", "qemu-m33": "mps2-an505"}
    assert get_target("qemu-m4").name == "qemu-m4" and get_target("qemu-m4-hard").name == "qemu-m4-hard"
    assert get_target("qemu-m33").core.cpu == "cortex-m33"
    # the M4 builds as before
    assert qemu_m4.compile_flags()[7:11] == ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft", "-O2"]


@pytest.mark.parametrize("name", CORE_NAMES)
def test_acle_macros_of_each_core(name):
    """-mcpu of each core gives the feature macros the kernels choose by: DSP on M4/M7/M33 only."""
    c = CORES[name]
    flags = [f for f in qemu_m4.compile_flags("soft", core=c) if f.startswith("-m")]
    out = subprocess.run([qemu_m4.CC, *flags, "-dM", "-E", "-"], input="", capture_output=True,
                         text=True, check=True).stdout
    macros = dict(line.split(" ", 2)[1:] for line in out.splitlines() if line.count(" ") >= 2)
    assert ("__ARM_FEATURE_DSP" in macros) == (name in ("qemu-m4", "qemu-m7", "qemu-m33"))
    assert macros["__ARM_ARCH"] == {"qemu-m0": "6", "qemu-m33": "8"}.get(name, "7")
    assert ("__ARM_FEATURE_SAT" in macros) == (name != "qemu-m0")
    assert "__ARM_FP" not in macros   # soft float everywhere by default


@pytest.mark.parametrize("name", CORE_NAMES)
def test_verify_identifier_on_each_core(name, identifier, capsys):
    from annfw.cli import main

    rc = main(["verify", str(MODEL), "--source", str(identifier), "--target", name,
               "--vectors", "2000", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and doc["mismatches"] == 0 and doc["target"] == name


@pytest.mark.parametrize("name", CORE_NAMES)
def test_bench_identifier_on_each_core(name, identifier, capsys):
    from annfw.cli import main

    rc = main(["bench", str(MODEL), "--source", str(identifier), "--target", name, "--calls", "300", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and doc["mismatches"] == 0 and doc["target"] == name
    b = doc["blocks"]["eps_identifier"]
    assert b["calls"] >= 300 and b["instructions_max"] >= b["instructions_mean"] > 50
    assert 0 < b["flash_bytes"] < 4096 and b["stack_bytes"] > 0
    if name == "qemu-m0":   # ARMv6-M: no SMULBB/SSAT/UDIV, several times the M4's count
        assert b["instructions_mean"] > 2 * 194


def test_m0_runner_fits_the_microbit(identifier, tmp_path):
    """The M0 runner links no newlib stdio (no _impure_ptr, no __sfp) and fits 16 KiB of SRAM."""
    from annfw.cli import main

    assert main(["build", str(MODEL), "--source", str(identifier), "--target", "qemu-m0",
                 "-o", str(tmp_path)]) == 0
    elf = next(tmp_path.glob("*/*.elf"))
    syms = qemu_m4.symbol_sizes(elf)
    assert "_impure_ptr" not in syms and "__sfp" not in syms and "fread" in syms
    sz = qemu_m4.elf_sizes(elf)
    assert sz["ram"] + 0x800 <= 16 * 1024 and sz["flash"] <= 256 * 1024
    assert (tmp_path / elf.parent.name / f"{elf.stem}.target").read_text().strip() == "qemu-m0"


def test_build_rejects_hard_float_on_m0(identifier, tmp_path):
    from annfw.cli import main

    assert main(["build", str(MODEL), "--source", str(identifier), "--target", "qemu-m0",
                 "--float-abi", "hard", "-o", str(tmp_path)]) == 2


@pytest.mark.parametrize("name", ("qemu-m0", "qemu-m33"))
def test_board_verify_on_core(name, rack, capsys):
    from annfw.cli import main

    rc = main(["verify", "--board", str(BOARD), "--source", str(rack), "--target", name,
               "--vectors", "150", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0 and doc["mismatches"] == 0
    assert {"control_step", "commutation_step", "pid"} <= set(doc["blocks"])


@pytest.mark.parametrize("name", ("qemu-m0", "qemu-m3", "qemu-m7", "qemu-m33"))
def test_hil_sim_pil_on_core(name, tmp_path, capsys):
    """annfw hil --sim --target CORE --mode pil: the drive on that core in QEMU, its UART on TCP,
    every output record bit-exact (qemu-m4: tests/hil/test_drive_pil_qemu.py)."""
    from annfw.cli import main

    scen = tmp_path / "ref.csv"
    scen.write_text("time_s,r_deg\n0,5\n0.05,5\n")
    rc = main(["hil", "--sim", "--target", name, "--board", str(BOARD), "--mode", "pil",
               "--scenario", f"csv:{scen}", "--settle", "0.025", "--json"])
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rc == 0, doc
    assert doc["target"] == name and doc["mismatches"] == 0 and doc["steps"] == 30
    # no fault is injected, but QEMU on a loaded machine can answer after the RTT-based per-try
    # timeout: the retry recovers it (a late reply is dropped by sequence number); a few are tolerated
    assert doc["timeouts"] <= 3, doc
