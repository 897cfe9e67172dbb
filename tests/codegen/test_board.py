"""The board file loader: the shipped rack, every error names file, field and expectation, the ANN path."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from annfw.errors import InputError
from annfw.models.board import attach_model, load_board
from annfw.models.model_file import load_model
from tests.conftest import ROOT, SHIPPED_IDENTIFIER, annfw

SHIPPED_BOARD = ROOT / "models" / "eps_rack.toml"


def controller_doc(rng=None, name="ann_ctrl", ts=0.0025, u=(-12.0, 12.0), ry=(-46.0, 46.0), units=("deg", "V"),
                   out="u", hidden=10) -> dict:
    """A 6-10-1 controller of random weights: inputs r lag 1,2; u lag 1,2; y lag 1,2; output u."""
    rng = rng or np.random.default_rng(0)
    inputs = [{"signal": s, "lag": l} for s in ("r", "u", "y") for l in (1, 2)]
    w1 = (rng.standard_normal((hidden, 6)) / np.sqrt(6)).round(6).tolist()
    w2 = (rng.standard_normal((1, hidden)) / np.sqrt(hidden)).round(6).tolist()
    sig = {"r": {"min": ry[0], "max": ry[1], "unit": units[0]}, "y": {"min": ry[0], "max": ry[1], "unit": units[0]},
           "u": {"min": u[0], "max": u[1], "unit": units[1]}}
    return {"format": "annfw-mlp/1", "name": name, "sample_time_s": ts, "signals": sig, "inputs": inputs,
            "output": out, "layers": [{"activation": "tanh", "weights": w1, "bias": rng.standard_normal(hidden).round(4).tolist()},
                                      {"activation": "linear", "weights": w2, "bias": [0.1]}]}


def board_text(calibration: bool = False, **replace: str) -> str:
    """The shipped board text with `key = value` lines replaced (key -> new line, or '' to delete); without
    its [calibration] table (the literal build) unless ``calibration``."""
    text = SHIPPED_BOARD.read_text()
    if not calibration:
        text = re.sub(r"^\[calibration\]\n(?:[^\n\[].*\n)*", "", text, flags=re.M)
    for key, line in replace.items():
        pat = re.compile(rf"^{re.escape(key)}\s*=.*$", re.M)
        assert pat.search(text), key
        text = pat.sub(line, text, count=1)
    return text


def write_board(tmp_path: Path, text: str, name="b.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def ann_board(tmp_path: Path, doc: dict | None = None, extra: str = "") -> Path:
    (tmp_path / "ctrl.json").write_text(json.dumps(doc or controller_doc()))
    text = board_text(kind='kind = "ann"\nmodel = "ctrl.json"', k1="", k2="", k3="", tau_d_s="", anti_windup="")
    return write_board(tmp_path, text + extra)


def test_shipped_board_has_the_papers_values():
    b = load_board(SHIPPED_BOARD)
    assert (b.pole_pairs, b.counts_per_rev, b.gear_ratio, b.supply_v, b.loop_hz) == (4, 4096, 26.0, 12.0, 400.0)
    assert (b.steer_min_deg, b.steer_max_deg) == (-46.0, 46.0)
    pid = b.controller.pid
    assert b.controller.kind == "pid" and (pid.k1, pid.k2, pid.k3) == (0.113, 2.016, 0.0000025)
    assert (b.controller.output_min, b.controller.output_max) == (-12.0, 12.0)
    assert b.warnings == [] and len(b.sha256) == 64
    assert b.watchdog_steps == 40 and b.counter_modulus == 65536


@pytest.mark.parametrize("key,line,field,words", [
    ("format", 'format = "annfw-board/2"', "format", "annfw-board/1"),
    ("pole_pairs", "pole_pairs = 0", "motor.pole_pairs", "[1, 64]"),
    ("counts_per_rev", "counts_per_rev = 3", "encoder.counts_per_rev", "[4, 65536]"),
    ("counts_per_rev", "counts_per_rev = 70000", "encoder.counts_per_rev", "[4, 65536]"),
    ("counter_modulus", "counter_modulus = 4095", "encoder.counter_modulus", "ARR"),
    ("direction", "direction = 0", "alignment.direction", "1 or -1"),
    ("offset_counts", "offset_counts = 4096", "alignment.offset_counts", "[0, 4095]"),
    ("gear_ratio", "gear_ratio = 0", "steering.gear_ratio", "(0"),
    ("gear_ratio", 'gear_ratio = "26"', "steering.gear_ratio", "number"),
    ("limit_min_deg", "limit_min_deg = 5.0", "steering", "limit_min_deg < 0"),
    ("homing", 'homing = "guess"', "steering.homing", "end_stop"),
    ("pwm_mode", 'pwm_mode = "svpwm"', "power.pwm_mode", "complementary"),
    ("dead_time_ticks", "dead_time_ticks = 1000", "power.dead_time_ticks", "[0, 600]"),
    ("high_side_polarity", 'high_side_polarity = "high"', "power.high_side_polarity", "active_low"),
    ("loop_hz", "loop_hz = 0.5", "timing.loop_hz", "[1"),
    ("commutation_hz", "commutation_hz = 1000.0", "timing.commutation_hz", "6 x loop_hz"),
    ("commutation", 'commutation = "hall"', "timing.commutation", "encoder_edge"),
    ("output_max", "output_max = 24.0", "controller.output_max", "[0, 12]"),
    ("kind", 'kind = "mpc"', "controller.kind", "'pid'"),
    ("k3", "k3 = -1.0", "controller.k3", "[0"),
    ("k1", "", "controller.k1", "missing"),
    ("pole_pairs", "pole_pairs = 4\npoles = 8", "motor.poles", "unknown field"),
])
def test_errors_name_file_field_and_expectation(tmp_path, key, line, field, words):
    p = write_board(tmp_path, board_text(**{key: line}))
    with pytest.raises(InputError) as ei:
        load_board(p)
    e = ei.value
    assert e.file == str(p) and e.field == field, str(e)
    assert words in e.expected, str(e)


def test_not_toml_and_missing_file(tmp_path):
    p = write_board(tmp_path, "format = \n")
    with pytest.raises(InputError, match="valid TOML"):
        load_board(p)
    with pytest.raises(InputError, match="cannot read board file"):
        load_board(tmp_path / "nope.toml")


def test_cli_exit_code_2_with_message(tmp_path):
    p = write_board(tmp_path, board_text(counts_per_rev="counts_per_rev = 2"))
    res = annfw("generate", "--board", p, "-o", tmp_path / "out")
    assert res.returncode == 2
    assert str(p) in res.stderr and "encoder.counts_per_rev" in res.stderr and "[4, 65536]" in res.stderr


@pytest.mark.parametrize("cpr", [4, 1000, 1200, 4095, 4096, 65536])
def test_any_counts_per_rev(tmp_path, cpr):
    text = board_text(counts_per_rev=f"counts_per_rev = {cpr}", index_window="",
                      counter_modulus=f"counter_modulus = {cpr if cpr != 4096 else 65536}")
    b = load_board(write_board(tmp_path, text))
    assert b.counts_per_rev == cpr and b.counter_modulus in (cpr, 65536)


def test_ann_controller_path(tmp_path):
    b = load_board(ann_board(tmp_path))
    c = b.controller
    assert c.kind == "ann" and c.model.name == "ann_ctrl" and c.pid is None
    assert Path(c.model_path) == tmp_path / "ctrl.json"       # relative to the board file
    assert (c.output_min, c.output_max) == (-12.0, 12.0) and b.warnings == []


def test_tighter_output_range_wins_with_a_warning(tmp_path):
    b = load_board(ann_board(tmp_path, controller_doc(u=(-10.0, 14.0))))
    assert (b.controller.output_min, b.controller.output_max) == (-10.0, 12.0)
    assert len(b.warnings) == 2
    assert any("tighter" in w and "-10" in w for w in b.warnings)
    assert any("wider" in w and "14" in w for w in b.warnings)
    res = annfw("generate", "--board", tmp_path / "b.toml", "-o", tmp_path / "o")
    assert res.returncode == 0, res.stderr
    assert "warning" in res.stderr and "tighter" in res.stderr


def test_sample_time_must_be_one_over_loop_rate(tmp_path):
    with pytest.raises(InputError) as ei:
        load_board(ann_board(tmp_path, controller_doc(ts=0.005)))
    assert ei.value.field == "sample_time_s" and "0.0025" in ei.value.expected
    assert ei.value.file == str(tmp_path / "ctrl.json")


def test_identifier_is_not_a_controller(tmp_path):
    b = load_board(SHIPPED_BOARD)
    with pytest.raises(InputError) as ei:
        attach_model(b, load_model(SHIPPED_IDENTIFIER))
    assert "identifier, not a controller" in str(ei.value) and ei.value.field == "output"
    res = annfw("generate", SHIPPED_IDENTIFIER, "--board", SHIPPED_BOARD, "-o", tmp_path / "o")
    assert res.returncode == 2 and "identifier, not a controller" in res.stderr


@pytest.mark.parametrize("change,field,words", [
    (dict(units=("rad", "V")), "signals.r.unit", "deg"),      # rad is an angle, but not the board's unit
    (dict(units=("deg", "A")), "signals.u.unit", "'V'"),
    (dict(ry=(-30.0, 30.0)), "signals.r", "cover"),
    (dict(out="y"), "output", "identifier"),
])
def test_roles_units_and_ranges_must_agree(tmp_path, change, field, words):
    with pytest.raises(InputError) as ei:
        load_board(ann_board(tmp_path, controller_doc(**change)))
    assert ei.value.field == field and words in str(ei.value), str(ei.value)


def test_model_roles_from_the_board(tmp_path):
    doc = controller_doc()
    # rename signals: reference "ref", measured "ang", command "v"
    txt = json.dumps(doc).replace('"r"', '"ref"').replace('"y"', '"ang"').replace('"u"', '"v"')
    (tmp_path / "ctrl.json").write_text(txt)
    base = board_text(kind='kind = "ann"\nmodel = "ctrl.json"', k1="", k2="", k3="", tau_d_s="", anti_windup="")
    with pytest.raises(InputError, match="expected a signal 'r'|has no role|command signal"):
        load_board(write_board(tmp_path, base))
    roles = base.replace('reference = "r"', 'reference = "ref"').replace('measured = "y"', 'measured = "ang"') \
                .replace('command = "u"', 'command = "v"')
    b = load_board(write_board(tmp_path, roles))
    assert b.controller.roles.command == "v"


def test_pid_fields_rejected_for_ann(tmp_path):
    (tmp_path / "ctrl.json").write_text(json.dumps(controller_doc()))
    text = board_text(kind='kind = "ann"\nmodel = "ctrl.json"')
    with pytest.raises(InputError) as ei:
        load_board(write_board(tmp_path, text))
    assert ei.value.field == "controller.k1" and "kind = 'ann'" in ei.value.expected


def test_documented_fields_match_the_loader():
    """Every field of docs/board-config.md's table is one the loader accepts, and the shipped file parses as TOML."""
    doc = (ROOT / "docs" / "board-config.md").read_text()
    shipped = tomllib.loads(SHIPPED_BOARD.read_text())
    for table in ("motor", "encoder", "alignment", "steering", "power", "timing", "safety", "controller"):
        assert f"`[{table}]`" in doc
        for k in shipped.get(table, {}):
            if k != "roles":
                assert f"`{k}`" in doc, (table, k)
