"""benchmarks/control_step_cases.py: the grouping of the control step's calls by case (no M4 run)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _module():
    spec = importlib.util.spec_from_file_location("control_step_cases", ROOT / "benchmarks" / "control_step_cases.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_cases_cover_every_call_in_order():
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import firmware_checks, plan_firmware

    m = _module()
    checks = firmware_checks(plan_firmware(load_board_and_model(str(ROOT / "models" / "eps_rack.toml"), warn=False)))
    check = next(c for c in checks if c.name == "control_step")
    sets = check.vectors(600, 5)               # one sequence: arming, the alignment, homing, RUN
    kl = m.classify(sets, check.fw.drive)
    assert len(kl) == 600
    counts = [(k * 7919) % 1000 for k in range(600)]   # stand-ins for the instruction counts
    cases = m.group(kl, counts)
    assert sum(c["calls"] for c in cases.values()) == 600
    assert max(c["max"] for c in cases.values()) == max(counts)
    assert min(c["min"] for c in cases.values()) == min(counts)
    labels = list(cases)
    for want in ("DISARMED -> ALIGN (arm)", "ALIGN -> HOMING", "HOMING -> RUN"):
        assert sum(lab.startswith(want) for lab in labels) == 1, labels
    assert labels.index("ALIGN") < labels.index("RUN")
    # the first index pulse of the sequence is the homing one, at most once
    assert sum(c["calls"] for lab, c in cases.items() if "homing index pulse" in lab) <= 1
    with pytest.raises(SystemExit):
        m.group(kl, counts[:-1])
