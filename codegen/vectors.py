"""Test-vector sets and their binary encoding for the block runners."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .plan import MlpPlan, SignalFormat


@dataclass
class MlpVectors:
    """Sequences of one length each: arrays have shape (n_seq, steps)."""

    kind: str
    init: dict[str, np.ndarray]          # signal -> (n_seq,) physical int16
    inputs: dict[str, np.ndarray]        # step signal -> (n_seq, steps)
    set_mask: np.ndarray                 # (n_seq, steps) bool: overwrite y(k-1) before step k
    set_value: np.ndarray                # (n_seq, steps)

    @property
    def shape(self) -> tuple[int, int]:
        return self.set_mask.shape

    @property
    def steps(self) -> int:
        return int(np.prod(self.shape))


def _edge_values(f: SignalFormat) -> np.ndarray:
    v = {-32768, -32767, f.lo - 1, f.lo, f.lo + 1, f.centre - 1, f.centre, f.centre + 1,
         f.hi - 1, f.hi, f.hi + 1, 32766, 32767, 0, -1, 1, f.init}
    return np.array(sorted(x for x in v if -32768 <= x <= 32767), dtype=np.int64)


def _smooth(rng, f: SignalFormat, n: int, steps: int) -> np.ndarray:
    """Free-run excitation inside the declared range: held random levels and sines."""
    k = np.arange(steps)
    out = np.empty((n, steps), dtype=np.int64)
    half = n // 2
    # held levels with random switching times
    levels = rng.integers(f.lo, f.hi + 1, size=(half, steps))
    hold = rng.random((half, steps)) < 0.05
    hold[:, 0] = True
    idx = np.maximum.accumulate(np.where(hold, k[None, :], 0), axis=1)
    out[:half] = np.take_along_axis(levels, idx, axis=1)
    # sines of random frequency, amplitude and phase
    amp = rng.uniform(0.1, 1.0, (n - half, 1)) * (f.hi - f.lo) / 2
    w = rng.uniform(0.002, 0.2, (n - half, 1))
    ph = rng.uniform(0, 2 * np.pi, (n - half, 1))
    out[half:] = np.round(f.centre + amp * np.sin(w * k[None, :] + ph)).astype(np.int64)
    return np.clip(out, f.lo, f.hi)


def mlp_vectors(plan: MlpPlan, n_steps: int, seed: int) -> list[MlpVectors]:
    """Random (whole int16 range, random y(k-1) overwrites), edge and free-run sequences."""
    sets = vector_sets(np.random.default_rng(seed), n_steps, list(plan.signals.values()), plan.step_signals,
                       [plan.output])
    for v in sets:
        v.set_value = v.set_value[:, :, 0]
    return sets


def vector_sets(rng, n_steps: int, init_sigs, in_sigs, outs) -> list[MlpVectors]:
    """The random, edge and free-run sequences of ``n_steps`` steps in all (annfw-mlp/1 and /2):
    ``init`` has ``init_sigs``, ``inputs`` has ``in_sigs``, ``set_value`` is (n_seq, steps, len(outs))."""
    n_out = len(outs)
    steps_of = {"random": 64, "edge": 32, "free_run": 256}
    share = {"random": 0.4, "edge": 0.2, "free_run": 0.4}
    sets = []
    remaining = n_steps
    for kind in ("random", "edge", "free_run"):
        want = remaining if kind == "free_run" else int(round(n_steps * share[kind]))
        remaining -= want
        if want <= 0:
            continue
        steps = min(steps_of[kind], want)
        n_seq = max(1, want // steps)
        extra = want - n_seq * steps
        for n, st in ((n_seq, steps), (1 if extra else 0, extra)):
            if n == 0:
                continue
            if kind == "random":
                init = {s.name: rng.integers(-32768, 32768, n) for s in init_sigs}
                inputs = {s.name: rng.integers(-32768, 32768, (n, st)) for s in in_sigs}
                mask = rng.random((n, st)) < 0.5
                val = rng.integers(-32768, 32768, (n, st, n_out))
            elif kind == "edge":
                init = {s.name: rng.choice(_edge_values(s), n) for s in init_sigs}
                inputs = {s.name: rng.choice(_edge_values(s), (n, st)) for s in in_sigs}
                mask = rng.random((n, st)) < 0.3
                val = np.stack([rng.choice(_edge_values(o), (n, st)) for o in outs], axis=2)
            else:
                init = {s.name: np.where(rng.random(n) < 0.5, s.init, rng.integers(s.lo, s.hi + 1, n)) for s in init_sigs}
                inputs = {s.name: _smooth(rng, s, n, st) for s in in_sigs}
                mask = np.zeros((n, st), dtype=bool)
                val = np.zeros((n, st, n_out), dtype=np.int64)
            sets.append(MlpVectors(kind, init, inputs, mask, val))
    return sets


def encode_mlp(plan: MlpPlan, sets: list[MlpVectors]) -> bytes:
    """The runner's stdin (see firmware_templates/runners/mlp_runner.c.j2)."""
    sigs = list(plan.signals)
    step_sigs = [s.name for s in plan.step_signals]
    parts = [b"AFV1", np.array([sum(v.shape[0] for v in sets)], dtype="<i4").tobytes()]
    for v in sets:
        n, steps = v.shape
        count = np.full((n, 1), steps, dtype="<i4").view(np.uint8).reshape(n, 4)
        init = np.stack([v.init[s] for s in sigs], axis=1).astype("<i2").view(np.uint8).reshape(n, -1)
        body = np.empty((n, steps, 2 + len(step_sigs)), dtype="<i2")
        body[:, :, 0] = v.set_mask
        body[:, :, 1] = v.set_value
        for j, s in enumerate(step_sigs):
            body[:, :, 2 + j] = v.inputs[s]
        rows = np.concatenate([count, init, body.view(np.uint8).reshape(n, -1)], axis=1)
        parts.append(rows.tobytes())
    return b"".join(parts)
