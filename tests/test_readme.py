"""The figures the README quotes come from the reports, and the reports from a fresh run."""

from __future__ import annotations

import json
import re

import pytest

from tests.conftest import ROOT

README = ROOT / "README.md"
FIGURES = ROOT / "docs" / "training" / "controller_figures.json"
BEGIN, END = "<!-- controller-figures:begin (tests/test_readme.py) -->", "<!-- controller-figures:end -->"


def controller_table(fig: dict) -> str:
    """The README's controller table, rendered from docs/training/controller_figures.json."""
    lines = ["| controller (nominal rack) | rise [s] | settling [s] | overshoot [%] | SSE [%] "
             "| RMS 0.25 / 0.5 / 1 Hz [deg] | Table 4 |",
             "|---|---|---|---|---|---|---|",
             "| paper: PID (Table 3) | 0.155 | 0.3085 | 3.45 | 1.65 | | |",
             "| paper: ANN (Table 4) | 0.07 | 0.1795 | 6.275 | 0.835 | | |"]
    for name, cases in fig.items():
        e = cases["nominal"]
        a, sc = e["step_average"], e["scenarios"]
        rms = " / ".join(f"{sc[f'sine:{f}:10']['rms_error_deg']:.2f}" for f in ("0.25", "0.5", "1"))
        ok = "meets" if all(e["table4"].values()) else "misses " + ", ".join(k for k, v in e["table4"].items() if not v)
        lines.append(f"| {name} | {a['rise_time_s']:.3f} | {a['settling_time_s']:.3f} | {a['overshoot_pct']:.2f} "
                     f"| {a['steady_state_error_pct']:.2f} | {rms} | {ok} |")
    return "\n".join(lines)


def test_readme_controller_table_is_the_report():
    text = README.read_text()
    block = text[text.index(BEGIN) + len(BEGIN):text.index(END)].strip()
    assert block == controller_table(json.loads(FIGURES.read_text()))


@pytest.mark.parametrize("scenario", ["step:+10", "step:-10"])
def test_report_pid_figures_equal_a_fresh_run(scenario):
    from annfw.models.closed_loop import run_scenario
    from annfw.models.training.loop import PidController, default_params

    _, fresh = run_scenario(scenario, PidController(), params=default_params())
    stated = json.loads(FIGURES.read_text())["PID"]["nominal"]["scenarios"][scenario]
    for k in ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_pct", "rms_error_deg"):
        assert fresh[k] == pytest.approx(stated[k], rel=1e-6, abs=1e-9), k


def test_readme_commands_are_the_scripts():
    first = [ln for ln in README.read_text().splitlines() if ln.startswith("bash ")][:2]
    assert [ln.split()[1] for ln in first] == ["scripts/demo.sh", "scripts/test.sh"]
    assert "scripts/test.sh" in (ROOT / ".ci" / "run").read_text()
    assert re.search(r"bootstrap\.sh", (ROOT / "scripts" / "demo.sh").read_text())
