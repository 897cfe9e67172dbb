"""The shipped controller's free-run error against float64 over the board check's closed-loop vectors,
default formats against ``--max-error u=0.0024`` (1e-4 of the span), issue 13.

The board's control_step check (codegen/checks/control_step.py, drive_vectors) runs the drive's bit-exact
reference in closed loop with the rack model; here the ANN controller of that reference also evaluates the
float64 network on the same saturated inputs and delay-line contents (its own fed-back u(k-1), u(k-2): free
run), at every control step where the controller runs (the check's mask).  Prints per build the max and
the 99.9th percentile of |C - float64| in V, LSB and share of the span, and the proven bound.

    .venv/bin/python benchmarks/max_error_controller.py [--steps N] [--seed S] [--json]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

import annfw  # noqa: F401  (the folder mapping when run from a checkout)
from annfw.codegen import firmware
from annfw.codegen.bound import error_bounds
from annfw.codegen.checks.control_step import drive_vectors
from annfw.codegen.cli_codegen import load_board_and_model
from annfw.codegen.plan import plan_model
from annfw.codegen.reference.mlp import MlpReference
from annfw.models import SHIPPED_BOARD
from annfw.models.model_file import load_model

CTRL = "models/eps_controller_6-10-1_refmodel.json"


def measure(widen, steps: int, seed: int) -> dict:
    model = load_model(CTRL)
    plan = plan_model(model, widen)
    fw = firmware.plan_firmware(load_board_and_model(str(SHIPPED_BOARD), CTRL, warn=False))
    errs: list[np.ndarray] = []
    orig = firmware.drive_reference

    def patched(fw_):
        d, fast = orig(fw_)
        ref = MlpReference(plan)
        d.ctrl = ref
        inner = d._ctrl_step

        def ctrl_step(st, r, y, lo, hi, m):
            mask = np.asarray(m, dtype=bool)
            step = ref.step

            def step_f(state, ins, want_float=False, trace=None):
                yq, yf = step(state, ins, want_float=True)
                errs.append(np.abs(yq * plan.output.lsb - yf)[mask])
                return yq
            ref.step = step_f
            try:
                return inner(st, r, y, lo, hi, m)
            finally:
                ref.step = step
        d._ctrl_step = ctrl_step
        return d, fast

    firmware.drive_reference = patched
    try:
        drive_vectors(fw, steps, seed)
    finally:
        firmware.drive_reference = orig
    e = np.concatenate(errs)
    span = model.signals["u"].max - model.signals["u"].min
    b = error_bounds(plan)[0]
    return {"widened_layers": list(widen), "steps": int(e.size), "max_V": float(e.max()),
            "max_lsb": float(e.max() / plan.output.lsb), "max_share_of_span": float(e.max() / span),
            "p999_share_of_span": float(np.quantile(e, 0.999) / span),
            "bound_lsb": b, "bound_share_of_span": b * plan.output.lsb / span}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=40000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    res = {"default": measure((), a.steps, a.seed), "max_error_u_0.0024": measure((0,), a.steps, a.seed)}
    if a.json:
        print(json.dumps(res, indent=1))
        return
    for k, r in res.items():
        print(f"{k:<20} {r['steps']} controller steps: max |C - float64| {r['max_V']:.3g} V = {r['max_lsb']:.2f} LSB "
              f"= {r['max_share_of_span']:.2e} of the span (99.9 %: {r['p999_share_of_span']:.2e}); proven bound "
              f"{r['bound_lsb']:.2f} LSB = {r['bound_share_of_span']:.2e}")


if __name__ == "__main__":
    main()
