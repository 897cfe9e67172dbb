"""MLP Jacobian, LM (vs scipy), BP, NOE, linear baselines, grid, model files."""

import numpy as np
import pytest
from scipy.optimize import least_squares

from annfw.models.fit import fit_percent, free_run, regressor_matrix
from annfw.models.training import grid as gr
from annfw.models.training.bp import train_bp, train_bp_stacked
from annfw.models.training.linear import SecondOrderTf, arx_regressors, fit_arx, fit_tfe
from annfw.models.training.lm import levenberg_marquardt, train_mlp_lm
from annfw.models.training.mlp import Mlp, init_mlp, init_nguyen_widrow
from annfw.models.training.model_io import NarxModel, Range, load_narx
from annfw.models.training.noe import simulate, train_noe
from tests.models.synth import pid_loop

REG = arx_regressors(2, 3, 0)


@pytest.fixture(scope="module")
def data():
    """A nonlinear servo loop sampled at 0.032 s, scaled to about [-1, 1]."""
    rng = np.random.default_rng(5)
    levels = rng.uniform(-30, 30, 40)
    r400 = np.repeat(levels, 300)
    y400 = pid_loop(r400)
    idx = (np.arange(900) * 12.8).astype(int)
    r, y = r400[idx] / 35.0, y400[idx] / 35.0
    return {"r": r[:600], "y": y[:600]}, {"r": r[600:], "y": y[600:]}


@pytest.mark.parametrize("bias", [False, True])
def test_jacobian_matches_finite_differences(bias):
    rng = np.random.default_rng(1)
    net = init_mlp(4, 3, bias=bias, rng=rng)
    if bias:
        net = net.with_params(rng.normal(size=net.n_params))
    x = rng.normal(size=(7, 4))
    jac = net.jacobian(x)
    p = net.params()
    num = np.empty_like(jac)
    for i in range(p.size):
        q = p.copy()
        q[i] += 1e-6
        num[:, i] = (net.with_params(q)(x) - net(x)) / 1e-6
    np.testing.assert_allclose(jac, num, atol=1e-5)
    assert net.with_params(p).params().tolist() == p.tolist()


def test_lm_rosenbrock_adaptive_lambda():
    def resjac(p):
        r = np.array([10 * (p[1] - p[0] ** 2), 1 - p[0]])
        j = np.array([[-20 * p[0], 10.0], [-1.0, 0.0]])
        return r, j

    res = levenberg_marquardt(resjac, np.array([-1.2, 1.0]), max_iter=200)
    np.testing.assert_allclose(res.params, [1.0, 1.0], atol=1e-6)
    assert all(b <= a for a, b in zip(res.history, res.history[1:]))  # monotone cost


def test_lm_matches_scipy_on_a_well_posed_fit():
    rng = np.random.default_rng(12)
    teacher = init_mlp(3, 3, bias=True, rng=rng).with_params(rng.normal(size=16))
    x = rng.uniform(-1, 1, (200, 3))
    y = teacher(x) + 0.01 * rng.normal(size=200)
    start = teacher.with_params(teacher.params() + 0.2 * rng.normal(size=16))
    ours, res = train_mlp_lm(start, x, y, max_iter=200)
    sol = least_squares(lambda p: start.with_params(p)(x) - y, start.params(),
                        jac=lambda p: start.with_params(p).jacobian(x), method="lm", max_nfev=400)
    assert res.cost == pytest.approx(sol.cost, rel=1e-6)
    np.testing.assert_allclose(ours.params(), sol.x, atol=1e-4)


def test_lm_not_worse_than_scipy_on_narx(data):
    tr, _ = data
    x = regressor_matrix(tr, REG)
    y = tr["y"][2:]
    net = init_nguyen_widrow(5, 5, bias=False, rng=np.random.default_rng(2))
    _, res = train_mlp_lm(net, x, y, max_iter=150)
    sol = least_squares(lambda p: net.with_params(p)(x) - y, net.params(),
                        jac=lambda p: net.with_params(p).jacobian(x), method="lm", max_nfev=300)
    assert res.cost <= 1.05 * sol.cost
    assert res.cost < 0.01 * 0.5 * float(np.sum((net(x) - y) ** 2))


def test_lm_regularisation_shrinks_weights(data):
    tr, _ = data
    x = regressor_matrix(tr, REG)
    y = tr["y"][2:]
    net = init_nguyen_widrow(5, 5, bias=True, rng=np.random.default_rng(3))
    free, _ = train_mlp_lm(net, x, y, max_iter=60)
    reg, _ = train_mlp_lm(net, x, y, max_iter=60, alpha=1.0)
    assert np.linalg.norm(reg.params()) < np.linalg.norm(free.params())


def test_lm_early_stopping_returns_best_validation(data):
    tr, va = data
    x, y = regressor_matrix(tr, REG), tr["y"][2:]
    xv, yv = regressor_matrix(va, REG), va["y"][2:]
    net = init_nguyen_widrow(5, 9, bias=True, rng=np.random.default_rng(4))
    m, res = train_mlp_lm(net, x, y, x_val=xv, y_val=yv, max_iter=300, max_fail=3)
    assert float(np.mean((m(xv) - yv) ** 2)) == pytest.approx(min(res.val_history))


def test_bp_online_update_is_eq17_19():
    rng = np.random.default_rng(6)
    net = init_mlp(3, 4, bias=False, rng=rng)
    x = rng.normal(size=(1, 3))
    y = np.array([0.3])
    after = train_bp(net, x, y, lr=0.1, epochs=1, mode="online")

    def e2(p):
        return float((net.with_params(p)(x) - y)[0] ** 2)   # eq. (7)
    p = net.params()
    grad = np.array([(e2(p + 1e-7 * np.eye(p.size)[i]) - e2(p)) / 1e-7 for i in range(p.size)])
    np.testing.assert_allclose(after.params(), p - 0.1 * grad, atol=1e-6)


def test_bp_learns_and_masks_stay_zero(data):
    tr, _ = data
    x = gr.layout_matrix(tr["r"], tr["y"])
    y = tr["y"][gr.MAX_ORDER:]
    rng = np.random.default_rng(7)
    m1 = np.zeros((2, 9, gr.N_COLS))
    m1[:, :5, :] = gr.column_mask(2)
    m2 = np.zeros((2, 9))
    m2[:, :5] = 1
    w1 = rng.uniform(-0.5, 0.5, m1.shape) * m1
    w2 = rng.uniform(-0.5, 0.5, m2.shape) * m2
    for mode in ("online", "batch"):
        out = train_bp_stacked(x, y, w1, w2, m1, m2, np.array([0.1, 0.01]), 5, mode=mode)[5]
        assert np.all(out[0][m1 == 0] == 0) and np.all(out[1][m2 == 0] == 0)
        mse0 = np.mean((np.einsum("ch,cnh->cn", w2, np.tanh(np.einsum("chi,ni->cnh", w1, x))) - y) ** 2, axis=1)
        mse1 = np.mean((np.einsum("ch,cnh->cn", out[1], np.tanh(np.einsum("chi,ni->cnh", out[0], x))) - y) ** 2, axis=1)
        assert mse1[0] < mse0[0]


def test_grid_stacked_free_run_matches_generic(data):
    tr, te = data
    rows, weights = gr.run_grid(tr, {"t": te}, iterations=(1, 2), orders=(2, 3), hidden=(3,), rates=(0.1,))
    assert [r.no for r in rows] == [1, 2, 3, 4]
    w1, w2 = weights[(2, 3, 3, 0.1)]
    cols = [("r", i) for i in range(6)] + [("y", i) for i in range(1, 6)]
    net = Mlp(w1, w2)
    sim = free_run(net, te, cols, "y")
    assert fit_percent(te["y"], sim) == pytest.approx(rows[3].fits["t"]["free_run"], abs=1e-9)


def test_noe_sensitivities_and_training(data):
    tr, va = data
    x, y = regressor_matrix(tr, REG), tr["y"][2:]
    net, _ = train_mlp_lm(init_nguyen_widrow(5, 4, bias=False, rng=np.random.default_rng(8)), x, y, max_iter=50)
    yh, sens = simulate(net, tr, REG, "y", sensitivities=True)
    p = net.params()
    for i in (0, 7, p.size - 1):
        q = p.copy()
        q[i] += 1e-6
        yq, _ = simulate(net.with_params(q), tr, REG, "y")
        np.testing.assert_allclose((yq - yh) / 1e-6, sens[:, i], atol=1e-3 * max(1, np.abs(sens[:, i]).max()))
    noe, res = train_noe(net, [tr], REG, "y", max_iter=15)
    f0 = fit_percent(tr["y"], simulate(net, tr, REG, "y")[0])
    f1 = fit_percent(tr["y"], simulate(noe, tr, REG, "y")[0])
    assert f1 > f0


def test_arx_recovers_linear_system():
    rng = np.random.default_rng(9)
    r = rng.normal(size=400)
    y = np.zeros(400)
    for t in range(2, 400):
        y[t] = 1.5 * y[t - 1] - 0.7 * y[t - 2] + 0.1 * r[t] + 0.05 * r[t - 1] + 0.02 * r[t - 2]
    m = fit_arx({"r": r, "y": y}, REG)
    np.testing.assert_allclose(m.theta, [0.1, 0.05, 0.02, 1.5, -0.7], atol=1e-9)


def test_tfe_recovers_wn_zeta():
    r = np.repeat([0.0, 1.0, -0.5, 0.8, 0.0], 60)
    y = SecondOrderTf(7.0, 0.35, 0.032).simulate(r)
    tf = fit_tfe(r, y, 0.032)
    assert tf.wn == pytest.approx(7.0, rel=1e-4) and tf.zeta == pytest.approx(0.35, rel=1e-4)


def test_model_file_roundtrip_through_loader(tmp_path):
    rng = np.random.default_rng(10)
    net = init_mlp(5, 5, bias=False, rng=rng)
    m = NarxModel("eps_identifier", net, {"r": Range(-35, 35, "deg"), "y": Range(-40, 41, "deg")},
                  [("r", 0), ("r", 1), ("r", 2), ("y", 1), ("y", 2)], "y", 0.032, "test", {"training": "x"})
    p = tmp_path / "m.json"
    m.save(p)
    back = load_narx(p)
    x = rng.uniform(-30, 30, (10, 5))
    np.testing.assert_allclose(back(x), m(x))
    assert back.regressors == m.regressors and back.sample_time_s == 0.032


def test_grid_csv_and_plot(tmp_path, data):
    import csv as _csv

    from annfw.models.training import reports

    tr, te = data
    tests = {"sine": te, "square": te, "triangle": te}
    rows, _ = gr.run_grid(tr, tests, iterations=(1,), orders=(2,), hidden=(3, 5), rates=(0.1, 0.01))
    nan = float("nan")
    base = {k: {t: {"free_run": 50.0, "one_step": nan} for t in tests} for k in ("TFE", "ARX")}
    reports.write_grid_csv(tmp_path / "g.csv", rows, base)
    reports.plot_grid(tmp_path / "g.png", rows, base)
    table = list(_csv.reader(open(tmp_path / "g.csv")))
    assert table[0][:5] == ["no", "iterations", "order", "hidden", "lr"]
    assert len(table) == 1 + 4 + 2 and table[-2][0] == "TFE" and table[-2][-3:] == ["87.6", "92.1", "87.3"]
    assert (tmp_path / "g.png").stat().st_size > 10_000
