"""Local stability of the sampled nonlinear loop against the linear (flat / Phi_alpha) prediction."""
import numpy as np
import pytest

import flatnr
from flatnr.control.laws import law_from_model
from flatnr.analysis.local import flat_prediction, local_stability
from flatnr.core.plant import find_equilibrium
from flatnr.stability.nrpoly import analyse_channel


@pytest.fixture(scope="module")
def unicycle():
    m = flatnr.load_model("models/unicycle.toml")
    return m, flatnr.derive_transform(m)


def test_equilibria():
    assert find_equilibrium(flatnr.load_model("models/unicycle.toml")) is None      # v > 0
    x, u = find_equilibrium(flatnr.load_model("models/cart_pole.toml"))
    assert np.allclose(x, 0) and np.allclose(u, 0)
    x, u = find_equilibrium(flatnr.load_model("models/quadrotor.toml"))
    assert np.isclose(u[0], 9.81) and np.allclose(u[1:], 0)


def test_flat_prediction_is_the_channel_polynomial():
    roots = flat_prediction([3], [7.0], 0.4, "dnrc")
    import sympy
    from flatnr.stability.nrpoly import T, alpha, s
    poly = analyse_channel(3).dnrc_poly.subs({alpha: 7, T: sympy.Rational(2, 5)})
    assert len(roots) == 4
    for z in roots:
        assert abs(complex(poly.subs(s, complex(z)).evalf())) < 1e-8 * 7 * 6 / 0.4 ** 3


@pytest.mark.parametrize("kind", ["dnrc", "snrc", "predictor_ff"])
def test_nonlinear_loop_has_the_linear_poles_as_dt_shrinks(unicycle, kind):
    m, t = unicycle
    law = law_from_model(m, kind, transform=t)
    coarse = local_stability(law, dt=0.01, duration=0.2)
    fine = local_stability(law, dt=0.0005, duration=0.05)
    assert coarse.kind == "reference" and coarse.constant        # straight line: translation invariant
    assert fine.max_mismatch < 0.02 < coarse.max_mismatch
    assert fine.stable and coarse.stable


@pytest.mark.slow
def test_order_four_threshold_from_both_sides_on_the_nonlinear_pvtol():
    m = flatnr.load_model("models/pvtol.toml")
    t = flatnr.derive_transform(m)
    law = law_from_model(m, "dnrc", transform=t)
    thr = analyse_channel(4).beta_threshold                     # 3 + 2 sqrt(3)
    T = 0.3
    below = local_stability(law, alpha=0.9 * thr / T, dt=0.002)
    above = local_stability(law, alpha=1.1 * thr / T, dt=0.002)
    assert below.kind == "equilibrium"
    assert not below.stable and above.stable


def test_cart_pole_predictor_nr_is_locally_unstable():
    m = flatnr.load_model("models/cart_pole.toml")
    ls = local_stability(law_from_model(m, "predictor"))
    assert ls.kind == "equilibrium" and not ls.stable and ls.spectral_radius > 1
    assert ls.fixed_point_residual < 1e-12
    assert ls.max_mismatch < 0.05          # the unstable pole is predicted by Phi_alpha too
    assert max(z.real for z in ls.predicted) > 0
