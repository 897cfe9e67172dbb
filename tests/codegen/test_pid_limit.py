"""The PID's own output limit (board file ``output_limit_v``, docs/board-config.md, docs/pid.md):
parsed and rejected as documented, planned into the pid block (its clamp, integrator and anti-windup at
+-output_limit_v, the command format and the drive at the controller's range), bit-exact in C, honoured
by the float PID of ``annfw sim eps --float``, and the ANN -> PID bumpless transfer from a command
outside it."""

from __future__ import annotations

import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from annfw.codegen.checks.control_step import OUT_CTRL, ControlStepCheck
from annfw.codegen.checks.pid import PidCheck
from annfw.codegen.cli_codegen import generate_board
from annfw.hil.cli_sim import make_controller
from annfw.errors import InputError
from annfw.codegen.firmware import plan_firmware
from annfw.codegen.reference.control_step import RUN
from annfw.codegen.reference.pid import PidFloat64, PidReference, plan_pid_for_board, run_pid
from annfw.codegen.verify import run_checks
from annfw.models.board import attach_model, load_board
from annfw.models.model_file import load_model
from tests.codegen.test_board import SHIPPED_BOARD, ann_board, board_text, controller_doc, write_board
from tests.conftest import annfw

LIMIT = 1.0
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]


def limited_text(limit: str = "1.0", **replace: str) -> str:
    """The shipped board with ``output_limit_v = LIMIT`` added under [controller]."""
    return board_text(anti_windup=f'anti_windup = "clamping"\noutput_limit_v = {limit}', **replace)


def fast_text() -> str:
    # the closed-loop checks below only need a short alignment: 200 ms whatever the shipped align_ms
    return limited_text(align_ms="align_ms = 200.0")


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    d = tmp_path_factory.mktemp("lim")
    bp = write_board(d, fast_text())
    src = d / "src"
    generate_board(str(bp), str(src))
    return bp, src, plan_firmware(load_board(bp))


def s16(x):
    x = np.asarray(x, dtype=np.int64) & 0xFFFF
    return np.where(x >= 0x8000, x - 0x10000, x)


def run_control_outputs(sets):
    """(state, active, u) of every control event of every sequence, one row per sequence."""
    rows = []
    for v in sets:
        for q in range(v.shape[0]):
            c = v.want[q][v.rec["type"][q] == 1].copy().view(OUT_CTRL).reshape(-1)
            rows.append((c["state"] & 0x7F, c["state"] >> 7, s16(c["cmd"])))
    return rows


# ------------------------------------------------------------------------ board file
def test_parsed_and_default(tmp_path):
    b = load_board(write_board(tmp_path, limited_text()))
    c = b.controller
    assert c.pid.output_limit_v == LIMIT and c.pid_limits == (-LIMIT, LIMIT)
    assert (c.output_min, c.output_max) == (-12.0, 12.0) and b.warnings == []
    shipped = load_board(SHIPPED_BOARD).controller
    assert shipped.pid.output_limit_v is None and shipped.pid_limits == (shipped.output_min, shipped.output_max)
    # the limit may equal the smaller magnitude of an asymmetric range
    b = load_board(write_board(tmp_path, limited_text("5", output_min="output_min = -5.0"), "a.toml"))
    assert b.controller.pid_limits == (-5.0, 5.0)


@pytest.mark.parametrize("value,words", [
    ("0", "> 0"), ("0.0", "> 0"), ("-1.0", "> 0"), ("12.5", "<= 12"), ('"1 V"', "a number"), ("true", "a number"),
    ("nan", "finite"), ("inf", "finite"),
])
def test_bad_values_rejected(tmp_path, value, words):
    p = write_board(tmp_path, limited_text(value))
    with pytest.raises(InputError) as ei:
        load_board(p)
    e = ei.value
    assert e.file == str(p) and e.field == "controller.output_limit_v", str(e)
    assert words in e.expected, str(e)


def test_larger_than_the_smaller_magnitude_of_the_range(tmp_path):
    p = write_board(tmp_path, limited_text("3.0", output_min="output_min = -2.0"))
    with pytest.raises(InputError) as ei:
        load_board(p)
    assert ei.value.field == "controller.output_limit_v" and "<= 2" in ei.value.expected


def test_cli_exit_code_2(tmp_path):
    p = write_board(tmp_path, limited_text("-1"))
    res = annfw("generate", "--board", p, "-o", tmp_path / "out")
    assert res.returncode == 2
    assert str(p) in res.stderr and "controller.output_limit_v" in res.stderr and "> 0" in res.stderr


def test_fallback_pid_of_an_ann_board(tmp_path):
    extra = ('\n[controller.fallback_pid]\nk1 = 0.113\nk2 = 2.016\nk3 = 0.0000025\noutput_limit_v = 1.5\n')
    b = load_board(ann_board(tmp_path, controller_doc(), extra))
    c = b.controller
    assert c.kind == "ann" and c.pid_limits == (-1.5, 1.5) and (c.output_min, c.output_max) == (-12.0, 12.0)
    fw = plan_firmware(b)
    assert fw.pid.u_hi == int(1.5 * 2**fw.drive.u_frac) and fw.drive.u_hi == 12 * 2**fw.drive.u_frac
    # bad value: the fallback table's field
    bad = ann_board(tmp_path, controller_doc(), extra.replace("1.5", "0"))
    with pytest.raises(InputError) as ei:
        load_board(bad)
    assert ei.value.field == "controller.fallback_pid.output_limit_v"
    # not a field of [controller] for kind = "ann"
    (tmp_path / "ctrl.json").write_text(json.dumps(controller_doc()))
    text = board_text(kind='kind = "ann"\nmodel = "ctrl.json"', k1="", k2="", k3="", tau_d_s="",
                      anti_windup="output_limit_v = 1.0")
    with pytest.raises(InputError) as ei:
        load_board(write_board(tmp_path, text, "x.toml"))
    assert ei.value.field == "controller.output_limit_v" and "kind = 'ann'" in ei.value.expected
    # a model that tightens the range below the limit: the PID uses the model's range, with a warning
    doc = controller_doc(u=(-1.0, 12.0))
    b = load_board(ann_board(tmp_path, doc, extra))
    assert b.controller.pid_limits == (-1.0, 1.5)
    assert any("output_limit_v" in w for w in b.warnings)


@pytest.mark.parametrize("gain", ["k1", "k2", "k3"])
def test_fallback_gain_too_large_names_the_fallback_table(tmp_path, gain):
    # in range for the board reader, too large for the fixed-point plan: the plan's error names the table
    big = {"k1": "1e4", "k2": "1e6", "k3": "1e4"}[gain]
    gains = {"k1": "0.113", "k2": "2.016", "k3": "0.0000025", gain: big}
    extra = "\n[controller.fallback_pid]\n" + "".join(f"{k} = {v}\n" for k, v in gains.items())
    b = load_board(ann_board(tmp_path, controller_doc(), extra))
    with pytest.raises(InputError) as ei:
        plan_firmware(b)
    assert ei.value.field == f"controller.fallback_pid.{gain}" and "expected a gain below" in ei.value.expected
    pid = load_board(write_board(tmp_path, board_text(**{gain: f"{gain} = {big}"}), "pid.toml"))
    with pytest.raises(InputError) as ei:
        plan_firmware(pid)
    assert ei.value.field == f"controller.{gain}"


# ------------------------------------------------------------------------ the plan and the pid block
def test_plan_limits_the_pid_not_the_drive(limited):
    _, src, fw = limited
    uf = fw.drive.u_frac
    full = plan_firmware(load_board(SHIPPED_BOARD))
    assert uf == full.drive.u_frac == fw.pid.u_frac                       # one command format
    assert (fw.pid.u_lo, fw.pid.u_hi) == (-int(LIMIT * 2**uf), int(LIMIT * 2**uf))
    assert (fw.drive.u_lo, fw.drive.u_hi) == (full.drive.u_lo, full.drive.u_hi)   # the drive: +-12 V
    assert (fw.drive.soft_k, fw.drive.home_u) == (full.drive.soft_k, full.drive.home_u)
    assert fw.pid.acc_hi == fw.pid.u_hi << fw.pid.acc_shift
    assert plan_pid_for_board(load_board(limited[0]), fw.pid.angle_frac) == fw.pid
    h = (src / "pid.h").read_text()
    assert re.search(rf"#define PID_U_MAX_Q \({fw.pid.u_hi}\)", h) and re.search(rf"#define PID_U_MIN_Q \({fw.pid.u_lo}\)", h)
    assert re.search(rf"#define U_HI\s+\({full.drive.u_hi}\)", (src / "annfw_drive.c").read_text())


def test_reference_never_exceeds_the_limit_and_bumpless_clamps(limited):
    _, _, fw = limited
    p = fw.pid
    rng = np.random.default_rng(5)
    n, steps = 64, 300
    af = 2.0**p.angle_frac
    r = (rng.uniform(-46, 46, (n, 1)) * af).astype(np.int64) * np.ones((1, steps), dtype=np.int64)
    y = (rng.uniform(-46, 46, (n, steps)) * af).astype(np.int64)
    wide_lo, wide_hi = np.full((n, steps), -32768), np.full((n, steps), 32767)   # wider than the PID's: clamped
    reset = rng.random((n, steps)) < 0.05
    u_now = rng.integers(-32768, 32768, (n, steps))                         # mostly far outside +-1 V
    u, uf = run_pid(p, r, y, wide_lo, wide_hi, reset, u_now, want_float=True)
    assert np.abs(u).max() == p.u_hi == int(LIMIT * 2**p.u_frac)           # reached, never exceeded
    assert np.abs(uf).max() <= LIMIT + 1e-12
    # bumpless from a command outside the limit: the integrator starts at the limit
    ref = PidReference(p)
    st = ref.init_state(2)
    ref.bumpless(st, np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64), np.array([20000, -20000]))
    assert list(st["i"]) == [p.acc_hi, p.acc_lo]
    out = ref.step(st, np.zeros(2, dtype=np.int64), np.zeros(2, dtype=np.int64), np.array([-32768] * 2),
                   np.array([32767] * 2))
    assert list(out) == [p.u_hi, p.u_lo]
    fl = PidFloat64(p, 2)
    fl.bumpless(np.zeros(2), np.zeros(2), np.array([20000, -20000]))
    assert list(fl.i) == [LIMIT, -LIMIT]


def test_c_pid_never_exceeds_the_limit_and_builds_warning_free(tmp_path, limited):
    _, src, fw = limited
    for cc in ("gcc", "clang"):
        if shutil.which(cc):
            for c in ("pid.c", "annfw_drive.c"):
                subprocess.run([cc, *STRICT, "-O2", "-c", str(src / c), "-o", str(tmp_path / "x.o"), f"-I{src}"],
                               check=True)
    if shutil.which("arm-none-eabi-gcc"):
        for c in ("pid.c", "annfw_drive.c"):
            subprocess.run(["arm-none-eabi-gcc", "-mcpu=cortex-m4", "-mthumb", *STRICT, "-O2", "-c", str(src / c),
                            "-o", str(tmp_path / "x.o"), f"-I{src}"], check=True)
    # the C block driven hard both ways, wide per-step limits, bumpless from +-12 V
    main = tmp_path / "main.c"
    main.write_text("""#include <stdio.h>
#include "pid.h"
int main(void) {
    pid_state_t s; int k; int hi = 0, lo = 0, first = 0;
    pid_init(&s);
    for (k = 0; k < 4000; k++) {
        const int32_t r = (k / 500) % 2 ? 46 * 512 : -46 * 512;
        const int16_t u = pid_step(&s, r, 0, -32768, 32767);
        if (u > hi) hi = u;
        if (u < lo) lo = u;
    }
    pid_bumpless(&s, 0, 0, 24576);
    first = pid_step(&s, 0, 0, -32768, 32767);
    printf("%d %d %d %d\\n", lo, hi, first, pid_enter_step(&s, 0, 0, -24576, -32768, 32767));
    return 0;
}
""")
    exe = tmp_path / "m"
    subprocess.run(["gcc", *STRICT, "-O2", str(main), str(src / "pid.c"), f"-I{src}", "-o", str(exe)], check=True)
    lo, hi, first, enter = map(int, subprocess.run([str(exe)], capture_output=True, text=True,
                                                   check=True).stdout.split())
    assert (lo, hi, first, enter) == (fw.pid.u_lo, fw.pid.u_hi, fw.pid.u_hi, fw.pid.u_lo)


def test_verify_board_bit_exact_cli(limited):
    bp, src, _ = limited
    res = annfw("verify", "--board", bp, "--source", src, "--vectors", "400", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert doc["mismatches"] == 0 and "pid" in doc["blocks"] and "control_step" in doc["blocks"]


def test_verify_catches_one_lsb_of_the_limit(tmp_path, limited):
    _, src, fw = limited
    d = tmp_path / "p"
    shutil.copytree(src, d)
    f = d / "pid.h"
    text = f.read_text()
    new = re.sub(r"#define PID_U_MAX_Q \((\d+)\)", lambda m: f"#define PID_U_MAX_Q ({int(m.group(1)) + 1})", text)
    assert new != text
    f.write_text(new)
    s = run_checks([PidCheck(fw.pid)], d, 2000, 3)
    assert s["blocks"]["pid"]["mismatches"] > 0


def test_closed_loop_pid_stays_inside_the_limit(tmp_path, limited):
    """The composed control step of the limited board, bit-exact in C; its command in RUN within +-1 V."""
    _, src, fw = limited
    c = ControlStepCheck(fw)
    c.seq_ctrl = 12 + fw.drive.align_steps + 300
    s = run_checks([c], src, 4 * c.seq_ctrl, 7)
    assert s["mismatches"] == 0, s["first_mismatch"]
    run_u = np.concatenate([u[st == RUN] for st, _, u in run_control_outputs(c.last_sets)])
    assert len(run_u) > 300 and np.abs(run_u).max() <= fw.pid.u_hi
    assert np.abs(run_u).max() == fw.pid.u_hi    # the limit is reached on these runs


def test_ann_to_limited_pid_bumpless_from_outside_the_limit(tmp_path, limited):
    """MODEL + the limited board: the ANN keeps +-12 V, the fallback PID +-1 V; a switch from an ANN
    command beyond 1 V starts the PID at its limit, bit-exact in C."""
    bp, _, _ = limited
    (tmp_path / "m.json").write_text(json.dumps(controller_doc(np.random.default_rng(13), name="annc")))
    board = attach_model(load_board(bp), load_model(tmp_path / "m.json"))
    fw = plan_firmware(board)
    assert fw.drive.fallback and (fw.pid.u_lo, fw.pid.u_hi) == (-int(LIMIT * 2**fw.pid.u_frac), int(LIMIT * 2**fw.pid.u_frac))
    assert fw.drive.u_hi == 12 * 2**fw.drive.u_frac
    src = tmp_path / "src"
    generate_board(str(bp), str(src), str(tmp_path / "m.json"))
    c = ControlStepCheck(fw)
    c.seq_ctrl = 12 + fw.drive.align_steps + 300
    s = run_checks([c], src, 8 * c.seq_ctrl, 3)
    assert s["mismatches"] == 0, s["first_mismatch"]
    outside = 0
    for st, act, u in run_control_outputs(c.last_sets):
        pid_run = (st == RUN) & (act == 1)
        assert np.abs(u[pid_run]).max(initial=0) <= fw.pid.u_hi
        k = np.nonzero(pid_run[1:] & (st[:-1] == RUN) & (act[:-1] == 0))[0] + 1
        for j in k:
            if abs(u[j - 1]) > fw.pid.u_hi:        # the ANN's last command beyond the PID's limit
                outside += 1
                assert abs(u[j]) <= fw.pid.u_hi      # the PID's first command: inside its limit (bit-exact above;
                #  where |K1 e| < the limit it is the limit on the ANN's side, test_reference_..._bumpless_clamps)
    assert outside >= 1
    assert np.abs(np.concatenate([u[(st == RUN) & (act == 0)] for st, act, u in
                                  run_control_outputs(c.last_sets)])).max() > fw.pid.u_hi   # the ANN is not limited


# ------------------------------------------------------------------------ float PID and annfw sim eps
def test_float_pid_from_the_board(tmp_path):
    b = load_board(write_board(tmp_path, limited_text()))
    pid = make_controller(None, True, b)
    assert (pid.u_min, pid.u_max) == (-LIMIT, LIMIT)
    us = [pid.step(40.0, 0.0) for _ in range(200)] + [pid.step(-40.0, 0.0) for _ in range(200)]
    assert max(us) == LIMIT and min(us) == -LIMIT
    full = make_controller(None, True, load_board(SHIPPED_BOARD))
    assert (full.u_min, full.u_max) == (-12.0, 12.0)


def test_sim_eps_end_to_end(tmp_path):
    """A copy of the shipped board with output_limit_v = 1.0 under [controller]: the firmware and --float."""
    p = write_board(tmp_path, limited_text())
    out = {}
    for flag in ((), ("--float",)):
        res = annfw("sim", "eps", "--board", p, "--scenario", "step:+10", "--json", *flag)
        assert res.returncode == 0, res.stderr
        out[flag] = json.loads(res.stdout.splitlines()[-1])
        assert np.isfinite(out[flag]["rms_error_deg"])
