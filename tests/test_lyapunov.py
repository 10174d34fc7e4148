"""Lyapunov certificate of the feedforward law (per-output alpha) and the nu1 + nu2/alpha bound along a run."""
from dataclasses import replace

import numpy as np
import pytest

import flatnr
from flatnr.analysis.lyapunov import (LyapunovCertificate, _symbolic_check, lyapunov_certificate,  # noqa: F401
                                      tracking_bound)
from flatnr.control.laws import predictor_law
from flatnr.sim.simulate import simulate

R, W = 2.0, 0.5


def _circle(t):
    return np.stack([R * np.cos(W * t), R * np.sin(W * t)], 1)


def _circle_rate(t):
    return np.stack([-R * W * np.sin(W * t), R * W * np.cos(W * t)], 1)


@pytest.mark.parametrize("name", ["unicycle", "pvtol", "cart_pole"])
def test_feedforward_law_certificate(name):
    cert = lyapunov_certificate(flatnr.load_model(f"models/{name}.toml"), points=50)
    assert cert.symbolic is True and cert.proved
    assert cert.numeric_max_residual < 1e-12
    assert "min(alpha)" in cert.statement and "exact model" in cert.assumptions


def test_symbolic_check_fails_for_a_wrong_law():
    m = flatnr.load_model("models/unicycle.toml")
    ok, note = _symbolic_check(m, 20.0, gain=2)
    assert ok is False and "FAILED" in note


def test_euler_condition_is_alpha_dt_below_two_for_every_output():
    assert LyapunovCertificate.euler_condition([20.0, 150.0], 0.01)
    assert not LyapunovCertificate.euler_condition([20.0, 250.0], 0.01)
    assert not LyapunovCertificate.euler_condition([-1.0], 0.01)


@pytest.fixture(scope="module")
def unicycle_run():
    m = flatnr.load_model("models/unicycle.toml")
    law = predictor_law(m)
    alpha = np.array([4.0, 6.0])                  # per output
    sim = simulate(law, [2.3, -0.2, np.pi / 2], [1.0, 0.5], _circle, 20.0, alpha=alpha)
    return law, alpha, sim


def test_tracking_bound_holds_along_the_run(unicycle_run):
    law, alpha, sim = unicycle_run
    b = tracking_bound(law, sim, _circle_rate, alpha=alpha)
    assert b.alpha == 4.0 and b.points > 900 and b.total == 1000
    assert b.bound is not None and b.holds
    worst = np.linalg.norm(sim.error, axis=1)[-500:].max()
    assert worst <= b.bound
    # nu2 is sup |r'(t+T) - g_x f|, not the output rate: it is far below |r'| = R W once the loop tracks
    assert b.nu2 < R * W


def test_no_number_when_the_run_leaves_the_region(unicycle_run):
    law, alpha, sim = unicycle_run
    backwards = replace(sim, u=-sim.u)            # v < 0 everywhere: outside the region v > 0
    b = tracking_bound(law, backwards, _circle_rate, alpha=alpha)
    assert b.bound is None and b.nu1 is None and "not computed" in b.note and b.points == 0
