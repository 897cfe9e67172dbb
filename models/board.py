"""The annfw board file (``annfw-board/1``, TOML): loading and validation.

A board file describes one drive: motor, encoder, power stage, timing, the
controller and its signal roles, safety.  See docs/board-config.md.  Every
error names the file, the dotted TOML path of the field and what was
expected, and is a :class:`annfw.errors.InputError` (exit code 2).

Non-fatal findings (the tighter of the controller model's output range and
the board's output limits wins) are collected in :attr:`Board.warnings`; the
command line prints them.
"""

from __future__ import annotations

import hashlib
import math
import os
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from annfw.errors import InputError
from annfw.files import decode_utf8, read_bytes_capped

from .model_file import C_IDENT, C_KEYWORDS, Model, load_model

# The board's current-limit foldback (firmware and float training share it): volts of
# command removed per amp of excess current, per control step.
CL_V_PER_A_STEP = 0.1

FORMAT = "annfw-board/1"
ANGLE_UNITS = ("deg", "degree", "degrees", "rad", "radian", "radians")
VOLT_UNITS = ("V", "v", "volt", "volts")
PWM_MODES = ("high_side_chopping", "complementary")
POLARITIES = ("active_high", "active_low")
COMMUTATION_TRIGGERS = ("pwm", "encoder_edge")
HOMING_MODES = ("absolute", "end_stop")
ANTI_WINDUP = ("clamping", "back_calculation")
CONTROLLER_KINDS = ("pid", "ann")
ENCODER_INPUTS = ("counter", "levels")


@dataclass(frozen=True)
class Roles:
    reference: str = "r"
    measured: str = "y"
    command: str = "u"


@dataclass(frozen=True)
class PidGains:
    k1: float                   # V/deg, proportional
    k2: float                   # V/(deg s), integral
    k3: float                   # V s/deg, derivative (on the measurement)
    tau_d_s: float = 0.005      # derivative first-order filter time constant
    anti_windup: str = "clamping"
    kb: float = 0.0             # back-calculation gain (1/s), only for "back_calculation"
    output_limit_v: float | None = None  # the PID's own symmetric command limit (V); None: the controller's range
    reference_rate_dps: float | None = None  # slew-rate limit of the PID's reference (deg/s); None: off

    def limits(self, lo: float, hi: float) -> tuple[float, float]:
        """The PID's output limits (V) inside the controller's range [lo, hi]: +-output_limit_v where set."""
        if self.output_limit_v is None:
            return lo, hi
        return max(lo, -self.output_limit_v), min(hi, self.output_limit_v)


@dataclass(frozen=True)
class Controller:
    kind: str                   # "pid" or "ann"
    output_min: float           # effective limits (V): the tighter of model and board
    output_max: float
    roles: Roles
    pid: PidGains | None = None     # kind "pid": the controller; kind "ann": the fallback PID (or None)
    model: Model | None = None
    model_path: str | None = None
    board_output_min: float = 0.0   # the board's own limits, before any tightening
    board_output_max: float = 0.0

    @property
    def pid_limits(self) -> tuple[float, float]:
        """The output limits (V) of the PID (kind "pid": the controller; kind "ann": the fallback):
        its ``output_limit_v`` where set, always inside the controller's effective range."""
        if self.pid is None:
            raise ValueError("this controller has no PID")
        return self.pid.limits(self.output_min, self.output_max)


@dataclass(frozen=True)
class Board:
    name: str
    path: str | None
    sha256: str
    # motor
    pole_pairs: int
    # encoder
    counts_per_rev: int
    encoder_input: str
    counter_modulus: int
    index_present: bool
    index_count: int
    index_window: int
    index_bad_limit: int
    align_offset_counts: int
    direction: int
    # steering
    gear_ratio: float
    steer_min_deg: float
    steer_max_deg: float
    soft_stop_band_deg: float
    homing: str
    home_search_v: float
    home_stop_offset_deg: float
    # power stage
    supply_v: float
    pwm_period_ticks: int
    dead_time_ticks: int
    pwm_mode: str
    high_side_polarity: str
    low_side_polarity: str
    duty_min_ticks: int
    duty_max_ticks: int
    current_limit_a: float | None
    # timing
    loop_hz: float
    commutation_trigger: str
    commutation_hz: float
    capture_hz: int
    # safety / start-up
    watchdog_steps: int
    align_v: float
    align_steps: int
    controller: Controller
    hall_code_to_sector: tuple | None = None
    description: str = ""
    warnings: list[str] = field(default_factory=list)
    # [calibration]: ((key, min, max), ...) in CAL_KEYS order, physical units; () for none (literal build)
    calibration: tuple = ()
    # [xcp]: XCP on CAN's 29-bit identifiers, master -> slave (CMD) and slave -> master (RES/ERR/EV/DAQ)
    xcp_can_id_cmd: int = 0x18FFA000
    xcp_can_id_res: int = 0x18FFA001

    @property
    def sample_time_s(self) -> float:
        return 1.0 / self.loop_hz

    @property
    def steer_deg_per_count(self) -> float:
        return 360.0 / (self.counts_per_rev * self.gear_ratio)

    def with_controller(self, controller: Controller, warnings: list[str]) -> "Board":
        from dataclasses import replace
        return replace(self, controller=controller, warnings=list(self.warnings) + warnings)


# --------------------------------------------------------------------- helpers
class _Reader:
    """Typed access to one TOML table, with the dotted path for error messages."""

    def __init__(self, path: str | None, fp: str, doc: Any, known: tuple[str, ...]):
        self.path, self.fp = path, fp
        if not isinstance(doc, dict):
            raise InputError(path, fp, f"expected a table, got {type(doc).__name__}")
        for k in doc:
            if k not in known:
                raise InputError(path, self.f(k), f"unknown field (allowed: {', '.join(known)})")
        self.doc = doc

    def f(self, key: str) -> str:
        return f"{self.fp}.{key}" if self.fp else key

    def has(self, key: str) -> bool:
        return key in self.doc

    def raw(self, key: str, default: Any = ...):
        if key not in self.doc:
            if default is ...:
                raise InputError(self.path, self.f(key), "missing required field")
            return default
        return self.doc[key]

    def int(self, key: str, lo: int, hi: int, default: Any = ...) -> int:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise InputError(self.path, self.f(key), f"expected an integer in [{lo}, {hi}], got {v!r}")
        if not lo <= v <= hi:
            raise InputError(self.path, self.f(key), f"expected an integer in [{lo}, {hi}], got {v}")
        return v

    def num(self, key: str, lo: float = -math.inf, hi: float = math.inf, default: Any = ...,
            lo_open: bool = False) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise InputError(self.path, self.f(key), f"expected a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise InputError(self.path, self.f(key), f"expected a finite number, got {v!r}")
        if v < lo or v > hi or (lo_open and v == lo):
            lo_s = f"({lo:g}" if lo_open else f"[{lo:g}"
            raise InputError(self.path, self.f(key), f"expected a number in {lo_s}, {hi:g}], got {v:g}")
        return v

    def bool(self, key: str, default: Any = ...) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise InputError(self.path, self.f(key), f"expected true or false, got {v!r}")
        return v

    def choice(self, key: str, options: tuple[str, ...], default: Any = ...) -> str:
        v = self.raw(key, default)
        if v not in options:
            raise InputError(self.path, self.f(key), f"expected one of {', '.join(map(repr, options))}, got {v!r}")
        return v

    def str(self, key: str, default: Any = ...) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise InputError(self.path, self.f(key), f"expected a string, got {v!r}")
        return v

    def table(self, key: str, known: tuple[str, ...], required: bool = True) -> "_Reader":
        if key not in self.doc and not required:
            return _Reader(self.path, self.f(key), {}, known)
        return _Reader(self.path, self.f(key), self.raw(key), known)


def _is_angle(unit: str) -> bool:
    return unit in ANGLE_UNITS


# ----------------------------------------------------------------- controller
def check_controller_model(model: Model, roles: Roles, board_min: float, board_max: float,
                           loop_hz: float, steer_min: float, steer_max: float,
                           where: tuple[str | None, str] = (None, "controller.model")) -> tuple[float, float, list[str]]:
    """Check that ``model`` is a controller that fits the board.

    Returns the effective output limits (the tighter of model range and board
    limits) and the warnings.  Raises InputError naming the model file for
    everything that does not fit.
    """
    mp = model.path
    if model.version >= 2:   # issue 12: the drive calls the /1 step API of one output
        raise InputError(mp, "format", "expected an annfw-mlp/1 model as the board's controller (the drive calls "
                                       "its one-output step); an annfw-mlp/2 model goes beside the firmware: "
                                       "`annfw generate MODEL ... --board BOARD -o DIR`")
    out = model.signals[model.output]
    # An identifier predicts the plant angle; it is not a controller.
    if model.output == roles.measured or _is_angle(out.unit):
        raise InputError(mp, "output",
                         f"this is an identifier, not a controller: its output {model.output!r} "
                         f"[{out.unit or '-'}] is the plant angle; expected a model whose output is the actuator "
                         f"command {roles.command!r} [V] (board roles: reference={roles.reference!r}, "
                         f"measured={roles.measured!r}, command={roles.command!r})")
    if model.output != roles.command:
        raise InputError(mp, "output", f"expected the board's command signal {roles.command!r}, got {model.output!r}")
    ts = 1.0 / loop_hz
    if abs(model.sample_time_s - ts) > 1e-9 * ts:
        raise InputError(mp, "sample_time_s",
                         f"expected {ts:g} s (1 / the board's loop rate {loop_hz:g} Hz), got {model.sample_time_s:g}")
    for role, sname in (("reference", roles.reference), ("measured", roles.measured)):
        if sname not in model.signals:
            raise InputError(mp, "signals", f"expected a signal {sname!r} (the board's {role} role)")
        s = model.signals[sname]
        if s.unit and s.unit not in ("deg", "degree", "degrees"):
            raise InputError(mp, f"signals.{sname}.unit",
                             f"expected 'deg' (the board's steering angle, the {role} role), got {s.unit!r}")
        if s.min > steer_min or s.max < steer_max:
            raise InputError(mp, f"signals.{sname}",
                             f"expected a range covering the board's steering limits [{steer_min:g}, {steer_max:g}] deg "
                             f"(the {role} role), got [{s.min:g}, {s.max:g}]")
    for sname in model.step_signals:
        if sname not in (roles.reference, roles.measured):
            raise InputError(mp, f"signals.{sname}",
                             f"has no role on this board; expected only {roles.reference!r} (reference), "
                             f"{roles.measured!r} (measured) and {roles.command!r} (command)")
    if out.unit and out.unit not in VOLT_UNITS:
        raise InputError(mp, f"signals.{model.output}.unit",
                         f"expected 'V' (the board's command is the average phase voltage), got {out.unit!r}")
    warnings = []
    lo, hi = board_min, board_max
    if out.min > board_min:
        warnings.append(f"{mp}: signals.{model.output}.min = {out.min:g} V is tighter than the board's "
                        f"controller.output_min = {board_min:g} V; using {out.min:g} V")
        lo = out.min
    elif out.min < board_min:
        warnings.append(f"{mp}: signals.{model.output}.min = {out.min:g} V is wider than the board's "
                        f"controller.output_min = {board_min:g} V; using {board_min:g} V")
    if out.max < board_max:
        warnings.append(f"{mp}: signals.{model.output}.max = {out.max:g} V is tighter than the board's "
                        f"controller.output_max = {board_max:g} V; using {out.max:g} V")
        hi = out.max
    elif out.max > board_max:
        warnings.append(f"{mp}: signals.{model.output}.max = {out.max:g} V is wider than the board's "
                        f"controller.output_max = {board_max:g} V; using {board_max:g} V")
    if not lo < hi:
        raise InputError(mp, f"signals.{model.output}",
                         f"expected a range overlapping the board's output limits [{board_min:g}, {board_max:g}] V")
    if lo > 0 or hi < 0:
        raise InputError(mp, f"signals.{model.output}", "expected an output range that contains 0 V (outputs off)")
    return lo, hi, warnings


def attach_model(board: Board, model: Model) -> Board:
    """The board with ``model`` as its ANN controller (``annfw generate MODEL --board BOARD``)."""
    c = board.controller
    lo, hi, warns = check_controller_model(model, c.roles, c.board_output_min, c.board_output_max,
                                           board.loop_hz, board.steer_min_deg, board.steer_max_deg)
    # the board's PID (or its ANN's fallback PID) stays in the build as the fallback controller
    new = Controller("ann", lo, hi, c.roles, c.pid, model, model.path, c.board_output_min, c.board_output_max)
    return board.with_controller(new, warns + _fallback_limit_warnings(new, board.path))


def _fallback_limit_warnings(c: Controller, path: str | None) -> list[str]:
    """A fallback PID limit wider than the ANN-tightened range is cut to that range: say so."""
    g = c.pid
    if g is None or g.output_limit_v is None or (-g.output_limit_v >= c.output_min and g.output_limit_v <= c.output_max):
        return []
    lo, hi = c.pid_limits
    return [f"{path}: the PID's output_limit_v = {g.output_limit_v:g} V is wider than the controller's output range "
            f"[{c.output_min:g}, {c.output_max:g}] V (tightened by its model); the PID uses [{lo:g}, {hi:g}] V"]


# ---------------------------------------------------------------------- parse
TOP = ("format", "name", "description", "motor", "encoder", "alignment", "steering", "power", "timing",
       "controller", "safety", "hall", "calibration", "xcp")

# the calibratable values of [calibration] (docs/board-config.md), in the calibration page's order; the ANN's
# weights are not among them: they are measurable, a change needs a new plan
CAL_KEYS = ("pid_k1", "pid_k2", "pid_k3", "reference_rate_dps", "current_limit_a", "soft_stop_band_deg")


def _parse_calibration(path: str | None, top: "_Reader", controller: Controller, ilim: float | None,
                       band: float, band_max: float) -> tuple:
    """The [calibration] table: ``key = {min = .., max = ..}`` per tunable, each range containing the board's
    own value; returns ((key, min, max), ...) in CAL_KEYS order."""
    if not top.has("calibration"):
        return ()
    ct = top.table("calibration", CAL_KEYS)
    g = controller.pid
    pid_tab = "controller" if controller.kind == "pid" else "controller.fallback_pid"
    shipped = {"pid_k1": (g.k1 if g else None, f"{pid_tab}.k1"), "pid_k2": (g.k2 if g else None, f"{pid_tab}.k2"),
               "pid_k3": (g.k3 if g else None, f"{pid_tab}.k3"),
               "reference_rate_dps": (g.reference_rate_dps if g else None, f"{pid_tab}.reference_rate_dps"),
               "current_limit_a": (ilim, "power.current_limit_a"),
               "soft_stop_band_deg": (band, "steering.soft_stop_band_deg")}
    out = []
    for key in CAL_KEYS:
        if not ct.has(key):
            continue
        f = ct.f(key)
        value, src = shipped[key]
        if key.startswith("pid_") and g is None:
            raise InputError(path, f, "expected a PID on the board (kind = 'pid', or [controller.fallback_pid]): "
                                      "an ANN's weights are not calibratable (a change needs a new plan)")
        if value is None:
            raise InputError(path, f, f"expected {src} on the board: there is no value to calibrate")
        r = ct.table(key, ("min", "max"))
        lo, hi = r.num("min"), r.num("max")
        if key.startswith("pid_"):
            if lo < 0:
                raise InputError(path, f"{f}.min", f"expected a gain >= 0, got {lo:g}")
            if hi <= 0:
                raise InputError(path, f"{f}.max", f"expected a gain > 0, got {hi:g}")
        elif key == "soft_stop_band_deg":
            if lo <= 0:
                raise InputError(path, f"{f}.min", f"expected a band > 0 deg (the soft end stops cannot be "
                                                   f"calibrated away), got {lo:g}")
            if hi > band_max:
                raise InputError(path, f"{f}.max", f"expected at most {band_max:g} deg (a quarter of the steering "
                                                   f"range, as steering.soft_stop_band_deg), got {hi:g}")
        elif lo <= 0:
            raise InputError(path, f"{f}.min", f"expected a value > 0, got {lo:g}")
        if not lo <= hi:
            raise InputError(path, f, f"expected min <= max, got min = {lo:g}, max = {hi:g}")
        if not lo <= value <= hi:
            raise InputError(path, f, f"expected a range containing the board's {src} = {value:g}, "
                                      f"got [{lo:g}, {hi:g}]")
        out.append((key, lo, hi))
    return tuple(out)


def _parse_xcp(path: str | None, top: "_Reader") -> tuple[int, int]:
    """The [xcp] table: ``can_id_cmd``, ``can_id_res``, XCP on CAN's 29-bit identifiers (annfw's own link
    uses the 11-bit ones of nodes 0-7, so the two share a bus), distinct; defaults 0x18FFA000/0x18FFA001."""
    xt = top.table("xcp", ("can_id_cmd", "can_id_res"), required=False)
    ids = []
    for key, default in (("can_id_cmd", Board.xcp_can_id_cmd), ("can_id_res", Board.xcp_can_id_res)):
        v = xt.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 0x1FFFFFFF:
            raise InputError(path, xt.f(key), f"expected a 29-bit CAN identifier, an integer in "
                                              f"[0x0, 0x1FFFFFFF], got {v!r}")
        ids.append(v)
    if ids[0] == ids[1]:
        raise InputError(path, xt.f("can_id_res"), f"expected an identifier other than xcp.can_id_cmd "
                                                   f"(0x{ids[0]:08X}): the master's and the slave's objects differ")
    return ids[0], ids[1]


def parse_board(doc: dict, path: str | None = None, sha256: str = "") -> Board:
    top = _Reader(path, "", doc, TOP)
    fmt = top.raw("format")
    if fmt != FORMAT:
        raise InputError(path, "format", f"expected {FORMAT!r}, got {fmt!r}")
    name = top.str("name")
    if not C_IDENT.match(name) or name in C_KEYWORDS:
        raise InputError(path, "name", f"expected a C identifier (letters, digits, _; not a keyword), got {name!r}")
    description = top.str("description", "")

    motor = top.table("motor", ("pole_pairs",))
    pole_pairs = motor.int("pole_pairs", 1, 64)

    enc = top.table("encoder", ("counts_per_rev", "counter_modulus", "index", "index_count", "index_window",
                                "index_bad_limit", "input"))
    enc_input = enc.choice("input", ENCODER_INPUTS, "counter")
    cpr = enc.int("counts_per_rev", 4, 65536)
    modulus = enc.int("counter_modulus", 4, 65536, 65536)
    if modulus not in (65536, cpr):
        raise InputError(path, "encoder.counter_modulus",
                         f"expected 65536 (a free-running 16-bit timer) or counts_per_rev = {cpr} "
                         f"(the timer wraps at ARR = counts - 1), got {modulus}")
    index_present = enc.bool("index", True)
    index_count = enc.int("index_count", 0, cpr - 1, 0)
    index_window = enc.int("index_window", 1, max(1, cpr // 2), max(1, cpr // 20))
    index_bad_limit = enc.int("index_bad_limit", 1, 1000, 5)

    al = top.table("alignment", ("offset_counts", "direction"))
    align = al.int("offset_counts", 0, cpr - 1)
    direction = al.int("direction", -1, 1)
    if direction == 0:
        raise InputError(path, "alignment.direction", "expected 1 or -1, got 0")

    st = top.table("steering", ("gear_ratio", "limit_min_deg", "limit_max_deg", "soft_stop_band_deg", "homing",
                                "home_search_v", "home_stop_offset_deg"))
    gear = st.num("gear_ratio", 0.0, 10000.0, lo_open=True)
    smin = st.num("limit_min_deg", -3600.0, 3600.0)
    smax = st.num("limit_max_deg", -3600.0, 3600.0)
    if not smin < 0 < smax:
        raise InputError(path, "steering", f"expected limit_min_deg < 0 < limit_max_deg, got {smin:g}, {smax:g}")
    # the steering range in counts must fit the int32 position and the angle format
    if max(-smin, smax) * gear / 360.0 * cpr > 2**30:
        raise InputError(path, "steering", "expected a travel of fewer than 2^30 counts (gear_ratio x limits x counts)")
    band = st.num("soft_stop_band_deg", 0.0, (smax - smin) / 4, 3.0)
    homing = st.choice("homing", HOMING_MODES, "absolute")
    home_v = st.num("home_search_v", 0.0, 1e3, 1.5, lo_open=True)
    home_off = st.num("home_stop_offset_deg", 0.0, 3600.0, 0.5)

    pw = top.table("power", ("supply_v", "pwm_period_ticks", "dead_time_ticks", "pwm_mode", "high_side_polarity",
                             "low_side_polarity", "duty_min_ticks", "duty_max_ticks", "current_limit_a"))
    supply = pw.num("supply_v", 0.0, 1000.0, lo_open=True)
    period = pw.int("pwm_period_ticks", 16, 65535)
    dead = pw.int("dead_time_ticks", 0, period // 4)  # < period/2 - 1 as the six_step block needs
    mode = pw.choice("pwm_mode", PWM_MODES, "complementary")
    hpol = pw.choice("high_side_polarity", POLARITIES, "active_high")
    lpol = pw.choice("low_side_polarity", POLARITIES, "active_high")
    dmin = pw.int("duty_min_ticks", dead + 1, period - dead - 1, dead + 1)
    dmax = pw.int("duty_max_ticks", dead + 1, period - dead - 1, period - dead - 1)
    if dmin > dmax:
        raise InputError(path, "power.duty_max_ticks", f"expected duty_min_ticks <= duty_max_ticks, got {dmin}, {dmax}")
    ilim = pw.raw("current_limit_a", None)
    if ilim is not None:
        ilim = pw.num("current_limit_a", 0.0, 1e4, lo_open=True)

    tm = top.table("timing", ("loop_hz", "commutation", "commutation_hz", "capture_hz"))
    loop_hz = tm.num("loop_hz", 1.0, 100000.0)
    trig = tm.choice("commutation", COMMUTATION_TRIGGERS, "pwm")
    comm_hz = tm.num("commutation_hz", loop_hz, 1e6, 20000.0)
    capture_hz = tm.int("capture_hz", 1000, 10**9, 1_000_000)
    if comm_hz < 6 * loop_hz:
        raise InputError(path, "timing.commutation_hz",
                         f"expected at least 6 x loop_hz = {6 * loop_hz:g} Hz (commutation must be much faster than "
                         f"the angle loop), got {comm_hz:g}")

    sf = top.table("safety", ("watchdog_ms", "align_v", "align_ms"), required=False)
    wd_ms = sf.num("watchdog_ms", 1.0, 60000.0, 100.0)
    watchdog_steps = max(1, int(round(wd_ms * loop_hz / 1000.0)))
    align_v = sf.num("align_v", 0.0, supply, min(1.0, supply), lo_open=True)
    align_steps = max(1, int(round(sf.num("align_ms", 1.0, 10000.0, 200.0) * loop_hz / 1000.0)))

    hl = top.table("hall", ("code_to_sector",), required=False)
    hall_map = None
    if hl.has("code_to_sector"):
        v = hl.raw("code_to_sector")
        if (not isinstance(v, list) or len(v) != 8 or any(isinstance(x, bool) or not isinstance(x, int) for x in v)
                or v[0] != -1 or v[7] != -1 or sorted(x for x in v if x != -1) != list(range(6))):
            raise InputError(path, "hall.code_to_sector",
                             f"expected 8 integers, -1 for the invalid codes 0 and 7 and sectors 0..5 once each, got {v!r}")
        hall_map = tuple(None if x == -1 else x for x in v)

    pid_keys = ("k1", "k2", "k3", "tau_d_s", "anti_windup", "kb", "output_limit_v", "reference_rate_dps")
    ct = top.table("controller", ("kind", "output_min", "output_max", "model", "roles", *pid_keys, "fallback_pid"))
    kind = ct.choice("kind", CONTROLLER_KINDS)
    omin = ct.num("output_min", -supply, 0.0)
    omax = ct.num("output_max", 0.0, supply)
    if not omin < omax:
        raise InputError(path, "controller", f"expected output_min < output_max, got {omin:g}, {omax:g}")
    ro = ct.table("roles", ("reference", "measured", "command"), required=False)
    roles = Roles(*(ro.str(k, d) for k, d in (("reference", "r"), ("measured", "y"), ("command", "u"))))
    if len({roles.reference, roles.measured, roles.command}) != 3:
        raise InputError(path, "controller.roles", f"expected three different signal names, got {roles}")
    warnings: list[str] = []
    def pid_gains(t: _Reader) -> PidGains:
        aw = t.choice("anti_windup", ANTI_WINDUP, "clamping")
        g = PidGains(t.num("k1", 0.0, 1e6), t.num("k2", 0.0, 1e6), t.num("k3", 0.0, 1e6),
                     t.num("tau_d_s", 0.0, 10.0, 0.005), aw,
                     t.num("kb", 0.0, loop_hz, 0.0 if aw == "clamping" else 100.0))
        if aw == "back_calculation" and g.kb == 0.0:
            raise InputError(path, t.f("kb"), "expected a back-calculation gain > 0 (1/s)")
        if t.has("output_limit_v"):
            # symmetric, inside the controller's range: a PID can be calibrated to a tighter command than the drive
            lim = t.num("output_limit_v")
            mag = min(-omin, omax)
            if not 0.0 < lim <= mag:
                raise InputError(path, t.f("output_limit_v"),
                                 f"expected a symmetric limit in volts, > 0 and <= {mag:g} (the smaller magnitude of "
                                 f"controller.output_min = {omin:g} V and controller.output_max = {omax:g} V), "
                                 f"got {lim:g}")
            g = replace(g, output_limit_v=lim)
        if t.has("reference_rate_dps"):
            # a setpoint rate limiter: the PID follows r at most this fast (docs/pid.md)
            rate = t.num("reference_rate_dps")
            if not rate > 0.0:
                raise InputError(path, t.f("reference_rate_dps"),
                                 f"expected a reference slew rate in deg/s, > 0 and finite, got {rate:g}")
            g = replace(g, reference_rate_dps=rate)
        return g

    if kind == "pid":
        for k in ("model", "fallback_pid"):
            if ct.has(k):
                raise InputError(path, f"controller.{k}", "not used by kind = 'pid' (remove it, or set kind = 'ann')")
        controller = Controller("pid", omin, omax, roles, pid_gains(ct), None, None, omin, omax)
    else:
        for k in pid_keys:
            if ct.has(k):
                raise InputError(path, f"controller.{k}", "not used by kind = 'ann' (remove it, or set kind = 'pid')")
        rel = ct.str("model")
        mpath = (Path(path).parent if path else Path(".")) / rel
        if not mpath.is_file():
            why = "a directory" if mpath.is_dir() else "not a file" if os.path.lexists(mpath) else "missing"
            raise InputError(path, "controller.model",
                             f"expected a model file (annfw-mlp JSON, relative to the board file), got {rel!r}, "
                             f"which resolves to {mpath}: {why}")
        model = load_model(mpath)
        lo, hi, w = check_controller_model(model, roles, omin, omax, loop_hz, smin, smax)
        warnings += w
        fb = None
        if ct.has("fallback_pid"):
            fb = pid_gains(ct.table("fallback_pid", pid_keys))
        controller = Controller("ann", lo, hi, roles, fb, model, str(mpath), omin, omax)
        warnings += _fallback_limit_warnings(controller, path)

    calibration = _parse_calibration(path, top, controller, ilim, band, (smax - smin) / 4)
    can_cmd, can_res = _parse_xcp(path, top)
    return Board(name, path, sha256, pole_pairs, cpr, enc_input, modulus, index_present, index_count, index_window,
                 index_bad_limit, align, direction, gear, smin, smax, band, homing, home_v, home_off,
                 supply, period, dead, mode, hpol, lpol, dmin, dmax, ilim, loop_hz, trig, comm_hz, capture_hz,
                 watchdog_steps, align_v, align_steps, controller, hall_map, description, warnings, calibration,
                 can_cmd, can_res)


def load_board(path: str | Path) -> Board:
    """Read and validate a board file."""
    p = Path(path)
    raw = read_bytes_capped(p, "board file")   # missing, a directory, unreadable, over 16 MiB: InputError
    try:
        doc = tomllib.loads(decode_utf8(raw, p))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(str(p), None, f"expected valid TOML: {exc}") from None
    except RecursionError:
        raise InputError(str(p), None, "expected valid TOML: nested too deeply") from None
    return parse_board(doc, str(p), hashlib.sha256(raw).hexdigest())
