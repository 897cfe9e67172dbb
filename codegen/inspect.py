"""``annfw inspect MODEL [--json] [--max-error OUTPUT=VALUE]`` and ``annfw generate ... --report``:
the table a user reads before choosing a chip, per layer:

* the Q formats: of the inputs, the weights (int16 or int32, the range of the per-neuron exponents
  E, real weight = W * 2^-E in the accumulator's scale), the pre-activation and the output;
* the accumulator width and why the plan chose it (the proven bound sum |W| max|x| + |B| +
  rounding against 2^31 - 1, the weight bits given up to keep int32, or widened by --max-error);
* MACs, and flash bytes for the weights (the constants as the emitter lays them out: packed tables
  of int16 pairs, or literals in unrolled code, with biases and shifts) and for the code (an
  estimate: per-layer constants measured on Cortex-M4 -O2 builds, docs/fixed-point.md);
* the layer's share of the proven error bound per output (codegen/bound.layer_shares), in LSB and
  as a share of the bound, and the rest (the interaction of every layer's error at once).
"""

from __future__ import annotations

import json

import numpy as np

from . import fixed
from .plan import MlpPlan, _weight_exp, plan_model

# code bytes per layer on Cortex-M4 (-O2, Thumb-2), measured on the shipped and test models
# (docs/fixed-point.md, "The report per layer"): a packed loop, per unrolled MAC, per activation call
CODE_PACKED_LOOP = 64          # the pair loop's frame, plus per packed word of inputs:
CODE_PACKED_PER_WORD = 8
CODE_MAC32 = 6                 # unrolled int32 MAC (ldrsh + mla, the weight an immediate)
CODE_MAC64 = 10                # unrolled int64 MAC (the weight from the literal pool: 4 B more data)
CODE_ACT = {"tanh": 36, "sigmoid": 44, "tanh_q30": 360, "sigmoid_q30": 370, "leaky_relu": 16,
            "linear": 8, "relu": 8, "clip": 8}   # per call site (inlined); a packed loop has two


def _why(lp, n, e_max: int, xm: list[int]) -> str:
    absum = sum(abs(w) * m for w, m in zip(n.weights, xm)) + abs(n.bias) + \
        ((1 << (n.shift - 1)) if n.shift > 0 else 0)
    if lp.widened:
        return "int64: widened (--max-error), int32 weights"
    if lp.widened_in:
        return "int64: int32 inputs from a widened layer (int32 weights)"
    if n.acc64:
        if n.shift > 30:
            return f"int64: a shift of {n.shift} (> 30)"
        return f"int64: the proven bound sum|W|max|x| + |B| + rounding exceeds 2^31 - 1 even with " \
               f"{e_max - n.exp} weight bits given up"
    drop = f", {e_max - n.exp} weight bit{'s' if e_max - n.exp > 1 else ''} given up for it" if e_max > n.exp else ""
    return f"int32: the proven bound sum|W|max|x| + |B| + rounding <= 2^31 - 1{drop}"


def layer_rows(plan: MlpPlan) -> list[dict]:
    """One dict per layer of the plan (the appended identity included), the report's rows."""
    from .bound import error_bounds, layer_shares
    from .emit_mlp import packable
    shares = layer_shares(plan)
    bounds = error_bounds(plan)
    m = plan.model
    x_lo = [plan.signals[i.signal].lo - plan.signals[i.signal].centre for i in m.inputs]
    x_hi = [plan.signals[i.signal].hi - plan.signals[i.signal].centre for i in m.inputs]
    in_fmt = [f"Q{plan.signals[i.signal].frac} ({i.signal})" for i in m.inputs]
    rows = []
    for li, lp in enumerate(plan.layers):
        xm = [max(abs(a), abs(b)) for a, b in zip(x_lo, x_hi)]
        n_in = len(lp.neurons[0].weights)
        n_out = len(lp.neurons)
        wbytes_each = 4 if lp.widened or lp.widened_in else 2
        whys, exps = [], []
        for n in lp.neurons:
            w_eff = np.array(n.w_eff) if n.w_eff else np.zeros(n_in)
            e_max = _weight_exp(w_eff, fixed.INT32_MAX if lp.widened or lp.widened_in else 32767)
            whys.append(_why(lp, n, e_max, xm))
            exps.append(n.exp)
        pk = packable(lp)
        if pk:   # rows {bias + rnd, pairs..., shift} of int32 words, padded to an even neuron count
            nw = (n_in + 1) // 2
            wb = 4 * (nw + 2) * (n_out + n_out % 2)
            code = CODE_PACKED_LOOP + CODE_PACKED_PER_WORD * nw
        else:
            nz = sum(1 for n in lp.neurons for w in n.weights if w)
            wb = wbytes_each * nz + sum(8 if n.acc64 else 4 for n in lp.neurons if n.bias)
            code = sum((CODE_MAC64 if n.acc64 else CODE_MAC32) * sum(1 for w in n.weights if w) for n in lp.neurons)
        act = lp.activation if not lp.is_output else "linear"
        key = act + ("_q30" if lp.widened and act in ("tanh", "sigmoid") else "")
        code += CODE_ACT.get(key, 8) * (2 if pk else n_out)
        if lp.is_output:
            out_fmt = [f"Q{f.frac} ({f.name})" for f in plan.outputs]
            pre_fmt = out_fmt
        else:
            out_fmt = sorted(set(f"Q{q}" for q in lp.out_frac))
            pre_fmt = sorted(set(f"Q{n.exp - n.shift}" for n in lp.neurons))
        acc = "int64" if all(n.acc64 for n in lp.neurons) else ("int32" if not any(n.acc64 for n in lp.neurons)
                                                                else f"int32/int64 ({sum(n.acc64 for n in lp.neurons)} int64)")
        rows.append({
            "layer": li, "activation": act + (" (appended identity)" if lp.is_output and plan.appended_identity else ""),
            "neurons": n_out, "inputs": n_in, "macs": n_in * n_out,
            "in_format": in_fmt if li == 0 else sorted(set(in_fmt)),
            "weights": f"int{8 * wbytes_each}, E {min(exps)}..{max(exps)}" if min(exps) != max(exps)
                       else f"int{8 * wbytes_each}, E {exps[0]}",
            "pre_format": pre_fmt, "out_format": out_fmt,
            "out_type": "int32" if lp.widened and not lp.is_output else "int16",
            "accumulator": acc, "accumulator_why": [f"{w} ({whys.count(w)} of {n_out})" if len(set(whys)) > 1 else w
                                                    for w in sorted(set(whys))],
            "shape": "packed (SMLAD pairs)" if pk else "unrolled",
            "weight_bytes": wb, "code_bytes_est": code,
            "widened": lp.widened,
            "bound_share_lsb": {f.name: round(shares[li][k], 4) for k, f in enumerate(plan.outputs)},
            "bound_share": {f.name: round(shares[li][k] / bounds[k], 4) if bounds[k] > 0 else 0.0
                            for k, f in enumerate(plan.outputs)},
        })
        x_lo = [n.post_lo for n in lp.neurons]
        x_hi = [n.post_hi for n in lp.neurons]
        in_fmt = [f"Q{q}" for q in lp.out_frac]
    return rows


def report(plan: MlpPlan) -> dict:
    """The whole report: rows, bounds, totals, the shared tables the model needs."""
    from .bound import error_bounds, interaction, layer_shares
    from .render_mlp2 import uses_tanh_table
    from .tanh_q30 import table_bytes, uses_tanh_q30
    rows = layer_rows(plan)
    bounds = error_bounds(plan)
    rest = interaction(plan, layer_shares(plan))
    shared = {}
    if uses_tanh_table(plan):
        shared["annfw_tanh.c"] = 2 * 4 * fixed.TANH_SEGMENTS
    if uses_tanh_q30(plan):
        shared["annfw_tanh_q30.c"] = table_bytes()
    return {
        "model": plan.name, "format": plan.model.format, "widened_layers": list(plan.widened),
        "layers": rows,
        "bound_lsb": {f.name: round(b, 4) for f, b in zip(plan.outputs, bounds)},
        "bound": {f.name: b * f.lsb for f, b in zip(plan.outputs, bounds)},
        "bound_share_of_span": {f.name: b * f.lsb / (plan.model.signals[f.name].max - plan.model.signals[f.name].min)
                                for f, b in zip(plan.outputs, bounds)},
        "interaction_lsb": {f.name: round(max(r, 0.0), 4) for f, r in zip(plan.outputs, rest)},
        "macs": sum(r["macs"] for r in rows),
        "weight_bytes": sum(r["weight_bytes"] for r in rows),
        "code_bytes_est": sum(r["code_bytes_est"] for r in rows),
        "shared_table_bytes": shared,
    }


def format_report(rep: dict) -> str:
    outs = list(rep["bound_lsb"])
    head = ["layer", "act", "n_in x n", "MACs", "in", "weights", "pre", "out", "acc", "flash W", "flash code~"] + \
        [f"share {o}" for o in outs]
    lines = []
    for r in rep["layers"]:
        ins = r["in_format"]
        ins = ", ".join(sorted(set(ins))) if len(set(ins)) <= 3 else f"{len(set(ins))} formats"
        lines.append([str(r["layer"]) + (" *" if r["widened"] else ""), r["activation"].split(" ")[0],
                      f"{r['inputs']} x {r['neurons']}", str(r["macs"]), ins, r["weights"],
                      ", ".join(r["pre_format"]), ", ".join(r["out_format"]) + ("" if r["out_type"] == "int16" else " int32"),
                      r["accumulator"], str(r["weight_bytes"]), str(r["code_bytes_est"])] +
                     [f"{r['bound_share_lsb'][o]:.2f} LSB ({100 * r['bound_share'][o]:.0f} %)" for o in outs])
    w = [max(len(h), *(len(ln[i]) for ln in lines)) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.ljust(w[i]) for i, c in enumerate(cells)).rstrip()  # noqa: E731
    text = [f"{rep['model']} ({rep['format']})" + (f", widened layers {rep['widened_layers']} (*)" if rep["widened_layers"] else ""),
            fmt(head), fmt(["-" * x for x in w])] + [fmt(ln) for ln in lines]
    text.append("accumulators: " + "; ".join(f"layer {r['layer']}: " + " / ".join(r["accumulator_why"]) for r in rep["layers"]))
    for o in outs:
        text.append(f"proven |C - float64| of {o}: {rep['bound_lsb'][o]:.2f} LSB = {rep['bound'][o]:.3g} "
                    f"({rep['bound_share_of_span'][o]:.2e} of the span); layers' interaction {rep['interaction_lsb'][o]:.2f} LSB")
    shared = ", ".join(f"{k} {v} B" for k, v in rep["shared_table_bytes"].items()) or "none"
    text.append(f"total: {rep['macs']} MACs, {rep['weight_bytes']} B of weights, ~{rep['code_bytes_est']} B of code "
                f"(estimate); shared tables: {shared}")
    return "\n".join(text)


def cmd_inspect(args) -> int:
    from annfw.models.model_file import load_model

    from .max_error import parse_max_error, plan_for_budget
    from .model_source import resolve_models
    resolve_models(args)
    reps = []
    for mp in args.model:
        model = load_model(mp)
        budget = parse_max_error(args.max_error, model)
        plan = plan_for_budget(model, budget)[0] if budget else plan_model(model)
        reps.append(report(plan))
    if args.json:
        print(json.dumps(reps[0] if len(reps) == 1 else reps, sort_keys=True))
    else:
        print("\n\n".join(format_report(r) for r in reps))
    return 0


def register(sub) -> None:
    p = sub.add_parser(
        "inspect", help="per layer: Q formats, accumulator width and why, MACs, flash, share of the error bound",
        description="Print, per layer of MODEL's fixed-point plan, the Q formats, the accumulator width and why it "
                    "was chosen, the MACs, the flash bytes of the weights and (an estimate) of the code, and the "
                    "layer's share of the proven |C - float64| bound; the table `annfw generate --report` prints.")
    p.add_argument("model", metavar="MODEL", nargs="+", help="model files (annfw-mlp/1 or /2 JSON), or SRC to import")
    p.add_argument("--json", action="store_true", help="one JSON object (a list for several models)")
    p.add_argument("--max-error", metavar="OUTPUT=VALUE", action="append",
                   help="the plan that `generate --max-error` would make (physical units; repeatable)")
    from .model_source import add_import_options
    add_import_options(p)
    p.set_defaults(func=cmd_inspect)
