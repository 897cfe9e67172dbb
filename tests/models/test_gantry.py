"""Gantry crane of 002: re-derived nonlinear model against the printed linear model eq. (3)."""

import json

import numpy as np
import pytest

from annfw.cli import main
from annfw.models import gantry


def test_linearisation_matches_eq3_within_0p1pct():
    a, b, c, d = gantry.linearize()
    nz = gantry.A_PAPER != 0
    rel_a = np.abs(a[nz] - gantry.A_PAPER[nz]) / np.abs(gantry.A_PAPER[nz])
    assert rel_a.max() < 1e-3, rel_a
    assert np.all(a[~nz] == 0)
    nzb = gantry.B_PAPER != 0
    rel_b = np.abs(b[nzb] - gantry.B_PAPER[nzb]) / np.abs(gantry.B_PAPER[nzb])
    assert rel_b.max() < 1e-3
    assert np.array_equal(c, [[1, 0, 0, 0], [0, 1, 0, 0]]) and not d.any()


def test_analytic_linearisation_equals_jacobian_of_nonlinear_model():
    g = gantry.Gantry()
    a, b, _, _ = g.linearize()
    x0, h = np.zeros(4), 1e-6
    jac = np.column_stack([(g.deriv(x0 + h * e, 0.0) - g.deriv(x0 - h * e, 0.0)) / (2 * h) for e in np.eye(4)])
    jb = (g.deriv(x0, h) - g.deriv(x0, -h)) / (2 * h)
    np.testing.assert_allclose(jac, a, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(jb, b.ravel(), rtol=1e-6)


def test_nonlinear_terms_present_at_large_angle():
    g = gantry.Gantry()
    a, _, _, _ = g.linearize()
    x = np.array([0.0, 1.0, 0.0, 2.0])  # 57 deg and swinging: far from linear
    assert not np.allclose(g.deriv(x, 0.0), a @ x, rtol=0.05)


def test_pendulum_swings_at_linear_frequency_and_energy_decays():
    g = gantry.Gantry()
    a, _, _, _ = g.linearize()
    x = g.simulate(np.zeros(300), Ts=0.01, x0=[0, 0.02, 0, 0], substeps=4)
    alpha = x[:, 1]
    crossings = np.flatnonzero(np.diff(np.sign(alpha)) != 0)
    period = 2 * np.mean(np.diff(crossings)) * 0.01
    # imaginary part of the pendulum eigenvalues of A
    w = np.abs(np.linalg.eigvals(a).imag).max()
    assert period == pytest.approx(2 * np.pi / w, rel=0.02)
    assert np.abs(alpha[-50:]).max() < 0.02


def test_simulate_matches_zoh_discretisation_for_small_inputs():
    from scipy.signal import cont2discrete

    g = gantry.Gantry()
    a, b, c, d = g.linearize()
    ad, bd, *_ = cont2discrete((a, b, c, d), 0.06, method="zoh")
    rng = np.random.default_rng(4)
    u = 0.05 * rng.standard_normal(40)
    x = g.simulate(u, Ts=0.06)
    xl = np.zeros(4)
    for k, uk in enumerate(u):
        xl = ad @ xl + bd.ravel() * uk
        np.testing.assert_allclose(x[k + 1], xl, atol=2e-5 + 1e-3 * np.abs(xl).max())
    assert x.shape == (41, 4)


def test_cli_linearize_json_last_line(capsys):
    assert main(["plant", "linearize", "gantry", "--json"]) == 0
    doc = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert doc["states"] == ["x_c", "alpha", "x_c_dot", "alpha_dot"]
    assert np.allclose(doc["A"], gantry.linearize()[0])
    assert np.array(doc["B"]).shape == (4, 1)


def test_cli_linearize_unknown_plant_exit_2(capsys):
    assert main(["plant", "linearize", "crane9"]) == 2
    assert "gantry" in capsys.readouterr().err
