"""The lean commutation step of a counter board (docs/timing.md): its angle arithmetic, its sector
table, what it calls, and bit-exact closed loops on boards that take each arithmetic path."""

from __future__ import annotations

import re
import subprocess

import numpy as np
import pytest

from annfw.codegen.checks.control_step import drive_vectors, run_lead, trim_vectors
from annfw.codegen.checks.encoder import EncoderCheck, EncoderParams
from annfw.codegen.checks.six_step import SixStepParams
from annfw.codegen.cli_codegen import generate_board
from annfw.codegen.firmware import firmware_checks, plan_firmware
from annfw.codegen.reference.commutation_step import ENTRY_BYTES, fast_angle, fast_constants, publish_angle
from annfw.codegen.reference.encoder import EncoderReference
from annfw.codegen.reference.six_step import SixStepReference
from annfw.codegen.verify import run_checks
from annfw.models.board import load_board
from tests.codegen.test_board import SHIPPED_BOARD, board_text, write_board

# (counts_per_rev, counter modulus, pole pairs, direction): each arithmetic path of the fast angle
FORMS = [(4096, 65536, 4, 1), (4096, 4096, 4, -1), (4095, 65536, 4, -1), (2000, 2000, 7, 1), (6000, 65536, 5, 1),
         (65536, 65536, 1, -1), (5, 5, 1, 1)]


@pytest.mark.parametrize("cpr,mod,pp,dirn", FORMS)
def test_fast_angle_is_the_encoders_electrical_angle(cpr, mod, pp, dirn):
    """The angle word of the control step and a later counter reading give the electrical angle the
    encoder block would compute after extending that reading, plus the correction (every form)."""
    ep = EncoderParams(counts_per_rev=cpr, pole_pairs=pp, counter_modulus=mod, direction=dirn,
                       align_offset=min(cpr - 1, 123))
    fk = fast_constants(ep.constants(), SixStepParams(counts_per_rev=cpr, pwm_period=2400, dead_time=48).constants())
    assert fk.pow2 == (cpr & (cpr - 1) == 0) and fk.form == ("abs" if fk.pow2 or mod == cpr else "delta")
    enc = EncoderReference(ep)
    rng = np.random.default_rng(cpr + mod)
    n = 4000
    st = enc.init_state(n)
    raw0 = rng.integers(0, mod, n)
    enc.update_counter(st, raw0)
    enc.update_counter(st, (raw0 + rng.integers(-mod // 2 + 1, mod // 2, n)) % mod)   # move the count
    corr = rng.integers(0, cpr, n)
    e = (enc.elec_angle(st) + corr) % cpr
    ang = publish_angle(fk, e, st["last_raw"])
    # a reading within half the modulus of the control step's (mod 65536: of int16 range)
    step = rng.integers(-(min(mod, 65536) // 2) + 1, min(mod, 65536) // 2, n)
    raw = (st["last_raw"] + step) % mod
    got = fast_angle(fk, ang, raw)
    enc.update_counter(st, raw)
    assert np.array_equal(got, (enc.elec_angle(st) + corr) % cpr)
    assert got.min() >= 0 and got.max() < cpr


@pytest.mark.parametrize("cpr", [4096, 4095, 2000, 6000, 17, 65536])
def test_sector_table_gives_the_six_step_sector_at_every_angle(cpr):
    """annfw_sec_tab (thr << 16 | hi * 16 << 8 | lo * 16) decodes to the six_step block's sector for
    every electrical angle."""
    k6 = SixStepParams(counts_per_rev=cpr, pwm_period=2400, dead_time=48).constants()
    fk = fast_constants(EncoderParams(counts_per_rev=cpr, pole_pairs=1).constants(), k6)
    e = np.arange(cpr)
    w = np.array(fk.sec_tab, dtype=np.int64)[e >> fk.bucket_shift]
    off = np.where(e >= (w >> 16), (w >> 8) & 0xFF, w & 0xFF)
    assert np.all(off % ENTRY_BYTES == 0)
    assert np.array_equal(off // ENTRY_BYTES, SixStepReference(SixStepParams(counts_per_rev=cpr, pwm_period=2400,
                                                                              dead_time=48)).sector(e))


def test_fast_step_calls_only_the_hal(tmp_path, have_arm_gcc):
    """annfw_commutation_step reads the counter and the faults and writes the phases; the encoder, the
    six_step block and any libcall stay out of it (they run at 400 Hz or not at all)."""
    src = tmp_path / "src"
    generate_board(str(SHIPPED_BOARD), str(src))
    o = tmp_path / "d.o"
    subprocess.run([have_arm_gcc, "-mcpu=cortex-m4", "-mthumb", "-std=c99", "-O2", "-ffunction-sections", "-c",
                    str(src / "annfw_drive.c"), f"-I{src}", "-o", str(o)], check=True)
    dump = subprocess.run(["arm-none-eabi-objdump", "-dr", "-j", ".text.annfw_commutation_step", str(o)],
                          capture_output=True, text=True, check=True).stdout
    called = set(re.findall(r"R_ARM_THM_(?:CALL|JUMP24)\s+(\w+)", dump))
    assert called == {"annfw_hal_encoder_counter", "annfw_hal_faults", "annfw_hal_set_phases"}, called


def test_commutation_vectors_are_exactly_n():
    """--vectors N gives the commutation_step check exactly N fast steps (stale-command pauses turn
    control events into fast ones; the last sequence is cut)."""
    fw = plan_firmware(load_board(SHIPPED_BOARD))
    fc = [c for c in firmware_checks(fw) if c.name == "commutation_step"][0]
    fc.seq_ctrl = 100
    for n in (1, 500, 1234):
        sets = fc.vectors(n, 5)
        assert sum(v.count(0) for v in sets) == n
    sets = drive_vectors(fw, 300, 1, k_fast=12, seq_ctrl=100, stress=True)
    cut = trim_vectors(sets, 2000, 0)
    assert sum(v.count(0) for v in cut) == 2000
    assert all(v.want.shape[:2] == v.rec.shape for v in cut)


def test_encoder_bench_function_is_an_encoder_function():
    assert EncoderCheck.bench_function == "encoder_update_counter"
    assert "void encoder_update_counter(" in (SHIPPED_BOARD.parent.parent / "firmware_templates" /
                                              "encoder.c.j2").read_text()


@pytest.mark.parametrize("name,rep", [
    ("delta", {"counts_per_rev": "counts_per_rev = 4095", "direction": "direction = -1"}),
    ("abs_reciprocal", {"counts_per_rev": "counts_per_rev = 2000", "counter_modulus": "counter_modulus = 2000",
                        "pole_pairs": "pole_pairs = 7", "index_window": "index_window = 100",
                        "high_side_polarity": 'high_side_polarity = "active_low"'}),
])
def test_closed_loop_on_each_angle_path(tmp_path, name, rep):
    """Bit-exact and right (the torque has the command's sign) on a board whose fast angle takes the
    int16-delta form (4095 counts on a 16-bit counter) or the reciprocal reduction (ARR = 1999)."""
    bp = write_board(tmp_path, board_text(**rep))
    fw = plan_firmware(load_board(bp))
    src = tmp_path / "src"
    generate_board(str(bp), str(src))
    checks = [c for c in firmware_checks(fw) if c.name in ("control_step", "commutation_step")]
    seq = run_lead(fw) + 208   # arming and the board's alignment, then 208 periods (300 at align_ms = 200)
    for c in checks:
        c.seq_ctrl = seq
    s = run_checks(checks, src, 8 * seq, 4)
    assert s["mismatches"] == 0, s["first_mismatch"]
    cc = checks[0]   # the control step's vectors: 8 sequences of seq periods (the fast steps interleaved)
    agree = sum(int(v.real["torque_agree"].sum()) for v in cc.last_sets)
    driven = sum(int(v.real["torque_driven"].sum()) for v in cc.last_sets)
    assert driven > 1000 and agree / driven > 0.9, (agree, driven)


def _same_state(a, b, path=""):
    assert a.keys() == b.keys(), path
    for k in a:
        if isinstance(a[k], dict):
            _same_state(a[k], b[k], f"{path}{k}.")
        else:
            assert a[k].dtype == b[k].dtype and np.array_equal(a[k], b[k]), f"{path}{k}"


@pytest.mark.parametrize("name,rep", [
    ("shipped", {}),
    ("delta", {"counts_per_rev": "counts_per_rev = 4095", "direction": "direction = -1"}),
    ("abs_reciprocal", {"counts_per_rev": "counts_per_rev = 2000", "counter_modulus": "counter_modulus = 2000",
                        "pole_pairs": "pole_pairs = 7", "index_window": "index_window = 100",
                        "high_side_polarity": 'high_side_polarity = "active_low"'}),
])
def test_scalar_fast_step_is_the_numpy_reference(tmp_path, name, rep):
    """The plain-int fast step of a PIL session / annfw sim eps (ScalarCommutationStep) gives every
    output and every state word of CommutationStepReference.step, side by side in a closed loop with
    faults, stale commands (skipped control steps), counter glitches and brake periods."""
    import copy

    from annfw.hil.drive_plant import make_drive_plant
    from annfw.codegen.firmware import drive_reference
    from annfw.codegen.reference.commutation_step import scalar_fast_step

    fw = plan_firmware(load_board(write_board(tmp_path, board_text(**rep))))
    drv, fast = drive_reference(fw)
    sc = scalar_fast_step(drv)
    st = drv.init_state(1)
    rack = make_drive_plant(fw, "test", 1.0 / fw.board.loop_hz / 4, 3)
    rng = np.random.default_rng(7)
    af = 2.0 ** fw.drive.angle_frac
    arr = lambda v: np.array([v], dtype=np.int64)  # noqa: E731
    one = np.ones(1, dtype=bool)
    seen = set()
    # the schedule below is for align_ms = 200 (80 steps); a longer alignment adds t0 clean periods first
    # (no glitches, faults or pauses), so that from kc = t0 on it is the same run, RUN from kc = 83 + t0
    t0 = max(0, fw.board.align_steps - 80)
    for kc in range(600 + t0):
        noisy = kc >= t0
        for _ in range(4):
            counter = rack.counter() if not noisy or rng.random() > 0.02 else int(rng.integers(0, 65536))
            faults = int(rng.integers(1, 8)) if noisy and rng.random() < 0.01 else 0
            te, tn = rack.t_edge, rack.t_ticks
            st2 = copy.deepcopy(st)
            want = fast.step(st, {"counter": arr(counter), "idx_valid": np.zeros(1, bool), "idx_cap": arr(0),
                                  "faults": arr(faults), "t_edge": arr(te), "t_now": arr(tn)}, one)
            got = sc(st2, counter, False, 0, faults, te, tn)
            assert {k: int(v[0]) for k, v in want.items()} == got, (kc, counter, faults)
            _same_state(st, st2)
            seen.add((got["flags"], got["sector"] == 0xFF))
            rack.step(got["states"], got["duty"])
        if noisy and rng.random() < 0.03:
            continue   # a paused control loop: the command goes stale
        drv.set_reference(st, arr(int(round(float(rng.uniform(-20, 20)) * af)) if kc > 150 + t0 else 0), one)
        drv.watchdog_feed(st, one)
        drv.arm(st, np.array([kc >= 2]), one)
        drv.brake(st, np.array([400 + t0 <= kc < 420 + t0]), one)
        drv.control_step(st, {"faults": arr(0), "cur_valid": one, "cur_ma": arr(rack.current_ma()),
                              "abs_valid": one, "abs_angle": arr(rack.abs_q(af)), "counter": arr(rack.counter()),
                              "t_edge": arr(rack.t_edge), "t_now": arr(rack.t_ticks)}, one)
    flags = {f for f, _ in seen}
    assert len(flags) >= 4, seen   # drive, fault, guard and coast or brake entries were all compared
