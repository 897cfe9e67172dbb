"""The ``hall`` block: Hall code -> sector map in front of the six-step drive.

Reference: :class:`annfw.codegen.reference.six_step.HallReference`; C: firmware_templates/hall.{h,c}.j2
(calls six_step_drive() of the six_step block, so a hall build also links six_step.c); runner:
firmware_templates/runners/hall_runner.c.j2.  Invalid codes 0 and 7 (and any code that the map
leaves out) coast and raise a sticky fault flag.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from annfw.errors import InputError
from ..reference.six_step import HALL_FIELDS, NO_SECTOR, HallReference
from . import build_and_run, check_size, render_block
from . import six_step as six

NAME = "hall"
# Hall A/B/C = bits 0/1/2 of the code.  Sensors 120 electrical degrees apart whose edges fall on the
# sector boundaries: A high on [-150, 30), B on [-30, 150), C on [90, 270) electrical degrees from the
# alignment position.  Sector s -> code: 0:3 1:2 2:6 3:4 4:5 5:1.
DEFAULT_CODE_TO_SECTOR = (None, 5, 1, 0, 3, 4, 2, None)


def hall_code_at(theta_deg) -> np.ndarray:
    """The code the default sensor placement reads at an electrical angle (for tests and models)."""
    t = np.asarray(theta_deg, dtype=float) % 360.0
    a = ((t >= 210.0) | (t < 30.0)).astype(np.int64)
    b = ((t >= 330.0) | (t < 150.0)).astype(np.int64)
    c = ((t >= 90.0) & (t < 270.0)).astype(np.int64)
    return a | (b << 1) | (c << 2)


@dataclass(frozen=True)
class HallParams:
    """code_to_sector[code] is the sector (0..5) of each Hall code 0..7, or None for an invalid code.
    The six valid codes must map one-to-one onto the six sectors; 0 and 7 must be invalid."""

    code_to_sector: tuple = DEFAULT_CODE_TO_SECTOR

    def __post_init__(self):
        m = tuple(self.code_to_sector)
        if len(m) != 8 or m[0] is not None or m[7] is not None:
            raise InputError("hall parameters", "code_to_sector", "expected 8 entries with codes 0 and 7 invalid")
        valid = [s for s in m if s is not None]
        if sorted(valid) != list(range(6)):
            raise InputError("hall parameters", "code_to_sector",
                             f"expected the six valid codes to map one-to-one onto sectors 0..5, got {m}")

    def constants(self) -> SimpleNamespace:
        arr = np.array([NO_SECTOR if s is None else s for s in self.code_to_sector], dtype=np.int64)
        return SimpleNamespace(sector_of_code=arr)


def context(params: HallParams) -> dict:
    return {"map": [int(v) for v in params.constants().sector_of_code], "name": NAME}


def render(params: HallParams, six_params: six.SixStepParams | None = None) -> dict[str, tuple[str, str]]:
    """hall.h and hall.c; with ``six_params`` also the six_step files it calls."""
    ctx = context(params)
    files = render_block("hall", ctx)
    if six_params is not None:
        files.update(six.render(six_params))
    return files


def hall_vectors(params: HallParams, six_params: six.SixStepParams, n_steps: int, seed: int,
                 seq_len: int = 256) -> list[six.SixStepVectors]:
    """Rotations in both directions through the valid codes, with invalid codes 0 and 7 (and > 7)
    inserted, brake/fault flags, fault clears, command extremes, zero and sign changes; plus an
    exhaustive grid of every code x command edge x flags."""
    rng = np.random.default_rng(seed)
    k6 = six_params.constants()
    km = params.constants()
    order = [int(np.flatnonzero(km.sector_of_code == s)[0]) for s in range(6)]   # code of each sector
    cmds = six._cmd_edges(k6)
    sets = []
    g = np.stack(np.meshgrid(np.arange(9), cmds, np.array([0, 1, 2, 4, 7, 0x4000])), -1).reshape(-1, 3)
    g = g[rng.permutation(len(g))][: max(1, n_steps // 5)]
    st = min(seq_len, len(g))
    n = len(g) // st
    if n:
        gg = g[: n * st].reshape(n, st, 3)
        sets.append(six.SixStepVectors("grid", gg[..., 0], gg[..., 1], gg[..., 2] | 0x8000))
    rest = n_steps - sum(v.steps for v in sets)
    while rest > 0:
        st = min(seq_len, rest)
        n = max(1, rest // st)
        rest -= n * st
        speed = rng.choice(np.array([0.05, 0.3, 1.0, -0.05, -0.3, -1.0]), (n, 1))
        pos = np.floor(rng.uniform(0, 6, (n, 1)) + speed * np.arange(st)[None, :]).astype(np.int64) % 6
        code = np.array(order)[pos]
        bad = rng.random((n, st)) < rng.choice(np.array([0.0, 0.01, 0.1]), (n, 1))
        code = np.where(bad, rng.choice(np.array([0, 7, 0, 7, 8, 255]), (n, st)), code)
        base = rng.choice(cmds, (n, 1))
        flip = np.cumsum(rng.random((n, st)) < 0.03, axis=1) % 2
        cmd = np.where(flip == 1, -base, base)
        cmd = np.where(rng.random((n, st)) < 0.3, rng.integers(-32768, 32768, (n, st)), cmd)
        cmd = np.clip(cmd, -32768, 32767)
        ev = rng.random((n, st))
        flags = np.where(ev < 0.01, 4, np.where(ev < 0.015, 1, np.where(ev < 0.03, 0x4000, 0)))
        flags[:, 0] |= 0x8000
        sets.append(six.SixStepVectors("rotate", code, cmd, flags))
    return sets


OUT_DTYPE = np.dtype(six.OUT_DTYPE.descr + [("fault", "<u2"), ("invalid_count", "<u2")])


class HallCheck:
    """Bit-exact check of the hall block (with the six_step drive it calls)."""

    name = NAME

    def __init__(self, params: HallParams, six_params: six.SixStepParams):
        self.params = params
        self.six_params = six_params
        self.ref = HallReference(params, six_params)

    def check(self, target, manifest, work: Path, n: int, seed: int, progress=None):
        from ..verify import BlockResult
        t0 = time.perf_counter()
        res = BlockResult(self.name)
        sets = hall_vectors(self.params, self.six_params, n, seed)
        raw = build_and_run(target, manifest, work, "runners/hall_runner.c.j2", context(self.params),
                            "hall_runner", six.encode(sets, b"AFH1"))
        check_size(raw, sum(v.steps for v in sets) * OUT_DTYPE.itemsize, "hall")
        six.compare(lambda v: self.ref.run(v.elec, v.cmd, v.flags), sets, six.decode(raw, OUT_DTYPE),
                    HALL_FIELDS, res, input_names=("code", "cmd", "flags"))
        res.seconds = time.perf_counter() - t0
        return res
