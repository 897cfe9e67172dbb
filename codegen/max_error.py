"""``annfw generate --max-error OUTPUT=VALUE``: widen formats only where the proven bound needs it.

The default plan (no budget) is today's.  With a budget per output (physical units), the plan is
widened one layer at a time, where the proven bound (codegen/bound.py) exceeds the budget: the
candidate layer (a hidden tanh or sigmoid layer, or the output layer; plan.widenable) whose own
share of the bound (bound.layer_shares) is the largest against the budgets it breaks.  A widened
layer has int32 weights and int64 accumulators; a widened hidden layer uses the Q30 table
(codegen/tanh_q30.py: int32 Q20 in, int32 Q30 out, its own shared file annfw_tanh_q30.c), so the
next layer reads int32 inputs (int64 accumulators too).  A budget that widening every candidate
cannot meet exits 2 with the best bound there is.

The widened layers are recorded in the manifest's block (``widened_layers``, with ``max_error``),
and ``annfw verify`` / ``bench`` / ``run`` plan the model as the manifest says (:func:`plan_for_source`).
"""

from __future__ import annotations

import json
from pathlib import Path

from annfw.errors import InputError
from annfw.models.model_file import Model

from .plan import MlpPlan, plan_model, widenable


def parse_max_error(texts: list[str] | None, model: Model) -> dict[str, float]:
    """{output: budget in physical units} from ``OUTPUT=VALUE`` items (a bare VALUE: every output)."""
    out: dict[str, float] = {}
    outs = list(model.output_signals)
    for t in texts or []:
        name, sep, val = t.rpartition("=")
        try:
            v = float(val)
        except ValueError:
            v = float("nan")
        if not v > 0 or v == float("inf"):
            raise InputError(None, "--max-error", f"expected OUTPUT=VALUE with VALUE a positive number in the "
                                                  f"output's physical units, got {t!r}")
        names = outs if not sep else [name]
        for n in names:
            if n not in outs:
                raise InputError(None, "--max-error", f"expected an output of {model.name} "
                                                      f"({', '.join(outs)}), got {n!r}")
            out[n] = v
    return out


def budgets_lsb(plan: MlpPlan, budget: dict[str, float]) -> list[float | None]:
    """Per output (the model's order): the budget in LSB of the output, or None."""
    return [budget[f.name] / f.lsb if f.name in budget else None for f in plan.outputs]


def plan_for_budget(model: Model, budget: dict[str, float]) -> tuple[MlpPlan, list[dict]]:
    """The plan whose proven bound meets ``budget`` with the fewest widened layers the greedy finds,
    and the steps taken: [{layer, bound_before, bound_after (per output, LSB)}]."""
    from .bound import error_bounds, layer_shares
    plan = plan_model(model)
    if not budget:
        return plan, []
    plan.budget = dict(budget)
    lim = budgets_lsb(plan, budget)
    n = len(plan.layers)
    widen: list[int] = []
    steps: list[dict] = []
    while True:
        bounds = error_bounds(plan)
        over = [k for k, (b, m) in enumerate(zip(bounds, lim)) if m is not None and b > m]
        if steps:
            steps[-1]["bound_after"] = {plan.outputs[k].name: round(b, 4) for k, b in enumerate(bounds)}
        if not over:
            plan.budget = dict(budget)
            return plan, steps
        cand = [li for li in range(n) if li not in widen and widenable(model, li)]
        if not cand:
            worst = over[0]
            f = plan.outputs[worst]
            raise InputError(None, "--max-error",
                             f"expected a budget the widened formats can meet: {f.name} is proven to "
                             f"{bounds[worst] * f.lsb:.3g} {model.signals[f.name].unit} ({bounds[worst]:.2f} LSB) "
                             f"with every layer that can be widened widened (layers {', '.join(map(str, widen))}), "
                             f"above the budget {budget[f.name]:.3g} ({lim[worst]:.2f} LSB)")
        shares = layer_shares(plan)
        best = max(cand, key=lambda li: (sum(shares[li][k] / lim[k] for k in over), -li))
        steps.append({"layer": best, "bound_before": {plan.outputs[k].name: round(b, 4) for k, b in enumerate(bounds)}})
        widen.append(best)
        plan = plan_model(model, widen)


def manifest_widened(src_dir, name: str) -> tuple[int, ...]:
    """The widened layers of block ``name`` in DIR's manifest (none where it has no such block or
    field, or cannot be read: verify's own manifest checks then speak)."""
    from .render import MANIFEST
    try:
        doc = json.loads((Path(src_dir) / MANIFEST).read_text())
        for b in doc.get("blocks", []):
            if isinstance(b, dict) and b.get("name") == name:
                w = b.get("widened_layers", [])
                if isinstance(w, list) and all(isinstance(i, int) and not isinstance(i, bool) for i in w):
                    return tuple(w)
    except (OSError, ValueError, AttributeError):
        pass
    return ()


def plan_for_source(model: Model, src_dir) -> MlpPlan:
    """The plan of ``model`` as generated into ``src_dir`` (its manifest's widened layers, if any)."""
    w = manifest_widened(src_dir, model.name) if src_dir is not None else ()
    try:
        return plan_model(model, w)
    except InputError as exc:
        raise InputError(str(Path(src_dir) / "annfw-manifest.json"), f"blocks[{model.name}].widened_layers",
                         exc.expected) from None


def describe(plan: MlpPlan, steps: list[dict], budget: dict[str, float]) -> list[str]:
    """Lines for ``generate``: what was widened, the bound before and after, what it costs."""
    from .inspect import layer_rows
    if not budget:
        return []
    lines = []
    base = layer_rows(plan_model(plan.model))
    rows = layer_rows(plan)
    if not steps:
        lines.append(f"{plan.name}: --max-error met by the default formats; nothing widened")
    for st in steps:
        li = st["layer"]
        b0 = ", ".join(f"{o} {v:.2f}" for o, v in st["bound_before"].items())
        b1 = ", ".join(f"{o} {v:.2f}" for o, v in st.get("bound_after", {}).items())
        r0, r1 = base[li], rows[li]
        what = ("int32 weights and int64 accumulators, the Q30 tanh table (int32 activations)"
                if not plan.layers[li].is_output else "int32 weights and int64 accumulators")
        lines.append(f"{plan.name}: widened layer {li} ({what}): bound {b0} -> {b1} LSB; "
                     f"weights {r0['weight_bytes']} -> {r1['weight_bytes']} B, "
                     f"accumulator {r0['accumulator']} -> {r1['accumulator']}")
    if any(plan.layers[li].widened and not plan.layers[li].is_output for li in range(len(plan.layers))):
        from .tanh_q30 import table_bytes
        lines.append(f"{plan.name}: + the shared Q30 tanh table annfw_tanh_q30.c: {table_bytes()} B of flash")
    return lines


def check_max_error(texts: list[str], models: list[Model], board_controller: bool) -> None:
    """Every ``OUTPUT=`` of --max-error names an output of a model generated beside (exit 2 otherwise)."""
    if board_controller:
        raise InputError(None, "--max-error", "applies to models generated as blocks of their own (MODEL, or "
                                              "annfw-mlp/2 models beside --board), not to the board's controller, "
                                              "which keeps its formats")
    outs = {o for m in models for o in m.output_signals}
    for t in texts:
        name, sep, _ = t.rpartition("=")
        if sep and name not in outs:
            raise InputError(None, "--max-error", f"expected an output of a model given ({', '.join(sorted(outs))}), "
                                                  f"got {name!r}")
    for m in models:   # the values themselves
        parse_max_error([t for t in texts if "=" not in t or t.rpartition("=")[0] in m.output_signals], m)


def generate_report(model_paths: list[str], texts: list[str] | None, table: bool) -> None:
    """``generate``'s lines after writing: per model what --max-error widened and its cost, and with
    ``--report`` the per-layer table (codegen/inspect.py)."""
    from annfw.models.model_file import load_model

    from .inspect import format_report, report
    for p in model_paths:
        model = load_model(p)
        items = [t for t in texts or [] if "=" not in t or t.rpartition("=")[0] in model.output_signals]
        budget = parse_max_error(items, model)
        plan, steps = plan_for_budget(model, budget)
        for line in describe(plan, steps, budget):
            print(line)
        if table:
            print(format_report(report(plan)))
