"""The generated directory drops into real projects (issue 13): CMakeLists.txt, annfw.mk, the
cmake/arm-none-eabi.cmake toolchain file and example/main.c (docs/integration.md).

For a model, a board, and a board with three annfw-mlp/2 models and an ANN controller: ``cmake -S DIR -B build && cmake --build build`` on the
host builds the library and the example, whose printed outputs equal the Python reference's; the
same with the toolchain file builds the library (with the M4 kernel) and links the example ELF; a
user Makefile that includes the fragment builds the example too.  Skipped without cmake / make /
arm-none-eabi-gcc.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from annfw.codegen.cli_codegen import generate_board, generate_model, generate_set, load_board_and_model
from annfw.codegen.firmware import DriveModel, angle_frac_of, plan_firmware
from annfw.codegen.integration import EXAMPLE_CONTROL_STEPS, EXAMPLE_STEPS, example_input
from annfw.codegen.plan import plan_model
from annfw.codegen.reference.mlp import MlpReference
from annfw.models.model_file import load_model
from tests.codegen.test_mlp2 import CASES, v2_doc
from tests.conftest import ROOT, write_json

IDENT = ROOT / "models" / "eps_identifier_5-5-1.json"
CTRL = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"
V2 = (0, 2, 5)   # annfw-mlp/2: static, NARX with a fed-back output, the M4 kernel
BOARD = ROOT / "models" / "eps_rack.toml"
STRICT = "-Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror"

needs_cmake = pytest.mark.skipif(shutil.which("cmake") is None, reason="cmake is not installed")
needs_arm = pytest.mark.skipif(shutil.which("arm-none-eabi-gcc") is None, reason="arm-none-eabi-gcc is not installed")
needs_make = pytest.mark.skipif(shutil.which("make") is None or shutil.which("cc") is None,
                                reason="make or cc is not installed")


def _run(cmd, cwd=None, env=None) -> str:
    p = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=120, env=env)
    assert p.returncode == 0, f"{' '.join(map(str, cmd))} failed ({p.returncode}):\n{p.stdout}\n{p.stderr}"
    return p.stdout


@pytest.fixture(scope="module")
def dirs(tmp_path_factory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("integration")
    with contextlib.redirect_stderr(io.StringIO()):
        generate_model(str(IDENT), str(base / "model"))
        generate_board(str(BOARD), str(base / "board"))
        v2 = [write_json(base / f"n{i}.json", v2_doc(np.random.default_rng(300 + i), name=f"n{i}", **CASES[i]))
              for i in V2]
        generate_set([*map(str, v2), str(CTRL)], str(base / "set"), str(BOARD))
    return {k: base / k for k in ("model", "board", "set")}


def _model_lines(path: Path) -> list[str]:
    plan = plan_model(load_model(str(path)))
    ref = MlpReference(plan)
    st = ref.init_state(1)
    sigs = plan.in_signals if plan.model.version >= 2 else plan.step_signals
    lines = []
    for k in range(EXAMPLE_STEPS):
        x = {s.name: np.array([example_input(k, i, s.lo, s.hi)], dtype=np.int64) for i, s in enumerate(sigs)}
        y = np.asarray(ref.step(st, x)).reshape(-1)
        lines.append(f"{plan.name} {k} " + " ".join(str(int(v)) for v in y))
    return lines


def _drive_lines(model: Path | None = None) -> list[str]:
    board = load_board_and_model(str(BOARD), str(model) if model else None, warn=False)
    fw = plan_firmware(board)
    m = DriveModel(fw)
    m.arm(True)
    m.set_reference(10 << angle_frac_of(board))
    ratio = max(1, round(board.commutation_hz / board.loop_hz))
    lines, out = [], None
    for k in range(EXAMPLE_CONTROL_STEPS):
        for _ in range(ratio):
            out = m.commutation_step(counter=0, faults=0)
        m.watchdog_feed()
        c = m.control_step(faults=0, counter=0, t_edge=0, t_now=0)
        lines.append(f"drive {k} {c['state']} {c['fault']} {out['cmp0']} {out['cmp1']} {out['cmp2']} {out['states']}")
    return lines


def _expected(kind: str, d: Path) -> list[str]:
    if kind == "model":
        return _model_lines(IDENT)
    if kind == "board":
        return _drive_lines()
    return [ln for i in V2 for ln in _model_lines(d.parent / f"n{i}.json")] + _drive_lines(CTRL)


def test_manifest_lists_the_integration_files_with_their_roles(dirs):
    for kind, d in dirs.items():
        roles = {f["path"]: f["role"] for f in json.loads((d / "annfw-manifest.json").read_text())["files"]}
        assert {n: roles.get(n) for n in ("CMakeLists.txt", "annfw.mk", "cmake/arm-none-eabi.cmake", "example/main.c")} \
            == {"CMakeLists.txt": "build", "annfw.mk": "build", "cmake/arm-none-eabi.cmake": "build",
                "example/main.c": "example"}, kind
    lib = {"model": "eps_identifier", "board": "eps_rack", "set": "eps_rack"}
    for kind, d in dirs.items():
        assert f"add_library({lib[kind]} STATIC" in (d / "CMakeLists.txt").read_text()


@needs_cmake
@pytest.mark.parametrize("kind", ["model", "board", "set"])
def test_cmake_host_builds_and_the_example_matches_the_reference(dirs, kind, tmp_path):
    d = dirs[kind]
    b = tmp_path / "build"
    _run(["cmake", "-S", d, "-B", b, f"-DCMAKE_C_FLAGS={STRICT}"])
    _run(["cmake", "--build", b, "-j2"])
    name = {"model": "eps_identifier", "board": "eps_rack", "set": "eps_rack"}[kind]
    assert (b / f"lib{name}.a").is_file()
    got = _run([b / f"{name}_example"]).splitlines()
    assert got == _expected(kind, d)


@needs_cmake
@needs_arm
@pytest.mark.parametrize("kind", ["model", "board"])
def test_cmake_arm_none_eabi_builds_the_library_with_the_kernel(dirs, kind, tmp_path):
    d = dirs[kind]
    b = tmp_path / "build-m4"
    # CFLAGS, not -DCMAKE_C_FLAGS: that would replace the toolchain file's -mcpu flags (CMAKE_C_FLAGS_INIT)
    _run(["cmake", "-S", d, "-B", b, f"-DCMAKE_TOOLCHAIN_FILE={d / 'cmake' / 'arm-none-eabi.cmake'}",
          "-DCMAKE_BUILD_TYPE=Release"], env={**os.environ, "CFLAGS": STRICT})
    _run(["cmake", "--build", b, "-j2"])
    name = {"model": "eps_identifier", "board": "eps_rack"}[kind]
    lib, elf = b / f"lib{name}.a", b / f"{name}_example"
    assert lib.is_file() and elf.is_file()
    assert elf.read_bytes()[:4] == b"\x7fELF" and elf.read_bytes()[18] == 40   # e_machine EM_ARM
    syms = _run(["arm-none-eabi-nm", lib])
    if kind == "model":   # the M4 kernel is assembled and the C calls it (ANNFW_DSP)
        assert " T annfw_m4_tanh_pairs3" in syms
        assert "annfw_m4_tanh_pairs3" in _run(["arm-none-eabi-nm", elf])


@needs_make
@pytest.mark.parametrize("kind", ["model", "board"])
def test_make_fragment_builds_the_example(dirs, kind, tmp_path):
    d = dirs[kind]
    name = {"model": "EPS_IDENTIFIER", "board": "EPS_RACK"}[kind]
    mk = tmp_path / "Makefile"
    mk.write_text(
        f"include {d}/annfw.mk\n"
        f"CFLAGS := $(ANNFW_{name}_CFLAGS) {STRICT} -O2 $(ANNFW_{name}_INC)\n"
        f"example: $(ANNFW_{name}_SRCS) $(ANNFW_{name}_EXAMPLE) $(ANNFW_{name}_HEADERS)\n"
        f"\t$(CC) $(CFLAGS) -o $@ $(ANNFW_{name}_SRCS) $(ANNFW_{name}_EXAMPLE)\n"
        f"arm.o: $(ANNFW_{name}_SRCS) $(ANNFW_{name}_ASM_SRCS)\n"
        f"\tarm-none-eabi-gcc $(CFLAGS) -mcpu=cortex-m4 -mthumb -r -nostdlib -o $@ $^\n")
    _run(["make", "-f", mk, "example"], cwd=tmp_path, env={**os.environ, "CC": "cc"})
    assert _run([tmp_path / "example"]).splitlines() == _expected(kind, d)
    if shutil.which("arm-none-eabi-gcc"):
        _run(["make", "-f", mk, "arm.o"], cwd=tmp_path)
