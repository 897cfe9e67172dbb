"""The whole firmware source set of a board: block parameters, the drive plan, rendering, checks.

``plan_firmware(board)`` derives every block's parameters from the board file
(models/board.py) and the composed drive's plan; ``render_firmware`` renders
every file; ``firmware_checks`` lists the verify checks, one per block:
``encoder``, ``six_step``, ``hall``, ``pid`` (PID boards), the ANN under its
model name (ANN boards), ``control_step`` and ``commutation_step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from fractions import Fraction

import numpy as np

from annfw.models.board import CL_V_PER_A_STEP, Board

from annfw import __version__
from .checks import encoder as enc_mod
from .checks import fixed_header, render_template
from .checks import hall as hall_mod
from .checks import six_step as six_mod
from .checks.pid import render as render_pid
from annfw.errors import InputError
from .plan import MlpPlan, plan_model
from .reference.control_step import ALIGN_SECTORS, CL_BITS, SOFT_BITS, DrivePlan, mantissa
from .reference.pid import PidPlan, plan_pid_for_board, signal_frac
from .render import mlp_context, render_mlp

HOME_WINDOW_S = 0.1       # no motion for this long means "at the end stop"
HOME_STILL_COUNTS = 4     # encoder jitter tolerated while pressed against the stop
HOME_TIMEOUT_S = 20.0     # the end-stop search gives up after this long
FAST_TIMEOUT_PERIODS = 4  # the fast step coasts when the command word is this many control periods old
LEVELS_K_FAST = 32        # fast steps per control step in the vectors of a levels board


@dataclass
class Firmware:
    board: Board
    enc: enc_mod.EncoderParams
    six: six_mod.SixStepParams
    hall: hall_mod.HallParams
    pid: PidPlan | None
    mlp: MlpPlan | None
    drive: DrivePlan
    cal: "CalPlan | None" = None   # the calibration page ([calibration] table), None: the literal build

    @property
    def controller_name(self) -> str:
        """The primary controller's block (the ANN when there is one; the PID is then the fallback)."""
        return self.mlp.name if self.mlp is not None else "pid"


def angle_frac_of(board: Board) -> int:
    return min(14, signal_frac(max(-board.steer_min_deg, board.steer_max_deg)))


def align_targets(six: six_mod.SixStepParams) -> tuple[int, ...]:
    """Electrical angle (0..CPR-1) where each ALIGN_SECTORS vector (positive command) holds the rotor:
    the stable zero of the ideal trapezoidal torque k_hi - k_lo of the six_step block's motor model."""
    cpr = six.counts_per_rev
    th = np.arange(0, 360.0, 0.05)
    k = six_mod.phase_k(th)
    out = []
    for s in ALIGN_SECTORS:
        hi, lo = six_mod.POSITIVE_TABLE[s]
        t = k[:, hi] - k[:, lo]
        nxt = np.roll(t, -1)
        idx = np.nonzero((t > 0) & (nxt <= 0))[0]
        assert len(idx) == 1, (s, idx)
        i = idx[0]
        theta = th[i] + 0.05 * t[i] / (t[i] - nxt[i])
        out.append(int(round(theta / 360.0 * cpr)) % cpr)
    return tuple(out)


def plan_firmware(board: Board) -> Firmware:
    c = board.controller
    fa = angle_frac_of(board)
    enc = enc_mod.EncoderParams(
        counts_per_rev=board.counts_per_rev, pole_pairs=board.pole_pairs, counter_modulus=board.counter_modulus,
        index_present=board.index_present, index_count=board.index_count, index_window=board.index_window,
        index_bad_limit=board.index_bad_limit, align_offset=board.align_offset_counts, direction=board.direction,
        gear_ratio=board.gear_ratio, steer_sign=1, steer_frac=fa, capture_hz=board.capture_hz)
    six = six_mod.SixStepParams(
        counts_per_rev=board.counts_per_rev, pwm_period=board.pwm_period_ticks, dead_time=board.dead_time_ticks,
        mode="high_side" if board.pwm_mode == "high_side_chopping" else "complementary",
        high_active_high=board.high_side_polarity == "active_high",
        low_active_high=board.low_side_polarity == "active_high",
        duty_min=board.duty_min_ticks, duty_max=board.duty_max_ticks)
    hall = hall_mod.HallParams(board.hall_code_to_sector) if board.hall_code_to_sector else hall_mod.HallParams()
    pid = mlp = None
    uf = signal_frac(max(-c.output_min, c.output_max))
    # the drive's command limits and format: the controller's range; the PID (the controller or the
    # ANN's fallback) clamps to its own limits inside it (controller.pid_limits: output_limit_v where set);
    # its reference rate limit (reference_rate_dps) is the pid block's own too (plan_pid_for_board)
    u_lo, u_hi = math.ceil(c.output_min * 2.0**uf), math.floor(c.output_max * 2.0**uf)
    if c.pid is not None:
        pid = plan_pid_for_board(board, fa)
    if c.kind == "pid":
        shifts = (0, 0, 0)
    else:
        mlp = plan_model(c.model)
        sig = mlp.signals
        shifts = (sig[c.roles.reference].frac - fa, sig[c.roles.measured].frac - fa, uf - sig[c.roles.command].frac)
    uabs = max(u_hi, -u_lo)
    band = int(round(board.soft_stop_band_deg * 2.0**fa))
    soft_k = int(round(uabs * 2**SOFT_BITS / band)) if band else 0
    v2c = Fraction(2**15) / (Fraction(2**uf) * Fraction(board.supply_v))
    v2c_k, v2c_s = mantissa(v2c, limit=2**16, smax=16)   # u * k fits int32 (the C multiplies in 32 bits)
    if v2c_k < 2**12:                                      # too coarse: a 64-bit product
        v2c_k, v2c_s = mantissa(v2c)
    a2c_k, a2c_s = mantissa(Fraction(board.counts_per_rev) * Fraction(board.gear_ratio) / (360 * 2**fa))
    home_pos = int(round((board.steer_min_deg - board.home_stop_offset_deg) / 360.0 * board.counts_per_rev
                         * board.gear_ratio))
    drive = DrivePlan(
        name=board.name, cpr=board.counts_per_rev, angle_frac=fa, u_frac=uf, u_lo=u_lo, u_hi=u_hi,
        lim_lo=math.ceil(board.steer_min_deg * 2.0**fa), lim_hi=math.floor(board.steer_max_deg * 2.0**fa),
        band=band, soft_k=soft_k, v2c_k=v2c_k, v2c_s=v2c_s,
        align_u=min(32767, int(round(board.align_v * 2.0**uf))), align_steps=max(2, board.align_steps),
        align_target=align_targets(six), watchdog_steps=board.watchdog_steps, homing=board.homing,
        home_u=min(uabs, int(round(board.home_search_v * 2.0**uf))),
        home_window=max(2, int(round(HOME_WINDOW_S * board.loop_hz))), home_still=HOME_STILL_COUNTS,
        home_timeout=int(round(HOME_TIMEOUT_S * board.loop_hz)), home_pos=home_pos, a2c_k=a2c_k, a2c_s=a2c_s,
        ilim_ma=int(round(board.current_limit_a * 1000)) if board.current_limit_a else 0,
        cl_k=int(round(CL_V_PER_A_STEP / 1000.0 * 2.0**uf * 2**CL_BITS)),
        fast_timeout=FAST_TIMEOUT_PERIODS * math.ceil(board.commutation_hz / board.loop_hz),
        controller=c.kind, ann_r_shift=shifts[0], ann_y_shift=shifts[1], ann_u_shift=shifts[2],
        enc_input=board.encoder_input, fallback=c.kind == "ann" and pid is not None)
    if abs(home_pos) >= 2**30:
        raise InputError(board.path, "steering", "expected an end-stop position within 2^30 counts")
    from .calibration import plan_calibration
    cal = plan_calibration(board, pid, drive)
    if cal is not None and cal.field("soft_stop_band_deg") is not None:
        band0 = cal.field("soft_stop_band_deg").raw_init   # the slope annfw_cal_write would compute for it
        drive = replace(drive, band=band0, soft_k=cal.soft_k(band0))
    if cal is not None and cal.field("current_limit_a") is not None:
        drive = replace(drive, ilim_ma=cal.field("current_limit_a").raw_init)
    return Firmware(board, enc, six, hall, pid, mlp, drive, cal)


def drive_context(fw: Firmware) -> dict:
    b, p = fw.board, fw.drive
    cal = fw.cal
    ctx = {"version": __version__, "b": b, "p": p, "board_sha256": b.sha256, "ann": None,
           "align_sectors": ALIGN_SECTORS, "soft_bits": SOFT_BITS, "cl_bits": CL_BITS,
           "ctrl": fw.controller_name, "fallback": p.fallback, "cal": cal,
           "cal_ilim": cal is not None and cal.field("current_limit_a") is not None,
           "cal_band": cal is not None and cal.field("soft_stop_band_deg") is not None,
           "cal_pid": cal is not None and bool(cal.pid_fields)}
    ctx["v2c32"] = p.v2c_k < 2**16 and 1 <= p.v2c_s <= 16
    # soft end stops and the current limit in 32 bits where the clamps make it exact (drive.c.j2)
    uabs = max(p.u_hi, -p.u_lo)
    ctx["soft32"] = None
    if ctx["cal_band"]:
        # a run-time slope k and caps ceil(U 2^16 / k) (annfw_cal_write derives them): dist * k + 2^15 < 2^32
        # below a cap for every band >= 1 LSB, since U 2^16 < 2^31 and k <= U 2^16 + 1
        assert p.band >= 1 and uabs < 2**15
        ctx["soft32"] = {"dcap_hi": -(-p.u_hi * 2**SOFT_BITS // p.soft_k),
                         "dcap_lo": -(-(-p.u_lo) * 2**SOFT_BITS // p.soft_k)}
    elif p.band > 0 and p.soft_k > 0:
        dh, dl = -(-p.u_hi * 2**SOFT_BITS // p.soft_k), -(-(-p.u_lo) * 2**SOFT_BITS // p.soft_k)
        if max(dh, dl) * p.soft_k + 2**(SOFT_BITS - 1) < 2**32:
            ctx["soft32"] = {"dcap_hi": dh, "dcap_lo": dl}
    ctx["cl32"] = None
    if p.ilim_ma > 0 and p.cl_k > 0:
        e2 = min(2**20, -(-(uabs + 1) * 2**CL_BITS // p.cl_k))
        if e2 * p.cl_k + 2**(CL_BITS - 1) < 2**31:
            ctx["cl32"] = {"excess": e2}
    ctx["fast"] = fast_context(fw) if p.enc_input != "levels" else None
    ctx["fk_desc"] = ""
    if ctx["fast"] is not None:
        f = ctx["fast"]
        ctx["fk_desc"] = ("((ang >> 16) + K int16(raw - (ang & 0xFFFF))) mod CPR" if f["form"] == "delta"
                          else "(ang + K raw) mod CPR")
    if fw.mlp is not None:
        mc = mlp_context(fw.mlp)
        roles = b.controller.roles
        mc["role_of"] = {s: ("r" if s == roles.reference else "y" if s == roles.measured else "u")
                         for s in fw.mlp.model.signals}
        ctx["ann"] = mc
    return ctx


def fast_context(fw: Firmware) -> dict:
    """The constants of the lean fast step of a counter board (drive.c.j2; reference/commutation_step.py)."""
    from .reference.commutation_step import fast_constants
    from .reference.six_step import ALL_LOW
    k6 = fw.six.constants()
    fk = fast_constants(fw.enc.constants(), k6)
    states = [int(v) for row in k6.table for v in row]
    pol = int(k6.pol_mask)
    w2 = [st | ((st & 0x2A) ^ pol) << 8 | (i % 6) << 16 for i, st in enumerate(states)]
    d = dict(vars(fk))
    d.update(states=states, w2=w2, pol=pol, off=0 if k6.high_active_high else k6.period,
             high_active_high=bool(k6.high_active_high), all_low=ALL_LOW, brake_pins=(ALL_LOW & 0x2A) ^ pol)
    return d


def render_firmware(fw: Firmware) -> dict[str, tuple[str, str]]:
    """Every file of the firmware source set: {name: (role, text)}."""
    files: dict[str, tuple[str, str]] = {}
    files.update(enc_mod.render(fw.enc))
    files.update(six_mod.render(fw.six))
    files.update(hall_mod.render(fw.hall))
    if fw.pid is not None:
        files.update(render_pid(fw.pid, fw.board.name, fw.board.sha256))
        files.update(fixed_header())
    if fw.mlp is not None:
        files.update(render_mlp(fw.mlp))
    ctx = drive_context(fw)
    files["annfw_hal.h"] = ("header", render_template("annfw_hal.h.j2", ctx))
    files["annfw_drive.h"] = ("header", render_template("drive.h.j2", ctx))
    # role "drive": built into the firmware and the drive runner, not into the block runners (it needs the HAL)
    files["annfw_drive.c"] = ("drive", render_template("drive.c.j2", ctx))
    from .render_xcp import render_xcp   # the XCP slave, role "xcp" (docs/xcp.md)
    files.update(render_xcp(fw, files))
    return files


def manifest_blocks(fw: Firmware) -> list[dict]:
    ctrl = [{"name": "pid", "kind": "pid", "files": ["pid.h", "pid.c"]}] if fw.pid is not None else []
    if fw.mlp is not None:
        ctrl.append({"name": fw.mlp.name, "kind": "mlp", "files": [f"{fw.mlp.name}.h", f"{fw.mlp.name}.c"]})
    return [
        {"name": "encoder", "kind": "encoder", "files": ["encoder.h", "encoder.c"]},
        {"name": "six_step", "kind": "six_step", "files": ["six_step.h", "six_step.c"]},
        {"name": "hall", "kind": "hall", "files": ["hall.h", "hall.c"]},
        *ctrl,
        {"name": "control_step", "kind": "control_step", "files": ["annfw_drive.h", "annfw_drive.c", "annfw_hal.h"]},
        {"name": "commutation_step", "kind": "commutation_step", "files": ["annfw_drive.h", "annfw_drive.c", "annfw_hal.h"]},
    ]


def firmware_checks(fw: Firmware) -> list:
    """One verify check per block, in manifest order."""
    from .checks.commutation_step import CommutationStepCheck
    from .checks.control_step import ControlStepCheck
    from .checks.pid import PidCheck
    from .check_mlp2 import mlp_check   # the ANN's every output bit, its proven bound and clamped share
    ctrl = ([PidCheck(fw.pid)] if fw.pid is not None else []) + ([mlp_check(fw.mlp)] if fw.mlp is not None else [])
    drive = [ControlStepCheck(fw), CommutationStepCheck(fw)]
    if fw.drive.enc_input == "levels":
        for c in drive:          # the fast step samples the levels: at least once per edge
            c.k_fast = LEVELS_K_FAST
    return [enc_mod.EncoderCheck(fw.enc), six_mod.SixStepCheck(fw.six), hall_mod.HallCheck(fw.hall, fw.six), *ctrl,
            *drive]


def drive_reference(fw: Firmware):
    """The composed Python reference: (DriveReference, CommutationStepReference)."""
    from .reference.commutation_step import CommutationStepReference
    from .reference.control_step import DriveReference
    from .reference.encoder import EncoderReference
    from .reference.mlp import MlpReference
    from .reference.pid import PidReference
    from .reference.six_step import SixStepReference
    ctrl = MlpReference(fw.mlp) if fw.mlp is not None else PidReference(fw.pid)
    fallback = PidReference(fw.pid) if fw.drive.fallback else None
    d = DriveReference(fw.drive, EncoderReference(fw.enc), SixStepReference(fw.six), ctrl, fallback, fw.cal)
    if fw.mlp is not None:
        d.roles = (fw.board.controller.roles.reference, fw.board.controller.roles.measured)
    return d, CommutationStepReference(d)


class DriveModel:
    """One drive instance of the bit-exact reference, with scalar inputs and outputs (PIL, HIL).

    ``control_step`` and ``commutation_step`` take the HAL readings of that step and return what the
    C returns (the same fields as the drive runner's output records)::

        m = DriveModel(plan_firmware(load_board("models/eps_rack.toml")))
        m.arm(True); m.set_reference(10 * 512); m.watchdog_feed()
        out = m.commutation_step(counter=123, faults=0)            # six_step outputs, elec, cmd_age
        out = m.control_step(faults=0, current_ma=None, abs_angle=0,
                             counter=123, t_edge=0, t_now=0)       # cmd, state, fault, corr, pos, steer, cl

    On a counter board the control step handles the counter extension, the index and the speed sample
    (docs/timing.md): an ``index_capture`` given to ``commutation_step`` sets the model's index latch, as
    the timer's would, and the next ``control_step`` reads it; ``control_step`` requires the counter and
    the edge times at its own instant (``counter``, ``t_edge``, ``t_now``: what annfw_hal_encoder_counter
    and annfw_hal_encoder_times return when the control step calls them), and ``commutation_step``
    ignores the times there.
    """

    def __init__(self, fw: Firmware):
        self.fw = fw
        self.drive, self.fast = drive_reference(fw)
        self.st = self.drive.init_state(1)
        self.latch: int | None = None    # the index latch (counter boards)

    @staticmethod
    def _a(v) -> np.ndarray:
        return np.array([int(v)], dtype=np.int64)

    def set_reference(self, steer_q: int) -> None:
        self.drive.set_reference(self.st, self._a(steer_q))

    def arm(self, on: bool) -> None:
        self.drive.arm(self.st, self._a(bool(on)))

    def brake(self, on: bool) -> None:
        self.drive.brake(self.st, self._a(bool(on)))

    def watchdog_feed(self) -> None:
        self.drive.watchdog_feed(self.st)

    def control_step(self, faults: int = 0, current_ma: int | None = None, abs_angle: int | None = None,
                     index_capture: int | None = None, counter: int | None = None, t_edge: int | None = None,
                     t_now: int | None = None) -> dict:
        a = self._a
        if index_capture is not None:
            self.latch = index_capture
        hal = {"faults": a(faults), "cur_valid": a(current_ma is not None), "cur_ma": a(current_ma or 0),
               "abs_valid": a(abs_angle is not None), "abs_angle": a(abs_angle or 0),
               "idx_valid": a(self.latch is not None), "idx_cap": a(self.latch or 0)}
        if self.fw.drive.enc_input != "levels":
            if counter is None or t_edge is None or t_now is None:
                raise ValueError("a counter board's control step reads the counter and the edge times at its own "
                                 "instant: give counter, t_edge and t_now")
            hal.update(counter=a(counter), t_edge=a(t_edge), t_now=a(t_now))
        self.latch = None
        self.drive.control_step(self.st, hal)
        return {k: int(v[0]) for k, v in self.drive.control_outputs(self.st).items()}

    def commutation_step(self, counter: int, faults: int = 0, index_capture: int | None = None,
                         t_edge: int = 0, t_now: int = 0) -> dict:
        a = self._a
        if index_capture is not None and self.fw.drive.enc_input != "levels":
            self.latch = index_capture
        hal = {"counter": a(counter), "idx_valid": a(index_capture is not None), "idx_cap": a(index_capture or 0),
               "faults": a(faults), "t_edge": a(t_edge), "t_now": a(t_now)}
        out = self.fast.step(self.st, hal)
        res = {k: int(np.asarray(v).reshape(-1)[0]) for k, v in out.items()}
        res["cmd_age"] = int(self.st["cmd_age"][0])
        return res
