"""Writing and reading ``annfw-mlp/1`` model files for the trained networks.

A :class:`NarxModel` bundles an :class:`~.mlp.Mlp` (in scaled units), the
per-signal min-max ranges of eq. (20) and the regressors.  Calling it maps
physical-unit regressor rows to the physical-unit output, so it plugs into
:mod:`annfw.models.fit` directly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .mlp import Mlp

FORMAT = "annfw-mlp/1"


@dataclass(frozen=True)
class Range:
    """Min-max scaling to [-1, 1], eq. (20) of 001."""

    min: float
    max: float
    unit: str = ""

    def scale(self, x: np.ndarray) -> np.ndarray:
        return (np.asarray(x, dtype=float) - (self.max + self.min) / 2) / ((self.max - self.min) / 2)

    def unscale(self, xn: np.ndarray) -> np.ndarray:
        return np.asarray(xn, dtype=float) * ((self.max - self.min) / 2) + (self.max + self.min) / 2

    @classmethod
    def of(cls, x: np.ndarray, unit: str = "") -> "Range":
        """Range of the data; a constant signal gets a unit-wide range around its value."""
        lo, hi = float(np.min(x)), float(np.max(x))
        if hi - lo < 1e-9 * max(1.0, abs(lo), abs(hi)):
            lo, hi = lo - 0.5, hi + 0.5
        return cls(lo, hi, unit)


@dataclass
class NarxModel:
    """A trained network with its scaling: ``output = net(scaled regressors)``."""

    name: str
    net: Mlp
    ranges: dict[str, Range]
    regressors: list[tuple[str, int]]
    output: str
    sample_time_s: float
    description: str = ""
    metadata: dict[str, Any] = field(default_factory=dict)

    def scale_rows(self, x: np.ndarray) -> np.ndarray:
        x = np.atleast_2d(np.asarray(x, dtype=float))
        cols = [self.ranges[s].scale(x[:, i]) for i, (s, _) in enumerate(self.regressors)]
        return np.column_stack(cols)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        return self.ranges[self.output].unscale(self.net(self.scale_rows(x)))

    def scaled_signals(self, signals: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {s: self.ranges[s].scale(v) for s, v in signals.items() if s in self.ranges}

    def to_json(self) -> dict[str, Any]:
        net = self.net
        hidden = {"activation": "tanh", "weights": net.w1.tolist(),
                  "bias": None if net.b1 is None else net.b1.tolist()}
        out = {"activation": "linear", "weights": [net.w2.tolist()],
               "bias": None if net.b2 is None else [float(net.b2)]}
        return {
            "format": FORMAT, "name": self.name, "sample_time_s": self.sample_time_s,
            "description": self.description, "metadata": _finite(self.metadata),
            "signals": {s: {"min": r.min, "max": r.max, "unit": r.unit} for s, r in self.ranges.items()},
            "inputs": [{"signal": s, "lag": int(lag)} for s, lag in self.regressors],
            "output": self.output,
            "layers": [hidden, out],
        }

    def save(self, path: str | Path) -> None:
        """Write the model file, whole or not at all (a full disk: InputError, the old file kept)."""
        from annfw.files import write_files_atomic

        p = Path(path)
        write_files_atomic(p.parent, {p.name: json.dumps(self.to_json(), indent=2) + "\n"}, field=None)


def _finite(obj: Any) -> Any:
    """JSON-safe copy: NaN/inf become null (the loader rejects non-finite numbers)."""
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return float(obj) if np.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def load_narx(path: str | Path) -> NarxModel:
    """Load a 2-layer (tanh, linear) model file through :func:`annfw.models.model_file.load_model`."""
    from annfw.errors import InputError
    from annfw.models.model_file import load_model

    m = load_model(path)
    if len(m.layers) != 2 or m.layers[0].activation != "tanh" or m.layers[1].activation != "linear":
        raise InputError(str(path), "layers", "expected two layers: tanh hidden, linear output")
    l1, l2 = m.layers
    net = Mlp(np.array(l1.weights, dtype=float), np.array(l2.weights[0], dtype=float),
              None if l1.bias is None else np.array(l1.bias, dtype=float),
              None if l2.bias is None else float(l2.bias[0]))
    ranges = {s.name: Range(s.min, s.max, s.unit) for s in m.signals.values()}
    return NarxModel(m.name, net, ranges, [(i.signal, i.lag) for i in m.inputs], m.output,
                     m.sample_time_s, m.description, dict(m.metadata))
