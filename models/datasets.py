"""Identification data sets of Table 1 of 001, CSV I/O and min-max scaling.

The identifier maps the reference ``r`` to the angle ``y`` of the rack under
its PID loop (the paper's set-up: the upper computer sends the steering
command to the PID-controlled rack and records both).  Records are generated
on the simulated rack: the upper computer sends the command ``r(k)`` at each
recording instant k * 0.032 s ("the EPS steering input command is given by
the upper computer and at the same time the data acquisition is recorded",
001 Sec. 4.1), the 400 Hz loop holds it, and the recorder samples the angle
``y(k)`` as the latest 400 Hz measurement at that instant (0.032 s is 12.8
loop periods, so the two clocks drift against each other).  ``y(k)`` is read
before ``r(k)`` can act.

Records (Table 1; the paper shows but does not give the signal shapes, so the
levels and periods are annfw's choice, written down here):

=========== ============ ======= =========================================================
name        duration [s] samples reference
=========== ============ ======= =========================================================
train       63.42        1982    step variations: levels U(-35, 35) deg held U(1.0, 3.5) s,
                                 with +/-35 deg visited (so the range covers the tests)
validation  38.08        1190    step variations, same law, another draw
sine        56.77        1774    25 deg sine at 0.1 Hz
square      79.65        2489    +/-25 deg square, period 6 s
triangle    59.81        1869    +/-25 deg triangle, period 8 s
=========== ============ ======= =========================================================

Everything random derives from :data:`SEED` (``numpy.random.default_rng``).

CSV format (physical units; comment lines first)::

    # annfw identification record: sine
    # sample_time_s=0.032
    time_s,r_deg,y_deg
    0.000000,0.000000,0.000000
    ...

:func:`read_record` accepts users' own recordings in this format and names the
file, line and column of anything wrong.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from annfw.errors import InputError

from .training.model_io import Range

SEED = 20250401
SAMPLE_TIME_S = 0.032
LOOP_TIME_S = 0.0025
TABLE1 = {  # name: (samples, remark)
    "train": (1982, "step variations, training"),
    "validation": (1190, "step variations-2, validation"),
    "sine": (1774, "sine wave, test"),
    "square": (2489, "square wave, test"),
    "triangle": (1869, "triangular wave, test"),
}
TEST_RECORDS = ("sine", "square", "triangle")
COLUMNS = ("time_s", "r_deg", "y_deg")
DATA_DIR = Path(__file__).resolve().parent / "data"

# a closed-loop simulator: reference at LOOP_TIME_S -> angle at LOOP_TIME_S (deg)
LoopSim = Callable[[np.ndarray], np.ndarray]


@dataclass
class Record:
    """One identification record in physical units."""

    name: str
    sample_time_s: float
    t: np.ndarray
    r: np.ndarray
    y: np.ndarray
    meta: dict[str, str] = field(default_factory=dict)

    def signals(self) -> dict[str, np.ndarray]:
        return {"r": self.r, "y": self.y}

    def __len__(self) -> int:
        return int(self.t.size)


# -- references ---------------------------------------------------------------
def _steps(n: int, rng: np.random.Generator, amp: float = 35.0) -> np.ndarray:
    """Step variations on the 0.032 s grid; levels U(-amp, amp), holds U(1.0, 3.5) s."""
    r = np.empty(n)
    i = 0
    k = 0
    forced = [amp, -amp]
    while i < n:
        hold = int(round(rng.uniform(1.0, 3.5) / SAMPLE_TIME_S))
        level = forced.pop(0) if k in (2, 5) and forced else rng.uniform(-amp, amp)
        r[i:i + hold] = level if k > 0 else 0.0
        i += hold
        k += 1
    return r


STEP_AMP_DEG = 35.0   # step levels U(-a, a), +/-a forced
TEST_AMP_DEG = 25.0   # peak of the sine, square and triangle tests


def reference(name: str, n_samples: int, rng: np.random.Generator, *,
              step_amp: float = STEP_AMP_DEG, test_amp: float = TEST_AMP_DEG) -> np.ndarray:
    """The reference (deg) at the record's sample instants k * 0.032 s.

    The upper computer sends the command when it records (001 Sec. 4.1), so the
    loop sees it held between sample instants (:func:`hold_to_loop`).
    """
    t = np.arange(n_samples) * SAMPLE_TIME_S
    if name in ("train", "validation"):
        return _steps(n_samples, rng, step_amp)
    if name == "sine":
        return test_amp * np.sin(2 * np.pi * 0.1 * t)
    if name == "square":
        return test_amp * np.where((t % 6.0) < 3.0, 1.0, -1.0) * (t >= 0.5)
    if name == "triangle":
        ph = (t / 8.0) % 1.0
        return test_amp * np.where(ph < 0.25, 4 * ph, np.where(ph < 0.75, 2 - 4 * ph, 4 * ph - 4))
    raise ValueError(f"unknown record {name!r}")


def hold_to_loop(r_samples: np.ndarray) -> np.ndarray:
    """The 400 Hz reference: at tick j (j * 2.5 ms) the latest command sent at a sample instant."""
    n = len(r_samples)
    n_loop = int(math.floor((n - 1) * SAMPLE_TIME_S / LOOP_TIME_S + 1e-9)) + 1
    k = np.floor(np.arange(n_loop) * LOOP_TIME_S / SAMPLE_TIME_S + 1e-9).astype(int)
    return np.asarray(r_samples)[k]


def resample(x_loop: np.ndarray, n_samples: int) -> np.ndarray:
    """Recorder sampling: the latest loop value at each k * 0.032 s."""
    idx = np.floor(np.arange(n_samples) * SAMPLE_TIME_S / LOOP_TIME_S + 1e-9).astype(int)
    return np.asarray(x_loop)[idx]


def default_loop() -> LoopSim:
    """The simulated rack (fast path, nominal) under the paper's float PID: r -> measured angle."""
    from .closed_loop import run_closed_loop
    from .eps_rack import EpsRack
    from .pid_float import PidFloat
    from .training.loop import default_params

    def loop(r: np.ndarray) -> np.ndarray:
        return run_closed_loop(EpsRack(default_params()), PidFloat(), r, fs=1.0 / LOOP_TIME_S).y_meas

    return loop


RACKS = ("shipped", "lag-variant", "rate-variant")


def rack_loop(rack: str = "shipped") -> LoopSim:
    """The PID loop of a rack: the shipped one (:func:`default_loop`) or a variant of models/calibrate.py.

    ``lag-variant``: the paper's PID limited to +-1.05 V (it holds only about +-11 deg, so the larger
    steps stall); ``rate-variant``: the reference rate-limited, the PID at +-12 V.
    """
    if rack == "shipped":
        return default_loop()
    from .calibrate import lag_variant, rate_variant
    from .closed_loop import run_closed_loop
    from .eps_rack import EpsRack

    variants = {"lag-variant": lag_variant, "rate-variant": rate_variant}
    if rack not in variants:
        raise ValueError(f"rack must be one of {', '.join(RACKS)}, not {rack!r}")
    params = variants[rack]()[0]

    def loop(r: np.ndarray) -> np.ndarray:
        return run_closed_loop(EpsRack(params), variants[rack]()[1], r, fs=1.0 / LOOP_TIME_S).y_meas

    return loop


def generate(loop: LoopSim | None = None, seed: int = SEED,
             names: tuple[str, ...] = tuple(TABLE1), *, step_amp: float = STEP_AMP_DEG,
             test_amp: float = TEST_AMP_DEG) -> dict[str, Record]:
    """Generate the Table 1 records by running ``loop`` on each reference."""
    loop = loop or default_loop()
    rng = np.random.default_rng(seed)
    out = {}
    for name in TABLE1:  # fixed order so each record's draw does not depend on ``names``
        n = TABLE1[name][0]
        r = reference(name, n, rng, step_amp=step_amp, test_amp=test_amp)
        if name not in names:
            continue
        y_loop = np.asarray(loop(hold_to_loop(r)), dtype=float)
        out[name] = Record(name, SAMPLE_TIME_S, np.arange(n) * SAMPLE_TIME_S,
                           r, resample(y_loop, n),
                           {"source": "annfw simulated EPS rack, PID loop", "seed": str(seed),
                            "step_amp_deg": f"{step_amp:g}", "test_amp_deg": f"{test_amp:g}",
                            "remark": TABLE1[name][1]})
    return out


# -- CSV --------------------------------------------------------------------------
def write_record(rec: Record, path: str | Path) -> None:
    buf = io.StringIO()
    buf.write(f"# annfw identification record: {rec.name}\n")
    buf.write(f"# sample_time_s={rec.sample_time_s:g}\n")
    for k, v in rec.meta.items():
        buf.write(f"# {k}={v}\n")
    buf.write(",".join(COLUMNS) + "\n")
    for t, r, y in zip(rec.t, rec.r, rec.y):
        buf.write(f"{t:.6f},{r:.6f},{y:.6f}\n")
    Path(path).write_text(buf.getvalue())


def read_record(path: str | Path, name: str | None = None, *, min_samples: int = 10) -> Record:
    """Read a record CSV; raises :class:`InputError` naming file, line and column."""
    p = Path(path)
    f = str(p)
    try:
        text = p.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f, None, f"cannot read record: {exc}") from None
    meta: dict[str, str] = {}
    header: list[str] | None = None
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s:
            continue
        if s.startswith("#"):
            body = s[1:].strip()
            if "=" in body and header is None:
                k, v = body.split("=", 1)
                meta[k.strip()] = v.strip()
            continue
        cells = next(csv.reader([s]))
        if header is None:
            header = [c.strip() for c in cells]
            if tuple(header) != COLUMNS:
                raise InputError(f, f"line {lineno}", f"expected the header {','.join(COLUMNS)}, "
                                 f"got {','.join(header)}")
            continue
        if len(cells) != len(COLUMNS):
            raise InputError(f, f"line {lineno}", f"expected {len(COLUMNS)} values, got {len(cells)}")
        row = []
        for c, (col, cell) in enumerate(zip(COLUMNS, cells), start=1):
            try:
                v = float(cell)
            except ValueError:
                v = math.nan
            if not math.isfinite(v):
                raise InputError(f, f"line {lineno}, column {c} ({col})",
                                 f"expected a finite number, got {cell.strip()!r}")
            row.append(v)
        rows.append(row)
    if "sample_time_s" not in meta:
        raise InputError(f, "header", "expected a comment line '# sample_time_s=<seconds>' before the column header")
    try:
        ts = float(meta["sample_time_s"])
    except ValueError:
        ts = math.nan
    if not (math.isfinite(ts) and ts > 0):
        raise InputError(f, "sample_time_s", f"expected a positive number, got {meta['sample_time_s']!r}")
    if header is None:
        raise InputError(f, None, f"expected a header line {','.join(COLUMNS)}")
    if len(rows) < min_samples:
        raise InputError(f, None, f"expected at least {min_samples} samples, got {len(rows)}")
    a = np.array(rows)
    dt = np.diff(a[:, 0])
    bad = np.flatnonzero(np.abs(dt - ts) > 0.01 * ts + 2e-6)
    if bad.size:
        i = int(bad[0]) + 1
        lineno = _data_line(text, i)
        raise InputError(f, f"line {lineno}, column 1 (time_s)",
                         f"expected uniform sampling every {ts:g} s, got a step of {dt[i - 1]:g} s")
    return Record(name or meta.get("name") or p.stem, ts, a[:, 0], a[:, 1], a[:, 2], meta)


def _data_line(text: str, k: int) -> int:
    """Line number of the k-th (0-based) data row."""
    seen = -1
    past_header = False
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        if not past_header:
            past_header = True
            continue
        seen += 1
        if seen == k:
            return lineno
    return 0


def write_all(records: Mapping[str, Record], directory: str | Path = DATA_DIR) -> list[Path]:
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, rec in records.items():
        p = d / f"eps_{name}.csv"
        write_record(rec, p)
        paths.append(p)
    return paths


def read_all(directory: str | Path = DATA_DIR, names: tuple[str, ...] = tuple(TABLE1)) -> dict[str, Record]:
    d = Path(directory)
    return {n: read_record(d / f"eps_{n}.csv", n) for n in names}


# -- scaling --------------------------------------------------------------------
def scaling_ranges(train: Record) -> dict[str, Range]:
    """Eq. (20) ranges, computed once from the training record only."""
    return {"r": Range.of(train.r, "deg"), "y": Range.of(train.y, "deg")}


def scaled(rec: Record, ranges: Mapping[str, Range]) -> dict[str, np.ndarray]:
    """The record's signals scaled with the given (training) ranges."""
    return {"r": ranges["r"].scale(rec.r), "y": ranges["y"].scale(rec.y)}
