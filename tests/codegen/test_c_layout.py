"""annfw.codegen.c_layout: struct layouts of the rendered headers against the compilers' own offsetof,
for the host (LP64, gcc) and Cortex-M (ILP32, arm-none-eabi-gcc)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

from annfw.codegen import c_layout
from annfw.codegen.cli_codegen import load_board_and_model
from annfw.codegen.firmware import plan_firmware, render_firmware

ROOT = Path(__file__).resolve().parents[2]
COMPILERS = {"lp64": ["gcc"], "ilp32": ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb"]}


@pytest.fixture(scope="module")
def board_headers(tmp_path_factory) -> tuple[Path, list[str]]:
    d = tmp_path_factory.mktemp("hdr")
    board = load_board_and_model(str(ROOT / "models/eps_rack.toml"),
                                 str(ROOT / "models/eps_controller_6-10-1.json"), warn=False)
    files = render_firmware(plan_firmware(board))
    for name, (_, text) in files.items():
        (d / name).write_text(text)
    return d, [t for n, (_, t) in files.items() if n.endswith(".h")]


def _check_source(lays: dict[str, c_layout.Layout], headers: list[str], wrong: str | None = None) -> str:
    lines = ["#include <stddef.h>"] + [f'#include "{h}"' for h in headers]
    for tname, lay in lays.items():
        lines.append(f"typedef char size_{tname}[(sizeof({tname}) == {lay.size}u) ? 1 : -1];")
        for m in lay.members:
            off = m.offset + (1 if f"{tname}.{m.name}" == wrong else 0)
            lines.append(f"typedef char off_{tname}_{m.name}[(offsetof({tname}, {m.name}) == {off}u) ? 1 : -1];")
    return "\n".join(lines) + "\n"


@pytest.mark.parametrize("abi", c_layout.ABIS)
def test_every_member_of_every_struct_matches_the_compiler(board_headers, abi, tmp_path):
    cc = COMPILERS[abi]
    if shutil.which(cc[0]) is None:
        pytest.fail(f"{cc[0]} is not installed (scripts/bootstrap.sh installs it)")
    d, texts = board_headers
    lays = c_layout.layouts(texts, abi)
    assert {"annfw_drive_t", "pid_state_t", "encoder_state_t", "six_step_out_t", "annfw_out_t"} <= set(lays)
    headers = sorted(p.name for p in d.glob("*.h"))
    n_members = sum(len(lay.members) for lay in lays.values())
    assert n_members > 50
    src = tmp_path / "chk.c"
    src.write_text(_check_source(lays, headers))
    res = subprocess.run(cc + ["-std=c99", "-c", "-I", str(d), str(src), "-o", str(tmp_path / "chk.o")],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-2000:]
    # the check can fail: one member's offset one byte off does not build
    src.write_text(_check_source(lays, headers, wrong="annfw_drive_t.reference"))
    res = subprocess.run(cc + ["-std=c99", "-c", "-I", str(d), str(src), "-o", str(tmp_path / "chk.o")],
                         capture_output=True, text=True)
    assert res.returncode != 0 and "off_annfw_drive_t_reference" in res.stderr


def test_pointer_members_differ_between_abis_and_are_refused_as_addresses():
    text = "typedef struct { uint8_t a; const uint8_t *volatile p; int32_t b; int64_t c; } t_t;"
    for abi, off_b, off_c in (("ilp32", 8, 16), ("lp64", 16, 24)):
        lay = c_layout.layouts([text], abi)["t_t"]
        assert lay.member("b").offset == off_b and lay.member("c").offset == off_c
    assert c_layout.field_offset([text], "t_t", "a") == (0, "uint8_t")
    with pytest.raises(c_layout.LayoutError, match="differs between ABIs"):
        c_layout.field_offset([text], "t_t", "b")


def test_paths_through_nested_structs_and_arrays():
    text = ("typedef struct { uint16_t x; int32_t y[3]; } in_t;\n"
            "typedef struct { uint8_t k; in_t tab[2][2]; volatile uint8_t u, v; } out_t;")
    lays = c_layout.layouts([text], "ilp32")
    assert lays["in_t"].size == 16
    assert c_layout.resolve(lays, "out_t", "tab[1][0].y[2]") == (4 + 2 * 16 + 4 + 8, "int32_t")
    assert c_layout.resolve(lays, "out_t", "v") == (4 + 64 + 1, "uint8_t")
    for bad, msg in (("tab[2][0].x", "index out of"), ("tab[0]", "is an array"), ("nope", "no member"),
                     ("tab[0][0]", "not a scalar")):
        with pytest.raises(c_layout.LayoutError, match=msg):
            c_layout.resolve(lays, "out_t", bad)


def test_macro_array_sizes_and_unreadable_typedefs_fail_only_when_used():
    text = ("#define N_Q 16u\n#define ANNFW_W (4)\n"
            "typedef struct { uint8_t q[N_Q]; uint32_t w[ANNFW_W]; } m_t;\n"
            "typedef struct { uint8_t z[UNKNOWN_N]; } bad_t;\n"
            "typedef struct { bad_t b; } uses_bad_t;\n"
            "typedef struct { int16_t k; } ok_t;")
    lays = c_layout.layouts([text], "ilp32")
    assert lays["m_t"].size == 32 and lays["m_t"].member("w").offset == 16
    assert "bad_t" not in lays and "uses_bad_t" not in lays and lays["ok_t"].size == 2
    with pytest.raises(c_layout.LayoutError, match="UNKNOWN_N"):
        c_layout.field_offset([text], "uses_bad_t", "b")
