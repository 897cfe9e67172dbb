"""MATLAB compare fit and the NARX free-run / one-step helpers."""

import numpy as np
import pytest

from annfw.models.fit import fit_percent, fits, free_run, max_lag, one_step_ahead, regressor_matrix


def test_fit_perfect_mean_and_known_value():
    y = np.array([1.0, 2.0, 4.0, 3.0])
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(4, y.mean())) == pytest.approx(0.0)
    yhat = y + np.array([0.1, -0.1, 0.1, -0.1])
    expected = 100 * (1 - 0.2 / np.linalg.norm(y - y.mean()))
    assert fit_percent(y, yhat) == pytest.approx(expected)
    assert fit_percent(y, -y) < 0  # can be negative


def test_fit_constant_and_shape():
    assert fit_percent(np.ones(3), np.ones(3)) == 100.0
    assert fit_percent(np.ones(3), np.zeros(3)) == float("-inf")
    with pytest.raises(ValueError):
        fit_percent(np.ones(3), np.ones(4))


def test_regressor_matrix_columns():
    s = {"r": np.arange(6.0), "y": 10 + np.arange(6.0)}
    reg = [("r", 0), ("r", 2), ("y", 1)]
    assert max_lag(reg) == 2
    x = regressor_matrix(s, reg)
    assert x.shape == (4, 3)
    np.testing.assert_array_equal(x[0], [2.0, 0.0, 11.0])
    np.testing.assert_array_equal(x[-1], [5.0, 3.0, 14.0])


def _arx_data(noise: float):
    rng = np.random.default_rng(0)
    r = rng.normal(size=300)
    y = np.zeros(300)
    for t in range(2, 300):
        y[t] = 1.2 * y[t - 1] - 0.5 * y[t - 2] + 0.3 * r[t] + 0.1 * r[t - 1]
    y_meas = y + noise * rng.normal(size=300)
    return {"r": r, "y": y_meas}, y


REG = [("r", 0), ("r", 1), ("y", 1), ("y", 2)]
THETA = np.array([0.3, 0.1, 1.2, -0.5])


def test_free_run_and_one_step_exact_model():
    s, _ = _arx_data(0.0)
    f = fits(lambda x: x @ THETA, s, REG, "y")
    assert f["free_run"] == pytest.approx(100.0)
    assert f["one_step"] == pytest.approx(100.0)


def test_free_run_uses_own_outputs_one_step_uses_measured():
    s, y_true = _arx_data(0.2)
    sim = free_run(lambda x: x @ THETA, s, REG, "y")
    # free run from the measured start-up samples follows the noise-free recursion
    manual = s["y"].copy()
    for t in range(2, 300):
        manual[t] = 1.2 * manual[t - 1] - 0.5 * manual[t - 2] + 0.3 * s["r"][t] + 0.1 * s["r"][t - 1]
    np.testing.assert_allclose(sim, manual)
    osa = one_step_ahead(lambda x: x @ THETA, s, REG, "y")
    t = 50
    assert osa[t] == pytest.approx(1.2 * s["y"][t - 1] - 0.5 * s["y"][t - 2] + 0.3 * s["r"][t] + 0.1 * s["r"][t - 1])
    np.testing.assert_array_equal(osa[:2], s["y"][:2])
