"""Closed-loop evaluation of a controller on the simulated EPS rack at 400 Hz.

Timing of one sample ``k`` (``t_k = k / fs``), as in the firmware's control
interrupt: the encoder counter is latched at ``t_k``, the controller turns
``(r_k, y_k)`` into ``u_k``, and ``u_k`` is applied from ``t_k`` to ``t_k+1``
(``extra_delay`` samples later for robustness studies).

Scenarios (issue 4): ``step:+10``, ``step:-10``, ``sine:FREQ:AMP`` (AMP is the
peak, ``sine:0.5:10`` swings +-10 deg), ``csv:FILE`` (columns ``time_s``,
``r_deg``; the reference is held between rows).  Limits (:class:`ScenarioLimits`):
angles within twice the rack's end stop (+-92 deg for the plant's defaults, +-93
on the shipped board), sines below the loop's Nyquist limit, at most
:data:`MAX_DURATION_S` (1 h) of scenario.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Protocol, Sequence

import numpy as np

from annfw.errors import InputError

from . import metrics
from .eps_rack import EpsRack, EpsRackParams, six_step_outputs

STEP_DURATION_S = 2.0

# Limits of a scenario (``annfw sim eps`` and ``annfw hil --sim``), so that a typo cannot ask for
# an absurd reference or fill memory (the reference and the record are arrays of one entry per
# control period):
MAX_DURATION_S = 3600.0     # the scenario: at most one hour (1.44 M control periods at 400 Hz)
MAX_SETTLE_S = 600.0        # the settle time before it: at most ten minutes
MAX_PERIODS = 2_000_000     # settle time and scenario together, in control periods (1 h 23 min at 400 Hz)
ANGLE_LIMIT_FACTOR = 2.0    # references up to twice the rack's end stop (past it, to test the stops)


class Controller(Protocol):
    """What the loop needs from a controller (float PID, ANN, firmware reference)."""

    def reset(self) -> None: ...

    def step(self, r_deg: float, y_meas_deg: float) -> float: ...


# (encoder count, command u in V) -> (phase states, duties); called every PWM period.
Commutation = Callable[[int, float], tuple[Sequence[int], Sequence[float]]]


def ideal_commutation(params: EpsRackParams) -> Commutation:
    """Six-step from the encoder counter, as a float reference for the firmware's table."""
    k = 2.0 * math.pi * params.pole_pairs / params.encoder_cpr
    off = math.radians(params.theta_e_offset_deg)

    def commutate(count: int, u: float):
        return six_step_outputs(k * count + off, u, params.v_bus)

    return commutate


@dataclass
class ClosedLoopResult:
    """Sampled record of one run."""

    t: np.ndarray
    r: np.ndarray
    y_meas: np.ndarray
    y_true: np.ndarray
    u: np.ndarray
    fs: float

    def step_metrics(self) -> dict[str, float]:
        """Step figures on the measured angle (the step is at t = 0, from rest at 0)."""
        return metrics.step_metrics(self.t, self.r, self.y_meas)

    def sine_metrics(self) -> dict[str, float]:
        """RMS error and cross-correlation lag on the measured angle."""
        return metrics.sine_metrics(self.t, self.r, self.y_meas)


def run_closed_loop(
    plant: EpsRack,
    controller: Controller,
    reference: Callable[[np.ndarray], np.ndarray] | Sequence[float] | np.ndarray,
    fs: float = 400.0,
    duration: float | None = None,
    *,
    extra_delay: int = 0,
    encoder_noise_counts: float = 0.0,
    seed: int = 0,
    commutation: Commutation | None = None,
) -> ClosedLoopResult:
    """Run ``controller`` on ``plant`` for ``duration`` s (or ``len(reference)`` samples).

    ``reference`` is a function of the time array (deg) or a sampled array.
    ``encoder_noise_counts`` adds seeded Gaussian noise (std, in counts, rounded
    to whole counts) to the latched counter.  ``commutation`` switches the
    plant to its six-step phase path driven by that commutation (see
    :func:`ideal_commutation`); without it the fast averaged-voltage path runs.
    """
    if callable(reference):
        if duration is None:
            raise ValueError("duration is required with a reference function")
        n = int(round(duration * fs))
        t = np.arange(n) / fs
        r = np.asarray(reference(t), dtype=float) * np.ones(n)
    else:
        r = np.asarray(reference, dtype=float).ravel()
        n = len(r) if duration is None else min(len(r), int(round(duration * fs)))
        r = r[:n]
        t = np.arange(n) / fs
    if extra_delay < 0:
        raise ValueError("extra_delay must be >= 0")
    ts = 1.0 / fs
    rng = np.random.default_rng(seed)
    noise = np.rint(rng.normal(0.0, encoder_noise_counts, n)).astype(int) if encoder_noise_counts > 0 else np.zeros(n, int)
    plant.reset()
    controller.reset()
    dpc = plant.p.deg_per_count
    y_meas = np.empty(n)
    y_true = np.empty(n)
    u = np.empty(n)
    pending = [0.0] * extra_delay
    rl = r.tolist()
    for k in range(n):
        count = plant.encoder_count + int(noise[k])
        y_true[k] = plant.steering_angle_deg
        y_meas[k] = count * dpc
        uk = float(controller.step(rl[k], y_meas[k]))
        u[k] = uk
        if extra_delay:
            pending.append(uk)
            uk = pending.pop(0)
        if commutation is None:
            plant.step_voltage(uk, ts)
        else:
            plant.run_commutated(lambda pl, uk=uk: commutation(pl.encoder_count, uk), ts)
    return ClosedLoopResult(t=t, r=r, y_meas=y_meas, y_true=y_true, u=u, fs=fs)


# ----------------------------------------------------------------- scenarios
@dataclass
class Scenario:
    """A reference signal: ``kind`` is ``step``, ``sine`` or ``csv``."""

    kind: str
    text: str
    amplitude: float = 0.0
    freq_hz: float = 0.0
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    values: np.ndarray = field(default_factory=lambda: np.zeros(0))

    @property
    def default_duration(self) -> float:
        """2 s for steps, two periods (at least 2 s) for sines, the file's span for CSV."""
        if self.kind == "step":
            return STEP_DURATION_S
        if self.kind == "sine":
            return max(STEP_DURATION_S, 2.0 / self.freq_hz)
        return float(self.times[-1])

    def reference(self, t: np.ndarray) -> np.ndarray:
        """Reference angle (deg) at the times ``t``."""
        t = np.asarray(t, dtype=float)
        if self.kind == "step":
            return np.full_like(t, self.amplitude)
        if self.kind == "sine":
            return self.amplitude * np.sin(2.0 * np.pi * self.freq_hz * t)
        idx = np.searchsorted(self.times, t, side="right") - 1
        return self.values[np.clip(idx, 0, len(self.values) - 1)]

    def metrics(self, result: ClosedLoopResult) -> dict[str, float]:
        """Step figures for steps, RMS error and lag for everything else."""
        return result.step_metrics() if self.kind == "step" else result.sine_metrics()


@dataclass(frozen=True)
class ScenarioLimits:
    """What a scenario may ask of the rack and the loop.

    ``travel_deg``: the rack's end stop (the board's steering limit plus its
    ``home_stop_offset_deg``; 46 deg for the plant's defaults); step angles, sine
    peaks and CSV references are allowed up to ``ANGLE_LIMIT_FACTOR`` times that
    (a reference past the stops tests them).  ``loop_hz``: the control loop rate;
    a sine must stay below its Nyquist limit ``loop_hz / 2``."""

    travel_deg: float = 46.0
    loop_hz: float = 400.0

    @property
    def max_angle_deg(self) -> float:
        return ANGLE_LIMIT_FACTOR * self.travel_deg

    @property
    def nyquist_hz(self) -> float:
        return self.loop_hz / 2.0

    @classmethod
    def for_board(cls, board) -> "ScenarioLimits":
        """The limits of a board's rack (``annfw.models.board.Board``)."""
        return cls(max(-board.steer_min_deg, board.steer_max_deg) + board.home_stop_offset_deg, board.loop_hz)

    def angle(self, x: float, what: str, scenario: str) -> float:
        if abs(x) > self.max_angle_deg:
            raise InputError(None, "--scenario", f"{what} must be within +-{self.max_angle_deg:g} deg (twice the "
                                                 f"rack's end stop at {self.travel_deg:g} deg), got {scenario!r}")
        return x


def scenario_duration(sc: "Scenario", duration: float | None) -> float:
    """The scenario's duration: ``duration`` (``--duration``) or its default, checked against
    :data:`MAX_DURATION_S`; bad values raise :class:`InputError`."""
    if duration is None:
        d = sc.default_duration
        if not d <= MAX_DURATION_S:
            raise InputError(None, "--scenario", f"{sc.text!r} lasts {d:g} s by default, more than the "
                                                 f"{MAX_DURATION_S:g} s limit; give a shorter --duration")
        return d
    if not (0 < duration <= MAX_DURATION_S):
        raise InputError(None, "--duration", f"expected a number of seconds in (0, {MAX_DURATION_S:g}], got {duration}")
    return float(duration)


def _number(text: str, what: str, scenario: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise InputError(None, "--scenario", f"{what} must be a number in {scenario!r}") from None
    if not math.isfinite(x):
        raise InputError(None, "--scenario", f"{what} must be finite in {scenario!r}")
    return x


def parse_scenario(text: str, limits: ScenarioLimits | None = None) -> Scenario:
    """Parse ``step:A``, ``sine:FREQ:AMP`` or ``csv:FILE``; bad input raises :class:`InputError`.

    ``limits`` (default: the plant's defaults, 46 deg stops, 400 Hz): angles within
    ``limits.max_angle_deg``, a sine's frequency below ``limits.nyquist_hz``."""
    lim = limits or ScenarioLimits()
    kind, _, rest = text.partition(":")
    if kind == "step":
        if not rest or ":" in rest:
            raise InputError(None, "--scenario", f"expected step:ANGLE_DEG (e.g. step:+10), got {text!r}")
        a = _number(rest, "the step angle", text)
        if a == 0:
            raise InputError(None, "--scenario", f"the step angle must be non-zero, got {text!r}")
        lim.angle(a, "the step angle", text)
        return Scenario("step", text, amplitude=a)
    if kind == "sine":
        parts = rest.split(":")
        if len(parts) != 2:
            raise InputError(None, "--scenario", f"expected sine:FREQ_HZ:PEAK_DEG (e.g. sine:0.5:10), got {text!r}")
        f = _number(parts[0], "the frequency", text)
        a = _number(parts[1], "the amplitude", text)
        if f <= 0:
            raise InputError(None, "--scenario", f"the frequency must be positive, got {text!r}")
        if f >= lim.nyquist_hz:
            raise InputError(None, "--scenario", f"the frequency must be below {lim.nyquist_hz:g} Hz (the Nyquist "
                                                 f"limit of the {lim.loop_hz:g} Hz loop), got {text!r}")
        lim.angle(a, "the amplitude", text)
        return Scenario("sine", text, amplitude=a, freq_hz=f)
    if kind == "csv":
        if not rest:
            raise InputError(None, "--scenario", "expected csv:FILE")
        times, values = read_reference_csv(rest)
        worst = float(np.max(np.abs(values)))
        if worst > lim.max_angle_deg:
            raise InputError(rest, "r_deg", f"references must be within +-{lim.max_angle_deg:g} deg (twice the "
                                            f"rack's end stop at {lim.travel_deg:g} deg), got {worst:g}")
        return Scenario("csv", text, times=times, values=values)
    raise InputError(None, "--scenario", f"expected step:ANGLE, sine:FREQ:AMP or csv:FILE, got {text!r}")


def read_reference_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read columns ``time_s`` and ``r_deg`` (other columns and ``#`` comment lines ignored)."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise InputError(str(path), None, f"cannot read the file ({exc.strerror})") from None
    rows = [ln for ln in lines if ln.strip() and not ln.lstrip().startswith("#")]
    if not rows:
        raise InputError(str(path), None, "no header row with columns time_s, r_deg")
    reader = csv.reader(rows)
    header = [h.strip() for h in next(reader)]
    for col in ("time_s", "r_deg"):
        if col not in header:
            raise InputError(str(path), col, f"missing column (header is {','.join(header)!r})")
    it, ir = header.index("time_s"), header.index("r_deg")
    times, values = [], []
    for lineno, row in enumerate(reader, start=2):
        for col, j, dest in (("time_s", it, times), ("r_deg", ir, values)):
            try:
                x = float(row[j])
            except (IndexError, ValueError):
                cell = row[j] if j < len(row) else ""
                raise InputError(str(path), col, f"row {lineno}: expected a number, got {cell!r}") from None
            if not math.isfinite(x):
                raise InputError(str(path), col, f"row {lineno}: expected a finite number, got {x}")
            dest.append(x)
    if len(times) < 2:
        raise InputError(str(path), "time_s", "need at least two rows")
    t = np.asarray(times)
    if np.any(np.diff(t) <= 0):
        raise InputError(str(path), "time_s", "times must be strictly increasing")
    if t[0] > 0:
        raise InputError(str(path), "time_s", "the first time must be 0 or earlier")
    return t, np.asarray(values)


# --------------------------------------------------------------- robustness
@dataclass(frozen=True)
class Perturbation:
    """One robustness case: parameter scales, encoder noise and extra delay."""

    name: str
    friction: float = 1.0
    inertia: float = 1.0
    encoder_noise_counts: float = 0.0
    extra_delay: int = 0


ROBUSTNESS_CASES = (
    Perturbation("nominal"),
    Perturbation("friction +20%", friction=1.2),
    Perturbation("friction -20%", friction=0.8),
    Perturbation("inertia +20%", inertia=1.2),
    Perturbation("inertia -20%", inertia=0.8),
    Perturbation("encoder noise 2 counts", encoder_noise_counts=2.0),
    Perturbation("one extra sample of delay", extra_delay=1),
)


def run_scenario(
    scenario: Scenario | str,
    controller: Controller,
    params: EpsRackParams | None = None,
    duration: float | None = None,
    fs: float = 400.0,
    perturbation: Perturbation | None = None,
    seed: int = 0,
    six_step: bool = False,
) -> tuple[ClosedLoopResult, dict[str, float]]:
    """Run a scenario on a fresh rack and return the record and its metrics."""
    sc = parse_scenario(scenario, ScenarioLimits(loop_hz=fs)) if isinstance(scenario, str) else scenario
    pert = perturbation or Perturbation("nominal")
    p = (params or EpsRackParams()).scaled(friction=pert.friction, inertia=pert.inertia)
    plant = EpsRack(p)
    res = run_closed_loop(
        plant,
        controller,
        sc.reference,
        fs=fs,
        duration=scenario_duration(sc, duration),
        extra_delay=pert.extra_delay,
        encoder_noise_counts=pert.encoder_noise_counts,
        seed=seed,
        commutation=ideal_commutation(p) if six_step else None,
    )
    return res, sc.metrics(res)


# -------------------------------------------------------------- calibration
# 000_3e97e16e7bdeaa94.txt, Table 3 (PID on the real rack, +-10 deg steps) and Sec. II-B.
PAPER_TABLE3 = {
    "step:+10": {"rise_time_s": 0.155, "settling_time_s": 0.307, "steady_state_error_pct": 2.1, "overshoot_pct": 3.6},
    "step:-10": {"rise_time_s": 0.155, "settling_time_s": 0.310, "steady_state_error_pct": 1.2, "overshoot_pct": 3.3},
}
PAPER_SINE_LAG_S = 0.0425  # 0.5 Hz, +-10 deg (Fig. 4(b))
STEP_KEYS = ("rise_time_s", "settling_time_s", "overshoot_pct", "steady_state_error_pct")


def calibration_figures(params: EpsRackParams | None = None,
                        controller_factory: Callable[[], Controller] | None = None,
                        six_step: bool = False) -> dict[str, dict[str, float]]:
    """Table 3 figures (each direction and their average) and the 0.5 Hz sine lag on the rack.

    ``six_step`` drives the rack through its six-step phase path (ideal commutation at 20 kHz)
    instead of the averaged drive.
    """
    if controller_factory is None:
        from .pid_float import PidFloat

        controller_factory = PidFloat
    out: dict[str, dict[str, float]] = {}
    for sc in PAPER_TABLE3:
        out[sc] = run_scenario(sc, controller_factory(), params=params, six_step=six_step)[1]
    out["average"] = {k: (out["step:+10"][k] + out["step:-10"][k]) / 2 for k in STEP_KEYS}
    out["sine:0.5:10"] = run_scenario("sine:0.5:10", controller_factory(), params=params, six_step=six_step)[1]
    return out


def _print_calibration() -> None:  # pragma: no cover - a report for docs/plants.md
    figs = calibration_figures()
    paper_avg = {k: (PAPER_TABLE3["step:+10"][k] + PAPER_TABLE3["step:-10"][k]) / 2 for k in STEP_KEYS}
    print(f"{'':10}" + "".join(f"{k:>24}" for k in STEP_KEYS))
    for name in ("step:+10", "step:-10", "average"):
        paper = PAPER_TABLE3.get(name, paper_avg)
        print(f"{name:10}" + "".join(f"{figs[name][k]:>12.4g} ({paper[k]:>7.4g})" for k in STEP_KEYS))
    dev = {k: 100 * (figs["average"][k] - paper_avg[k]) / paper_avg[k] for k in STEP_KEYS}
    print(f"{'dev. %':10}" + "".join(f"{dev[k]:>+24.1f}" for k in STEP_KEYS))
    s = figs["sine:0.5:10"]
    print(f"sine 0.5 Hz +-10 deg: lag {s['lag_s']:.4f} s (paper {PAPER_SINE_LAG_S}), rms error {s['rms_error_deg']:.3f} deg")


if __name__ == "__main__":  # pragma: no cover
    _print_calibration()
