"""Bit-exact Python reference of the ``mlp`` block (firmware_templates/mlp.*.j2).

Vectorised over a batch of independent instances: every array has the batch
on axis 0.  Integer semantics come from :mod:`annfw.codegen.fixed`; the numbers come
from the :class:`annfw.codegen.plan.MlpPlan`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import fixed
from ..plan import MlpPlan


@dataclass
class LayerArrays:
    W: np.ndarray        # (n_out, n_in) int64
    B: np.ndarray        # (n_out,)
    shift: np.ndarray    # (n_out,)
    lo: np.ndarray
    hi: np.ndarray
    tanh: bool
    act: str = "linear"          # the activation of a hidden layer ("linear" for the output layer)
    alpha_q: int | None = None   # leaky_relu
    widened: bool = False        # the Q30 tanh / sigmoid (codegen/tanh_q30.py)

    def activate(self, pre: np.ndarray) -> np.ndarray:
        if self.widened:
            return fixed.tanh_q20_q30(pre) if self.tanh else fixed.sigmoid_q19_q30(pre)
        if self.tanh:
            return fixed.tanh_q16_q15(pre)
        if self.act == "sigmoid":
            return fixed.sigmoid_q15_q15(pre)
        if self.act == "leaky_relu":
            return fixed.leaky_q15(pre, self.alpha_q)
        return pre               # linear; relu and clip are the clamp to [lo, hi]


class MlpReference:
    """Integer step of an MLP model, plus the float64 network on the same inputs."""

    def __init__(self, plan: MlpPlan):
        self.plan = plan
        self.model = plan.model
        self.layers = []
        for lp in plan.layers:
            self.layers.append(LayerArrays(
                np.array([n.weights for n in lp.neurons], dtype=np.int64),
                np.array([n.bias for n in lp.neurons], dtype=np.int64),
                np.array([n.shift for n in lp.neurons], dtype=np.int64),
                np.array([n.out_lo for n in lp.neurons], dtype=np.int64),
                np.array([n.out_hi for n in lp.neurons], dtype=np.int64),
                lp.activation == "tanh" and not lp.is_output,
                lp.activation if not lp.is_output else "linear",
                lp.alpha_q,
                lp.widened and not lp.is_output,
            ))
        self.hist_signals = [s for s, f in plan.signals.items() if f.history > 0]
        self.outputs = list(self.model.output_signals)
        self.v2 = self.model.version >= 2
        self.count_clamps = False    # count the outputs that their range clamps (verify's clamped share)
        self.clamped = 0             # per output (an array once counted), since the last reset_counts()
        self.counted = 0             # steps counted

    def reset_counts(self) -> None:
        self.clamped = self.counted = 0

    # --- state -----------------------------------------------------------
    def init_state(self, batch: int, values: dict[str, np.ndarray] | None = None) -> dict[str, np.ndarray]:
        """Delay lines (centred integers), every entry set to the physical value given (default 0), clamped."""
        state = {}
        for s in self.hist_signals:
            f = self.plan.signals[s]
            v = np.full(batch, f.init, dtype=np.int64) if values is None or s not in values \
                else fixed.clamp(values[s], f.lo, f.hi)
            state[s] = np.repeat((v - f.centre)[:, None], f.history, axis=1)
        return state

    def set_last_output(self, state: dict[str, np.ndarray], y: np.ndarray, mask: np.ndarray | None = None) -> None:
        """Overwrite y(k-1) with a measured/applied value (physical int16), where ``mask`` is true."""
        out = self.model.output
        if out not in state:
            return
        f = self.plan.signals[out]
        v = fixed.clamp(y, f.lo, f.hi) - f.centre
        if mask is None:
            state[out][:, 0] = v
        else:
            state[out][:, 0] = np.where(mask, v, state[out][:, 0])

    def set_last_outputs(self, state: dict[str, np.ndarray], y: np.ndarray, mask: np.ndarray | None = None) -> None:
        """annfw-mlp/2: overwrite y(k-1) of every fed-back output with y[:, k] (physical int16)."""
        for k, o in enumerate(self.outputs):
            if o not in state:
                continue
            f = self.plan.signals[o]
            v = fixed.clamp(y[:, k], f.lo, f.hi) - f.centre
            state[o][:, 0] = v if mask is None else np.where(mask, v, state[o][:, 0])

    # --- step ------------------------------------------------------------
    def _input_matrix(self, state, cur):
        cols = []
        for inp in self.model.inputs:
            cols.append(cur[inp.signal] if inp.lag == 0 else state[inp.signal][:, inp.lag - 1])
        return np.stack(cols, axis=1)

    def step(self, state: dict[str, np.ndarray], inputs: dict[str, np.ndarray],
             want_float: bool = False, trace: list | None = None):
        """One sample period.  ``inputs`` maps every non-output signal to physical int16 values.

        Returns the output (physical int16, as int64 array), or (output, float64 output in
        physical units) with ``want_float``.  ``trace`` collects (acc, pre, post) per layer.
        """
        cur = {}
        for s in (self.model.input_signals if self.v2 else self.model.step_signals):
            f = self.plan.signals[s]
            cur[s] = fixed.clamp(inputs[s], f.lo, f.hi) - f.centre
        x = self._input_matrix(state, cur)
        yf = self.float_output(x) if want_float else None
        last = len(self.layers) - 1
        for li, la in enumerate(self.layers):
            acc = x @ la.W.T + la.B[None, :]
            raw = fixed.shift(acc, la.shift[None, :])
            pre = fixed.clamp(raw, la.lo[None, :], la.hi[None, :])
            post = la.activate(pre)
            if li == last and self.count_clamps:
                self.clamped = self.clamped + np.count_nonzero(raw != pre, axis=0)
                self.counted += raw.shape[0]
            if trace is not None:
                trace.append((acc, pre, post))
            x = post
        if self.v2:
            d_outs = {o: x[:, k] for k, o in enumerate(self.outputs)}
            y = x + np.array([self.plan.signals[o].centre for o in self.outputs], dtype=np.int64)[None, :]
        else:
            d_outs = {self.model.output: x[:, 0]}
            y = x[:, 0] + self.plan.output.centre
        # shift delay lines: newest first
        for s in self.hist_signals:
            new = d_outs[s] if s in d_outs else cur[s]
            h = state[s]
            h[:, 1:] = h[:, :-1].copy()
            h[:, 0] = new
        return (y, yf) if want_float else y

    def float_output(self, x_centred: np.ndarray) -> np.ndarray:
        """The float64 network of the model on the given centred integer inputs (physical output, clamped).
        annfw-mlp/2: (batch, n_outputs), each clipped to its range."""
        m = self.model
        if self.v2:
            return self._float_outputs_v2(x_centred)
        cols = []
        for j, inp in enumerate(m.inputs):
            f = self.plan.signals[inp.signal]
            real = (x_centred[:, j] + f.centre) * f.lsb
            cols.append(m.signals[inp.signal].normalise(real))
        a = np.stack(cols, axis=1)
        for layer in m.layers:
            a = a @ np.array(layer.weights).T
            if layer.bias is not None:
                a = a + np.array(layer.bias)[None, :]
            if layer.activation == "tanh":
                a = np.tanh(a)
        sig = m.signals[m.output]
        return np.clip(sig.denormalise(a[:, 0]), sig.min, sig.max)

    def _float_outputs_v2(self, x_centred: np.ndarray) -> np.ndarray:
        from annfw.models.model_v2 import forward_normalised
        m = self.model
        cols = []
        for j, inp in enumerate(m.inputs):
            f = self.plan.signals[inp.signal]
            cols.append(m.signals[inp.signal].normalise((x_centred[:, j] + f.centre) * f.lsb))
        yn = forward_normalised(m, np.stack(cols, axis=1))
        out = np.empty_like(yn)
        for k, o in enumerate(self.outputs):
            sg = m.signals[o]
            out[:, k] = np.clip(sg.denormalise(yn[:, k]), sg.min, sg.max)
        return out

    def run(self, inputs: dict[str, np.ndarray], init: dict[str, np.ndarray] | None = None,
            set_out: np.ndarray | None = None, set_mask: np.ndarray | None = None, want_float: bool = False):
        """Run sequences: ``inputs[s]`` has shape (batch, steps).  Returns (batch, steps) outputs
        (and float outputs).  ``set_out``/``set_mask`` (batch, steps) overwrite y(k-1) before step k."""
        first = next(iter(inputs.values())) if inputs else set_out
        batch, steps = first.shape[:2]
        st = self.init_state(batch, init)
        shape = (batch, steps, len(self.outputs)) if self.v2 else (batch, steps)
        ys = np.empty(shape, dtype=np.int64)
        yfs = np.empty(shape) if want_float else None
        for k in range(steps):
            if set_out is not None and self.v2:
                self.set_last_outputs(st, set_out[:, k], None if set_mask is None else set_mask[:, k])
            elif set_out is not None:
                self.set_last_output(st, set_out[:, k], None if set_mask is None else set_mask[:, k])
            r = self.step(st, {s: v[:, k] for s, v in inputs.items()}, want_float=want_float)
            if want_float:
                ys[:, k], yfs[:, k] = r
            else:
                ys[:, k] = r
        return (ys, yfs) if want_float else ys
