"""``annfw verify`` of an annfw-mlp/2 model: vectors, the runner's encoding, and the bit-exact check.

Every output bit of every step is compared with :class:`annfw.codegen.reference.mlp.MlpReference`;
the float64 error of each output (on the same saturated inputs and delay-line contents) is measured
in LSB of that output and checked against the plan's proven bound (codegen/bound.py), and the share
of outputs that their range clamped is reported, so clipping is never silent.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from annfw.errors import BuildError

from .plan import MlpPlan
from .vectors import MlpVectors, vector_sets
from .verify import MlpCheck


def mlp2_vectors(plan: MlpPlan, n_steps: int, seed: int) -> list[MlpVectors]:
    """Random (whole int16 range, random y(k-1) overwrites), edge and free-run sequences for a /2 model.
    ``set_value`` is (n_seq, steps, n_outputs); ``init`` has every input and output signal."""
    ins, outs = plan.in_signals, plan.outputs
    return vector_sets(np.random.default_rng(seed), n_steps, ins + outs, ins, outs)


def encode_mlp2(plan: MlpPlan, sets: list[MlpVectors]) -> bytes:
    """The runner's stdin (see firmware_templates/runners/mlp2_runner.c.j2)."""
    ins = [s.name for s in plan.in_signals]
    outs = [s.name for s in plan.outputs]
    parts = [b"AFV2", np.array([sum(v.shape[0] for v in sets)], dtype="<i4").tobytes()]
    for v in sets:
        n, steps = v.shape
        count = np.full((n, 1), steps, dtype="<i4").view(np.uint8).reshape(n, 4)
        init = np.stack([v.init[s] for s in ins + outs], axis=1).astype("<i2").view(np.uint8).reshape(n, -1)
        body = np.empty((n, steps, 1 + len(outs) + len(ins)), dtype="<i2")
        body[:, :, 0] = v.set_mask
        body[:, :, 1:1 + len(outs)] = v.set_value
        for j, s in enumerate(ins):
            body[:, :, 1 + len(outs) + j] = v.inputs[s]
        rows = np.concatenate([count, init, body.view(np.uint8).reshape(n, -1)], axis=1)
        parts.append(rows.tobytes())
    return b"".join(parts)


@dataclass
class Mlp2Result:
    """A BlockResult (codegen/verify.py) with per-output figures."""

    name: str
    vectors: int = 0
    mismatches: int = 0
    first_mismatch: dict | None = None
    max_abs_error_vs_float: float = 0.0
    max_lsb_error_vs_float: float = 0.0
    seconds: float = 0.0
    outputs: dict = field(default_factory=dict)
    clamped_share: float = 0.0
    bound_exceeded: bool = False

    def as_json(self) -> dict:
        return {
            "vectors": self.vectors, "mismatches": self.mismatches, "first_mismatch": self.first_mismatch,
            "max_abs_error_vs_float": self.max_abs_error_vs_float,
            "max_lsb_error_vs_float": self.max_lsb_error_vs_float,
            "outputs": self.outputs, "clamped_share": self.clamped_share, "bound_exceeded": self.bound_exceeded,
        }


class Mlp2Check(MlpCheck):
    """Bit-exact check of an annfw-mlp/2 model against annfw.codegen.reference.mlp, every output
    (the plan, reference and runner source as :class:`annfw.codegen.verify.MlpCheck`)."""

    runner_template = "runners/mlp2_runner.c.j2"

    def runner_context(self) -> dict:
        from .render_mlp2 import mlp2_context
        return mlp2_context(self.plan)

    def check(self, target, manifest, work: Path, n: int, seed: int, progress=None) -> Mlp2Result:
        from .bound import error_bounds
        t0 = time.perf_counter()
        res = Mlp2Result(self.name)
        exe = target.build_runner([self.runner_source(work), *manifest.sources()], [manifest.dir, Path(work)],
                                  Path(work), f"{self.name}_runner")
        sets = mlp2_vectors(self.plan, n, seed)
        raw = target.run(exe, encode_mlp2(self.plan, sets))
        outs = self.plan.outputs
        n_out = len(outs)
        got_all = np.frombuffer(raw, dtype="<i2").astype(np.int64)
        expected_total = sum(v.steps for v in sets) * n_out
        if got_all.size != expected_total:
            raise BuildError(f"runner returned {got_all.size} outputs, expected {expected_total}")
        lsb = np.array([o.lsb for o in outs])
        err_max = np.zeros(n_out)
        self.ref.count_clamps = True
        self.ref.reset_counts()
        pos = seq_base = 0
        for v in sets:
            ys, yf = self.ref.run(v.inputs, v.init, v.set_value, v.set_mask, want_float=True)
            n_seq, steps = v.shape
            got = got_all[pos:pos + v.steps * n_out].reshape(n_seq, steps, n_out)
            pos += v.steps * n_out
            res.vectors += v.steps
            bad = got != ys
            nbad = int(bad.any(axis=2).sum())
            if nbad and res.first_mismatch is None:
                q, k, j = map(int, np.argwhere(bad)[0])
                res.first_mismatch = {
                    "sequence": seq_base + q, "kind": v.kind, "step": k, "output": outs[j].name,
                    "inputs": {s: int(a[q, k]) for s, a in v.inputs.items()},
                    "set_last_output": ({o.name: int(v.set_value[q, k, i]) for i, o in enumerate(outs)}
                                        if v.set_mask[q, k] else None),
                    "expected": int(ys[q, k, j]), "got": int(got[q, k, j]),
                }
            res.mismatches += nbad
            err = np.abs(ys * lsb[None, None, :] - yf) / lsb[None, None, :]
            err_max = np.maximum(err_max, err.reshape(-1, n_out).max(axis=0))
            seq_base += n_seq
        self.ref.count_clamps = False
        clamped = np.broadcast_to(np.asarray(self.ref.clamped), (n_out,))
        bounds = error_bounds(self.plan)
        total = max(res.vectors, 1)
        for j, o in enumerate(outs):
            b = bounds[j]
            res.outputs[o.name] = {
                "max_lsb_error_vs_float": float(err_max[j]), "bound_lsb": b,
                "clamped_share": float(clamped[j]) / total,
            }
            if err_max[j] > b:
                res.bound_exceeded = True
        res.max_lsb_error_vs_float = float(err_max.max())
        res.max_abs_error_vs_float = float((err_max * lsb).max())
        res.clamped_share = float(clamped.sum()) / (total * n_out)
        res.seconds = time.perf_counter() - t0
        return res


def _bounded_v1_check():
    class MlpCheckBounded(MlpCheck):
        """The annfw-mlp/1 check of codegen/verify.py, plus the proven bound and the clamped share."""

        def check(self, target, manifest, work, n, seed, progress=None):
            from .bound import error_bounds
            self.ref.count_clamps = True
            self.ref.reset_counts()
            try:
                r = super().check(target, manifest, work, n, seed, progress)
            finally:
                self.ref.count_clamps = False
            res = Mlp2Result(**{k: getattr(r, k) for k in ("name", "vectors", "mismatches", "first_mismatch",
                                                           "max_abs_error_vs_float", "max_lsb_error_vs_float",
                                                           "seconds")})
            b = error_bounds(self.plan)[0]
            share = float(np.sum(self.ref.clamped)) / max(res.vectors, 1)
            res.outputs = {self.plan.output.name: {"max_lsb_error_vs_float": res.max_lsb_error_vs_float,
                                                   "bound_lsb": b, "clamped_share": share}}
            res.clamped_share = share
            res.bound_exceeded = res.max_lsb_error_vs_float > b
            return res

    return MlpCheckBounded


def mlp_check(plan: MlpPlan):
    """The verify check of one model's ANN block: every output bit, the float64 error of each output
    against its proven bound, the share of clamped outputs."""
    if plan.model.version >= 2:
        return Mlp2Check(plan)
    return _bounded_v1_check()(plan)


def mlp_block(plan: MlpPlan) -> dict:
    """The manifest's entry of a model's block, with the proven error bound of each output."""
    from .bound import error_bounds
    m = plan.model
    block = {"name": m.name, "kind": "mlp", "format": m.format, "files": [f"{m.name}.h", f"{m.name}.c"],
             "outputs": [o.name for o in plan.outputs],
             "error_bound_lsb": {o.name: round(b, 4) for o, b in zip(plan.outputs, error_bounds(plan))}}
    if plan.budget:     # generate --max-error (codegen/max_error.py): verify plans the model as written here
        block["max_error"] = dict(plan.budget)
    if plan.widened:
        block["widened_layers"] = list(plan.widened)
    return block


def plan_warnings(plan: MlpPlan) -> list[str]:
    """annfw-mlp/2: the model's own warnings, and every output whose range only the plan's interval
    bound (an over-approximation) exceeds: the C clamps there, though no calibration row did."""
    m = plan.model
    if m.version < 2:
        return []
    out = list(m.warnings)
    last = plan.layers[-1]
    from . import fixed
    for k, (o, n) in enumerate(zip(plan.outputs, last.neurons)):
        raw = fixed.shift(np.array([n.acc_lo, n.acc_hi]), n.shift)
        if (raw[0] < n.out_lo or raw[1] > n.out_hi) and not m.clamp_outputs:
            sg = m.signals[o.name]
            lo, hi = (raw + o.centre) * o.lsb
            src = "from the calibration rows" if not sg.declared else "declared"
            out.append(f"{m.path or m.name}: the interval bound of output {o.name} [{lo:.6g}, {hi:.6g}] (an "
                       f"over-approximation) exceeds its range [{sg.min:.6g}, {sg.max:.6g}] ({src}); the C clamps "
                       f"there, and verify reports the share of clamped outputs")
    return out
