"""Lyapunov certificate of the feedforward law and the nu1 + nu2/alpha bound."""
import numpy as np
import pytest

import flatnr
from flatnr.control.laws import predictor_law
from flatnr.analysis.lyapunov import _symbolic_check, error_bound, lyapunov_certificate
from flatnr.sim.simulate import simulate


@pytest.mark.parametrize("name", ["unicycle", "pvtol", "cart_pole"])
def test_feedforward_law_certificate(name):
    cert = lyapunov_certificate(flatnr.load_model(f"models/{name}.toml"), points=50)
    assert cert.symbolic is True and cert.proved
    assert cert.numeric_max_residual < 1e-12


def test_symbolic_check_fails_for_a_wrong_law():
    m = flatnr.load_model("models/unicycle.toml")
    ok, note = _symbolic_check(m, 20.0, gain=2)
    assert ok is False and "FAILED" in note


def test_error_bound_holds_in_closed_loop():
    m = flatnr.load_model("models/unicycle.toml")
    law = predictor_law(m)
    alpha = 5.0
    b = error_bound(law, points=100, alpha=alpha)
    assert b.nu1 < 1e-6                     # RK4 with 8 steps over 0.2 s
    R, w = 2.0, 0.5
    ref = lambda t: np.stack([R * np.cos(w * t), R * np.sin(w * t)], 1)   # noqa: E731
    sim = simulate(law, [2.3, -0.2, np.pi / 2], [1.0, 0.5], ref, 20.0, alpha=alpha)
    worst = np.linalg.norm(sim.error, axis=1)[-500:].max()
    assert worst <= b.bound
