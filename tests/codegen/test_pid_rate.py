"""The PID's reference rate limit (board file ``reference_rate_dps``, docs/board-config.md, docs/pid.md):
parsed and rejected as documented, planned into the pid block (``PID_R_STEP_Q`` angle LSB per sample, the
state's ``r_lim``), bit-exact in C (the block, the composed control step, the ANN -> PID bumpless handover
and the HIL sim target), the float PID's ramp, and the generated C of a board without it unchanged."""

from __future__ import annotations

from dataclasses import replace

import json
import re
import shutil
import subprocess
import sys
import types
from pathlib import Path

import jinja2
import numpy as np
import pytest

from annfw.codegen.checks.control_step import ControlStepCheck
from annfw.codegen.checks.pid import PidCheck, context, render
from annfw.codegen.cli_codegen import generate_board
from annfw.hil.cli_sim import make_controller
from annfw.errors import InputError
from annfw.codegen.firmware import angle_frac_of, plan_firmware
from annfw.codegen.reference.control_step import RUN
from annfw.codegen.reference.pid import PidFloat64, PidReference, plan_pid, plan_pid_for_board, run_pid
from annfw.codegen.verify import run_checks
from annfw.models.board import attach_model, load_board
from annfw.models.model_file import load_model
from annfw.models.pid_float import PidFloat
from tests.codegen.test_board import SHIPPED_BOARD, ann_board, board_text, controller_doc, write_board
from tests.codegen.test_pid_limit import STRICT, run_control_outputs
from tests.conftest import ROOT, annfw

RATE = 50.0
FALLBACK = "\n[controller.fallback_pid]\nk1 = 0.113\nk2 = 2.016\nk3 = 0.0000025\nreference_rate_dps = {rate}\n"


def rate_text(rate: str = "50", **replace: str) -> str:
    """The shipped board with ``reference_rate_dps`` added under [controller]."""
    return board_text(anti_windup=f'anti_windup = "clamping"\nreference_rate_dps = {rate}', **replace)


@pytest.fixture(scope="module")
def rated(tmp_path_factory):
    d = tmp_path_factory.mktemp("rate")
    bp = write_board(d, rate_text(align_ms="align_ms = 200.0"))   # a short alignment for the closed loops
    src = d / "src"
    generate_board(str(bp), str(src))
    return bp, src, plan_firmware(load_board(bp))


def one_lsb_rate(board) -> float:
    return board.loop_hz * 2.0 ** -angle_frac_of(board)


# ------------------------------------------------------------------------ board file
def test_parsed_and_default(tmp_path):
    b = load_board(write_board(tmp_path, rate_text()))
    assert b.controller.pid.reference_rate_dps == RATE and b.warnings == []
    assert b.controller.pid.output_limit_v is None                      # independent of the output limit
    fw = plan_firmware(b)
    fa = angle_frac_of(b)
    assert fw.pid.r_step == round(RATE / b.loop_hz * 2**fa) == 64 and fw.pid.r_rate_dps == RATE
    assert plan_pid_for_board(b, fa) == fw.pid
    shipped = replace(load_board(SHIPPED_BOARD), calibration=())   # the literal build, as rate_text()'s
    assert shipped.controller.pid.reference_rate_dps is None
    sp = plan_firmware(shipped).pid
    assert sp.r_step == 0 and sp.r_rate_dps is None
    # everything else of the plan as without the key
    assert {k: v for k, v in vars(fw.pid).items() if k not in ("r_step", "r_rate_dps")} == \
           {k: v for k, v in vars(sp).items() if k not in ("r_step", "r_rate_dps")}
    # an integer, and together with output_limit_v
    b = load_board(write_board(tmp_path, board_text(anti_windup="output_limit_v = 2.0\nreference_rate_dps = 100"),
                               "both.toml"))
    assert (b.controller.pid.reference_rate_dps, b.controller.pid_limits) == (100.0, (-2.0, 2.0))
    assert plan_firmware(b).pid.r_step == 128


@pytest.mark.parametrize("value,words", [
    ("0", "> 0"), ("0.0", "> 0"), ("-50.0", "> 0"), ("-1e-9", "> 0"), ('"50 deg/s"', "a number"),
    ("true", "a number"), ("nan", "finite"), ("inf", "finite"), ("-inf", "finite"),
])
def test_bad_values_rejected(tmp_path, value, words):
    p = write_board(tmp_path, rate_text(value))
    with pytest.raises(InputError) as ei:
        load_board(p)
    e = ei.value
    assert e.file == str(p) and e.field == "controller.reference_rate_dps", str(e)
    assert words in e.expected, str(e)


def test_below_one_lsb_per_sample_rejected_by_the_plan(tmp_path):
    b = load_board(SHIPPED_BOARD)
    one = one_lsb_rate(b)
    assert one == 400.0 / 512
    for rate in (0.5 * one, 0.99 * one, 1e-6):
        p = write_board(tmp_path, rate_text(repr(rate)))
        with pytest.raises(InputError) as ei:
            plan_firmware(load_board(p))
        e = ei.value
        assert e.file == str(p) and e.field == "controller.reference_rate_dps", str(e)
        assert f"at least {one:g} deg/s, one angle LSB per sample" in e.expected, str(e)
    # exactly one LSB per sample is the smallest accepted
    assert plan_firmware(load_board(write_board(tmp_path, rate_text(repr(one)), "one.toml"))).pid.r_step == 1
    # a direct plan names the table it is given
    with pytest.raises(InputError) as ei:
        plan_pid(0.113, 2.016, 2.5e-6, 400.0, -12.0, 12.0, 9, table="controller.fallback_pid", r_rate_dps=0.1)
    assert ei.value.field == "controller.fallback_pid.reference_rate_dps"
    # a huge rate: capped at the largest |r - r_lim| (2^21 angle LSB), which acts the same
    assert plan_pid(0.113, 2.016, 2.5e-6, 400.0, -12.0, 12.0, 9, r_rate_dps=1e300).r_step == 2**21


@pytest.mark.parametrize("value,words", [("-1", "> 0"), ("0.5", "one angle LSB per sample")])
def test_cli_exit_code_2(tmp_path, value, words):
    p = write_board(tmp_path, rate_text(value))
    res = annfw("generate", "--board", p, "-o", tmp_path / "out")
    assert res.returncode == 2, res.stderr
    assert str(p) in res.stderr and "controller.reference_rate_dps" in res.stderr and words in res.stderr


def test_fallback_pid_of_an_ann_board(tmp_path):
    b = load_board(ann_board(tmp_path, controller_doc(), FALLBACK.format(rate="25")))
    c = b.controller
    assert c.kind == "ann" and c.pid.reference_rate_dps == 25.0
    fw = plan_firmware(b)
    assert fw.drive.fallback and fw.pid.r_step == 32
    # bad values: the fallback table's field
    for rate, words in (("0", "> 0"), ("nan", "finite")):
        bad = ann_board(tmp_path, controller_doc(), FALLBACK.format(rate=rate))
        with pytest.raises(InputError) as ei:
            load_board(bad)
        assert ei.value.field == "controller.fallback_pid.reference_rate_dps" and words in ei.value.expected
    small = ann_board(tmp_path, controller_doc(), FALLBACK.format(rate="0.1"))
    with pytest.raises(InputError) as ei:
        plan_firmware(load_board(small))
    assert ei.value.field == "controller.fallback_pid.reference_rate_dps" and ei.value.file == str(small)
    res = annfw("generate", "--board", small, "-o", tmp_path / "out")
    assert res.returncode == 2 and "controller.fallback_pid.reference_rate_dps" in res.stderr and str(small) in res.stderr
    # not a field of [controller] for kind = "ann"
    (tmp_path / "ctrl.json").write_text(json.dumps(controller_doc()))
    text = board_text(kind='kind = "ann"\nmodel = "ctrl.json"', k1="", k2="", k3="", tau_d_s="",
                      anti_windup="reference_rate_dps = 50")
    p = write_board(tmp_path, text, "x.toml")
    with pytest.raises(InputError) as ei:
        load_board(p)
    assert ei.value.field == "controller.reference_rate_dps" and "kind = 'ann'" in ei.value.expected
    res = annfw("generate", "--board", p, "-o", tmp_path / "out2")
    assert res.returncode == 2 and "controller.reference_rate_dps" in res.stderr and str(p) in res.stderr


# ------------------------------------------------------------------------ the references
def test_reference_ramp_moves_at_most_r_step_and_reaches_r(rated):
    _, _, fw = rated
    p = fw.pid
    rng = np.random.default_rng(11)
    n, steps = 48, 600
    af = 2 ** p.angle_frac
    # held steps of random size and sign, a measurement that wanders; some bumpless resets
    hold = rng.integers(50, 250, (n, 1))
    amp = rng.uniform(1, 46, (n, 1)) * af
    k = np.arange(steps)[None, :]
    r = np.round(np.where((k // hold) % 2 == 0, amp, -amp * rng.uniform(0, 1, (n, 1)))).astype(np.int64)
    r[:4] = rng.integers(-2**31, 2**31, (4, steps))                 # far outside +-2^20: clamped first
    y = np.round(rng.uniform(-30, 30, (n, 1)) * af + rng.normal(0, 2, (n, steps)).cumsum(axis=1)).astype(np.int64)
    lo, hi = np.full((n, steps), p.u_lo), np.full((n, steps), p.u_hi)
    reset = rng.random((n, steps)) < 0.01
    u_now = rng.integers(p.u_lo, p.u_hi + 1, (n, steps))
    tr: dict = {}
    us, uf = run_pid(p, r, y, lo, hi, reset, u_now, want_float=True, trace=tr)
    rl = tr["r_lim"]
    yc = np.clip(y, -2**20, 2**20)
    rc = np.clip(r, -2**20, 2**20)
    assert (rl[:, 0] == yc[:, 0]).all()                               # the first step starts at y
    d = np.diff(rl, axis=1)
    moved = ~reset[:, 1:]
    assert np.abs(d[moved]).max() == p.r_step                         # at most r_step, and that often
    # toward r, never past it
    prev = rl[:, :-1]
    assert (np.abs(rc[:, 1:] - rl[:, 1:])[moved] <= np.abs(rc[:, 1:] - prev)[moved]).all()
    assert (np.sign(d[moved]) * np.sign(rc[:, 1:] - prev)[moved] >= 0).all()
    # a bumpless reset restarts the ramp at y, then moves by at most r_step
    rk = np.nonzero(reset)
    assert (np.abs(rl[rk] - yc[rk]) <= p.r_step).all()
    # within one step of r it lands on r exactly
    near = moved & (np.abs(rc[:, 1:] - prev) <= p.r_step)
    assert near.sum() > 1000 and (rl[:, 1:][near] == rc[:, 1:][near]).all()
    # a held step from rest: the ramp of r_step per sample, then r
    ref = PidReference(p)
    st = ref.init_state(1)
    got = [int(st["r_lim"][0]) for _ in range(120) if ref.step(st, np.array([10 * af]), np.array([0]), np.array([p.u_lo]),
                                                             np.array([p.u_hi])) is not None]
    assert got == [min(kk * p.r_step, 10 * af) for kk in range(120)]
    # the float64 error reference follows the same ramp: its r_lim in deg is the integer one exactly
    fl = PidFloat64(p, n)
    for kk in range(steps):
        if reset[:, kk].any():
            fl.bumpless(r[:, kk], y[:, kk], u_now[:, kk], reset[:, kk])
        fl.step(r[:, kk], y[:, kk], lo[:, kk], hi[:, kk])
        assert (fl.r_lim * af == rl[:, kk]).all(), kk
    assert np.abs(us * 2.0**-p.u_frac - uf).max() < 4 * 2.0**-p.u_frac   # and agrees with the fixed point


def test_bumpless_restarts_the_ramp_at_y(rated):
    _, _, fw = rated
    p = fw.pid
    ref = PidReference(p)
    st = ref.init_state(2)
    z = np.zeros(2, dtype=np.int64)
    big = np.array([40 * 512, -40 * 512])
    for _ in range(50):
        ref.step(st, big, z, np.full(2, p.u_lo), np.full(2, p.u_hi))
    assert list(st["r_lim"]) == [49 * p.r_step, -49 * p.r_step]   # the first step at y = 0
    y = np.array([1000, -3000])
    ref.bumpless(st, big, y, np.array([5000, -7000]))
    assert list(st["r_lim"]) == list(y)
    assert list(st["i"]) == [5000 << p.acc_shift, -7000 << p.acc_shift]   # e = r_lim - y = 0: I = u_now
    ref.step(st, big, y, np.full(2, p.u_lo), np.full(2, p.u_hi))
    assert list(st["r_lim"]) == [1000 + p.r_step, -3000 - p.r_step]
    # without the rate limit: no r_lim in the state, I = u_now - K1 e
    plain = PidReference(plan_firmware(load_board(SHIPPED_BOARD)).pid)
    st = plain.init_state(1)
    assert "r_lim" not in st
    plain.bumpless(st, np.array([40 * 512]), np.array([0]), np.array([5000]))
    assert st["i"][0] != 5000 << p.acc_shift


def test_float_pid_tracks_a_step_as_a_ramp(tmp_path):
    ts = 1 / 400.0
    pid = PidFloat(r_rate_dps=RATE)
    seen = []
    for k in range(200):
        pid.step(10.0, 2.0)
        seen.append(pid.r_lim)
    # the first step starts at y, then RATE Ts = 0.125 deg per step until r
    expect = [min(10.0, 2.0 + RATE * ts * k) for k in range(200)]
    assert np.allclose(seen, expect, atol=1e-9) and seen[-1] == 10.0
    assert abs(seen[10] - seen[9] - RATE * ts) < 1e-12
    pid.reset()
    assert pid.r_lim is None
    pid.step(-5.0, 1.0)
    assert pid.r_lim == 1.0
    # with the rate limit the first command is 0 (e = 0); without it, K1 e
    assert PidFloat(r_rate_dps=RATE).step(10.0, 0.0) == 0.0
    # the float PID of annfw sim eps --float: from the board
    b = load_board(write_board(tmp_path, rate_text()))
    c = make_controller(None, True, b)
    assert c.r_rate_dps == RATE and (c.u_min, c.u_max) == (-12.0, 12.0)   # the command is not limited
    assert make_controller(None, True, load_board(SHIPPED_BOARD)).r_rate_dps is None


def _old_pid_float():
    """models/pid_float.py as it was before reference_rate_dps (None outside a git checkout)."""
    try:
        text = subprocess.run(["git", "show", "ee7c449:models/pid_float.py"], cwd=ROOT, capture_output=True,
                              text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    mod = types.ModuleType("_old_pid_float")
    sys.modules[mod.__name__] = mod     # the dataclass decorator looks its module up
    try:
        exec(compile(text, "old_pid_float.py", "exec"), mod.__dict__)
    finally:
        del sys.modules[mod.__name__]
    return mod.PidFloat


def test_float_pid_without_the_rate_is_unchanged():
    old = _old_pid_float()
    if old is None:
        pytest.skip("no git history")
    rng = np.random.default_rng(2)
    r = np.repeat(rng.uniform(-40, 40, 20), 50)
    y = np.cumsum(rng.normal(0, 0.3, r.size))
    for kw in ({}, {"u_max": 1.0, "u_min": -1.0, "tau_d": 0.01}):
        a, b = PidFloat(**kw), old(**kw)
        for k in range(r.size):
            if k == 500:
                a.reset(), b.reset()
            assert a.step(r[k], y[k]) == b.step(r[k], y[k])     # bit for bit
            assert (a.integral, a.d_term) == (b.integral, b.d_term)


# ------------------------------------------------------------------------ C
def test_verify_board_bit_exact_cli(rated):
    bp, src, fw = rated
    h = (src / "pid.h").read_text()
    assert re.search(rf"#define PID_R_STEP_Q \({fw.pid.r_step}\)", h) and "int32_t r_lim;" in h
    res = annfw("verify", "--board", bp, "--source", src, "--vectors", "400", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert doc["mismatches"] == 0 and "pid" in doc["blocks"] and "control_step" in doc["blocks"]


def test_verify_catches_one_lsb_of_the_rate(tmp_path, rated):
    _, src, fw = rated
    assert run_checks([PidCheck(fw.pid)], src, 2000, 3)["blocks"]["pid"]["mismatches"] == 0
    for delta in (1, -1):
        d = tmp_path / f"p{delta}"
        shutil.copytree(src, d)
        f = d / "pid.h"
        text = f.read_text()
        new = re.sub(r"#define PID_R_STEP_Q \((\d+)\)", lambda m: f"#define PID_R_STEP_Q ({int(m.group(1)) + delta})",
                     text)
        assert new != text
        f.write_text(new)
        s = run_checks([PidCheck(fw.pid)], d, 2000, 3)
        assert s["blocks"]["pid"]["mismatches"] > 0


def _render_to(plan, d: Path, src: Path) -> Path:
    d.mkdir()
    for name, (_, text) in render(plan, "t").items():
        (d / name).write_text(text)
    shutil.copy(src / "annfw_fixed.h", d)
    return d


def test_c_builds_warning_free_and_ramps(tmp_path, rated):
    _, src, fw = rated
    forms = {"board": src,
             "bc32": _render_to(plan_pid(0.113, 2.016, 2.5e-6, 400.0, -12.0, 12.0, 9, anti_windup="back_calculation",
                                         kb=100.0, r_rate_dps=RATE), tmp_path / "bc32", src),
             "big64": _render_to(plan_pid(50.0, 2000.0, 0.01, 400.0, -12.0, 12.0, 9, r_rate_dps=RATE),
                                 tmp_path / "big64", src),
             "bigbc64": _render_to(plan_pid(50.0, 2000.0, 0.01, 400.0, -12.0, 12.0, 9, anti_windup="back_calculation",
                                            kb=50.0, r_rate_dps=RATE), tmp_path / "bigbc64", src)}
    assert "int64_t i_acc" in (forms["big64"] / "pid.h").read_text()
    assert "int32_t i_acc" in (forms["bc32"] / "pid.h").read_text()
    for d in forms.values():
        for cc in ("gcc", "clang"):
            if shutil.which(cc):
                subprocess.run([cc, *STRICT, "-O2", "-c", str(d / "pid.c"), "-o", str(tmp_path / "x.o"), f"-I{d}"],
                               check=True)
        if shutil.which("arm-none-eabi-gcc"):
            subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", *STRICT, "-O2", "-c", str(d / "pid.c"),
                            "-o", str(tmp_path / "x.o"), f"-I{d}"], check=True)
    for cc in ("gcc", "clang"):
        if shutil.which(cc):
            subprocess.run([cc, *STRICT, "-O2", "-c", str(src / "annfw_drive.c"), "-o", str(tmp_path / "x.o"),
                            f"-I{src}"], check=True)
    # the C ramp: from y on the first step, r_step per step, bumpless and enter_step restart it at y
    main = tmp_path / "main.c"
    main.write_text("""#include <stdio.h>
#include "pid.h"
int main(void) {
    pid_state_t s; int k;
    pid_init(&s);
    printf("%ld", (long)s.r_lim);
    for (k = 0; k < 3; k++) {
        (void)pid_step(&s, 20 * 512, 100, -32768, 32767);
        printf(" %ld", (long)s.r_lim);
    }
    pid_bumpless(&s, 20 * 512, -700, 0);
    printf(" %ld", (long)s.r_lim);
    (void)pid_enter_step(&s, -20 * 512, 300, 0, -32768, 32767);
    printf(" %ld\\n", (long)s.r_lim);
    return 0;
}
""")
    exe = tmp_path / "m"
    subprocess.run(["gcc", *STRICT, "-O2", str(main), str(src / "pid.c"), f"-I{src}", "-o", str(exe)], check=True)
    got = list(map(int, subprocess.run([str(exe)], capture_output=True, text=True, check=True).stdout.split()))
    r = fw.pid.r_step
    assert got == [0, 100, 100 + r, 100 + 2 * r, -700, 300 - r]


def test_board_without_the_key_renders_unchanged(tmp_path):
    """The shipped board (no reference_rate_dps): pid.c / pid.h as the templates before the option rendered them."""
    src = tmp_path / "src"
    generate_board(str(SHIPPED_BOARD), str(src))
    for name in ("pid.c", "pid.h"):
        text = (src / name).read_text()
        assert "PID_R_STEP_Q" not in text and "r_lim" not in text and "pid_ramp" not in text
    fw = plan_firmware(load_board(SHIPPED_BOARD))
    lit = plan_firmware(replace(load_board(SHIPPED_BOARD), calibration=()))   # the literal build's PID
    plans = [lit.pid, plan_pid(0.113, 2.016, 2.5e-6, 400.0, -12.0, 12.0, 9, anti_windup="back_calculation", kb=100.0),
             plan_pid(50.0, 2000.0, 0.01, 400.0, -12.0, 12.0, 9),
             plan_pid(50.0, 2000.0, 0.01, 400.0, -12.0, 12.0, 9, anti_windup="back_calculation", kb=50.0)]
    assert [p.acc_bits for p in plans] == [32, 32, 64, 64]
    old = {}
    for name in ("pid.c.j2", "pid.h.j2"):
        try:
            old[name] = subprocess.run(["git", "show", f"ee7c449:firmware_templates/{name}"], cwd=ROOT,
                                       capture_output=True, text=True, check=True).stdout
        except (OSError, subprocess.CalledProcessError):
            pytest.skip("no git history")
    env = jinja2.Environment(loader=jinja2.DictLoader(old), undefined=jinja2.StrictUndefined,
                             keep_trailing_newline=True, trim_blocks=False, lstrip_blocks=False)
    for p in plans:
        now = render(p, "t")
        for name in ("pid.c", "pid.h"):
            assert now[name][1] == env.get_template(name + ".j2").render(context(p, "t")), name
    assert render(fw.pid, load_board(SHIPPED_BOARD).name, load_board(SHIPPED_BOARD).sha256)["pid.c"][1] == \
        (src / "pid.c").read_text()


# ------------------------------------------------------------------------ the composed drive
def test_closed_loop_control_step_bit_exact(tmp_path, rated):
    """The composed control step of the rated board, bit-exact in C; its reference ramps in RUN."""
    _, src, fw = rated
    c = ControlStepCheck(fw)
    c.seq_ctrl = 12 + fw.drive.align_steps + 300
    s = run_checks([c], src, 4 * c.seq_ctrl, 7)
    assert s["mismatches"] == 0, s["first_mismatch"]
    run_u = np.concatenate([u[st == RUN] for st, _, u in run_control_outputs(c.last_sets)])
    assert len(run_u) > 300
    # the ramp acts on these runs: one LSB more of PID_R_STEP_Q is caught by the control step too
    d = tmp_path / "p"
    shutil.copytree(src, d)
    f = d / "pid.h"
    f.write_text(re.sub(r"#define PID_R_STEP_Q \((\d+)\)", lambda m: f"#define PID_R_STEP_Q ({int(m.group(1)) + 1})",
                        f.read_text()))
    assert run_checks([c], d, 4 * c.seq_ctrl, 7)["mismatches"] > 0


def test_ann_to_rated_pid_bumpless_bit_exact(tmp_path):
    """An ANN board whose fallback PID has the rate limit: the handover (and back) bit-exact in C."""
    (tmp_path / "m.json").write_text(json.dumps(controller_doc(np.random.default_rng(13), name="annc")))
    bp = write_board(tmp_path, rate_text(align_ms="align_ms = 200.0"))
    board = attach_model(load_board(bp), load_model(tmp_path / "m.json"))
    fw = plan_firmware(board)
    assert fw.drive.fallback and fw.pid.r_step == 64
    src = tmp_path / "src"
    generate_board(str(bp), str(src), str(tmp_path / "m.json"))
    assert "PID_R_STEP_Q" in (src / "pid.h").read_text()
    c = ControlStepCheck(fw)
    c.seq_ctrl = 12 + fw.drive.align_steps + 300
    s = run_checks([c], src, 8 * c.seq_ctrl, 3)
    assert s["mismatches"] == 0, s["first_mismatch"]
    switches = sum(int(((st[1:] == RUN) & (st[:-1] == RUN) & (act[1:] != act[:-1])).sum())
                   for st, act, _ in run_control_outputs(c.last_sets))
    assert switches >= 1


def test_hil_sim_target_bit_exact(tmp_path):
    from annfw.hil.drive_target import board_identity, build_sim_drive, run_drive_pil
    from annfw.hil.link import ExpectedIdentity, LinkSession
    from annfw.hil.simtarget import SimTarget
    from annfw.hil.transport import SerialMessageTransport, SerialTransport
    from annfw.hil.drive_sim import run_period

    bp = write_board(tmp_path, rate_text())
    run_at = run_period(load_board(bp))
    exe = build_sim_drive(bp, tmp_path / "sim")
    steps = run_at + 116
    with SimTarget([str(exe)], "pty") as st:
        s = LinkSession(SerialMessageTransport(SerialTransport(st.endpoint)))
        try:
            s.handshake(ExpectedIdentity(bytes(32), board_identity(bp)))
            res = run_drive_pil(s, bp, np.where(np.arange(steps) >= run_at + 36, 10.0, 0.0))
        finally:
            s.close()
    assert res.mismatches == 0, res.first_mismatch
    assert 3 in res.state


def test_sim_eps_end_to_end(tmp_path):
    """``annfw sim eps`` (the firmware and --float) of a board with reference_rate_dps: a slower rise."""
    p = write_board(tmp_path, rate_text("20"))
    for flag in ((), ("--float",)):
        out = {}
        for name, board in (("rated", p), ("plain", SHIPPED_BOARD)):
            res = annfw("sim", "eps", "--board", board, "--scenario", "step:+10", "--json", *flag)
            assert res.returncode == 0, res.stderr
            out[name] = json.loads(res.stdout.splitlines()[-1])
            assert np.isfinite(out[name]["rms_error_deg"])
        # 10 deg at 20 deg/s: a 0.5 s ramp; the 10-90 % rise takes at least 0.4 s
        assert out["rated"]["rise_time_s"] >= 0.35 > out["plain"]["rise_time_s"], (flag, out)
