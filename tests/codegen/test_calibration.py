"""Calibration (issue 14): the board's [calibration] table, the page annfw_cal_t, annfw_cal_write, the hand-over
at the start of the control step, the plan's proof over the ranges, bumpless K2 changes, and the C against the
Python reference with gain changes mid-run."""

from __future__ import annotations

import re
import shutil
import struct
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from annfw.codegen import build
from annfw.codegen.calibration import E_RANGE, calibration_fields
from annfw.codegen.checks.control_step import ControlStepCheck, DriveVectors, out_ctrl_x, run_lead
from annfw.codegen.checks.pid import PidCheck
from annfw.codegen.cli_codegen import generate_board
from annfw.codegen.firmware import DriveModel, plan_firmware
from annfw.codegen.reference.control_step import RUN
from annfw.codegen.reference.pid import int32_bounds, plan_pid_for_board
from annfw.codegen.verify import run_checks
from annfw.errors import InputError
from annfw.models.board import load_board
from tests.conftest import ROOT

BOARD = ROOT / "models" / "eps_rack.toml"
SHIPPED = {"pid_k1": 0.113, "pid_k2": 2.016, "pid_k3": 0.0000025, "current_limit_a": 60.0, "soft_stop_band_deg": 3.0}


@pytest.fixture(scope="module")
def fw():
    return plan_firmware(load_board(BOARD))


@pytest.fixture(scope="module")
def src(tmp_path_factory):
    d = tmp_path_factory.mktemp("cal_src")
    import contextlib
    import io
    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        generate_board(str(BOARD), str(d), None)
    return d


def board_with(tmp_path: Path, table: str, text: str | None = None) -> Path:
    """The shipped board with its [calibration] table replaced by ``table`` (lines of key = {min, max})."""
    text = text if text is not None else BOARD.read_text()
    head, _, tail = text.partition("[calibration]\n")
    rest = tail.split("\n\n", 1)
    p = tmp_path / "b.toml"
    p.write_text(head + "[calibration]\n" + table + "\n\n" + (rest[1] if len(rest) > 1 else ""))
    return p


# ---------------------------------------------------------------------------------------- the board file
def test_shipped_ranges_hold_50_percent_around_the_values(fw):
    b = fw.board
    got = {k: (lo, hi) for k, lo, hi in b.calibration}
    assert set(got) == set(SHIPPED)
    for k, v in SHIPPED.items():
        lo, hi = got[k]
        assert lo <= 0.5 * v and hi >= 1.5 * v, k


@pytest.mark.parametrize("table,field,what", [
    ("pid_k1 = {min = 0.2, max = 0.3}", "calibration.pid_k1", "containing the board's controller.k1 = 0.113"),
    ("pid_k1 = {min = 0.1, max = 0.05}", "calibration.pid_k1", "expected min <= max"),
    ("pid_k2 = {min = -1.0, max = 3.0}", "calibration.pid_k2.min", "gain >= 0"),
    ("pid_k1 = {min = 0.05}", "calibration.pid_k1.max", "missing required field"),
    ("pid_k1 = {min = 0.05, max = 0.2, step = 1}", "calibration.pid_k1.step", "unknown field"),
    ("pid_k4 = {min = 0.05, max = 0.2}", "calibration.pid_k4", "unknown field"),
    ("pid_k1 = 0.1", "calibration.pid_k1", "expected a table"),
    ("reference_rate_dps = {min = 10.0, max = 50.0}", "calibration.reference_rate_dps",
     "expected controller.reference_rate_dps on the board"),
    ("soft_stop_band_deg = {min = 0.0, max = 5.0}", "calibration.soft_stop_band_deg.min", "band > 0"),
    ("soft_stop_band_deg = {min = 1.0, max = 30.0}", "calibration.soft_stop_band_deg.max", "at most 23"),
    ("current_limit_a = {min = 0.0, max = 90.0}", "calibration.current_limit_a.min", "> 0"),
    ("current_limit_a = {min = 10.0, max = \"x\"}", "calibration.current_limit_a.max", "expected a number"),
])
def test_bad_calibration_tables_name_the_field(tmp_path, table, field, what):
    with pytest.raises(InputError) as ei:
        load_board(board_with(tmp_path, table))
    assert ei.value.field == field and what in ei.value.expected, (ei.value.field, ei.value.expected)
    assert str(tmp_path / "b.toml") in str(ei.value)


def test_bad_table_exits_2_and_writes_nothing(tmp_path):
    bad = board_with(tmp_path, "pid_k1 = {min = 0.2, max = 0.3}")
    out = tmp_path / "out"
    res = subprocess.run([str(ROOT / ".venv" / "bin" / "annfw"), "generate", "--board", str(bad), "-o", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "calibration.pid_k1" in res.stderr and "Traceback" not in res.stderr
    assert not out.exists() or not any(out.iterdir())


def test_current_limit_needs_one_on_the_board(tmp_path):
    text = re.sub(r"^current_limit_a = 60\.0.*\n", "", BOARD.read_text(), flags=re.M)
    with pytest.raises(InputError) as ei:
        load_board(board_with(tmp_path, "current_limit_a = {min = 20.0, max = 90.0}", text))
    assert ei.value.field == "calibration.current_limit_a" and "power.current_limit_a" in ei.value.expected


def test_pid_gains_need_a_pid(tmp_path):
    (tmp_path / "ctrl.json").write_text((ROOT / "models" / "eps_controller_6-10-1_refmodel.json").read_text())
    text = re.sub(r'kind = "pid"\n(?:.*\n)*?anti_windup = "clamping"\n',
                  'kind = "ann"\noutput_min = -12.0\noutput_max = 12.0\nmodel = "ctrl.json"\n', BOARD.read_text())
    with pytest.raises(InputError) as ei:
        load_board(board_with(tmp_path, "pid_k1 = {min = 0.05, max = 0.2}", text))
    assert ei.value.field == "calibration.pid_k1" and "ANN's weights are not calibratable" in ei.value.expected
    # the current limit and the band stay calibratable on an ANN board
    b = load_board(board_with(tmp_path, "current_limit_a = {min = 20.0, max = 90.0}", text))
    assert [f.name for f in calibration_fields(plan_firmware(b))] == ["current_limit_a"]


# ------------------------------------------------------------------------------ the page and the proof
def test_fields_for_the_a2l(fw):
    fields = calibration_fields(fw)
    assert [f.name for f in fields] == ["pid_k1", "pid_k2", "pid_k3", "current_limit_a", "soft_stop_band_deg"]
    assert [f.c_field for f in fields] == ["pid.k1", "pid.k2", "pid.k3", "ilim_ma", "soft_band"]
    assert [f.offset for f in fields] == [0, 4, 8, 12, 16] and fw.cal.size == 20
    assert {f.c_type for f in fields} == {"int32_t"}
    units = {f.name: f.unit for f in fields}
    assert units == {"pid_k1": "V/deg", "pid_k2": "V/(deg s)", "pid_k3": "V s/deg", "current_limit_a": "A",
                     "soft_stop_band_deg": "deg"}
    rng = {k: (lo, hi) for k, lo, hi in fw.board.calibration}
    for f in fields:
        lo, hi = rng[f.name]
        # the physical range quantised inward: the raw limits lie inside it, one step more does not
        assert lo - 1e-12 <= f.raw_min * f.factor and f.raw_max * f.factor <= hi + 1e-12
        assert (f.raw_min - 1) * f.factor < lo and (f.raw_max + 1) * f.factor > hi
        assert f.raw_init * f.factor == pytest.approx(SHIPPED[f.name], rel=1e-8, abs=f.factor)
        assert -2**31 <= f.raw_min <= f.raw_init <= f.raw_max < 2**31


def test_header_declares_the_page(src, fw):
    h = (src / "annfw_drive.h").read_text()
    assert "pid_cal_t pid;" in h and "int32_t ilim_ma;" in h and "int32_t soft_band;" in h
    assert "#define ANNFW_CAL_SIZE sizeof(annfw_cal_t)" in h and "#define ANNFW_CAL_E_RANGE 0x22" in h
    assert "int annfw_cal_write(annfw_drive_t *d, uint32_t off, const uint8_t *src, uint32_t len);" in h
    # the literal build has no page
    lit = plan_firmware(replace(load_board(BOARD), calibration=()))
    assert lit.cal is None and lit.pid.cal == () and calibration_fields(lit) == []


def test_the_proof_takes_every_gain_at_its_raw_maximum(fw):
    p = fw.pid
    assert p.acc_bits == 32 and [f.name for f in p.cal] == ["kp", "ki", "kd"]
    tops = [replace(g, mant=p.cal_field(g.name).raw_max) for g in (p.kp, p.ki, p.kd)]
    assert dict(p.bounds) == int32_bounds(*tops, p.acc_abs, p.anti_windup)
    assert max(b for _, b in p.bounds) < 2**31 - 2**16
    # at the initial gains the bounds would be lower: the proof is not the literal one
    lit = plan_pid_for_board(replace(fw.board, calibration=()), p.angle_frac)
    assert dict(lit.bounds)["P"] < dict(p.bounds)["P"]
    # a range that would let P + I + D pass 2^31 gets the 64-bit form, even though the shipped 0.113 fits 32 bits
    wide = replace(fw.board, calibration=(("pid_k1", 0.05, 0.3),))
    assert plan_pid_for_board(wide, p.angle_frac).acc_bits == 64
    assert plan_pid_for_board(replace(fw.board, calibration=()), p.angle_frac).acc_bits == 32


def test_pid_block_bit_exact_over_the_ranges(src, fw):
    """The pid check runs each sequence with its own run-time gains (a quarter at the raw maxima)."""
    res = run_checks([PidCheck(fw.pid)], src, 30000, 7)["blocks"]["pid"]
    assert res["mismatches"] == 0 and res["vectors"] == 30000


def test_pid_check_catches_one_lsb_of_a_run_time_gain(src, fw, tmp_path):
    d = tmp_path / "patched"
    shutil.copytree(src, d)
    c = (d / "pid.c").read_text()
    assert c.count("g->k2") >= 1
    (d / "pid.c").write_text(c.replace("g->k2", "(g->k2 + 1)"))
    res = run_checks([PidCheck(fw.pid)], d, 20000, 7)["blocks"]["pid"]
    assert res["mismatches"] > 0


# ------------------------------------------------------------------------------ annfw_cal_write in C
SHELL = r"""
#include <stdio.h>
#include <stdint.h>
#include <string.h>
#include "annfw_drive.h"
#include "annfw_hal.h"
uint16_t annfw_hal_encoder_counter(void) { return 0; }
int annfw_hal_encoder_index(uint16_t *c) { (void)c; return 0; }
void annfw_hal_encoder_times(uint32_t *te, uint32_t *tn) { *te = 0; *tn = 0; }
uint32_t annfw_hal_faults(void) { return 0; }
void annfw_hal_set_phases(const six_step_out_t *o) { (void)o; }
int annfw_hal_current_ma(int32_t *ma) { *ma = 0; return 0; }
int annfw_hal_absolute_angle(int16_t *a) { *a = 0; return 1; }
static annfw_drive_t d;
static void put32(uint32_t v) { unsigned char b[4]; b[0] = (unsigned char)v; b[1] = (unsigned char)(v >> 8);
    b[2] = (unsigned char)(v >> 16); b[3] = (unsigned char)(v >> 24); fwrite(b, 1, 4, stdout); }
/* stdin: 'W' u16 off u16 len bytes -> i32 rc; 'S' -> a control step; 'P' -> count, applied, the page in force */
int main(void)
{
    int c;
    annfw_drive_init(&d);
    while ((c = getchar()) != EOF) {
        if (c == 'W') {
            unsigned char h[4], buf[256];
            uint32_t off, len;
            if (fread(h, 1, 4, stdin) != 4) return 2;
            off = (uint32_t)(h[0] | h[1] << 8);
            len = (uint32_t)(h[2] | h[3] << 8);
            if (len > sizeof buf || fread(buf, 1, len, stdin) != len) return 3;
            put32((uint32_t)annfw_cal_write(&d, off, buf, len));
        } else if (c == 'S') {
            annfw_control_step(&d);
        } else if (c == 'P') {
            unsigned char page[ANNFW_CAL_SIZE];
            uint32_t i;
            memcpy(page, &d.cal, sizeof page);
            put32(d.control_step_count);
            put32(d.cal_applied_step);
            for (i = 0; i < sizeof page; i += 4)
                put32((uint32_t)page[i] | (uint32_t)page[i + 1] << 8 | (uint32_t)page[i + 2] << 16 | (uint32_t)page[i + 3] << 24);
        }
    }
    fflush(stdout);
    return 0;
}
"""


@pytest.fixture(scope="module")
def shell(src, tmp_path_factory):
    w = tmp_path_factory.mktemp("cal_shell")
    (w / "shell.c").write_text(SHELL)
    drive = [src / n for n in ("annfw_drive.c", "encoder.c", "six_step.c", "pid.c")]
    return build.compile_exe([w / "shell.c", *drive], [src], w / "shell", werror=True)


class Script:
    """A script of annfw_cal_write calls, control steps and page reads for the shell, and the same on the Python
    reference (DriveReference.cal_write / control_step) for the expected answers."""

    def __init__(self, fw):
        self.fw = fw
        self.m = DriveModel(fw)
        self.cmd = bytearray()
        self.want = bytearray()

    def write(self, off: int, data: bytes) -> int:
        self.cmd += b"W" + struct.pack("<HH", off, len(data)) + data
        rc = self.m.drive.cal_write(self.m.st, 0, off, data)
        self.want += struct.pack("<i", rc)
        return rc

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.cmd += b"S"
            self.m.control_step(counter=0, t_edge=0, t_now=0, abs_angle=0)

    def page(self) -> tuple[int, int, list[int]]:
        self.cmd += b"P"
        st = self.m.st
        out = (int(st["count"][0]), int(st["cal_applied"][0]), [int(v) for v in st["cal"][0]])
        self.want += struct.pack(f"<II{len(out[2])}i", out[0], out[1], *out[2])
        return out

    def run(self, exe) -> None:
        got = build.run_exe(exe, bytes(self.cmd))
        assert got == bytes(self.want)


def words(*v: int) -> bytes:
    return struct.pack(f"<{len(v)}i", *v)


def test_cal_write_refuses_and_changes_nothing(shell, fw):
    s = Script(fw)
    f = fw.cal.fields
    init = [x.raw_init for x in f]
    assert s.page()[2] == init
    bad = [(0, words(f[0].raw_max + 1)),                     # one LSB above
           (4, words(f[1].raw_min - 1)),                     # one LSB below
           (0, words(f[0].raw_init, f[1].raw_max + 1)),      # the second of two out of range: neither is taken
           (0, words(f[0].raw_init)[:3]),                    # a partial field
           (4, words(f[1].raw_init, f[2].raw_init)[:6]),     # a whole field and half of the next
           (2, words(f[0].raw_init)),                        # misaligned
           (fw.cal.size - 4, words(f[-1].raw_init, 0)),      # past the page's end
           (fw.cal.size, words(1)),
           (0xFFFC, words(1))]
    for off, data in bad:
        assert s.write(off, data) == E_RANGE, (off, data)
    s.step(3)
    count, applied, page = s.page()
    assert (count, applied, page) == (3, 0, init)
    assert s.write(0, b"") == 0           # zero bytes: nothing staged
    s.step()
    assert s.page()[1:] == (0, init)
    s.run(shell)


def test_several_fields_take_effect_together_at_the_next_step(shell, fw):
    s = Script(fw)
    f = fw.cal.fields
    s.step(5)
    new = [f[0].raw_min, f[1].raw_max, f[2].raw_min]
    assert s.write(0, words(*new)) == 0
    count, applied, page = s.page()                        # staged, not in force
    assert (count, applied) == (5, 0) and page[:3] == [x.raw_init for x in f[:3]]
    assert s.write(12, words(f[3].raw_max, f[4].raw_min)) == 0   # a second write before the step: the same step
    s.step()
    count, applied, page = s.page()
    assert (count, applied) == (6, 6) and page == new + [f[3].raw_max, f[4].raw_min]
    s.step(4)
    assert s.page()[1] == 6                                 # cal_applied_step stays with the write that took effect
    assert s.write(16, words(f[4].raw_max)) == 0
    s.step()
    assert s.page()[:2] == (11, 11)
    s.run(shell)


def test_soft_band_slope_is_derived_as_the_literal_one(fw):
    """annfw_cal_write's integer slope of a band equals the plan's, round(U_ABS 2^16 / band), for the shipped one."""
    band = fw.cal.field("soft_stop_band_deg").raw_init
    assert fw.cal.soft_k(band) == round(fw.cal.uabs * 2**16 / band) == fw.drive.soft_k
    lit = plan_firmware(replace(fw.board, calibration=()))
    assert lit.drive.soft_k == fw.drive.soft_k and lit.drive.band == fw.drive.band


# ------------------------------------------------------------------------- preemption: never half a page
PREEMPT = r"""
#define _POSIX_C_SOURCE 200809L
#include <signal.h>
#include <stdio.h>
#include <stdint.h>
#include <string.h>
#include <sys/time.h>
#include "annfw_drive.h"
#include "annfw_hal.h"
uint16_t annfw_hal_encoder_counter(void) { return 0; }
int annfw_hal_encoder_index(uint16_t *c) { (void)c; return 0; }
void annfw_hal_encoder_times(uint32_t *te, uint32_t *tn) { *te = 0; *tn = 0; }
uint32_t annfw_hal_faults(void) { return 0; }
void annfw_hal_set_phases(const six_step_out_t *o) { (void)o; }
int annfw_hal_current_ma(int32_t *ma) { *ma = 0; return 0; }
int annfw_hal_absolute_angle(int16_t *a) { *a = 0; return 1; }
static annfw_drive_t d;
static volatile sig_atomic_t steps, torn, applied;
static uint32_t last;
/* the control step as an interrupt: SIGALRM; it checks the page it now runs with */
static void tick(int sig)
{
    (void)sig;
    annfw_control_step(&d);
    steps++;
    if (d.cal_applied_step != last) { last = d.cal_applied_step; applied++; }
    if (d.cal.pid.k1 - K1_0 != d.cal.pid.k2 - K2_0) torn++;   /* a page the writer never wrote whole */
}
int main(int argc, char **argv)
{
    struct itimerval it;
    long i, n = 0;
    (void)argv;
    annfw_drive_init(&d);
    d.cal.pid.k1 = K1_0; d.cal.pid.k2 = K2_0; d.cal_stage.pid.k1 = K1_0; d.cal_stage.pid.k2 = K2_0;
    {
        struct sigaction sa;
        memset(&sa, 0, sizeof sa);
        sa.sa_handler = tick;
        sa.sa_flags = SA_RESTART;
        sigemptyset(&sa.sa_mask);
        sigaction(SIGALRM, &sa, NULL);
    }
    memset(&it, 0, sizeof it);
    it.it_interval.tv_usec = 50;
    it.it_value.tv_usec = 50;
    setitimer(ITIMER_REAL, &it, NULL);
    while (steps < STEPS) {
        /* k1 and k2 always change together, by the same amount */
        int32_t v[2];
        i = (n++ % 1000);
        v[0] = (int32_t)(K1_0 + i); v[1] = (int32_t)(K2_0 + i);
        if (argc > 1) {   /* the broken hand-over: two separate writes */
            annfw_cal_write(&d, 0, (const uint8_t *)&v[0], 4);
            annfw_cal_write(&d, 4, (const uint8_t *)&v[1], 4);
        } else if (annfw_cal_write(&d, 0, (const uint8_t *)v, 8) != 0) {
            return 3;
        }
    }
    memset(&it, 0, sizeof it);
    setitimer(ITIMER_REAL, &it, NULL);
    printf("%ld %d %d %d\n", n, (int)steps, (int)applied, (int)torn);
    return 0;
}
"""


def test_the_step_never_sees_half_a_page(src, fw, tmp_path):
    """The control step as a signal handler preempting a main loop that writes k1 and k2 together: every step
    runs with a page the writer wrote whole (the odd/even cal_seq hand-over); two separate writes instead, which
    a step can fall between, are seen torn (so the check can fail)."""
    f = fw.cal.fields
    (tmp_path / "p.c").write_text(PREEMPT)
    drive = [src / n for n in ("annfw_drive.c", "encoder.c", "six_step.c", "pid.c")]
    exe = build.compile_exe([tmp_path / "p.c", *drive], [src], tmp_path / "p",
                            extra_flags=[f"-DK1_0={f[0].raw_min}", f"-DK2_0={f[1].raw_min}", "-DSTEPS=4000"])
    n, steps, applied, torn = map(int, subprocess.run([str(exe)], capture_output=True, text=True, timeout=120,
                                                      check=True).stdout.split())
    assert steps >= 4000 and applied > 1000 and torn == 0 and n > steps
    n, steps, applied, torn = map(int, subprocess.run([str(exe), "split"], capture_output=True, text=True,
                                                      timeout=120, check=True).stdout.split())
    assert torn > 0


# ------------------------------------------------------------------------ gain changes mid-run, C vs Python
def _step_run(fw, changes: dict[int, dict], steps: int = 1200, ref_deg: float = 10.0, seed: int = 0):
    """One closed-loop sequence of the drive check with a step of the reference, and calibration writes before
    the given control steps ({control step index: {field name: raw}}): the check's vectors with our writes."""
    from annfw.codegen.checks import control_step as cs
    rng = np.random.default_rng(seed)
    sched = {}
    for kc, vals in changes.items():
        for name, v in vals.items():
            i = fw.cal.index(name)
            sched.setdefault(kc * 5 + 4, []).append((0, 4 * i, struct.pack("<i", v)))   # before the control event
    orig = cs.cal_schedule
    orig_prof = cs._reference_profile
    cs.cal_schedule = lambda *a, **k: sched
    cs._reference_profile = lambda rng_, n, st, fs, lim: np.full((n, st), ref_deg)
    try:
        v = cs._one_batch(fw, rng, 1, steps, 4, False)
    finally:
        cs.cal_schedule = orig
        cs._reference_profile = orig_prof
    return v


def test_gain_changes_mid_run_bit_exact_and_k2_bumpless(src, fw):
    """A step response in RUN with K2 (and then K1 and the current limit) changed mid-run: the C and the
    Python reference agree on every output of every event; the K2 change moves the command by no more than
    the integrator's own increment (I stores the K2-weighted integral, so its contribution is continuous)."""
    f = {x.name: x for x in fw.cal.fields}
    k2_at, k1_at = run_lead(fw) + 400, run_lead(fw) + 700
    changes = {k2_at: {"pid_k2": f["pid_k2"].raw_max}, k1_at: {"pid_k1": f["pid_k1"].raw_min,
                                                             "current_limit_a": f["current_limit_a"].raw_max}}
    v = _step_run(fw, changes)
    xd = out_ctrl_x(fw)
    ctrl = v.rec["type"][0] == 1
    x = v.want_x[0][ctrl].copy().view(xd).reshape(-1)
    st = v.real["state"][0]
    assert (st[run_lead(fw):] == RUN).all()
    # the writes took effect at the control steps they preceded (write-to-effect: the next step)
    assert int(x["cal_applied"][k2_at]) == k2_at + 1 and int(x["cal_applied"][k1_at]) == k1_at + 1
    assert int(x["cal"][k2_at - 1][1]) == f["pid_k2"].raw_init and int(x["cal"][k2_at][1]) == f["pid_k2"].raw_max
    c = ControlStepCheck(fw)
    c.fixed_sets = [v]
    res = run_checks([c], src, 1, 0)["blocks"]["control_step"]
    assert res["mismatches"] == 0 and res["vectors"] == int(ctrl.sum())
    # bumpless: the same run without the writes is identical up to the change; at the step the new K2 takes
    # effect the command differs by the new integration increment alone, (K2new - K2old) Ts e, within an output
    # LSB: the integral term itself does not move (an integrator of the plain sum of e would jump by
    # (K2new / K2old - 1) I there; tests/codegen/test_calibration.py::test_k2_change_is_bumpless_in_the_pid)
    from annfw.codegen.checks.control_step import OUT_CTRL
    v0 = _step_run(fw, {})

    def cmd(vv):
        u = (vv.want[0][vv.rec["type"][0] == 1].copy().view(OUT_CTRL).reshape(-1)["cmd"] & 0xFFFF).astype(np.int64)
        return np.where(u >= 0x8000, u - 0x10000, u)
    u0, u1 = cmd(v0), cmd(v)
    assert np.array_equal(u0[:k2_at], u1[:k2_at]) and not np.array_equal(u0, u1)
    e = int(np.clip(round(10.0 * 2**fw.drive.angle_frac), fw.drive.lim_lo, fw.drive.lim_hi) - x["meas_angle"][k2_at])
    ki = fw.pid.ki
    inc = lambda m: (m * e + (1 << (ki.shift - 1))) >> ki.shift   # noqa: E731  rshift_round(m e, shift)
    want = (inc(f["pid_k2"].raw_max) - inc(f["pid_k2"].raw_init)) / 2**fw.pid.acc_shift
    assert abs(e) > 0 and abs((u1[k2_at] - u0[k2_at]) - want) <= 1, (u1[k2_at] - u0[k2_at], want, e)


def test_apply_calibration_at_a_known_step(fw):
    """DriveReference.apply_calibration: the change is in force from the next control step on, whose count
    cal_applied_step reports; a value the C would refuse raises."""
    m = DriveModel(fw)
    for _ in range(3):
        m.control_step(counter=0, t_edge=0, t_now=0, abs_angle=0)
    f = fw.cal.field("pid_k2")
    m.drive.apply_calibration(m.st, 0, {"pid_k2": f.raw_max}, step=4)
    assert int(m.st["cal"][0][1]) == f.raw_init
    m.control_step(counter=0, t_edge=0, t_now=0, abs_angle=0)
    assert int(m.st["cal"][0][1]) == f.raw_max and int(m.st["cal_applied"][0]) == 4
    with pytest.raises(ValueError):
        m.drive.apply_calibration(m.st, 0, {"pid_k2": f.raw_max + 1})
    with pytest.raises(ValueError):
        m.drive.apply_calibration(m.st, 0, {"pid_k1": f.raw_init}, step=9)


def test_drive_check_catches_a_one_lsb_wider_range(src, fw, tmp_path):
    """The drive check's writes one LSB outside a range are refused by the reference: a C that accepts one LSB
    more is a mismatch (the return code, then the page in force)."""
    d = tmp_path / "patched"
    shutil.copytree(src, d)
    c = (d / "annfw_drive.c").read_text()
    hi = [str(x.raw_max) for x in fw.cal.fields]
    old = "annfw_cal_max[%d] = { %s };" % (len(hi), ", ".join(hi))
    assert old in c
    hi[1] = str(fw.cal.fields[1].raw_max + 1)
    (d / "annfw_drive.c").write_text(c.replace(old, "annfw_cal_max[%d] = { %s };" % (len(hi), ", ".join(hi))))
    f = fw.cal.fields
    v = _step_run(fw, {run_lead(fw) + 10: {"pid_k2": f[1].raw_max + 1}}, steps=run_lead(fw) + 40)
    chk = ControlStepCheck(fw)
    chk.fixed_sets = [v]
    assert run_checks([chk], src, 1, 0)["blocks"]["control_step"]["mismatches"] == 0
    assert run_checks([chk], d, 1, 0)["blocks"]["control_step"]["mismatches"] > 0


def test_k2_change_is_bumpless_in_the_pid(fw):
    """The integrator stores I = sum K2 Ts e (accumulator LSB of volts): a K2 change alters only the next
    increments.  After 300 steps of a constant error the command moves, across the change, by one integration
    step of the new K2 (within an output LSB), where an integrator of the plain sum of e would jump by
    (K2new / K2old - 1) I."""
    from annfw.codegen.reference.pid import PidReference, default_gains
    p = fw.pid
    ref = PidReference(p)
    st = ref.init_state(1)
    g = default_gains(p, 1)
    e = np.array([200])                       # angle LSB (0.39 deg) of error, held
    us = []
    f = p.cal_field("ki")
    for k in range(400):
        if k == 300:
            g = dict(g, k2=np.array([f.raw_max]))
        us.append(int(ref.step(st, e, np.array([0]), np.array([p.u_lo]), np.array([p.u_hi]), g)[0]))
    inc_old, jump = us[299] - us[298], us[300] - us[299]
    inc_new = us[301] - us[300]
    i_acc = int(st["i"][0])
    plain_jump = (f.raw_max / f.init - 1) * i_acc / 2**p.acc_shift
    assert abs(jump - inc_new) <= 1 and abs(inc_new) <= 3 * max(1, abs(inc_old))
    assert plain_jump > 50 * max(1, abs(jump))
