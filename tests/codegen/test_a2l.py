"""annfw generate --board writes NAME.a2l and the XCP identification ROM (annfw.codegen.a2l): the A2L
parses with pya2ldb (IF_DATA too, through its own A2ML), every address is the C offsetof on the host
and on Cortex-M (compile-time checks in annfw_xcp_rom.c), the ROM holds the EPK and the A2L text."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from annfw.codegen import a2l
from annfw.codegen.cli_codegen import generate_board

ROOT = Path(__file__).resolve().parents[2]
BOARD = ROOT / "models/eps_rack.toml"
ANN = ROOT / "models/eps_controller_6-10-1.json"
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-c"]
COMPILERS = {"host": ["gcc"], "cortex-m4": ["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb"],
             "cortex-m0": ["arm-none-eabi-gcc", "-mcpu=cortex-m0", "-mthumb"]}

PARSE = r"""
import json, sys, logging
import pya2l
from pya2l import model
s = pya2l.import_a2l(sys.argv[1], in_memory=True, progress_bar=False, loglevel="ERROR", encoding="ascii")
meas = {m.name: {"ext": m.ecu_address_extension.extension if m.ecu_address_extension else None,
                 "addr": m.ecu_address.address, "type": m.datatype, "cm": m.conversion,
                 "unit": m.phys_unit.unit if m.phys_unit else None} for m in s.query(model.Measurement).all()}
cms = {c.name: {"type": c.conversionType, "coeffs": [c.coeffs.a, c.coeffs.b, c.coeffs.c, c.coeffs.d, c.coeffs.e,
                c.coeffs.f] if c.coeffs else None} for c in s.query(model.CompuMethod).all()}
mp = s.query(model.ModPar).first()
ifdata = s.parse_ifdata(s.query(model.IfData).all())
print(json.dumps({"meas": meas, "cms": cms, "epk": mp.epk.identifier, "ifdata": ifdata}, default=str))
"""


@pytest.fixture(scope="module")
def pid_out(tmp_path_factory) -> Path:
    return generate_board(str(BOARD), str(tmp_path_factory.mktemp("pid") / "out")).parent


@pytest.fixture(scope="module")
def ann_out(tmp_path_factory) -> Path:
    return generate_board(str(BOARD), str(tmp_path_factory.mktemp("ann") / "out"), model_path=str(ANN)).parent


@pytest.fixture(scope="module")
def parsed(pid_out) -> dict:
    res = subprocess.run([sys.executable, "-c", PARSE, str(pid_out / "eps_rack.a2l")], capture_output=True,
                         text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def _rom(out: Path) -> bytes:
    text = (out / "annfw_xcp_rom.c").read_text()
    body = text[text.index("annfw_xcp_rom[ANNFW_XCP_ROM_SIZE] = {"):]
    return bytes(int(x, 16) for x in re.findall(r"0x([0-9A-F]{2}),", body))


def test_manifest_lists_the_a2l_and_the_rom(pid_out):
    man = json.loads((pid_out / "annfw-manifest.json").read_text())
    roles = {f["path"]: f["role"] for f in man["files"]}
    assert roles["eps_rack.a2l"] == "a2l" and roles["annfw_xcp_rom.c"] == "source"
    assert roles["annfw_xcp_rom.h"] == "header"


def test_a2l_parses_with_pya2ldb_and_names_every_signal(parsed, pid_out):
    meas = parsed["meas"]
    need = {"rack_angle": "deg", "reference_angle": "deg", "command_v": "V", "phase_current_a": "A",
            "speed_rpm": "rpm", "drive_state": None, "control_step_count": None, "cal_applied_step": None,
            "pid_integrator": "V"}
    for name, unit in need.items():
        assert name in meas, name
        assert meas[name]["ext"] == a2l.EXT_DRIVE
        if unit:
            assert meas[name]["unit"] == unit, name
    # the conversions are the Q formats of the rendered headers
    hdr = (pid_out / "annfw_drive.h").read_text()
    fa = int(re.search(r"#define ANNFW_ANGLE_FRAC (\d+)", hdr).group(1))
    cm = parsed["cms"][meas["rack_angle"]["cm"]]
    assert cm["type"] == "RAT_FUNC" and cm["coeffs"][1] == 2.0**fa
    assert parsed["cms"][meas["drive_state"]["cm"]]["type"] == "TAB_VERB"
    # EPK in MOD_PAR = the ROM's
    assert parsed["epk"] == _rom(pid_out)[:a2l.ROM_EPK_LEN].decode()


def test_if_data_parses_for_four_transports(parsed):
    (xcp,) = [d["XCP"] for d in parsed["ifdata"] if "XCP" in d]
    flat = json.dumps(xcp)
    for tag in ("XCP_ON_TCP_IP", "XCP_ON_UDP_IP", "XCP_ON_SxI", "XCP_ON_CAN", "PROTOCOL_LAYER", "DAQ"):
        assert tag in flat, tag
    can = next(x["XCP_ON_CAN"] for x in xcp if isinstance(x, dict) and "XCP_ON_CAN" in x)
    ids = can[0][1]
    assert ids["CAN_ID_MASTER"] == a2l.CAN_ID_CMD | 0x80000000 and ids["CAN_ID_SLAVE"] == a2l.CAN_ID_RES | 0x80000000
    daq = next(x["DAQ"] for x in xcp if isinstance(x, dict) and "DAQ" in x)
    events = daq[-1]["EVENT"]
    assert events[0][1:] == ["control", 0, "DAQ", a2l.MAX_DAQ, 25, 5, 0]    # 2.5 ms = 25 x 100 us
    assert events[1][2] == 1 and daq[-1]["TIMESTAMP_SUPPORTED"] == [1, "SIZE_DWORD", "UNIT_1US"]


def test_rom_holds_epk_name_and_the_a2l_text(pid_out):
    rom = _rom(pid_out)
    text = (pid_out / "eps_rack.a2l").read_bytes()
    assert rom[a2l.ROM_A2L_OFF:] == text
    assert rom[a2l.ROM_NAME_OFF:a2l.ROM_NAME_OFF + 8] == b"eps_rack"
    assert rom[a2l.ROM_A2LNAME_OFF:].split(b"\0")[0] == b"eps_rack.a2l"
    hdr = (pid_out / "annfw_xcp_rom.h").read_text()
    assert f"#define ANNFW_XCP_ROM_A2L_LEN {len(text)}u" in hdr
    assert f"#define ANNFW_XCP_ROM_SIZE {len(rom)}u" in hdr


@pytest.mark.parametrize("core", sorted(COMPILERS))
def test_addresses_are_checked_at_compile_time_on_every_abi(pid_out, ann_out, core, tmp_path):
    cc = COMPILERS[core]
    for out in (pid_out, ann_out):
        res = subprocess.run(cc + STRICT + ["-I", str(out), str(out / "annfw_xcp_rom.c"), "-o", str(tmp_path / "r.o")],
                             capture_output=True, text=True)
        assert res.returncode == 0, res.stderr[-2000:]
    # one address one byte off in the checks does not build
    src = (pid_out / "annfw_xcp_rom.c").read_text()
    m = re.search(r"offsetof\(annfw_drive_t, reference\) == (\d+)u", src)
    bad = src.replace(m.group(0), f"offsetof(annfw_drive_t, reference) == {int(m.group(1)) + 1}u")
    (tmp_path / "annfw_xcp_rom.c").write_text(bad)
    res = subprocess.run(cc + STRICT + ["-I", str(pid_out), str(tmp_path / "annfw_xcp_rom.c"), "-o",
                                        str(tmp_path / "r.o")], capture_output=True, text=True)
    assert res.returncode != 0 and "annfw_a2l_reference_angle" in res.stderr


def test_ann_board_measures_the_delay_lines_and_the_fallback_pid(ann_out):
    text = (ann_out / "eps_rack.a2l").read_text()
    names = re.findall(r"/begin MEASUREMENT (\w+)", text)
    assert {"ann_r_1", "ann_y_1", "ann_u_1", "pid_integrator"} <= set(names)
    assert "not calibratable" in text


def test_same_input_same_bytes_and_the_epk_names_board_model_version(pid_out, tmp_path):
    again = generate_board(str(BOARD), str(tmp_path / "again")).parent
    for n in ("eps_rack.a2l", "annfw_xcp_rom.c", "annfw_xcp_rom.h"):
        assert (again / n).read_bytes() == (pid_out / n).read_bytes(), n
    e = a2l.epk("a" * 64, None, "1.0")
    assert len(e) == a2l.ROM_EPK_LEN and e != a2l.epk("b" * 64, None, "1.0")
    assert e != a2l.epk("a" * 64, "c" * 64, "1.0") and e != a2l.epk("a" * 64, None, "1.1")


def test_optional_commands_are_the_ones_the_slave_answers():
    from annfw.firmware_templates import TEMPLATE_DIR

    src = (TEMPLATE_DIR / "xcp" / "annfw_xcp.c").read_text()
    answered = set(re.findall(r"case ANNFW_XCP_CMD_(\w+):", src))
    assert answered - {"CONNECT", "DISCONNECT", "GET_STATUS", "SYNCH"} == set(a2l.OPTIONAL_CMDS)
