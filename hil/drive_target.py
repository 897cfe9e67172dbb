"""The simulated target for the composed drive, and a closed-loop PIL session with it.

:func:`build_sim_drive` generates the firmware of a board (``annfw generate
--board``), writes the identity header (SHA-256 of the board file and of the
model, firmware version) and compiles ``firmware_templates/link/sim_drive.c``
with the generated drive and the link layer for the host.

:func:`run_drive_pil` runs the rack (``annfw.codegen.checks.control_step.RackPlant``)
in closed loop *through the target*: every commutation and control step is one
PIL_STEP with that instant's HAL inputs; the rack is driven by the target's
phase outputs.  The composed Python reference (``annfw.codegen.firmware.drive_reference``)
is fed the same inputs, and every output record is compared bit for bit.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import struct
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from annfw.firmware_templates import TEMPLATE_DIR

LINK_DIR = TEMPLATE_DIR / "link"
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
# the period records (one PIL_STEP per control period: 8 + 4 k words in, 4 k + 5 out, k <= 4)
PERIOD_MAX_IO = 24
_OVERLAP = os.environ.get("ANNFW_PIL_OVERLAP", "1") != "0"
DEFINES = [f"ANNFW_LINK_MAX_IO={PERIOD_MAX_IO}u"]


def _c_bytes(digest: bytes) -> str:
    return "{" + ", ".join(f"0x{b:02X}" for b in digest) + "}"


def _plant_macros(fw: Any) -> str:
    """The rack of the stream mode (the drive check's RackPlant, nominal parameters)."""
    import math

    from annfw.codegen.checks.control_step import J_MOTOR, J_RACK, KE_PHASE, R_PHASE

    b = fw.board
    gear = b.gear_ratio
    vals = {
        "CPR": b.counts_per_rev, "POLES": b.pole_pairs, "GEAR": gear, "VBUS": b.supply_v,
        "PERIOD": b.pwm_period_ticks, "MODULUS": b.counter_modulus, "DIRN": b.direction,
        "STOP_LO": math.radians(b.steer_min_deg - b.home_stop_offset_deg) * gear,
        "STOP_HI": math.radians(b.steer_max_deg + b.home_stop_offset_deg) * gear,
        "CAPTURE_HZ": b.capture_hz, "LOOP_HZ": b.loop_hz, "K_FAST": 4,
        "J": J_MOTOR + J_RACK / gear**2, "TC": 0.3, "R": R_PHASE, "KE": KE_PHASE,
        "ANGLE_FRAC": fw.drive.angle_frac, "U_FRAC": fw.drive.u_frac,
        "INDEX": int(bool(b.index_present)), "IDX_AT": b.index_count,
    }
    return "".join(f"#define ANNFW_SIM_{k} ({float(v)!r})\n" if isinstance(v, float) else
                   f"#define ANNFW_SIM_{k} ({int(v)})\n" for k, v in vals.items())


def build_sim_drive(board_path: str | Path, out_dir: str | Path, model_path: str | None = None,
                    cc: str | None = None, patch: Callable[[Path], None] | None = None,
                    sanitize: bool = False) -> Path:
    """Generate and compile the simulated drive target; returns the executable.

    ``cc``: the host compiler (default ``$CC``, else cc, gcc or clang: :func:`annfw.codegen.build.host_cc`).
    ``sanitize``: with AddressSanitizer and UBSan (:data:`annfw.codegen.build.SANITIZE_FLAGS`,
    clang by default); a report aborts the target (run it with :func:`annfw.codegen.build.sanitizer_env`
    in its environment, or its defaults: halt on the first report, exit code 1).
    ``patch`` may edit the generated sources before compiling (tests use it to
    change one constant and require PIL mismatches)."""
    from annfw.codegen import build

    cc = cc or build.host_cc(sanitize)   # before any work: a $CC that names no executable is exit 2
    out = Path(out_dir)
    src = generate_sim_drive_sources(board_path, out, model_path, patch)
    sources = sorted(str(p) for p in src.glob("*.c")) + [str(LINK_DIR / "annfw_link.c"),
                                                         str(LINK_DIR / "sim_drive.c"),
                                                         str(LINK_DIR / "sim_xcp.c")]   # --xcp (docs/xcp.md)
    exe = out / "sim_drive"
    flags = ([f for f in CFLAGS if f != "-O2"] + build.SANITIZE_FLAGS) if sanitize else CFLAGS
    try:
        r = subprocess.run([cc, *flags, *(f"-D{d}" for d in DEFINES), f"-I{src}", f"-I{LINK_DIR}", *sources,
                            "-o", str(exe), "-lm"],
                           capture_output=True, text=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired) as exc:
        from annfw.errors import BuildError

        raise BuildError(f"building the simulated drive: cannot run {cc}: {exc}") from None
    if r.returncode != 0:
        from annfw.errors import BuildError

        raise BuildError(f"building the simulated drive failed ({cc}):\n{r.stderr[-3000:]}"
                         + build.build_hint(r.stderr, sanitize))
    return exe


# XCP on SxI on UART1 (docs/xcp.md): the CMSDK UART1 of the mps2 boards (not the micro:bit's nRF51, not the
# an505's Secure map); the slave's command buffer sized for SxI's MAX_CTO alone
XCP_SXI_TARGETS = ("qemu-m4",)
XCP_SXI_DEFINES = ["ANNFW_SIM_XCP_SXI", "ANNFW_XCP_MAX_CTO_BUF=64u"]


def build_sim_drive_m4(board_path: str | Path, out_dir: str | Path, model_path: str | None = None,
                       patch: Callable[[Path], None] | None = None, float_abi: str = "soft",
                       core: str = "qemu-m4", xcp_sxi: bool = False) -> Path:
    """The same simulated drive for the Cortex-M4 (``qemu-m4``) or another core with an
    emulated UART (``core``: qemu-m0, qemu-m3, qemu-m7, qemu-m33): the generated drive,
    the link layer and ``sim_drive.c`` (``-DANNFW_PORT_MAIN``) with ``sim_drive_m4.c``
    on the core's port (UART0 link, SysTick), built with arm-none-eabi-gcc and the
    strict flags; returns the ELF.  Run it with :class:`annfw.hil.simtarget.QemuTarget`.
    ``xcp_sxi`` (:data:`XCP_SXI_TARGETS`): the drive also serves XCP on SxI on UART1
    (``ports/cortex_m/xcp_sxi_cmsdk.c``; run it with :class:`annfw.hil.xcp_sxi.QemuSxiTarget`)."""
    from annfw.codegen.targets import qemu_m4
    from annfw.codegen.targets.cores import core_of

    c = core_of(core)
    if xcp_sxi and c.target not in XCP_SXI_TARGETS:
        raise ValueError(f"XCP on SxI (UART1) is built for {', '.join(XCP_SXI_TARGETS)}, not {c.target}")
    out = Path(out_dir)
    src = generate_sim_drive_sources(board_path, out, model_path, patch)
    ports = qemu_m4.PORTS_DIR
    sources = sorted(src.glob("*.c")) + [LINK_DIR / "annfw_link.c", LINK_DIR / "sim_drive.c",
                                         LINK_DIR / "sim_drive_m4.c", ports / "port_link.c",
                                         *c.firmware_sources()]
    if xcp_sxi:
        sources.append(qemu_m4.PORT_DIR / "xcp_sxi_cmsdk.c")
    sub = "m4" if c.target == "qemu-m4" else c.target[len("qemu-"):]
    return qemu_m4.build_elf(sources, [src, LINK_DIR], out / (sub + ("-sxi" if xcp_sxi else "")), float_abi,
                             name="sim_drive_m4",
                             defines=["ANNFW_PORT_MAIN", *DEFINES, *(XCP_SXI_DEFINES if xcp_sxi else [])], core=c)


def generate_sim_drive_sources(board_path: str | Path, out_dir: str | Path, model_path: str | None = None,
                               patch: Callable[[Path], None] | None = None) -> Path:
    """``annfw generate --board`` into ``out_dir/src`` plus ``annfw_identity.h``; returns the directory."""
    from annfw.codegen import __version__
    from annfw.codegen.cli_codegen import generate_board, load_board_and_model
    from annfw.codegen.firmware import plan_firmware

    out = Path(out_dir)
    src = out / "src"
    if src.exists():
        shutil.rmtree(src)
    board = load_board_and_model(str(board_path), model_path, warn=False)
    generate_board(str(board_path), str(src), model_path, board=board)
    fw = plan_firmware(board)
    model = board.controller.model
    model_sha = bytes.fromhex(model.sha256) if model is not None and getattr(model, "sha256", "") else bytes(32)
    (src / "annfw_identity.h").write_text(
        "/* annfw_identity.h - generated by hil/drive_target.py */\n"
        f'#define ANNFW_ID_FW_VERSION "annfw-{__version__}"\n'
        f"#define ANNFW_ID_BOARD_SHA256 {_c_bytes(bytes.fromhex(board.sha256))}\n"
        f"#define ANNFW_ID_MODEL_SHA256 {_c_bytes(model_sha)}\n"
        f"#define ANNFW_ID_CPR {fw.drive.cpr}u\n"
        + _plant_macros(fw))
    if patch is not None:
        patch(src)
    return src


def board_identity(board_path: str | Path) -> bytes:
    return hashlib.sha256(Path(board_path).read_bytes()).digest()


@dataclass
class DrivePilResult:
    control_steps: int = 0
    events: int = 0
    mismatches: int = 0
    first_mismatch: dict[str, Any] | None = None
    resyncs: int = 0
    steer_deg: list[float] = field(default_factory=list)
    ref_deg: list[float] = field(default_factory=list)
    state: list[int] = field(default_factory=list)
    # the encoder speed estimate after each control step (int32 rpm * 2^speed_frac): the target's
    # (period records answer it, compared with the reference's), the reference's with frames="event";
    # true_rpm: the rack motor's true speed then (rpm)
    speed: list[int] = field(default_factory=list)
    true_rpm: list[float] = field(default_factory=list)
    seconds: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        d = {"steps": self.control_steps, "events": self.events, "mismatches": self.mismatches,
             "resyncs": self.resyncs, "seconds": round(self.seconds, 3)}
        if self.seconds > 0:
            d["steps_per_s"] = round(self.control_steps / self.seconds, 1)
            d["events_per_s"] = round(self.events / self.seconds, 1)
        if self.first_mismatch is not None:
            d["first_mismatch"] = self.first_mismatch
        return d


# the scenario reference and its metrics are annfw sim's (hil/drive_sim.py)
from annfw.hil.drive_sim import RPM_PER_RAD_S as _RPM  # noqa: E402
from annfw.hil.drive_sim import drive_metrics, scenario_reference  # noqa: E402,F401


STREAM_COLUMNS = ("steer_encoder", "u", "state", "fault", "steer_rack", "reference")


def run_drive_stream(session: Any, board_path: str | Path, reference: Callable[[float], float],
                     seconds: float, recording: Any = None) -> tuple[Any, DrivePilResult]:
    """Stream mode of the simulated drive: it runs its own 400 Hz loop against its
    rack; the harness sends the reference every period and records telemetry.
    Returns (SessionResult, trace) where the trace holds the rack angle per frame."""
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware

    from .session import run_stream

    fw = plan_firmware(load_board_and_model(str(board_path), warn=False))
    af = 2.0 ** fw.drive.angle_frac
    trace = DrivePilResult()
    last_tick: list[int] = []

    def on_tlm(t: float, f: Any) -> None:
        trace.steer_deg.append(f.values[4] / af)
        trace.ref_deg.append(f.values[5] / af)
        trace.state.append(f.values[2])
        last_tick.append(f.step)

    if recording is not None:   # the telemetry's raw integers in physical units (the MF4's conversions)
        deg, volt = {"unit": "deg", "factor": 1.0 / af}, {"unit": "V", "factor": 2.0 ** -fw.drive.u_frac}
        recording.meta["physical"] = {"steer_encoder": deg, "u": volt, "steer_rack": deg, "reference": deg}
    res = run_stream(session, seconds, lambda t: [int(round(reference(t) * af))], recording,
                     watchdog_ms=200, on_telemetry=on_tlm, columns=STREAM_COLUMNS)
    trace.control_steps = len(trace.steer_deg)
    if last_tick:
        trace.events = last_tick[-1] - last_tick[0] + 1  # periods the target ran
    return res, trace


def _watchdog_ms(session: Any) -> int:
    """The target's link watchdog for a PIL session: 5 s, and above twice the step budget
    (a step being re-sent must not trip it)."""
    return max(5000, int(2000 * getattr(session, "step_budget", 2.0)))


def _s32(x: int) -> int:
    x &= 0xFFFFFFFF
    return x - 0x100000000 if x & 0x80000000 else x


_FAST_FMT = struct.Struct("<4H4B2H")   # OUT_FAST
_CTRL_FMT = struct.Struct("<I2BHI2H")  # OUT_CTRL
_WORDS = struct.Struct("<4i")


def _fast_words(o: dict, cmd_age: int) -> tuple[int, ...]:
    v = [int(o[f][0]) for f in ("cmp0", "cmp1", "cmp2", "duty", "states", "pins", "sector", "flags", "elec")]
    return _WORDS.unpack(_FAST_FMT.pack(*(x & 0xFFFF for x in v[:4]), *(x & 0xFF for x in v[4:8]),
                                        v[8] & 0xFFFF, cmd_age & 0xFFFF))


def _ctrl_words(o: dict) -> tuple[int, ...]:
    v = [int(o[f][0]) for f in ("cmd", "state", "fault", "corr", "pos", "steer", "cl")]
    return _WORDS.unpack(_CTRL_FMT.pack(v[0] & 0xFFFFFFFF, v[1] & 0xFF, v[2] & 0xFF, v[3] & 0xFFFF,
                                        v[4] & 0xFFFFFFFF, v[5] & 0xFFFF, v[6] & 0xFFFF))


# the PIL recording's columns; speed: the encoder's M/T estimate after the control step (rpm)
PIL_COLUMNS = [("step", ""), ("ref", "deg"), ("steer", "deg"), ("state", ""), ("u", "V"), ("phase_states", ""),
               ("mismatch", ""), ("speed", "rpm")]


def _rpm(rack: Any) -> float:
    """The rack motor's true speed (rpm), NaN for a rack without one."""
    return float(getattr(rack, "w", np.nan)) * _RPM


def _fields(words: Any, dt: Any) -> dict[str, int]:
    rec = np.frombuffer(_WORDS.pack(*words), dtype=dt)[0]
    return {f: int(rec[f]) for f in dt.names}


def run_drive_pil(session: Any, board_path: str | Path, ref_deg: Any, k_fast: int = 4, seed: int = 0,
                  recording: Any = None, hook: Callable[[int], None] | None = None,
                  max_resyncs: int = 5, frames: str = "period", plant: Any = "calibrated",
                  model_path: str | None = None) -> DrivePilResult:
    """Closed-loop PIL of the composed drive through ``session`` (a LinkSession).

    ``plant``: the rack behind the HAL (``annfw.hil.drive_plant.make_drive_plant``):
    ``"calibrated"`` (default; models/eps_rack.py from the board, from rest at 0 deg,
    the plant of ``annfw sim eps``) or ``"test"`` (the drive vectors' randomised
    RackPlant drawn from ``seed``, as :class:`annfw.hil.drive_plant.ScalarRack`).  The
    harness side of a period is :class:`annfw.hil.drive_sim.DrivePeriods`, the code
    ``annfw sim eps`` runs, so both give the same trajectory bit for bit.
    ``model_path``: the controller model the target was generated with (as ``--model``).

    ``ref_deg``: the steering reference per control step (its length is the
    number of control steps); ``k_fast`` commutation steps per control step.
    A target reset (or a drop to idle) mid-session is resynchronised: the
    control period it hit is dropped, the session re-handshakes and re-enters
    PIL (the target's drive starts from init), the reference drive restarts
    from init too, the rack carries on, and the gap is marked in the
    recording.  ``hook(step)`` runs before each control period (tests).

    ``frames="period"`` (default): one PIL_STEP per control period (the
    period record of sim_drive.c: the k commutation steps and the control
    step), the rack (:class:`annfw.hil.drive_plant.ScalarRack`, bit-identical to
    RackPlant) driven between the commutation steps by the reference's phase
    outputs, and every output record of the target (4 fast, 1 control)
    compared bit for bit with the reference's.  ``frames="event"``: one
    PIL_STEP per drive event, the rack driven by the phase outputs the target
    returned.  While the target matches the reference both give the same
    trajectory, bit for bit."""
    if frames == "period":
        return _run_drive_pil_periods(session, board_path, ref_deg, k_fast, seed, recording, hook, max_resyncs,
                                      plant, model_path)
    if frames != "event":
        raise ValueError(f"frames must be 'period' or 'event', not {frames!r}")
    import time

    from annfw.codegen.checks.control_step import CTRL_FIELDS, OUT_CTRL, OUT_FAST, REC, _pack_fast
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.hil.drive_plant import make_drive_plant
    from annfw.codegen.firmware import drive_reference, plan_firmware

    from .link import LinkNack, TargetReset
    from .protocol import Mode
    from .session import resync_pil

    fw = plan_firmware(load_board_and_model(str(board_path), model_path, warn=False))
    b, p = fw.board, fw.drive
    drv, fast = drive_reference(fw)
    st = drv.init_state(1)
    rack = make_drive_plant(fw, plant, 1.0 / b.loop_hz / k_fast, seed)
    af = 2.0 ** p.angle_frac
    ref_deg = np.asarray(ref_deg, dtype=float)
    steps = len(ref_deg)
    ref_q = np.round(ref_deg * af).astype(np.int64)
    hal_bits = 2 | 4  # current sense and absolute angle present
    one = np.ones(1, dtype=bool)
    # pend: an index edge in the fast period before this event (the event's record carries its capture);
    # latch: the timer's index latch, set by such a record, read and cleared by the control step
    pend, pend_cap = np.zeros(1, dtype=bool), np.zeros(1, dtype=np.int64)
    latch, latch_cap = np.zeros(1, dtype=bool), np.zeros(1, dtype=np.int64)
    last_out = {"states": np.zeros(1, dtype=np.int64), "duty": np.zeros(1, dtype=np.int64)}
    res = DrivePilResult()
    session.set_watchdog(_watchdog_ms(session))
    session.set_mode(Mode.PIL)
    if recording is not None and not recording.has_columns:
        recording.set_columns(PIL_COLUMNS)
    spd_lsb = 2.0 ** -drv.enc.k.speed_frac
    t0 = time.monotonic()
    ev = 0
    for kc in range(steps):
        if hook is not None:
            hook(kc)
        lost_period = False
        for j in range(k_fast + 1):
            ctrl = j == k_fast
            r = np.zeros(1, dtype=REC)
            r["type"] = int(ctrl)
            if ctrl:
                app = 1 | 32 | 4 | 16 | (2 if kc >= 2 else 0)   # reference, feed, arm from step 2
                drv.set_reference(st, ref_q[kc:kc + 1], one)
                drv.watchdog_feed(st, one)
                drv.arm(st, np.array([kc >= 2]), one)
                drv.brake(st, np.array([False]), one)
                r["app"], r["ref"] = app, ref_q[kc]
            counter = np.array([rack.counter()], dtype=np.int64)
            cur_ma = np.array([rack.current_ma()], dtype=np.int64)
            a_q = np.array([rack.abs_q(af)], dtype=np.int64)
            idx = pend.copy()
            r["counter"], r["cur"], r["abs"] = counter, cur_ma, a_q
            r["cap"] = np.where(idx, pend_cap, 0)
            r["hal"] = hal_bits | np.where(idx, 1, 0)
            # the HAL at this event's instant (the control step reads the counter and the edge times itself)
            r["te"], r["tn"] = rack.t_edge, rack.t_ticks
            t_edge, t_now = np.array([rack.t_edge], dtype=np.int64), np.array([rack.t_ticks], dtype=np.int64)
            words = tuple(int(x) for x in r.view("<i4"))
            try:
                got = session.pil_step(ev, words).values
            except (TargetReset, LinkNack) as exc:
                resync_pil(session, exc, res, max_resyncs, _watchdog_ms(session))
                st = drv.init_state(1)
                pend = np.zeros(1, dtype=bool)
                latch = np.zeros(1, dtype=bool)
                if recording is not None:
                    recording.mark_gap("reset" if isinstance(exc, TargetReset) else "idle", step=kc)
                lost_period = True
                ev += 1
                break
            got_b = np.array(got, dtype="<i4").view(np.uint8)
            if idx[0]:
                latch, latch_cap = one.copy(), pend_cap.copy()
            pend = pend & ~one
            if ctrl:
                drv.control_step(st, {"faults": np.zeros(1, dtype=np.int64), "cur_valid": one,
                                      "cur_ma": cur_ma, "abs_valid": one, "abs_angle": a_q,
                                      "idx_valid": latch.copy(), "idx_cap": latch_cap.copy(),
                                      "counter": counter, "t_edge": t_edge, "t_now": t_now}, one)
                latch = np.zeros(1, dtype=bool)
                o = drv.control_outputs(st)
                want = np.zeros(1, dtype=OUT_CTRL)
                for f in CTRL_FIELDS:
                    want[f] = o[f]
            else:
                out = fast.step(st, {"counter": counter, "idx_valid": idx, "idx_cap": pend_cap,
                                     "faults": np.zeros(1, dtype=np.int64), "t_edge": t_edge,
                                     "t_now": t_now}, one)
                want = _pack_fast(out, 1)
                want["cmd_age"] = st["cmd_age"]
            want_b = want.view(np.uint8).reshape(16)
            bad = not np.array_equal(got_b, want_b)
            if bad:
                res.mismatches += 1
                if res.first_mismatch is None:
                    dt = OUT_CTRL if ctrl else OUT_FAST
                    res.first_mismatch = {
                        "step": kc, "event": "control_step" if ctrl else "commutation_step",
                        "inputs": {f: int(r[f][0]) for f in REC.names if not f.startswith("pad")},
                        "target": {f: int(got_b.view(dt)[0][f]) for f in dt.names},
                        "reference": {f: int(want[f][0]) for f in dt.names}}
            if not ctrl:
                # the rack is driven by what the *target* put on the phases
                tgt = got_b.view(OUT_FAST)[0]
                last_out["states"] = np.array([int(tgt["states"])])
                last_out["duty"] = np.array([int(tgt["duty"])])
                cross, cap = rack.step(int(last_out["states"][0]), int(last_out["duty"][0]))
                if cross:
                    pend_cap, pend = np.array([cap], dtype=np.int64), one.copy()
            ev += 1
        if lost_period:
            continue
        steer = float(rack.steer_deg())
        spd = int(st["enc"]["speed"][0])
        res.steer_deg.append(steer)
        res.ref_deg.append(float(ref_deg[kc]))
        res.state.append(int(st["state"][0]))
        res.speed.append(spd)
        res.true_rpm.append(_rpm(rack))
        if recording is not None:
            recording.row([kc, round(float(ref_deg[kc]), 6), round(steer, 6), int(st["state"][0]),
                           round(int(np.int16(st["u_cmd"][0])) / 2.0 ** p.u_frac, 6),
                           int(last_out["states"][0]), int(bad), round(spd * spd_lsb, 6)])
    res.control_steps = steps
    res.events = ev
    res.seconds = time.monotonic() - t0
    session.set_mode(Mode.IDLE)
    return res


def _run_drive_pil_periods(session: Any, board_path: str | Path, ref_deg: Any, k_fast: int, seed: int,
                           recording: Any, hook: Callable[[int], None] | None,
                           max_resyncs: int, plant: Any = "calibrated",
                           model_path: str | None = None) -> DrivePilResult:
    """run_drive_pil with one PIL_STEP per control period (see there)."""
    import time

    from annfw.codegen.checks.control_step import OUT_CTRL, OUT_FAST
    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.hil.drive_sim import DrivePeriods
    from annfw.codegen.firmware import plan_firmware

    from .link import LinkNack, TargetReset
    from .protocol import Mode
    from .session import resync_pil

    if not 1 <= k_fast <= 4:
        raise ValueError("period records carry 1..4 commutation steps")
    fw = plan_firmware(load_board_and_model(str(board_path), model_path, warn=False))
    b, p = fw.board, fw.drive
    # the harness side of a period: the same code as annfw sim eps (hil/drive_sim.py)
    periods = DrivePeriods(fw, k_fast, plant, seed)
    ref_deg = np.asarray(ref_deg, dtype=float)
    steps = len(ref_deg)
    ref_q = periods.quantise(ref_deg)
    last_states = 0
    spd_lsb = 2.0 ** -periods.drv.enc.k.speed_frac
    res = DrivePilResult()
    session.set_watchdog(_watchdog_ms(session))
    session.set_mode(Mode.PIL)
    if recording is not None and not recording.has_columns:
        recording.set_columns(PIL_COLUMNS)

    def prepare(kc: int) -> dict[str, Any]:
        """Period kc on the harness side (annfw.hil.drive_sim.DrivePeriods.prepare)."""
        return periods.prepare(kc, ref_q[kc])

    t0 = time.monotonic()
    ev = 0
    nxt: dict[str, Any] | None = None
    for kc in range(steps):
        if hook is not None:
            hook(kc)
        cur = nxt if nxt is not None and nxt["kc"] == kc else prepare(kc)
        nxt = None

        def ahead(kc: int = kc) -> None:
            # the next period does not depend on this answer (the rack runs on the reference),
            # so it is computed while this PIL_STEP is on the wire and in the target
            nonlocal nxt
            if kc + 1 < steps:
                nxt = prepare(kc + 1)

        try:
            got = session.pil_step(kc, cur["words"], overlap=ahead if _OVERLAP else None).values
        except (TargetReset, LinkNack) as exc:
            resync_pil(session, exc, res, max_resyncs, _watchdog_ms(session))
            # the reference restarts from init with the target; the next period computed ahead
            # (from the old state) is dropped too, its rack motion is part of the gap
            periods.restart_drive()
            nxt = None
            if recording is not None:
                recording.mark_gap("reset" if isinstance(exc, TargetReset) else "idle", step=kc)
            ev += k_fast + 1
            continue
        ev += k_fast + 1
        want = cur["want"]
        n_rec = 4 * (k_fast + 1)
        bad = len(got) != n_rec + 1
        for j in range(k_fast + 1):
            g = tuple(got[4 * j:4 * j + 4])
            if g == want[j]:
                continue
            bad = True
            res.mismatches += 1
            if res.first_mismatch is None:
                ctrl = j == k_fast
                dt = OUT_CTRL if ctrl else OUT_FAST
                inputs = ({"faults": 0, "cur": cur["cur"], "abs": cur["abs"], "ref": ref_q[kc], "app": cur["app"]}
                          if ctrl else {**cur["fast_in"][j], "faults": 0})
                res.first_mismatch = {
                    "step": kc, "event": "control_step" if ctrl else "commutation_step",
                    "fast_step": None if ctrl else j, "inputs": inputs,
                    "target": _fields(g, dt) if len(g) == 4 else list(g), "reference": _fields(want[j], dt)}
        # the word after the records: the target's encoder speed estimate after the control step
        spd = got[n_rec] if len(got) > n_rec else None
        if spd != cur["speed"]:
            bad = True
            res.mismatches += 1
            if res.first_mismatch is None:
                res.first_mismatch = {
                    "step": kc, "event": "speed", "fast_step": None,
                    "inputs": {"t_edge": cur["te"], "t_now": cur["tn"], "counter": cur["counter"]},
                    "target": spd, "reference": cur["speed"]}
        if len(got) >= 4 * k_fast:
            last_states = (got[4 * (k_fast - 1) + 2]) & 0xFF   # the target's phase states, last fast step
        res.steer_deg.append(cur["steer"])
        res.ref_deg.append(float(ref_deg[kc]))
        res.state.append(cur["state"])
        res.speed.append(cur["speed"] if spd is None else spd)
        res.true_rpm.append(cur["w"] * _RPM)
        if recording is not None:
            recording.row([kc, round(float(ref_deg[kc]), 6), round(cur["steer"], 6), cur["state"],
                           round(cur["u"] / 2.0 ** p.u_frac, 6), last_states, int(bad),
                           round((cur["speed"] if spd is None else spd) * spd_lsb, 6)])
    res.control_steps = steps
    res.events = ev
    res.seconds = time.monotonic() - t0
    session.set_mode(Mode.IDLE)
    return res
