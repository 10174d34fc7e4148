"""Linearised models and the linear flat DNRC on the nonlinear cart-pole (Niu et al. 2025)."""
import pytest
import numpy as np

import flatnr
from flatnr.control.laws import flat_law
from flatnr.core.linearise import linearised_model
from flatnr.core.plant import linearisation
from flatnr.sim.simulate import simulate


def test_matrices_match_and_the_linearisation_is_flat():
    m = flatnr.load_model("models/cart_pole.toml")
    lm = linearised_model(m, np.zeros(4), np.zeros(1))
    assert lm.is_linear() and lm.state_names == m.state_names
    p = np.array([q.value for q in m.parameters])
    A, B, _ = linearisation(m, np.zeros(4), np.zeros(1), p)
    A2, B2 = (np.array(M, float) for M in lm.linear_matrices())
    assert np.allclose(A, A2, atol=1e-12) and np.allclose(B, B2, atol=1e-12)
    t = flatnr.derive_transform(lm)
    assert t.flat and t.orders == (4,) and t.certificate.ok


@pytest.mark.slow
def test_linear_flat_dnrc_regulates_the_nonlinear_cart_pole():
    m = flatnr.load_model("models/cart_pole.toml")
    law = flat_law(flatnr.derive_transform(linearised_model(m, np.zeros(4), np.zeros(1))), "dnrc")
    zero = lambda t: np.zeros((len(t), 1))        # noqa: E731
    fast = simulate(law, [0, 0.1, 0, 0], [0], zero, 15.0, plant=m, alpha=20.0, horizon=0.5)
    slow = simulate(law, [0, 0.1, 0, 0], [0], zero, 15.0, plant=m, alpha=10.0, horizon=1.0)
    assert np.abs(fast.x[-1]).max() < 0.01 and np.abs(slow.x[-1]).max() < 0.02
    assert np.abs(fast.u).max() > 2 * np.abs(slow.u).max()         # smaller T: more aggressive
    far = simulate(law, [0, 0.5, 0, 0], [0], zero, 15.0, plant=m, alpha=100.0, horizon=0.3)
    assert not np.isfinite(far.x[-1]).all() or np.abs(far.x[-1]).max() > 1   # outside the region of attraction
