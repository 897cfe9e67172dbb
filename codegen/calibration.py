"""The calibration page of a board with a ``[calibration]`` table (issue 14; docs/board-config.md, "Calibration").

``annfw_cal_t`` (annfw_drive.h) holds the board's tunables as raw ``int32_t`` fields, naturally aligned and
contiguous (offset 4 i), in this order: the PID's run-time gains (``pid``, a ``pid_cal_t``: k1, k2, k3, r_step,
those calibrated), then ``ilim_ma`` and ``soft_band``.  ``phys = raw * factor``; each field's raw range is the
board's physical range quantised inward, and the plan proves the firmware for every raw value in it (the PID's
form and bounds take each gain's raw maximum, docs/pid.md).  ``annfw_cal_write`` refuses anything else.

The ANN's weights are *not* calibratable: they are measurable, and a change needs a new plan (its formats and
its proven error bound depend on them).

:func:`calibration_fields` is what the A2L writer needs: name, C field, offset, C type, raw min/max, factor
and unit of each CHARACTERISTIC.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from annfw.errors import InputError

from .reference.control_step import SOFT_BITS

C_TYPE = "int32_t"
E_RANGE = 0x22        # ANNFW_CAL_E_RANGE: XCP's ERR_OUT_OF_RANGE

_PID_UNITS = {"kp": ("pid_k1", "V/deg", "K1 of eq. (1)"), "ki": ("pid_k2", "V/(deg s)", "K2 of eq. (1)"),
              "kd": ("pid_k3", "V s/deg", "K3 of eq. (1)"),
              "r_step": ("reference_rate_dps", "deg/s", "the PID's reference rate limit")}


@dataclass(frozen=True)
class CalField:
    """One field of annfw_cal_t."""

    name: str          # the board's [calibration] key and the A2L CHARACTERISTIC: "pid_k1", ...
    c_field: str       # the member of annfw_cal_t: "pid.k1", "ilim_ma", "soft_band"
    offset: int        # offsetof(annfw_cal_t, c_field), the same on every ABI (int32 fields only)
    c_type: str        # "int32_t"
    raw_min: int       # the range annfw_cal_write accepts (the physical one quantised inward)
    raw_max: int
    raw_init: int      # the board's value, quantised (annfw_drive_init)
    factor: float      # phys = raw * factor
    unit: str
    board_field: str   # the board field the initial value comes from
    description: str

    @property
    def ctype(self) -> str:
        """The C type (alias of ``c_type``)."""
        return self.c_type

    @property
    def text(self) -> str:
        """A one-line description for the A2L (the long identifier)."""
        return f"{self.description}; from {self.board_field}"

    @property
    def phys_min(self) -> float:
        return self.raw_min * self.factor

    @property
    def phys_max(self) -> float:
        return self.raw_max * self.factor


@dataclass(frozen=True)
class CalPlan:
    """The calibration page of one board."""

    fields: tuple[CalField, ...]
    uabs: int          # the drive's largest command magnitude (u LSB): the soft end-stop slope's numerator

    @property
    def size(self) -> int:
        """sizeof(annfw_cal_t)."""
        return 4 * len(self.fields)

    def field(self, name: str) -> CalField | None:
        return next((f for f in self.fields if f.name == name), None)

    def index(self, name: str) -> int:
        return next(i for i, f in enumerate(self.fields) if f.name == name)

    @property
    def pid_fields(self) -> tuple[CalField, ...]:
        return tuple(f for f in self.fields if f.c_field.startswith("pid."))

    def soft_k(self, band: int) -> int:
        """The soft end-stop slope of a band (angle LSB >= 1): round(uabs 2^SOFT_BITS / band), half up, in
        integers (annfw_cal_write computes it so, and annfw_drive_init starts from it)."""
        return (self.uabs * 2**SOFT_BITS + band // 2) // band


def _inward(path, field: str, lo: float, hi: float, factor: float, step: str) -> tuple[int, int]:
    raw_min, raw_max = math.ceil(lo / factor - 1e-9), math.floor(hi / factor + 1e-9)
    if raw_min > raw_max:
        raise InputError(path, field, f"expected a range at least one step ({step}) wide, got [{lo:g}, {hi:g}]")
    return raw_min, raw_max


def plan_calibration(board, pid, drive) -> CalPlan | None:
    """The calibration page of ``board`` (None without a [calibration] table); ``pid`` the PidPlan of the
    board's PID (its run-time fields, ``pid.cal``), ``drive`` the DrivePlan (formats, initial values)."""
    ranges = {k: (a, b) for k, a, b in getattr(board, "calibration", ())}
    if not ranges:
        return None
    fields: list[CalField] = []
    tab = "controller" if board.controller.kind == "pid" else "controller.fallback_pid"
    for f in (pid.cal if pid is not None else ()):
        key, unit, what = _PID_UNITS[f.name]
        if f.name == "r_step":
            factor = pid.fs * 2.0**-pid.angle_frac
            src = f"{tab}.reference_rate_dps"
            desc = f"{what}: angle LSB per control step (raw * {factor:g} deg/s)"
        else:
            g = getattr(pid, f.name)
            e = pid.gain_exponent(g)
            factor = 2.0**-e * {"kp": 1.0, "ki": pid.fs, "kd": 1.0 / pid.fs}[f.name]
            src = f"{tab}.k{key[-1]}"
            desc = (f"{what}, the mantissa of {'K1' if f.name == 'kp' else 'K2 Ts' if f.name == 'ki' else 'K3 fs'}"
                    f" at 2^-{e}")
        fields.append(CalField(key, f"pid.{f.c_field}", 0, C_TYPE, f.raw_min, f.raw_max, f.init, factor, unit,
                               src, desc))
    if "current_limit_a" in ranges:
        lo, hi = ranges["current_limit_a"]
        rmin, rmax = _inward(board.path, "calibration.current_limit_a", lo, hi, 1e-3, "1 mA")
        fields.append(CalField("current_limit_a", "ilim_ma", 0, C_TYPE, rmin, rmax,
                               min(max(drive.ilim_ma, rmin), rmax), 1e-3, "A", "power.current_limit_a",
                               "current limit of the foldback, mA"))
    if "soft_stop_band_deg" in ranges:
        lo, hi = ranges["soft_stop_band_deg"]
        factor = 2.0**-drive.angle_frac
        rmin, rmax = _inward(board.path, "calibration.soft_stop_band_deg", lo, hi, factor,
                             f"2^-{drive.angle_frac} deg")
        rmin = max(rmin, 1)
        fields.append(CalField("soft_stop_band_deg", "soft_band", 0, C_TYPE, rmin, rmax,
                               min(max(drive.band, rmin), rmax), factor, "deg", "steering.soft_stop_band_deg",
                               "soft end-stop band, angle LSB"))
    fields = [CalField(f.name, f.c_field, 4 * i, *[getattr(f, k) for k in
                       ("c_type", "raw_min", "raw_max", "raw_init", "factor", "unit", "board_field", "description")])
              for i, f in enumerate(fields)]
    return CalPlan(tuple(fields), max(drive.u_hi, -drive.u_lo))


def calibration_fields(fw) -> list[CalField]:
    """The calibration fields of a generated board (``annfw.codegen.firmware.plan_firmware``), in page order
    (empty without a [calibration] table): what the A2L's CHARACTERISTICs are made of."""
    return list(fw.cal.fields) if getattr(fw, "cal", None) is not None else []
