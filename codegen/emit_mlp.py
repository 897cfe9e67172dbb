"""C code of the ANN step, emitted from the plan.

Two shapes, the same integers (both computed exactly as annfw.codegen.reference.mlp):

* *packed*: a layer whose neurons all have int32 accumulators and a right
  shift becomes a loop over pairs of neurons; weights are int16 pairs in int32
  words (one SMLAD per two MACs on a Cortex-M4), each row is
  ``{bias + 2^(shift-1), w01, w23, ..., shift}`` so that rounding costs
  nothing, and the outputs are stored as packed pairs for the next layer.
  Odd layers are padded with one all-zero neuron (its output is 0 and the next
  layer's weight for it is 0).
* *looped*: a layer of at least LOOP_MACS multiply-accumulates with right shifts
  runs four rows at a time through the shared kernels of annfw_dot.h (annfw_dot_m4.S with
  SMLAD/SMLALD on a core with the DSP extension, annfw_dot.c elsewhere), any width, the weights
  in packed int16 tables at 2 bytes each.  Rows that need int64 go to groups of their own
  (annfw_dot4_64); the layer's outputs are stored in that order (int32 rows first) and the next
  layer's weight columns follow it.  Activations live in two ping-pong buffers of packed pairs,
  so the stack holds at most the two widest adjacent layers.
* *unrolled*: any other layer (int64 accumulators, left shifts) is written
  neuron by neuron with literal weights (small layers, where unrolling pays).
"""

from __future__ import annotations

import re

import numpy as np

from . import fixed
from .plan import LayerPlan, MlpPlan, Neuron


def c_int32(v: int) -> str:
    return "(-2147483647 - 1)" if v == -(2**31) else str(int(v))


def _acc_expr(n: Neuron, inputs: list[str], widened: bool = False) -> str:
    t = "int64_t" if n.acc64 else "int32_t"
    terms = []
    if n.bias:
        terms.append(f"INT64_C({n.bias})" if n.acc64 else f"(int32_t){c_int32(n.bias)}")
    for w, x in zip(n.weights, inputs):
        if w and widened:  # int32 weights or inputs (--max-error, always acc64): the product in int64
            terms.append(f"(int64_t){w} * {x}")
        elif w:  # int16 x int16 always fits int32: widen the product, not the operands
            terms.append(f"(int64_t)((int32_t){w} * {x})" if n.acc64 else f"(int32_t){w} * {x}")
    return "(" + " + ".join(terms) + ")" if terms else f"({t})0"


def neuron_expr(n: Neuron, inputs: list[str], tanh: bool, force_clamp: bool, lp: LayerPlan | None = None) -> str:
    """Unrolled C expression of one neuron (``lp``: its layer, for the annfw-mlp/2 activations)."""
    acc = _acc_expr(n, inputs, lp is not None and (lp.widened or lp.widened_in))
    bits = "64" if n.acc64 else "32"
    if n.shift < 0:
        pre = f"annfw_lshift_sat{bits}({acc}, {-n.shift}, {n.out_lo}, {n.out_hi})"
    else:
        shifted = acc if n.shift == 0 else f"annfw_rshift_rnd{bits}({acc}, {n.shift})"
        raw = fixed.shift(np.array([n.acc_lo, n.acc_hi]), n.shift)
        if force_clamp or n.acc64 or raw[0] < n.out_lo or raw[1] > n.out_hi:
            if n.acc64:
                pre = f"(int32_t)annfw_clamp64({shifted}, {n.out_lo}, {n.out_hi})"
            else:
                pre = f"annfw_clamp32({shifted}, {n.out_lo}, {n.out_hi})"
        else:
            pre = shifted
    if lp is not None and lp.widened and not lp.is_output:   # the Q30 table (codegen/tanh_q30.py)
        return f"annfw_{'tanh_q20' if lp.activation == 'tanh' else 'sigmoid_q19'}_q30({pre})"
    if tanh:
        return f"annfw_tanh_q16_q15({pre})"
    act = lp.activation if lp is not None and not lp.is_output else "linear"
    if act == "sigmoid":
        return f"annfw_sigmoid_q15_q15({pre})"
    if act == "leaky_relu":
        return f"annfw_leaky_q15((int16_t){pre}, {lp.alpha_q})"
    return f"(int16_t){pre}"


LOOP_MACS = 256   # a layer with at least this many MACs is looped (the shipped 5-5-1 and 6-10-1 stay unrolled)


def looped(lp: LayerPlan) -> bool:
    """Looped through annfw_dot.h: many MACs, int16 weights and inputs (not a widened layer of
    --max-error), right shifts of 0..31 bits only."""
    if getattr(lp, "widened", False) or getattr(lp, "widened_in", False):
        return False
    n_in = len(lp.neurons[0].weights)
    return n_in * len(lp.neurons) >= LOOP_MACS and all(0 <= n.shift <= 31 for n in lp.neurons)


def uses_looped(plan: MlpPlan) -> bool:
    return any(looped(lp) for lp in plan.layers)


def _split(lp: LayerPlan) -> tuple[list[int], list[int]]:
    """(int32 rows, int64 rows) of a looped layer, each in the plan's order."""
    return ([j for j, n in enumerate(lp.neurons) if not n.acc64], [j for j, n in enumerate(lp.neurons) if n.acc64])


def _group_counts(lp: LayerPlan) -> tuple[int, int]:
    """Groups of a looped layer: int32 rows four at a time, int64 rows two at a time."""
    r32, r64 = _split(lp)
    return (len(r32) + 3) // 4, (len(r64) + 1) // 2


def _words(n_vals: int) -> int:
    """Packed words holding n_vals int16 values, even (the kernels step two input pairs at a time)."""
    return max(2, (n_vals + 3) // 4 * 2)


def _out_words(lp: LayerPlan) -> int:
    g32, g64 = _group_counts(lp)
    return _words(4 * g32 + 2 * g64)


def _fused_tanh(lp: LayerPlan) -> bool:
    """A hidden tanh layer whose every row's shifted, unclamped pre-activation provably lies in
    [-2^29, 2^29]: the clamp is the identity and the kernel applies tanh itself."""
    if lp.activation != "tanh" or lp.is_output:
        return False
    for n in lp.neurons:
        raw = fixed.shift(np.array([n.acc_lo, n.acc_hi]), n.shift)
        if raw[0] < -fixed.TANH_Z_LIM or raw[1] > fixed.TANH_Z_LIM:
            return False
    return True


def looped_buffer_words(plan: MlpPlan) -> int:
    """Words of the one activation buffer of the looped layers: a layer reads one end and writes
    the other, so it holds the widest adjacent pair (docs/cortex-m.md, "Looped layers")."""
    words = 0
    for lp in plan.layers:
        if looped(lp):
            words = max(words, _words(len(lp.neurons[0].weights)) + _out_words(lp))
    return words


def _input_loop(plan: MlpPlan, in_exprs: dict[str, str] | None, n_in: int, nw_in: int,
                tables: list[str]) -> list[str] | None:
    """The packing of in[] into the words of a looped first layer as a loop over input pairs, where
    input p is in[p] with no lag (annfw-mlp/2): unrolled, some compilers compute every clamp first and
    spill them (the Cortex-M0's gcc: 100 B of stack for 32 inputs).  The bounds and centres are
    constants when every input shares them, else tables.  None where the inputs are not so."""
    m = plan.model
    if in_exprs is None or [(i.signal, i.lag) for i in m.inputs] != [(f.name, 0) for f in plan.in_signals]:
        return None
    sigs = plan.in_signals
    name = plan.name
    lines: list[str] = []
    if len({(f.lo, f.hi, f.centre) for f in sigs}) == 1:
        f0 = sigs[0]
        lo, hi, c = (lambda j: str(f0.lo)), (lambda j: str(f0.hi)), (lambda j: f"({f0.centre})")
    else:
        for key in ("lo", "hi", "centre"):
            tables.append(f"static const int16_t {name}_in_{key}[{n_in}] = {{ "
                          + ", ".join(str(getattr(f, key)) for f in sigs) + " };")
        lo, hi, c = ((lambda j, k=k: f"{name}_in_{k}[{j}]") for k in ("lo", "hi", "centre"))

    def val(j: str) -> str:
        return f"(int16_t)(annfw_clamp32(in[{j}], {lo(j)}, {hi(j)}) - {c(j)})"

    lines.append("{")
    lines.append("    int k;")
    lines.append(f"    for (k = 0; k < {n_in // 2}; k++) {{")
    lines.append(f"        annfw_x[k] = annfw_pack16({val('2 * k')}, {val('2 * k + 1')});")
    lines.append("    }")
    lines.append("}")
    if n_in % 2:
        lines.append(f"annfw_x[{n_in // 2}] = annfw_pack16({val(str(n_in - 1))}, 0);")
    for k in range((n_in + 1) // 2, nw_in):
        lines.append(f"annfw_x[{k}] = 0;")
    return lines


def _looped_layer(plan: MlpPlan, li: int, lp: LayerPlan, src_cols: list[int | None], nw_in: int,
                  xin: str, xout: str, tables: list[str], body: list[str],
                  zbuf: str | None = None) -> tuple[list[int | None], int]:
    """Statements of one looped layer reading the packed words at ``xin`` (nw_in of them; value
    position p holds the layer's input src_cols[p], None: a zero pad) and writing those at ``xout``.
    ``zbuf``: four free words for the z of the *_z kernels (None: a local array).
    Returns (the positions of this layer's neurons in xout, the word count of xout)."""
    name = plan.name
    r32, r64 = _split(lp)
    g32, g64 = _group_counts(lp)
    rows32: list[int | None] = r32 + [None] * (4 * g32 - len(r32))
    rows64: list[int | None] = r64 + [None] * (2 * g64 - len(r64))
    rows = rows32 + rows64
    pos: list[int | None] = [None] * len(lp.neurons)
    for p, j in enumerate(rows):
        if j is not None:
            pos[j] = p
    nw_out = _out_words(lp)

    def wvals(j: int | None) -> list[int]:
        """Row j's weight at every value position of xin (0 for pads)."""
        vals = [0] * (2 * nw_in)
        if j is not None:
            for p, c in enumerate(src_cols):
                if c is not None:
                    vals[p] = lp.neurons[j].weights[c]
        return vals

    def wrow(j: int | None) -> list[int]:
        vals = wvals(j)
        return [int(fixed.pack16(vals[2 * k], vals[2 * k + 1])) for k in range(nw_in)]

    def bias(j: int | None) -> int:
        if j is None:
            return 0
        n = lp.neurons[j]
        return n.bias + ((1 << (n.shift - 1)) if n.shift > 0 else 0)

    def sh(j: int | None) -> int:
        return 0 if j is None else lp.neurons[j].shift

    def lo32(b: int) -> int:
        """The signed low word of b."""
        return ((b + 2**31) & 0xFFFFFFFF) - 2**31

    stream: list[str] = []   # one line per group
    v6m: list[str] = []      # the ARMv6-M stream (annfw_dot.h), one line per group
    for g in range(g32):
        rs = rows32[4 * g:4 * g + 4]
        pk = [wrow(j) for j in rs]
        words = [bias(j) for j in rs] + [pk[r][k] for k in range(nw_in) for r in range(4)] + [sh(j) for j in rs]
        stream.append(", ".join(c_int32(v) for v in words))
        wv = [wvals(j) for j in rs]
        words = ([bias(j) for j in rs] + [wv[r][2 * k + h] for k in range(nw_in) for r in range(4) for h in (0, 1)]
                 + [sh(j) for j in rs])
        v6m.append(", ".join(c_int32(v) for v in words))
    for g in range(g64):
        rs = rows64[2 * g:2 * g + 2]
        pk = [wrow(j) for j in rs]
        words = []
        for j in rs:
            b = bias(j)
            words += [int(np.int64(b & 0xFFFFFFFF).astype(np.uint32).astype(np.int32)), b >> 32]
        for k in range(0, nw_in, 2):
            words += [pk[0][k], pk[0][k + 1], pk[1][k], pk[1][k + 1]]
        for j in rs:
            words += [sh(j), 32 - sh(j)]
        stream.append(", ".join(c_int32(v) for v in words))
        wv = [wvals(j) for j in rs]
        words = []
        for j in rs:
            b = bias(j)
            words += [lo32(b), (b - lo32(b)) >> 32]
        words += [wv[r][2 * k + h] for k in range(nw_in) for r in range(2) for h in (0, 1)]
        for j in rs:
            words += [sh(j), 32 - sh(j)]
        v6m.append(", ".join(c_int32(v) for v in words))
    gw32, gw64 = f"ANNFW_DOT_W32({nw_in})", f"ANNFW_DOT_W64({nw_in})"
    tw = f"{name}_w{li}"
    head = (f"/* layer {li}: {len(lp.neurons)} x {lp.activation}, looped ({g32} int32 groups of four rows, "
            f"{g64} int64 groups of two; the stream of annfw_dot.h, one group per line) */\n")
    tables.append("#if ANNFW_DOT_V6M\n" + head
                  + f"static const int32_t {tw}[{g32 * (8 + 8 * nw_in) + g64 * (8 + 4 * nw_in)}] = {{\n"
                  + "".join(f"    {ln},\n" for ln in v6m) + "};\n#else\n" + head
                  + f"static const int32_t {tw}[{g32 * (8 + 4 * nw_in) + g64 * (8 + 2 * nw_in)}] = {{\n"
                  + "".join(f"    {ln},\n" for ln in stream) + "};\n#endif")
    out = lp.is_output
    fused = _fused_tanh(lp)
    body.append(f"/* layer {li}: {len(lp.neurons)} x {lp.activation}{' (output)' if out else ''}, looped"
                f"{' (tanh in the kernel)' if fused else ''} */")
    if fused:
        if g32:
            body.append(f"annfw_dot32_tanh({tw}, {xin}, {nw_in}, {g32}, {xout});")
        if g64:
            body.append(f"annfw_dot64_tanh({tw + f' + {g32} * {gw32}' if g32 else tw}, {xin}, {nw_in}, {g64}, {xout} + {2 * g32});")
    else:
        if out:
            tables.append(f"static const int16_t {name}_lo{li}[{len(rows)}] = {{ "
                          + ", ".join(str(lp.neurons[j].out_lo) if j is not None else "0" for j in rows) + " };")
            tables.append(f"static const int16_t {name}_hi{li}[{len(rows)}] = {{ "
                          + ", ".join(str(lp.neurons[j].out_hi) if j is not None else "0" for j in rows) + " };")
            lo, hi = f"{name}_lo{li}[i + r]", f"{name}_hi{li}[i + r]"
        else:
            n0 = lp.neurons[0]
            lo, hi = str(n0.out_lo), str(n0.out_hi)

        def act(x: str) -> str:
            if out or lp.activation in ("linear", "relu", "clip"):
                return f"(int16_t){x}"
            if lp.activation == "tanh":
                return f"annfw_tanh_q16_q15({x})"
            if lp.activation == "sigmoid":
                return f"annfw_sigmoid_q15_q15({x})"
            if lp.activation == "leaky_relu":
                return f"annfw_leaky_q15((int16_t){x}, {lp.alpha_q})"
            raise ValueError(lp.activation)

        body.append("{")
        body.append("    int i;")
        if zbuf is None:
            body.append("    int32_t zb[4];")
        z = zbuf or "zb"
        # four rows per call (one int32 group or two int64 groups), then a tail of two int64 rows;
        # z in the buffer's gap between this layer's input and output where there is room
        for kind, p0, p1, gw, per in (("32", 0, 4 * g32, gw32, 4), ("64", 4 * g32, len(rows), gw64, 2)):
            if p1 == p0:
                continue
            base = tw if kind == "32" or not g32 else f"{tw} + {g32} * {gw32}"
            full = p0 + (p1 - p0) // 4 * 4
            y = [act(f"annfw_clamp32({z}[{r}], {lo.replace('i + r', f'i + {r}')}, {hi.replace('i + r', f'i + {r}')})")
                 for r in range(4)]
            if full > p0:
                body.append(f"    for (i = {p0}; i < {full}; i += 4) {{")
                body.append(f"        annfw_dot{kind}_z({base} + (i - {p0}) / {per} * {gw}, {xin}, {nw_in}, "
                            f"{4 // per}, {z});")
                body.append(f"        {xout}[i / 2] = annfw_pack16({y[0]}, {y[1]});")
                body.append(f"        {xout}[i / 2 + 1] = annfw_pack16({y[2]}, {y[3]});")
                body.append("    }")
            if full < p1:   # two int64 rows left
                body.append(f"    i = {full};")
                body.append(f"    annfw_dot{kind}_z({base} + {(full - p0) // per} * {gw}, {xin}, {nw_in}, 1, {z});")
                body.append(f"    {xout}[{full // 2}] = annfw_pack16({y[0]}, {y[1]});")
        body.append("}")
    for k in range(len(rows) // 2, nw_out):
        body.append(f"{xout}[{k}] = 0;")
    return pos, nw_out


def packable(lp: LayerPlan) -> bool:
    """int32 accumulators and right shifts; tanh layers need shift >= 2 so that the
    unclamped pre-activation already lies within +/-2**29 (the tanh input range)."""
    tanh = lp.activation in ("tanh", "sigmoid") and not lp.is_output
    return all(not n.acc64 and n.shift >= (2 if tanh else 1) for n in lp.neurons)


def _packed_weights(n: Neuron, nw: int) -> list[int]:
    w = list(n.weights) + [0] * (2 * nw - len(n.weights))
    return [int(fixed.pack16(w[2 * k], w[2 * k + 1])) for k in range(nw)]


def _pair(vals: list[str], j: int) -> str:
    """C expression of the packed word (vals[j], vals[j+1])."""
    lo, hi = vals[j], (vals[j + 1] if j + 1 < len(vals) else "0")
    m1, m2 = re.fullmatch(r"s->(\w+)_hist\[(\d+)\]", lo), re.fullmatch(r"s->(\w+)_hist\[(\d+)\]", hi)
    if m1 and m2 and m1.group(1) == m2.group(1) and int(m2.group(2)) == int(m1.group(2)) + 1:
        return f"annfw_load_pair(&{lo})"  # adjacent delay-line entries: one word load
    return f"annfw_pack16({lo}, {hi})"


def _activation(lp: LayerPlan, n: Neuron | None, x: str) -> str:
    tanh = lp.activation == "tanh" and not lp.is_output
    if tanh:
        return f"annfw_tanh_q16_q15({x})"
    if lp.activation == "sigmoid" and not lp.is_output:
        return f"annfw_sigmoid_q15_q15({x})"
    lo, hi = (n.out_lo, n.out_hi) if n is not None else (fixed.INT16_MIN, fixed.INT16_MAX)
    if lp.activation == "leaky_relu" and not lp.is_output:
        return f"annfw_leaky_q15((int16_t)annfw_clamp32({x}, {lo}, {hi}), {lp.alpha_q})"
    return f"(int16_t)annfw_clamp32({x}, {lo}, {hi})"


def emit_step(plan: MlpPlan) -> tuple[list[str], list[str], str]:
    """(const tables, statements of the step body, C expression of the centred output)."""
    tables, body, results = emit_step_outputs(plan)
    return tables, body, results[0]


def emit_step_outputs(plan: MlpPlan, in_exprs: dict[str, str] | None = None) -> tuple[list[str], list[str], list[str]]:
    """(const tables, statements of the step body, C expressions of the centred outputs, in order).
    ``in_exprs``: C expressions of the centred inputs ``d_NAME`` (annfw-mlp/2: from in[]), which the
    packing of a looped first layer uses in place of the names, so that the compiler computes each
    just before its store instead of keeping them all live (spills on the stack)."""
    m = plan.model
    name = m.name
    vals = [f"d_{i.signal}" if i.lag == 0 else f"s->{i.signal}_hist[{i.lag - 1}]" for i in m.inputs]
    words: list[str] | None = None
    tables: list[str] = []
    body: list[str] = []
    if any(lp.widened and not lp.is_output for lp in plan.layers):
        tables.append('#include "annfw_tanh_q30.h"')
    cur: tuple[str, list[int | None], int] | None = None   # packed words of vals: (region, positions, words)
    nbuf = looped_buffer_words(plan)
    if nbuf:
        tables.insert(0, '#include "annfw_dot.h"')
        body.append(f"int32_t annfw_x[{nbuf}];   /* packed activations of the looped layers: a layer reads one "
                    "end, writes the other */")
    for li, lp in enumerate(plan.layers):
        if looped(lp):
            n_in = len(lp.neurons[0].weights)
            if cur is None:   # pack the inputs at the start of the buffer
                xin = "annfw_x"
                nw_in = _words(n_in)
                loop = _input_loop(plan, in_exprs, n_in, nw_in, tables)
                if loop is not None:
                    body += loop
                else:
                    pv = [(in_exprs or {}).get(v, v) for v in vals]
                    for k in range(nw_in):
                        w = _pair(pv, 2 * k) if 2 * k < n_in else "0"
                        body.append(f"{xin}[{k}] = {w};")
                src_cols: list[int | None] = [c if c < n_in else None for c in range(2 * nw_in)]
            else:
                xin, pos_in, nw_in = cur
                src_cols = [None] * (2 * nw_in)
                for c, p in enumerate(pos_in):
                    if p is not None:
                        src_cols[p] = c
            nw_out = _out_words(lp)
            xout = f"annfw_x + {nbuf - nw_out}" if xin == "annfw_x" else "annfw_x"
            xo = f"(annfw_x + {nbuf - nw_out})" if xin == "annfw_x" else "annfw_x"
            gap = (nw_in, nbuf - nw_out) if xin == "annfw_x" else (nw_out, nbuf - nw_in)
            zbuf = f"(annfw_x + {gap[0]})" if gap[1] - gap[0] >= 4 else None
            pos, nw_out = _looped_layer(plan, li, lp, src_cols, nw_in, xin, xo, tables, body, zbuf)
            cur = (xout, pos, nw_out)
            vals = [f"annfw_{'hi' if p % 2 else 'lo'}16({xo}[{p // 2}])" for p in pos]
            words = ([f"{xo}[{k}]" for k in range((len(pos) + 1) // 2)]
                     if pos == list(range(len(pos))) else None)
            continue
        cur = None
        body.append(f"/* layer {li}: {len(lp.neurons)} x {lp.activation}"
                    f"{' (output)' if lp.is_output else ''} */")
        if not packable(lp):
            tanh = lp.activation == "tanh" and not lp.is_output
            for j, n in enumerate(lp.neurons):
                typ = "int32_t" if lp.widened and not lp.is_output else "int16_t"
                body.append(f"const {typ} v{li}_{j} = {neuron_expr(n, vals, tanh, lp.is_output, lp)};")
            vals = [f"v{li}_{j}" for j in range(len(lp.neurons))]
            words = None
            continue
        nw = (len(vals) + 1) // 2
        if words is None:
            packs = [_pair(vals, 2 * k) for k in range(nw)]
            body.append(f"const int32_t xw{li}[{nw}] = {{ {', '.join(packs)} }};")
            words = [f"xw{li}[{k}]" for k in range(nw)]
        if lp.is_output:
            for j, n in enumerate(lp.neurons):
                a = f"acc{li}" if len(lp.neurons) == 1 else f"acc{li}_{j}"
                body.append(f"int32_t {a} = {c_int32(n.bias + (1 << (n.shift - 1)))};")
                for k, w in enumerate(_packed_weights(n, nw)):
                    if w:
                        body.append(f"{a} = annfw_smlad({c_int32(w)}, {words[k]}, {a});")
                body.append(f"const int16_t v{li}_{j} = {_activation(lp, n, f'{a} >> {n.shift}')};")
            vals, words = [f"v{li}_{j}" for j in range(len(lp.neurons))], None
            continue
        rows = []
        neurons: list[Neuron | None] = list(lp.neurons) + ([None] if len(lp.neurons) % 2 else [])
        for n in neurons:
            if n is None:
                rows.append([0] * (nw + 1) + [1])
            else:
                rows.append([n.bias + (1 << (n.shift - 1)), *_packed_weights(n, nw), n.shift])
        row = nw + 2
        tname = f"{name}_layer{li}"
        tables.append(f"/* layer {li}: per neuron {{bias + 2^(shift-1), packed weight pairs, shift}} */\n"
                      f"static const int32_t {tname}[{len(rows)}][{row}] = {{\n"
                      + "".join(f"    {{ {', '.join(c_int32(v) for v in r)} }},\n" for r in rows) + "};")
        npairs = len(rows) // 2
        # every real neuron of a packable hidden layer has the same activation bounds
        act = lambda x: _activation(lp, lp.neurons[0], x)  # noqa: E731
        nxt = plan.layers[li + 1]
        fuse = nxt.is_output and packable(nxt) and len(nxt.neurons) == 1 and not looped(nxt)
        if fuse:
            # the output neuron accumulates pair by pair inside this loop: no hidden vector in memory
            on = nxt.neurons[0]
            ow = _packed_weights(on, npairs)
            tables.append(f"/* layer {li + 1} (output): weight pairs, fused into the layer {li} loop */\n"
                          f"static const int32_t {name}_layer{li + 1}[{npairs}] = {{ {', '.join(c_int32(v) for v in ow)} }};")
            body.append(f"int32_t acc{li + 1} = {c_int32(on.bias + (1 << (on.shift - 1)))};")
        else:
            body.append(f"int32_t h{li}[{npairs}];")
        asm = fuse and nw == 3 and lp.activation == "tanh"
        if asm:  # hand-scheduled M4 kernel (firmware_templates/annfw_kernels_m4.S), same integers
            body.append("#if ANNFW_DSP")
            body.append(f"acc{li + 1} = annfw_m4_tanh_pairs3({tname}[0], {tname}[{len(rows)}], {words[0].split('[')[0]}, "
                        f"{name}_layer{li + 1}, acc{li + 1});")
            body.append("#else")
        body.append("{")
        body.append(f"    const int32_t *p = {tname}[0];")
        body.append("    int i;")
        body.append(f"    for (i = 0; i < {npairs}; i++, p += {2 * row}) {{")
        body.append(f"        int32_t a0 = p[0], a1 = p[{row}];")
        for k in range(nw):
            body.append(f"        a0 = annfw_smlad(p[{1 + k}], {words[k]}, a0);")
            body.append(f"        a1 = annfw_smlad(p[{row + 1 + k}], {words[k]}, a1);")
        pair = f"annfw_pack16({act(f'a0 >> p[{row - 1}]')}, {act(f'a1 >> p[{2 * row - 1}]')})"
        if fuse:
            body.append(f"        acc{li + 1} = annfw_smlad({name}_layer{li + 1}[i], {pair}, acc{li + 1});")
        else:
            body.append(f"        h{li}[i] = {pair};")
        body.append("    }")
        body.append("}")
        if asm:
            body.append("#endif")
        if fuse:
            body.append(f"/* layer {li + 1}: 1 x linear (output) */")
            body.append(f"const int16_t v{li + 1}_0 = {_activation(nxt, on, f'acc{li + 1} >> {on.shift}')};")
            break
        words = [f"h{li}[{k}]" for k in range(npairs)]
        vals = [f"annfw_{'hi' if j % 2 else 'lo'}16(h{li}[{j // 2}])" for j in range(len(lp.neurons))]
    if looped(plan.layers[-1]):
        return tables, body, vals
    return tables, body, [f"v{len(plan.layers) - 1}_{j}" for j in range(len(plan.layers[-1].neurons))]
