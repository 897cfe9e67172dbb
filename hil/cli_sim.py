"""``annfw sim``: the simulated plants in closed loop on the command line.

* ``annfw sim eps --scenario ...``: the simulated EPS rack in closed loop at
  400 Hz with a controller; prints the issue-4 metrics.

It lives in ``annfw.hil`` because it runs where firmware and plant meet: the
firmware's bit-exact reference (``annfw.codegen``) on the plant (``annfw.models``).

By default what runs is the composed firmware's bit-exact reference on the
calibrated rack (:func:`annfw.hil.drive_sim.simulate_drive`: alignment, homing,
the 400 Hz control step with the board's controller, ``k_fast`` commutation
steps per period driving the rack's phases), the same per-period code as the
drive PIL of ``annfw hil --sim --mode pil``, so both give the same trajectory
bit for bit.  ``--float`` runs the float64 controller (:func:`make_controller`)
on the rack instead, with ideal or six-step commutation.
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np

from annfw.errors import InputError

def _positive_float(text: str) -> float:
    from annfw.models.closed_loop import MAX_DURATION_S

    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (0 < v <= MAX_DURATION_S):
        raise argparse.ArgumentTypeError(f"expected a number of seconds in (0, {MAX_DURATION_S:g}], got {text!r}")
    return v


def _bounded(lo: float, hi: float, what: str, integer: bool = False):
    """An argparse type: a finite number (an integer with ``integer``) in [lo, hi]."""
    def parse(text: str):
        try:
            v = int(text, 0) if integer else float(text)
        except ValueError:
            v = math.nan
        if not (lo <= v <= hi):
            raise argparse.ArgumentTypeError(f"expected {what} in [{lo}, {hi}], got {text!r}")
        return v
    return parse


def _settle_float(text: str) -> float:
    from annfw.models.closed_loop import MAX_SETTLE_S

    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (0 <= v <= MAX_SETTLE_S):
        raise argparse.ArgumentTypeError(f"expected a number of seconds in [0, {MAX_SETTLE_S:g}], got {text!r}")
    return v


def _json_safe(d: dict) -> dict:
    """NaN is not JSON: metrics that do not apply are written as null."""
    return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


# -------------------------------------------------------------------- sim
def make_controller(spec: str | None, use_float: bool, board=None):
    """The float64 controller of ``--float`` named on the command line: ``pid`` or a controller
    model file (default: the board's controller).

    Any object with ``reset()`` and ``step(r_deg, y_meas_deg) -> u_volts``; without
    ``--float`` the composed firmware runs instead (:func:`_cmd_sim_firmware`).
    """
    from annfw.models.pid_float import PidFloat

    if spec is None:
        spec = board.controller.kind if board is not None else "pid"
        if spec == "ann":
            spec = board.controller.model_path
    if spec != "pid":
        # a controller model file: its float64 network (eq. (13)-(14) of 000) with the same
        # saturations as the firmware, fed back the command it applied
        from annfw.models.training.loop import AnnController
        from annfw.models.training.model_io import load_narx

        u_max = 12.0
        if board is not None:  # the board's roles, ranges and sample time, as the firmware checks them
            from annfw.models.board import attach_model
            from annfw.models.model_file import load_model

            u_max = attach_model(board, load_model(spec)).controller.output_max
        return AnnController(load_narx(spec), u_max=u_max)
    if spec == "pid":
        if board is not None and board.controller.pid is not None:
            g, (lo, hi) = board.controller.pid, board.controller.pid_limits   # output_limit_v where set
            return PidFloat(k1=g.k1, k2=g.k2, k3=g.k3, fs=board.loop_hz, u_min=lo, u_max=hi, tau_d=g.tau_d_s,
                            r_rate_dps=g.reference_rate_dps)   # reference_rate_dps where set
        return PidFloat()


def cmd_sim(args) -> int:
    from annfw.models.closed_loop import Perturbation, ScenarioLimits, parse_scenario, run_scenario
    from annfw.models.eps_rack import EpsRackParams

    if not (args.encoder_noise >= 0 and math.isfinite(args.encoder_noise)):
        raise InputError(None, "--encoder-noise", f"expected a non-negative number of counts, got {args.encoder_noise}")
    board = None
    if args.board != "none":
        from annfw.models.board import load_board

        board = load_board(args.board or _default_board())
    # the scenario's limits: the rack's end stops and the loop's Nyquist limit
    limits = ScenarioLimits.for_board(board) if board is not None else ScenarioLimits(EpsRackParams().stop_deg)
    scenario = parse_scenario(args.scenario, limits)
    if args.plot:   # writable, before the run
        from .cli import _check_output_file

        _check_output_file(args.plot, "--plot")
    if not args.float:
        return _cmd_sim_firmware(args, scenario, board)
    controller = make_controller(args.controller, args.float, board)
    params = EpsRackParams.from_board(board) if board is not None else EpsRackParams()
    if args.no_stribeck or args.no_end_stops:
        from dataclasses import replace

        params = replace(params, stribeck=not args.no_stribeck, end_stops=not args.no_end_stops)
    pert = Perturbation("cli", extra_delay=args.extra_delay, encoder_noise_counts=args.encoder_noise)
    fs = board.loop_hz if board is not None else 400.0
    res, m = run_scenario(scenario, controller, params=params, duration=args.duration, fs=fs,
                          perturbation=pert, seed=args.seed, six_step=args.six_step)
    if args.plot:
        _plot(res, scenario.text, args.plot)
    if not args.json:
        print(f"scenario {scenario.text}: {len(res.t)} samples at {res.fs:g} Hz "
              f"({'six-step phase drive' if args.six_step else 'averaged voltage drive'})")
    return _report(args, m)


def _report(args, m: dict) -> int:
    """The metrics: one per line after the header the caller printed, or one JSON object with --json."""
    if args.json:
        print(json.dumps(_json_safe(m)))
        return 0
    for key, v in m.items():
        print(f"  {key:<24} {'-' if not math.isfinite(v) else f'{v:.4g}'}")
    if args.plot:
        print(f"wrote {args.plot}")
    return 0


def _cmd_sim_firmware(args, scenario, board) -> int:
    """``annfw sim eps`` without ``--float``: the composed firmware reference on the calibrated rack."""
    from dataclasses import replace

    from annfw.models.closed_loop import ClosedLoopResult
    from annfw.models.eps_rack import EpsRackParams

    from annfw.hil.drive_sim import drive_metrics, scenario_reference, simulate_drive

    if board is None:
        raise InputError(None, "--board", "the firmware needs a board file ('none' only with --float)")
    for bad, flag in ((args.extra_delay, "--extra-delay"), (args.encoder_noise, "--encoder-noise")):
        if bad:
            raise InputError(None, flag, "only with --float (the firmware composition has no such input)")
    model = None if args.controller in (None, "pid") else args.controller
    if args.controller == "pid" and board.controller.kind != "pid":
        raise InputError(None, "--controller", "this board's controller is an ANN; its PID runs with --float")
    if args.settle is None:
        from annfw.hil.drive_sim import default_settle_s

        args.settle = default_settle_s(board)
    fs = board.loop_hz
    ref, _ = scenario_reference(scenario.text, fs, args.settle, args.duration, scenario_limits(board))
    plant = "calibrated"
    if args.no_stribeck or args.no_end_stops:
        plant = replace(EpsRackParams.from_board(board), stribeck=not args.no_stribeck,
                        end_stops=not args.no_end_stops)
    tr = simulate_drive(board.path, model, ref, k_fast=args.k_fast, plant=plant)
    m = drive_metrics(tr, scenario, fs, args.settle)
    k = int(round(args.settle * fs))
    if args.plot:
        n = len(ref) - k
        _plot(ClosedLoopResult(t=np.arange(n) / fs, r=tr.ref_deg[k:], y_meas=tr.steer_deg[k:],
                               y_true=tr.steer_deg[k:], u=tr.u_v[k:], fs=fs), scenario.text, args.plot)
    if not args.json:
        ctrl = "the board's PID" if model is None else model
        print(f"scenario {scenario.text}: {len(ref) - k} samples at {fs:g} Hz after {args.settle:g} s of "
              f"alignment, homing and settling; bit-exact composed firmware ({ctrl}, {args.k_fast} commutation "
              f"steps per period) on the calibrated rack")
    return _report(args, m)


def scenario_limits(board):
    """The scenario limits of a board's rack (end stops, loop rate)."""
    from annfw.models.closed_loop import ScenarioLimits

    return ScenarioLimits.for_board(board)


def _default_board() -> str:
    from annfw.models import SHIPPED_BOARD

    return str(SHIPPED_BOARD)


def _plot(res, title: str, path: str) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        raise InputError(path, "--plot", "matplotlib is needed for plots (pip install matplotlib)") from None
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    ax1.plot(res.t, res.r, "k--", lw=1, label="reference")
    ax1.plot(res.t, res.y_meas, lw=1.2, label="measured angle")
    ax1.set_ylabel("steering angle [deg]")
    ax1.legend(loc="best")
    ax1.set_title(f"EPS rack, {title}")
    ax1.grid(alpha=0.3)
    ax2.plot(res.t, res.u, lw=1)
    ax2.set_ylabel("command u [V]")
    ax2.set_xlabel("time [s]")
    ax2.grid(alpha=0.3)
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=110)
    except OSError as exc:
        raise InputError(path, "--plot", f"cannot write the plot ({exc.strerror})") from None
    finally:
        plt.close(fig)


def register(sub) -> None:
    s = sub.add_parser("sim", help="closed-loop simulation of a plant (docs/plants.md)",
                       description="Closed-loop simulations on the simulated plants.")
    ssub = s.add_subparsers(dest="sim_plant", metavar="PLANT")
    e = ssub.add_parser(
        "eps", help="the EPS rack at 400 Hz with a controller",
        description="Run the simulated EPS rack (models/eps_rack.py) in closed loop at 400 Hz and print "
                    "rise_time_s, settling_time_s, overshoot_pct, steady_state_error_pct, rms_error_deg "
                    "and lag_s (metrics that do not apply to the scenario are null).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="scenarios:\n"
               "  step:+10, step:-10     a step of that many degrees at t = 0 (2 s by default)\n"
               "  sine:FREQ:AMP          AMP is the peak: sine:0.5:10 swings +-10 deg (two periods)\n"
               "  csv:FILE               columns time_s, r_deg; held between rows (the file's span)\n")
    e.add_argument("--scenario", required=True,
                   help="step:ANGLE, sine:FREQ:AMP or csv:FILE; angles within twice the rack's end stop "
                        "(+-93 deg on the shipped board), FREQ below half the loop rate (200 Hz at 400 Hz)")
    e.add_argument("--board", default=None, metavar="BOARD.toml",
                   help="board file: poles, encoder, gear, supply, stops and the controller "
                        "(default models/eps_rack.toml; 'none' for the plant's built-in defaults)")
    e.add_argument("--controller", default=None, metavar="pid|MODEL.json",
                   help="controller: pid (the board's PID; 000 eq. (1) gains in models/eps_rack.toml) or an "
                        "ANN model file (through the board's controller roles, the PID as its fallback)")
    e.add_argument("--duration", type=_positive_float, default=None, metavar="S",
                   help="seconds to simulate, at most 3600 (default: 2 s for steps, two periods for sines, "
                        "the CSV span)")
    e.add_argument("--float", action="store_true",
                   help="run the controller in float64 (models/pid_float.py) instead of the bit-exact composed "
                        "firmware (alignment, homing, control step, commutation steps)")
    e.add_argument("--settle", type=_settle_float, default=None, metavar="S",
                   help="firmware: seconds at 0 deg before the scenario while the drive aligns, homes and "
                        "settles, 0..600 (default 1 s, or the board's alignment + 0.5 s if longer; as annfw hil --sim)")
    e.add_argument("--k-fast", type=int, default=4, choices=range(1, 65), metavar="K",
                   help="firmware: commutation steps per control period (default 4, as the drive PIL)")
    e.add_argument("--json", action="store_true", help="print the metrics as one JSON object on the last line")
    e.add_argument("--plot", metavar="FILE.png", help="plot reference, angle and command to FILE.png")
    e.add_argument("--six-step", action="store_true",
                   help="drive the plant through six-step phase outputs (slower) instead of the averaged voltage")
    e.add_argument("--extra-delay", type=int, default=0, choices=(0, 1, 2), help="extra samples of delay on u")
    e.add_argument("--encoder-noise", type=_bounded(0.0, 1000.0, "a noise in encoder counts"), default=0.0,
                   metavar="COUNTS",
                   help="Gaussian encoder noise, std in counts (seeded)")
    e.add_argument("--seed", type=_bounded(0, 2**32 - 1, "a seed", integer=True), default=0,
                   help="seed for the encoder noise")
    e.add_argument("--no-stribeck", action="store_true", help="switch off the Stribeck friction term")
    e.add_argument("--no-end-stops", action="store_true", help="switch off the end stops at +-46 deg")
    e.set_defaults(func=cmd_sim)
    s.set_defaults(func=lambda a: (s.print_help(), 2)[1])
