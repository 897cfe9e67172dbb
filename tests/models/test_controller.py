"""Controller training: PID record, LM imitation, the ANN in the loop, refmodel objective."""

import numpy as np
import pytest

from annfw.models.training import controller as ct
from annfw.models.training.loop import AnnController


@pytest.fixture(scope="module")
def imitation():
    return ct.train_imitation(max_iter=60)


def test_pid_record():
    rec = ct.pid_record()
    assert len(rec["r"]) == 2 * ct.N_SAMPLES
    assert np.abs(rec["u"]).max() <= 12.0
    assert np.abs(rec["r"]).max() == pytest.approx(10.0, abs=1e-3)


def test_imitation_fits_the_pid_command(imitation):
    assert imitation.info["mse_V2"]["test"] < 1e-3
    m = imitation.model
    assert m.regressors == ct.REGRESSORS and m.net.n_hidden == 10 and m.net.b1 is None


def test_ann_controller_feeds_back_its_limited_command(imitation):
    m = imitation.model
    c = AnnController(m, u_max=0.5)
    rng = np.random.default_rng(0)
    r = rng.uniform(-10, 10, 30)
    y = rng.uniform(-10, 10, 30)
    u = [c.step(a, b) for a, b in zip(r, y)]
    assert max(abs(v) for v in u) <= 0.5
    k = 10                       # recompute step k from the model and the recorded history
    row = np.array([[r[k - 1], r[k - 2], u[k - 1], u[k - 2], y[k - 1], y[k - 2]]])
    assert u[k] == pytest.approx(float(np.clip(m(row)[0], -0.5, 0.5)))


def test_reference_model_step():
    r = np.ones(400)
    y = ct.reference_model(r, wn=90.0)
    assert y[0] == 0.0 and y[1] == 0.0 and y[-1] == pytest.approx(1.0, abs=1e-6)
    t10 = np.argmax(y > 0.1) * ct.TS
    t90 = np.argmax(y > 0.9) * ct.TS
    assert t90 - t10 == pytest.approx(3.36 / 90.0, abs=2 * ct.TS)


def test_refmodel_iteration_lowers_the_closed_loop_cost(imitation):
    res = ct.train_refmodel(imitation.model, max_iter=1, step_s=0.3)
    assert res.info["cost_end"] < res.info["cost_start"]


def test_meets_table4():
    good = {"rise_time_s": 0.05, "settling_time_s": 0.1, "overshoot_pct": 2.0, "steady_state_error_pct": -0.5}
    bad = dict(good, settling_time_s=float("nan"))
    assert all(ct.meets_table4({"step:+10": good, "step:-10": good}).values())
    assert not ct.meets_table4({"step:+10": good, "step:-10": bad})["settling<=0.18"]


def test_linear_net_is_the_incremental_pid():
    net = ct.linear_net(ct.pid_theta(), rng=np.random.default_rng(0))
    net.w1[1:] = 0.0
    net.w2[1:] = 0.0
    c = AnnController(ct._model(net, "lin", "", {}))
    rng = np.random.default_rng(1)
    r = rng.uniform(-2, 2, 20)
    y = rng.uniform(-2, 2, 20)
    u = [c.step(a, b) for a, b in zip(r, y)]
    e = r - y
    k = 10
    expect = u[k - 1] + (0.113 + 2.016 * ct.TS) * e[k - 1] - 0.113 * e[k - 2]
    assert u[k] == pytest.approx(expect, abs=2e-3)


def test_current_limit_is_the_firmwares_foldback():
    """The float foldback of the training loop: the board's limit, the firmware's law and constants."""
    from types import SimpleNamespace

    from annfw.codegen.cli_codegen import load_board_and_model
    from annfw.codegen.firmware import plan_firmware
    from annfw.models.training.loop import BOARD, CurrentLimited, board_current_limit

    lim = board_current_limit()
    drive = plan_firmware(load_board_and_model(str(BOARD), None, warn=False)).drive
    assert lim.limit_a * 1000 == drive.ilim_ma
    assert lim.v_per_a_step == pytest.approx(drive.cl_k / 2.0 ** (drive.u_frac + 16) * 1000, rel=1e-3)
    assert lim.u_max == max(drive.u_hi, -drive.u_lo) / 2.0 ** drive.u_frac

    class Full:          # asks for the whole supply; records the limits it was given
        def reset(self):
            self.seen = []

        def step(self, r, y, lo, hi):
            self.seen.append((lo, hi))
            return hi

    plant = SimpleNamespace(state=SimpleNamespace(i_line=0.0))
    c = CurrentLimited(Full(), plant, lim)
    c.reset()
    u = []
    for i in [80.0, -80.0, 80.0, 50.0, 0.0, 0.0, 200.0]:
        plant.state.i_line = i
        u.append(c.step(0.0, 0.0))
    # cl: +2, +2, +2 V (20 A over), -1 V (10 A under), -6 V, clipped at 0, then 14 V clipped at 12
    assert u == pytest.approx([10.0, 8.0, 6.0, 7.0, 12.0, 12.0, 0.0])
    assert c.ctrl.seen[0] == (-10.0, 10.0) and c.currents[1] == 80.0


def test_ann_controller_takes_step_limits(imitation):
    m = imitation.model
    a, b = AnnController(m), AnnController(m, u_max=0.3)
    for k in range(20):
        r, y = 10.0 * np.sin(k / 3.0), 5.0 * np.cos(k / 4.0)
        assert a.step(r, y, -0.3, 0.3) == pytest.approx(b.step(r, y))
