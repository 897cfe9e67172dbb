"""Shared test helpers."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
SHIPPED_IDENTIFIER = ROOT / "models" / "eps_identifier_5-5-1.json"


def annfw(*args: str, cwd: Path | None = None, env: dict | None = None) -> subprocess.CompletedProcess:
    """Run the annfw command line in a subprocess."""
    return subprocess.run([sys.executable, "-m", "annfw.cli", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd or ROOT, env=env)


def random_model_doc(rng: np.random.Generator, name: str = "rnd", hidden: list[int] | None = None,
                     acts: list[str] | None = None, bias: bool = True, scale: float = 1.0,
                     ranges: dict[str, tuple[float, float]] | None = None, lags=(0, 1, 2), out_lags=(1, 2)) -> dict:
    """A random annfw-mlp/1 document: inputs u at the given lags and y at lags 1..2, output y."""
    hidden = hidden if hidden is not None else [int(rng.integers(1, 11))]
    acts = acts or ["tanh"] * len(hidden) + ["linear"]
    ranges = ranges or {"u": (-10.0, 10.0), "y": (-46.0, 46.0)}
    inputs = [{"signal": "u", "lag": l} for l in lags] + [{"signal": "y", "lag": l} for l in out_lags]
    sizes = [len(inputs), *hidden, 1]
    layers = []
    for i in range(len(sizes) - 1):
        w = rng.standard_normal((sizes[i + 1], sizes[i])) * scale / np.sqrt(sizes[i])
        b = (rng.standard_normal(sizes[i + 1]) * 0.3 * scale).tolist() if bias else None
        layers.append({"activation": acts[i], "weights": w.tolist(), "bias": b})
    return {"format": "annfw-mlp/1", "name": name, "sample_time_s": 0.0025,
            "signals": {s: {"min": lo, "max": hi, "unit": "x"} for s, (lo, hi) in ranges.items()},
            "inputs": inputs, "output": "y", "layers": layers}


def write_json(path: Path, doc: dict) -> Path:
    path.write_text(json.dumps(doc, indent=1))
    return path


@pytest.fixture
def have_arm_gcc() -> str:
    cc = shutil.which("arm-none-eabi-gcc")
    if not cc:
        pytest.skip("arm-none-eabi-gcc not installed (scripts/bootstrap.sh installs it)")
    return cc
