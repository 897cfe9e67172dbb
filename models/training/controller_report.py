"""Closed-loop figures of the controllers vs Table 4 and the PID, nominal and robust.

Every case twice: as ``annfw sim eps --float`` runs it (no current limit), and
behind the board's current-limit foldback (``CASE, 60 A current limit``:
:class:`.loop.CurrentLimited`, the firmware's law in float on the fast path).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Mapping

import numpy as np

from ..closed_loop import ROBUSTNESS_CASES
from .controller import SCENARIOS, evaluate, meets_table4
from .loop import CurrentLimit, PidController, board_current_limit, run_loop
from .progress import Progress
from .reports import plot_controller

TABLE4 = {"rise_time_s": 0.07, "settling_time_s": 0.18, "overshoot_pct": 6.3, "steady_state_error_pct": 1.5}
TABLE3 = {"rise_time_s": 0.155, "settling_time_s": 0.3085, "overshoot_pct": 3.45, "steady_state_error_pct": 1.65}
STEP_KEYS = tuple(TABLE4)


def step_average(fig: Mapping[str, Mapping[str, float]]) -> dict[str, float]:
    """Average of |figure| over the +10 and -10 deg steps (as Table 3/4 are compared)."""
    return {k: float(np.mean([abs(fig[s][k]) for s in ("step:+10", "step:-10")])) for k in STEP_KEYS}


def limited_case(case_name: str, limit: CurrentLimit) -> str:
    """The report's name of a robustness case run behind the current limit."""
    return f"{case_name}, {limit.name}"


def evaluate_all(controllers: Mapping[str, object], report_dir: Path, *, progress: bool = True,
                 cases=ROBUSTNESS_CASES, current_limit: CurrentLimit | None | str = "board") -> dict:
    """Run PID and each controller on every scenario and robustness case; write JSON, MD, PNG.

    ``current_limit``: also every case behind this foldback ("board": the board
    file's, :func:`.loop.board_current_limit`; None: not)."""
    if current_limit == "board":
        current_limit = board_current_limit()
    ctrls = {"PID": PidController(), **controllers}
    limits = (None,) if current_limit is None else (None, current_limit)
    out: dict = {}
    with Progress(len(ctrls) * len(cases) * len(limits), "closed-loop evaluation", enabled=progress) as p:
        for name, c in ctrls.items():
            out[name] = {}
            for lim in limits:
                for case in cases:
                    fig = evaluate(c, case, lim)
                    key = case.name if lim is None else limited_case(case.name, lim)
                    out[name][key] = {"scenarios": fig, "step_average": step_average(fig),
                                      "table4": meets_table4(fig)}
                    p.update()
    report_dir.mkdir(parents=True, exist_ok=True)
    (report_dir / "controller_figures.json").write_text(json.dumps(out, indent=2, default=_nan) + "\n")
    (report_dir / "controller_figures.md").write_text(markdown(out))
    recs = {name: {sc: run_loop(c, _ref(sc)) for sc in ("step:+10", "sine:1:10")}
            for name, c in ctrls.items()}
    if current_limit is not None:
        for name, c in ctrls.items():
            recs[name][f"step:+10, {current_limit.name}"] = run_loop(c, _ref("step:+10"), current_limit=current_limit)
    plot_controller(report_dir / "controller_response.png",
                    {n: {sc: {"t": r["t"], "r": r["r"], "y": r["y_meas"]} for sc, r in v.items()}
                     for n, v in recs.items()})
    print(markdown(out))
    return out


def _ref(sc: str) -> np.ndarray:
    from ..closed_loop import parse_scenario

    s = parse_scenario(sc)
    n = int(round(s.default_duration * 400))
    return s.reference(np.arange(n) / 400.0)


def _nan(x):
    return None if isinstance(x, float) and math.isnan(x) else x


def _f(x: float, nd: int = 3) -> str:
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{nd}f}"


def markdown(out: Mapping) -> str:
    lines = ["| controller | case | rise [s] | settling [s] | overshoot [%] | SSE [%] | "
             "RMS 0.25 Hz | RMS 0.5 Hz | RMS 1 Hz | lag 0.5 Hz [s] | Table 4 |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    lines.append("| paper PID (Table 3) | measured | 0.155 | 0.3085 | 3.45 | 1.65 | | | | 0.0425 | |")
    lines.append("| paper ANN (Table 4) | measured | 0.07 | 0.1795 | 6.275 | 0.835 | | | | | |")
    for name, cases in out.items():
        for case, v in cases.items():
            a = v["step_average"]
            sc = v["scenarios"]
            ok = all(v["table4"].values())
            lines.append(f"| {name} | {case} | {_f(a['rise_time_s'])} | {_f(a['settling_time_s'])} | "
                         f"{_f(a['overshoot_pct'], 2)} | {_f(a['steady_state_error_pct'], 2)} | "
                         f"{_f(sc['sine:0.25:10']['rms_error_deg'])} | {_f(sc['sine:0.5:10']['rms_error_deg'])} | "
                         f"{_f(sc['sine:1:10']['rms_error_deg'])} | {_f(sc['sine:0.5:10']['lag_s'], 4)} | "
                         f"{'yes' if ok else 'no'} |")
    return "\n".join(lines) + "\n"
