"""The composed firmware of a board: generate/verify --board, the control and commutation steps
bit-exact over closed-loop runs, what they do (outputs off until armed, watchdog, soft end stops,
current limit, alignment, homing), the one-LSB catch, and the build rules."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from annfw.codegen.checks.commutation_step import CommutationStepCheck
from annfw.codegen.checks.control_step import (CTRL_FIELDS, OUT_CTRL, OUT_FAST, ControlStepCheck, drive_vectors,
                                                out_ctrl_x, run_lead)
from annfw.codegen.cli_codegen import generate_board
from annfw.codegen.firmware import drive_reference, plan_firmware
from annfw.codegen.reference.control_step import ALIGN, DISARMED, F_WATCHDOG, FAULT, M_COAST, RUN
from annfw.codegen.verify import run_checks
from annfw.models.board import load_board
from tests.codegen.test_board import SHIPPED_BOARD, ann_board, board_text, controller_doc, write_board
from tests.conftest import annfw

BLOCKS = {"encoder", "six_step", "hall", "pid", "control_step", "commutation_step"}
STRICT = ["-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Wconversion", "-Wshadow", "-Werror"]


@pytest.fixture(scope="module")
def shipped(tmp_path_factory):
    d = tmp_path_factory.mktemp("fw")
    generate_board(str(SHIPPED_BOARD), str(d))
    return d, plan_firmware(load_board(SHIPPED_BOARD))


# closed-loop sequences are sized as run_lead(fw) (arming + the board's align_ms) + the periods that
# exercise the drive after it (208: 300 control steps at align_ms = 200), whatever the board's align_ms
RUN_PERIODS = 208


def seq_len(fw, run=RUN_PERIODS):
    return run_lead(fw) + run


def short(check, run=RUN_PERIODS):
    check.seq_ctrl = seq_len(check.fw, run)
    return check


def drive_checks(fw, run=RUN_PERIODS):
    return [short(ControlStepCheck(fw), run), short(CommutationStepCheck(fw), run)]


def control_records(sets):
    """(control-event outputs, their inputs) of all sequences, flattened."""
    outs, recs = [], []
    for v in sets:
        m = v.rec["type"] == 1
        outs.append(v.want[m].copy().view(OUT_CTRL).reshape(-1))
        recs.append(v.rec[m])
    return np.concatenate(outs), np.concatenate(recs)


def s16(x):
    x = np.asarray(x, dtype=np.int64) & 0xFFFF
    return np.where(x >= 0x8000, x - 0x10000, x)


def test_generate_and_verify_board_cli(tmp_path):
    res = annfw("generate", "--board", SHIPPED_BOARD, "-o", tmp_path)
    assert res.returncode == 0, res.stderr
    man = json.loads((tmp_path / "annfw-manifest.json").read_text())
    b = load_board(SHIPPED_BOARD)
    assert man["inputs"]["board"]["sha256"] == b.sha256 and "model" not in man["inputs"]
    assert {x["name"] for x in man["blocks"]} == BLOCKS
    names = {f["path"] for f in man["files"]}
    assert {"annfw_drive.c", "annfw_drive.h", "annfw_hal.h", "encoder.c", "six_step.c", "hall.c", "pid.c"} <= names
    assert b.sha256 in (tmp_path / "annfw_drive.h").read_text()
    res = annfw("verify", "--board", SHIPPED_BOARD, "--source", tmp_path, "--vectors", "400", "--json")
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout.splitlines()[-1])
    assert set(doc["blocks"]) == BLOCKS and doc["mismatches"] == 0
    assert all(blk["vectors"] >= 400 for blk in doc["blocks"].values())
    # the MODEL-only path is unchanged: no board, just the ANN
    assert annfw("verify", "--source", tmp_path).returncode == 2


def test_ann_controller_board_bit_exact(tmp_path):
    """A 6-10-1 of random weights (r, u, y at lags 1 and 2) as the board's controller, and as MODEL."""
    bp = ann_board(tmp_path, controller_doc(np.random.default_rng(11)))
    board = load_board(bp)
    fw = plan_firmware(board)
    src = tmp_path / "src"
    generate_board(str(bp), str(src))
    man = json.loads((src / "annfw-manifest.json").read_text())
    assert man["inputs"]["model"]["sha256"] == board.controller.model.sha256
    assert {x["name"] for x in man["blocks"]} == BLOCKS - {"pid"} | {"ann_ctrl"}
    from annfw.codegen.verify import MlpCheck
    cc, fc = drive_checks(fw, 158)
    # 6 sequences of the control step; the commutation step's fast steps reach 33 periods of RUN
    n = max(6 * cc.seq_ctrl, fc.k_fast * seq_len(fw, 33))
    s = run_checks([MlpCheck(fw.mlp), cc, fc], src, n, 4)
    assert s["mismatches"] == 0, s["first_mismatch"]
    assert set(s["blocks"]) == {"ann_ctrl", "control_step", "commutation_step"}
    # MODEL on the command line replaces the board's PID as the controller, under the same rules
    # (the PID stays as the fallback: test_model_with_pid_board_keeps_the_pid_as_a_bumpless_fallback)
    (tmp_path / "m.json").write_text(json.dumps(controller_doc(np.random.default_rng(12), name="other")))
    res = annfw("generate", tmp_path / "m.json", "--board", SHIPPED_BOARD, "-o", tmp_path / "o2")
    assert res.returncode == 0, res.stderr
    man = json.loads((tmp_path / "o2" / "annfw-manifest.json").read_text())
    assert {x["name"] for x in man["blocks"]} == BLOCKS | {"other"}
    assert man["inputs"]["model"]["sha256"] and man["inputs"]["board"]["sha256"] == load_board(SHIPPED_BOARD).sha256
    (tmp_path / "slow.json").write_text(json.dumps(controller_doc(ts=0.01)))
    res = annfw("generate", tmp_path / "slow.json", "--board", SHIPPED_BOARD, "-o", tmp_path / "o3")
    assert res.returncode == 2 and "sample_time_s" in res.stderr


@pytest.fixture(scope="module")
def loop(shipped):
    """The shipped firmware verified once over closed-loop runs: 8 sequences (every scenario of
    annfw.codegen.checks.control_step once) of run_lead (arming + alignment) + 208 control steps for the
    control step, of run_lead + 108 for the commutation step (12 fast steps each)."""
    src, fw = shipped
    cc, fc = drive_checks(fw)
    short(fc, 108)
    s1 = run_checks([cc], src, 8 * cc.seq_ctrl, 7)
    s2 = run_checks([fc], src, 8 * fc.seq_ctrl * fc.k_fast, 8)
    return s1, s2, cc.last_sets, fc.last_sets


def test_closed_loop_bit_exact_and_right(shipped, loop):
    _, fw = shipped
    s1, s2, sets, _ = loop
    assert s1["mismatches"] == 0, s1["first_mismatch"]
    assert s2["mismatches"] == 0, s2["first_mismatch"]
    # bit-exact is not the same as right: after alignment the torque has the command's sign
    agree = sum(int(v.real["torque_agree"].sum()) for v in sets)
    driven = sum(int(v.real["torque_driven"].sum()) for v in sets)
    assert driven > 1000 and agree / driven > 0.9, (agree, driven)
    reached = np.concatenate([(v.real["state"] == RUN).any(axis=1) for v in sets])
    assert reached.mean() > 0.5
    out, rec = control_records(sets)
    u = s16(out["cmd"])
    mode = (out["cmd"] >> 16) & 0xF
    # outputs off unless armed and healthy
    off = (out["state"] == DISARMED) | (out["state"] == FAULT)
    assert np.all(u[off] == 0) and np.all(mode[out["state"] == FAULT] == M_COAST)
    assert (out["state"] == FAULT).any() and (out["fault"] & F_WATCHDOG).any()
    # soft end stops: near and beyond the limits the command that drives further in is ramped down
    p = fw.drive
    run = out["state"] == RUN
    steer = out["steer"].astype(np.int64)
    soft_k = np.full(len(out), p.soft_k)
    if fw.cal is not None and fw.cal.field("soft_stop_band_deg") is not None:
        # the band in force (the vectors calibrate it mid-run): its slope, as annfw_cal_write derives it
        xd = out_ctrl_x(fw)
        page = np.concatenate([v.want_x[v.rec["type"] == 1].copy().view(xd).reshape(-1)["cal"] for v in sets])
        soft_k = np.array([fw.cal.soft_k(int(b)) for b in page[:, fw.cal.index("soft_stop_band_deg")]])
    cap_hi = np.clip((p.lim_hi - steer) * soft_k / 2**16, 0, p.u_hi) + 1
    cap_lo = -np.clip((steer - p.lim_lo) * soft_k / 2**16, 0, -p.u_lo) - 1
    assert np.all(u[run] <= cap_hi[run]) and np.all(u[run] >= cap_lo[run])
    band = run & ((steer > p.lim_hi - p.band) | (steer < p.lim_lo + p.band))
    assert band.sum() > 20
    # homed on the absolute angle: the firmware's position is the plant's count (0.58 count of quantisation)
    for v in sets:
        for q in range(v.shape[0]):
            ctrl = v.want[q][v.rec["type"][q] == 1].copy().view(OUT_CTRL).reshape(-1)
            r = ctrl["state"] == RUN
            assert np.all(np.abs(ctrl["pos"][r].astype(np.int64) - v.real["count"][q][r]) <= 1)


def test_fast_step_coasts_when_disarmed_or_stale(shipped, loop):
    _, fw = shipped
    sets = loop[3]
    stale_seen = 0
    for v in sets:
        n, ne = v.shape
        typ = v.rec["type"]
        for q in range(n):
            ctrl_idx = np.nonzero(typ[q] == 1)[0]
            fast = v.want[q][typ[q] == 0].copy().view(OUT_FAST).reshape(-1)
            stale = fast["cmd_age"].astype(np.int64) > fw.drive.fast_timeout
            stale_seen += int(stale.sum())
            assert np.all(fast["states"][stale] == 0)   # all switches off
            ctrl = v.want[q][ctrl_idx].copy().view(OUT_CTRL).reshape(-1)
            # every fast event after a DISARMED or FAULT control step floats everything (or brakes)
            state_at = np.full(ne, -1)
            state_at[ctrl_idx] = ctrl["state"]
            last = np.maximum.accumulate(np.where(state_at >= 0, np.arange(ne), -1))
            prev = np.where(last >= 0, state_at[np.maximum(last, 0)], DISARMED)[typ[q] == 0]
            off = np.isin(prev, [DISARMED, FAULT])
            assert off.any()
            assert np.all(np.isin(fast["states"][off], [0, 0b101010])), q
    assert stale_seen > 0


def test_watchdog_faults_without_feeding(shipped):
    _, fw = shipped
    drv, fast = drive_reference(fw)
    st = drv.init_state(2)
    hal = {"faults": np.zeros(2), "cur_valid": np.zeros(2), "cur_ma": np.zeros(2), "abs_valid": np.ones(2),
           "abs_angle": np.zeros(2), "counter": np.zeros(2), "t_edge": np.zeros(2), "t_now": np.zeros(2)}
    drv.arm(st, np.ones(2))
    for k in range(60):
        drv.watchdog_feed(st, np.array([True, False]))
        drv.control_step(st, hal)
    assert st["state"][0] == ALIGN and st["state"][1] == FAULT and st["fault"][1] & F_WATCHDOG
    assert ((st["cmd"][1] >> 16) & 0xF) == M_COAST and (st["cmd"][1] & 0xFFFF) == 0
    drv.arm(st, np.zeros(2))
    drv.control_step(st, hal)
    assert np.all(st["state"] == DISARMED) and np.all(st["fault"] == 0)


def test_counter_board_control_step_requires_its_counter_and_times(shipped):
    """The control step reads the counter and the edge times at its own instant: a HAL dict (or a DriveModel
    call) without them is an error, not a silent 0 (a speed sample on times of 0 was garbage unnoticed)."""
    from annfw.codegen.firmware import DriveModel
    _, fw = shipped
    drv, _ = drive_reference(fw)
    st = drv.init_state(1)
    full = {"faults": np.zeros(1), "cur_valid": np.zeros(1), "cur_ma": np.zeros(1), "abs_valid": np.ones(1),
            "abs_angle": np.zeros(1), "counter": np.zeros(1), "t_edge": np.zeros(1), "t_now": np.zeros(1)}
    for k in ("counter", "t_edge", "t_now"):
        with pytest.raises(KeyError, match=k):
            drv.control_step(st, {f: v for f, v in full.items() if f != k})
    drv.control_step(st, full)
    m = DriveModel(fw)
    with pytest.raises(ValueError, match="t_edge"):
        m.control_step(counter=5)
    assert m.control_step(counter=5, t_edge=0, t_now=0)["pos"] == 0


def test_current_limit_folds_back(shipped, loop):
    _, fw = shipped
    out, _ = control_records(loop[2])
    u = s16(out["cmd"])
    cl = out["cl"].astype(np.int64)
    run = out["state"] == RUN
    uabs = max(fw.drive.u_hi, -fw.drive.u_lo)
    assert (cl[run] > 0).any()
    assert np.all(np.abs(u[run]) <= uabs - cl[run])


@pytest.mark.parametrize("homing", ["end_stop"])
def test_homing_finds_the_steering_zero(tmp_path, homing):
    text = board_text(homing=f'homing = "{homing}"')
    fw = plan_firmware(load_board(write_board(tmp_path, text)))
    n = seq_len(fw, 408)
    sets = drive_vectors(fw, 8 * n, 3, k_fast=4, seq_ctrl=n)
    checked = 0
    for v in sets:
        st, y = v.real["state"], v.real["steer_deg"]
        typ = v.rec["type"]
        for q in range(v.shape[0]):
            ctrl = v.want[q][typ[q] == 1].copy().view(OUT_CTRL).reshape(-1)
            run = ctrl["state"] == RUN
            if run.any():
                # the firmware's position is the plant's true count (0 = steering zero): to the
                # quantisation of the absolute angle (0.58 count), or the stall window of the search
                err = np.abs(ctrl["pos"][run].astype(np.int64) - v.real["count"][q][run])
                assert err.max() <= (1 if homing == "absolute" else fw.drive.home_still + 2), (homing, q, err.max())
                checked += 1
    assert checked >= 2
    src = tmp_path / "src"
    generate_board(str(write_board(tmp_path, text)), str(src))
    c = short(ControlStepCheck(fw))
    c.fixed_sets = sets
    s = run_checks([c], src, 0, 9)
    assert s["mismatches"] == 0, s["first_mismatch"]


@pytest.mark.parametrize("block,pattern", [
    ("control_step", r"#define WATCHDOG_STEPS\s+(\d+)u"),     # one step of the watchdog
    ("control_step", r"#define ALIGN_TARGET\s+(\d+)"),        # one count of the alignment target
    ("control_step", r"#define CL_K\s+INT64_C\((\d+)\)"),    # one LSB of the current-limit gain
    ("commutation_step", r"#define FAST_TIMEOUT\s+(\d+)u"),   # one step of the stale-command timeout
    ("commutation_step", r"#define ALIGN_SECTOR0\s+(\d+)u"),  # one entry: the first alignment vector
])
def test_verify_catches_a_patched_constant(tmp_path, shipped, loop, block, pattern):
    src, fw = shipped
    d = tmp_path / "p"
    shutil.copytree(src, d)
    f = d / "annfw_drive.c"
    text = f.read_text()
    m = re.search(pattern, text)
    assert m
    new = text[:m.start(1)] + str(int(m.group(1)) + 1) + text[m.end(1):]
    f.write_text(new)
    check = {"control_step": ControlStepCheck, "commutation_step": CommutationStepCheck}[block](fw)
    check.fixed_sets = loop[2] if block == "control_step" else loop[3]
    s = run_checks([check], d, 0, 2)
    assert s["blocks"][block]["mismatches"] > 0


def test_strict_warning_free_and_cortex_m0_integer_only(tmp_path, shipped, have_arm_gcc):
    src, _ = shipped
    ann = tmp_path / "ann"
    generate_board(str(ann_board(tmp_path, controller_doc(np.random.default_rng(3)))), str(ann))
    for d in (src, ann):
        for c in sorted(d.glob("*.c")):
            for cc in ("gcc", "clang"):
                if shutil.which(cc):
                    subprocess.run([cc, *STRICT, "-O2", "-c", str(c), "-o", str(tmp_path / "x.o"), f"-I{d}"],
                                   check=True)
            o = tmp_path / f"{c.stem}.o"
            subprocess.run([have_arm_gcc, "-mcpu=cortex-m0", "-mthumb", "-mfloat-abi=soft", *STRICT, "-O2", "-c",
                            str(c), "-o", str(o), f"-I{d}"], check=True)
            undef = subprocess.run(["arm-none-eabi-nm", "-u", str(o)], capture_output=True, text=True,
                                   check=True).stdout.split()
            libcalls = {s for s in undef if s.startswith("__aeabi")}
            assert not any(re.match(r"__aeabi_[fd]|__aeabi_d2|__aeabi_f2", s) for s in libcalls), (c.name, libcalls)
            if c.name in ("annfw_drive.c", "pid.c"):
                assert libcalls <= {"__aeabi_lmul"}, (c.name, libcalls)   # no division, no float
                body = re.sub(r"/\*.*?\*/", "", c.read_text(), flags=re.S)
                assert not re.search(r"\b(float|double|malloc)\b", body)
        # no mutable globals: every instance's state is in its struct
        o = tmp_path / "drive.o"
        subprocess.run(["gcc", "-std=c99", "-O2", "-c", str(d / "annfw_drive.c"), "-o", str(o), f"-I{d}"], check=True)
        nm = subprocess.run(["nm", str(o)], capture_output=True, text=True, check=True).stdout
        assert not re.search(r" [bBdDcC] ", nm), nm


def test_scalar_drive_model_replays_the_vectors(shipped, loop):
    """codegen.firmware.DriveModel (one instance, scalar in/out, for PIL) gives the vectors' outputs."""
    from annfw.codegen.firmware import DriveModel
    _, fw = shipped
    v = loop[2][0]
    m = DriveModel(fw)
    ne = 600
    for k in range(ne):
        r = v.rec[0, k]
        app = int(r["app"])
        if app & 1:
            m.set_reference(int(r["ref"]))
        if app & 4:
            m.arm(bool(app & 2))
        if app & 16:
            m.brake(bool(app & 8))
        if app & 32:
            m.watchdog_feed()
        hal = int(r["hal"])
        if r["type"] == 1:
            o = m.control_step(int(r["faults"]), int(r["cur"]) if hal & 2 else None, int(r["abs"]) if hal & 4 else None,
                               counter=int(r["counter"]), t_edge=int(r["te"]), t_now=int(r["tn"]))
            want = v.want[0, k].copy().view(OUT_CTRL)[0]
            assert all(o[f] == int(want[f]) for f in CTRL_FIELDS), (k, o, want)
        else:
            o = m.commutation_step(int(r["counter"]), int(r["faults"]), int(r["cap"]) if hal & 1 else None,
                                   int(r["te"]), int(r["tn"]))
            want = v.want[0, k].copy().view(OUT_FAST)[0]
            assert all(o[f] == int(want[f]) for f in OUT_FAST.names), (k, o, want)


def test_levels_input_board(tmp_path):
    """encoder.input = "levels": the HAL gives A/B/I levels, the fast step decodes them (K = 32 per period)."""
    # its own 200 ms alignment: 32 fast steps per period make the shipped board's 1 s of alignment the
    # larger part of the run (the sequences are sized from it either way: run_lead)
    text = board_text(counter_modulus='input = "levels"', output_min="output_min = -1.0",
                      output_max="output_max = 1.0", align_ms="align_ms = 200.0")
    bp = write_board(tmp_path, text)
    fw = plan_firmware(load_board(bp))
    assert fw.drive.enc_input == "levels" and fw.drive.align_u == 32767   # 2 V, above the 1 V output limit
    src = tmp_path / "src"
    generate_board(str(bp), str(src))
    hal = (src / "annfw_hal.h").read_text()
    assert "annfw_hal_encoder_levels" in hal and "annfw_hal_encoder_counter" not in hal
    from annfw.codegen.firmware import firmware_checks
    cc = [c for c in firmware_checks(fw) if c.name == "control_step"][0]
    assert cc.k_fast == 32
    short(cc, 68)
    s = run_checks([cc], src, 8 * cc.seq_ctrl, 6)
    assert s["mismatches"] == 0, s["first_mismatch"]
    agree = sum(int(v.real["torque_agree"].sum()) for v in cc.last_sets)
    driven = sum(int(v.real["torque_driven"].sum()) for v in cc.last_sets)
    assert driven > 1000 and agree / driven > 0.9, (agree, driven)


def test_model_with_pid_board_keeps_the_pid_as_a_bumpless_fallback(tmp_path):
    """MODEL + a PID board: both controllers are built (blocks pid and the ANN); annfw_select_controller
    switches between them in RUN, and the PID takes over from the command in force."""
    from annfw.models.board import attach_model
    from annfw.models.model_file import load_model
    (tmp_path / "m.json").write_text(json.dumps(controller_doc(np.random.default_rng(13), name="annc")))
    board = attach_model(load_board(SHIPPED_BOARD), load_model(tmp_path / "m.json"))
    fw = plan_firmware(board)
    assert fw.drive.fallback and fw.pid is not None and fw.mlp is not None
    src = tmp_path / "src"
    generate_board(str(SHIPPED_BOARD), str(src), str(tmp_path / "m.json"))
    assert "annfw_select_controller" in (src / "annfw_drive.h").read_text()
    cc = short(ControlStepCheck(fw))
    s = run_checks([cc], src, 8 * cc.seq_ctrl, 3)
    assert s["mismatches"] == 0, s["first_mismatch"]
    to_pid = []
    for v in cc.last_sets:
        for q in range(v.shape[0]):
            c = v.want[q][v.rec["type"][q] == 1].copy().view(OUT_CTRL).reshape(-1)
            st, act, u = c["state"] & 0x7F, c["state"] >> 7, s16(c["cmd"])
            k = np.nonzero((st[1:] == RUN) & (st[:-1] == RUN) & (act[1:] == 1) & (act[:-1] == 0))[0] + 1
            to_pid += list(np.abs(u[k] - u[k - 1]) / 2.0**fw.drive.u_frac)
    assert len(to_pid) >= 3
    assert np.median(to_pid) < 0.3, to_pid     # volts: one integration step plus the motion of one sample
