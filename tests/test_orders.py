"""Closed-form statements for every order (flatnr.stability.orders) against explicit orders."""
import numpy as np
import pytest
import sympy as sp

from flatnr.stability.nrpoly import analyse_channel
from flatnr.stability.orders import general_order_proofs, hurwitz_minor


def _numeric_minor(coeffs, k):
    H = np.array([[coeffs[2 * (j + 1) - (i + 1)] if 0 <= 2 * (j + 1) - (i + 1) < len(coeffs) else 0.0
                   for j in range(k)] for i in range(k)], float)
    return np.linalg.det(H)


@pytest.mark.parametrize("r", range(1, 12))
def test_symbolic_minors_equal_explicit_hurwitz_minors(r):
    g = general_order_proofs()
    rs = sp.Symbol("r", positive=True, integer=True)
    snrc = [float(sp.factorial(r) / sp.factorial(r - k)) for k in range(r + 1)]
    if r >= 3:
        assert float(g.snrc_delta3.subs(rs, r)) == pytest.approx(_numeric_minor(snrc, 3), rel=1e-9, abs=1e-9)
    for b in (0.7, 3.0, 11.0):
        dn = [1.0] + [b * float(sp.factorial(r) / sp.factorial(r - k + 1)) for k in range(1, r + 2)]
        bs = sp.Symbol("beta", positive=True)
        if r + 1 >= 3:
            assert float(g.dnrc_delta3.subs({rs: r, bs: b})) == pytest.approx(_numeric_minor(dn, 3), rel=1e-9, abs=1e-6)
        if r + 1 >= 5:
            assert float(g.dnrc_delta5.subs({rs: r, bs: b})) == pytest.approx(_numeric_minor(dn, 5), rel=1e-8, abs=1e-6)


def test_statements_match_the_per_order_analysis():
    g = general_order_proofs()
    assert g.snrc_zero_at == (5,) and g.snrc_negative_from == 6 and g.dnrc_f_positive_from == 5
    for r in range(1, 9):
        c = analyse_channel(r)
        assert c.snrc_hurwitz == (r <= 4)
        assert (c.stable_set is sp.EmptySet) == (r >= 5)
    assert "-16*(2*r - 9)*(r**2 - 7*r + 15)" == str(g.dnrc_f_discriminant)


def test_hurwitz_minor_of_a_known_polynomial():
    # (s + 1)^3 = s^3 + 3 s^2 + 3 s + 1: Delta_2 = 3*3 - 1*1 = 8, Delta_3 = 1 * Delta_2 = 8
    coeffs = [1, 3, 3, 1]
    assert hurwitz_minor(lambda k: coeffs[k] if k < 4 else 0, 2) == 8
    assert hurwitz_minor(lambda k: coeffs[k] if k < 4 else 0, 3) == 8
