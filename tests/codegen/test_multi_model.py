"""Several models in one firmware: ``annfw generate A B ... [--board BOARD] -o DIR`` writes one directory
with one manifest and each shared file once; the models (and the board's firmware) link into one
program, on the host and on the Cortex-M4; ``annfw verify A B ... [--board BOARD]`` checks every block."""

from __future__ import annotations

import json
import shutil
import subprocess

import numpy as np
import pytest

from annfw.codegen import build
from annfw.codegen.cli_codegen import generate_model, generate_set
from tests.codegen.test_mlp2 import CASES, v2_doc
from tests.conftest import ROOT, SHIPPED_IDENTIFIER, annfw, write_json

BOARD = ROOT / "models" / "eps_rack.toml"
CONTROLLER = ROOT / "models" / "eps_controller_6-10-1_refmodel.json"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]


def _models(tmp_path, which=(1, 5)):
    return [write_json(tmp_path / f"n{i}.json", v2_doc(np.random.default_rng(300 + i), name=f"n{i}", **CASES[i]))
            for i in which]


def test_two_models_one_directory_one_link(tmp_path):
    a, b = _models(tmp_path)
    res = annfw("generate", a, b, SHIPPED_IDENTIFIER, "-o", tmp_path / "src")
    assert res.returncode == 0, res.stderr
    man = json.loads((tmp_path / "src" / "annfw-manifest.json").read_text())
    paths = [f["path"] for f in man["files"]]
    assert len(paths) == len(set(paths))
    assert {"annfw_fixed.h", "annfw_act.h", "annfw_tanh.c", "annfw_kernels_m4.S", "n1.c", "n5.c",
            "eps_identifier.c"} <= set(paths)
    assert [b["name"] for b in man["blocks"]] == ["n1", "n5", "eps_identifier"]
    assert set(man["inputs"]) == {"model:n1", "model:n5", "model:eps_identifier"}
    assert all(b["error_bound_lsb"] for b in man["blocks"])
    # the /1 model's C is the one it has alone (byte for byte)
    generate_model(SHIPPED_IDENTIFIER, tmp_path / "alone")
    for f in ("eps_identifier.c", "eps_identifier.h", "annfw_tanh.c", "annfw_fixed.h"):
        assert (tmp_path / "alone" / f).read_text() == (tmp_path / "src" / f).read_text()
    # one program with all three: no symbol twice
    main = tmp_path / "main.c"
    main.write_text(r"""
#include <stdio.h>
#include "n1.h"
#include "n5.h"
#include "eps_identifier.h"
int main(void) {
    const int16_t x1[N1_N_IN] = {100, -200};
    int16_t y1[N1_N_OUT], y5[N5_N_OUT];
    int16_t x5[N5_N_IN] = {1, 2, 3};
    n5_state_t s5; eps_identifier_state_t si;
    n1_eval(x1, y1);
    n5_init(&s5); n5_step(&s5, x5, y5);
    eps_identifier_init(&si);
    printf("%d %d %d\n", y1[0], y5[0], eps_identifier_step(&si, 512));
    return 0;
}
""")
    srcs = [tmp_path / "src" / f["path"] for f in man["files"] if f["role"] == "source" and f["path"].endswith(".c")]
    exe = build.compile_exe([main, *srcs], [tmp_path / "src"], tmp_path / "prog", werror=True)
    subprocess.run([str(exe)], check=True, capture_output=True)
    res = annfw("verify", a, b, SHIPPED_IDENTIFIER, "--source", tmp_path / "src", "--vectors", "3000", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert set(doc["blocks"]) == {"n1", "n5", "eps_identifier"} and doc["mismatches"] == 0
    assert "was generated from" not in res.stderr      # each model's hash is the manifest's


def test_two_models_and_the_board_firmware(tmp_path):
    a, b = _models(tmp_path)
    res = annfw("generate", a, b, CONTROLLER, "--board", BOARD, "-o", tmp_path / "src")
    assert res.returncode == 0, res.stderr
    man = json.loads((tmp_path / "src" / "annfw-manifest.json").read_text())
    names = [b["name"] for b in man["blocks"]]
    assert {"encoder", "six_step", "hall", "pid", "eps_controller_refmodel", "control_step", "commutation_step",
            "n1", "n5"} == set(names)
    assert man["inputs"]["model"]["path"] == CONTROLLER.name and "model:n1" in man["inputs"]
    # the controller's and the board's C are those of `generate CONTROLLER --board BOARD` alone
    assert annfw("generate", CONTROLLER, "--board", BOARD, "-o", tmp_path / "alone").returncode == 0
    for f in (tmp_path / "alone").iterdir():   # not the build files and the example, which list every block
        if f.is_file() and f.name not in ("annfw-manifest.json", "CMakeLists.txt", "annfw.mk"):
            assert f.read_text() == (tmp_path / "src" / f.name).read_text(), f.name
    res = annfw("verify", a, b, CONTROLLER, "--board", BOARD, "--source", tmp_path / "src", "--vectors", "2000", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert {"n1", "n5", "eps_controller_refmodel", "control_step"} <= set(doc["blocks"]) and doc["mismatches"] == 0


def test_the_models_and_the_board_in_one_m4_elf(tmp_path):
    """The control step's runner links every source of the directory (the board's blocks, both models, one
    tanh table, one kernel) into one ELF for the M4; every block bit-exact under QEMU."""
    from annfw.codegen.targets.qemu_m4 import missing_tools
    if missing_tools():
        pytest.skip(f"missing {missing_tools()} (scripts/bootstrap.sh installs them)")
    a, b = _models(tmp_path)
    assert annfw("generate", a, b, "--board", BOARD, "-o", tmp_path / "src").returncode == 0
    res = annfw("verify", a, b, "--board", BOARD, "--source", tmp_path / "src", "--vectors", "400",
                "--target", "qemu-m4", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert doc["target"].startswith("qemu-m4") and doc["mismatches"] == 0 and {"n1", "n5"} <= set(doc["blocks"])


def test_errors_name_the_file_and_field(tmp_path):
    a, = _models(tmp_path, (1,))
    d = json.loads(a.read_text())
    twin = write_json(tmp_path / "twin.json", d)
    res = annfw("generate", a, twin, "-o", tmp_path / "o1")
    assert res.returncode == 2 and "twin.json: name" in res.stderr and not (tmp_path / "o1").exists()
    d["name"] = "pid"   # a board block's name
    clash = write_json(tmp_path / "pid.json", d)
    res = annfw("generate", clash, "--board", BOARD, "-o", tmp_path / "o2")
    assert res.returncode == 2 and "pid.json: name" in res.stderr
    res = annfw("generate", CONTROLLER, ROOT / "models" / "eps_controller_6-10-1.json", "--board", BOARD,
                "-o", tmp_path / "o3")
    assert res.returncode == 2 and "at most one annfw-mlp/1 model" in res.stderr


@pytest.mark.parametrize("cc", ["gcc", "clang"])
def test_strict_warning_free_together(tmp_path, cc):
    if not shutil.which(cc):
        pytest.skip(f"{cc} not installed")
    ms = _models(tmp_path, (0, 2, 3, 7))
    generate_set([str(m) for m in ms], str(tmp_path / "src"), str(BOARD))
    for c in sorted((tmp_path / "src").glob("*.c")):
        subprocess.run([cc, *STRICT, "-O2", "-c", str(c), "-o", str(tmp_path / "x.o"), f"-I{tmp_path / 'src'}"],
                       check=True)


def test_a_v2_model_is_not_a_board_controller(tmp_path):
    from annfw.errors import InputError
    from annfw.models.board import attach_model, load_board
    from annfw.models.model_file import load_model
    a, = _models(tmp_path, (2,))
    with pytest.raises(InputError) as ei:
        attach_model(load_board(BOARD), load_model(a))
    assert ei.value.field == "format" and "beside the firmware" in str(ei.value)
