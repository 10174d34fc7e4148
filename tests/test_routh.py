"""Tests of the exact Routh-Hurwitz module against known roots and numpy.roots."""
from __future__ import annotations

from fractions import Fraction
from functools import lru_cache

import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from flatnr.stability.nrpoly import condition_set, set_intervals, upper_threshold
from flatnr.stability.routh import (EPS, hurwitz_conditions, is_hurwitz, positivity_conditions,
                          routh_table)

s = sp.Symbol("s")
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def numpy_counts(coeffs, tol=1e-6):
    """(rhp, imaginary, decided) from numpy.roots; undecided if a root is near the axis."""
    roots = np.roots(np.array([float(c) for c in coeffs]))
    near = np.abs(roots.real) <= tol
    return int(np.sum(roots.real > tol)), int(np.sum(near)), not near.any()


# ---------------------------------------------------------------------------
# the classical special cases
# ---------------------------------------------------------------------------
def test_zero_in_first_column():
    t = routh_table(s**4 + s**3 + 2 * s**2 + 2 * s + 3, s)
    assert t.zero_first_column and not t.zero_row
    assert t.zero_first_column_rows == (2,)
    assert t.first_column[2] == EPS
    assert t.first_column_signs == (1, 1, 1, -1, 1)
    assert t.sign_changes == 2 and t.rhp_roots == 2 and t.imaginary_roots == 0
    assert t.hurwitz is False and not is_hurwitz([1, 1, 2, 2, 3])
    assert numpy_counts(t.coeffs) == (2, 0, True)


def test_zero_row_repeated_imaginary_pair():
    # (s + 2) (s^2 + 1)^2: two zero rows (repeated imaginary roots)
    p = s**5 + 2 * s**4 + 2 * s**3 + 4 * s**2 + s + 2
    assert sp.factor(p) == (s + 2) * (s**2 + 1) ** 2
    t = routh_table(p, s)
    assert t.zero_row and t.zero_rows == (2, 4)
    assert t.auxiliary[0] == 2 * s**4 + 4 * s**2 + 2
    assert t.sign_changes == 0 and t.rhp_roots == 0 and t.imaginary_roots == 4
    assert t.hurwitz is False and not is_hurwitz(p, s)


def test_s4_minus_1_zero_row_then_epsilon():
    t = routh_table(s**4 - 1, s)
    assert t.zero_row and t.zero_first_column
    assert t.auxiliary[0] == s**4 - 1
    assert t.rhp_roots == 1 and t.imaginary_roots == 2 and t.sign_changes == 1
    assert t.hurwitz is False


@pytest.mark.parametrize("p", [s**2 + 1, (s**2 + 1) * (s + 1), s**3 + s**2 + s + 1])
def test_imaginary_axis_roots_are_not_hurwitz(p):
    t = routh_table(sp.Poly(p, s))
    assert t.zero_row and t.rhp_roots == 0 and t.imaginary_roots == 2
    assert t.hurwitz is False and is_hurwitz(sp.Poly(p, s)) is False
    assert sp.rem(p, t.auxiliary[0], s) == 0           # the auxiliary polynomial divides p


@pytest.mark.parametrize("p, imag", [(s**2 + s, 1), (s**3 + 2 * s**2 + s, 1), (s**4 + s**3, 3),
                                      (s, 1), (s**3 + s**2 + s, 1)])
def test_roots_at_origin(p, imag):
    t = routh_table(p, s)
    assert t.zero_row and t.imaginary_roots == imag and t.rhp_roots == 0
    assert t.hurwitz is False and not is_hurwitz(p, s)


def test_epsilon_count_is_not_trusted_with_imaginary_roots():
    # (s^2 + 1)(s^3 - s - 1) has one RHP root and an imaginary pair, but no
    # zero row appears; the epsilon count depends on the (arbitrary) sign of
    # epsilon relative to the row: for -p the pair is counted as RHP roots
    p = sp.expand((s**2 + 1) * (s**3 - s - 1))
    t_plus, t_minus = routh_table(p, s), routh_table(-p, s)
    for t in (t_plus, t_minus):
        assert t.zero_first_column and not t.zero_row
        assert (t.rhp_roots, t.imaginary_roots) == (1, 2)
        assert t.hurwitz is False
    assert (t_plus.sign_changes, t_minus.sign_changes) == (1, 3)


def test_regular_tables_and_input_forms():
    t = routh_table([1, 3, 3, 1])
    assert t.regular and t.hurwitz and t.rhp_roots == 0 and t.first_column == (1, 3, sp.Rational(8, 3), 1)
    assert routh_table(sp.Poly((s + 1) ** 6, s)).hurwitz
    assert routh_table([-1, -3, -3, -1]).hurwitz            # sign of the leading coefficient is irrelevant
    assert routh_table([0.5, 1.5, 1.5, 0.5]).coeffs[0] == sp.Rational(1, 2)
    assert routh_table([7]).hurwitz and routh_table([7]).degree == 0
    assert routh_table([1, -1]).rhp_roots == 1
    with pytest.raises(ValueError):
        routh_table([0, 0])
    with pytest.raises(ValueError):
        routh_table(s**2 + sp.Symbol("a") * s + 1)          # variable needed


def test_is_hurwitz_fast_path_inputs():
    assert is_hurwitz([1.0, 2.0, 1.0])
    assert is_hurwitz(np.array([1, 6, 11, 6]))
    assert is_hurwitz([Fraction(1, 3), 1, 1])
    assert not is_hurwitz([1, 0, 1])
    assert is_hurwitz([1, sp.sqrt(2), 1])                   # irrational: falls back to the table
    with pytest.raises(ValueError):
        is_hurwitz([1, sp.Symbol("k"), 1])


# ---------------------------------------------------------------------------
# symbolic conditions
# ---------------------------------------------------------------------------
def test_conditions_third_order_gain():
    k = sp.Symbol("k")
    conds = hurwitz_conditions(s**3 + 3 * s**2 + 2 * s + k, s, [k > 0])
    assert conds == (sp.Lt(k, 6),)
    assert condition_set(conds, k) == sp.Interval.open(0, 6)
    assert hurwitz_conditions(s**3 + 3 * s**2 + 2 * s + k, s, [k > 7]) == (sp.false,)


def test_conditions_accept_a_table_and_sets_reject_other_symbols():
    k, a = sp.Symbol("k"), sp.Symbol("a")
    table = routh_table(s**3 + 3 * s**2 + 2 * s + k, s)
    assert hurwitz_conditions(table, assumptions=[k > 0]) == (sp.Lt(k, 6),)
    with pytest.raises(ValueError):
        condition_set((sp.Gt(k - a, 0),), k)


def test_conditions_general_cubic():
    a, b, c = sp.symbols("a b c", positive=True)
    assert hurwitz_conditions(s**3 + a * s**2 + b * s + c, s) == (sp.Gt(a * b - c, 0),)


def test_conditions_identically_zero_entry_never_hurwitz():
    k = sp.Symbol("k", positive=True)
    assert hurwitz_conditions(s**4 + k * s**3 + s**2 + k * s + 1, s) == (sp.false,)


def test_conditions_drop_trivially_true_factors():
    beta = sp.Symbol("beta", positive=True)
    sigma = sp.Symbol("sigma")
    p = sigma**3 + beta * (sigma**2 + 2 * sigma + 2)
    assert hurwitz_conditions(p, sigma, [beta > 0]) == (sp.Gt(beta, 1),)
    x = sp.Symbol("x")
    assert positivity_conditions((x**2 - x + 1) / (x + 2), [x > 0]) == ()
    assert positivity_conditions((x - 1) ** 2 * (x - 3), [x > 0]) == (sp.Gt(x, 3), sp.Ne(x - 1, 0))
    assert positivity_conditions(-x - 1, [x > 0]) == (sp.false,)


def test_condition_set_radical_and_rootof_endpoints():
    x = sp.Symbol("x")
    st2 = condition_set((sp.Gt(x**2 - 2, 0),), x)
    assert st2 == sp.Interval.open(sp.sqrt(2), sp.oo) and upper_threshold(st2) == sp.sqrt(2)
    st5 = condition_set((sp.Gt(x**5 - x - 1, 0),), x)
    (iv,) = set_intervals(st5)
    assert isinstance(iv.inf, sp.CRootOf) and abs(float(iv.inf) - 1.1673039782614187) < 1e-12
    bounded = condition_set((sp.Lt((x - 1) * (x - 2), 0),), x)
    assert bounded == sp.Interval.open(1, 2) and upper_threshold(bounded) is None
    assert upper_threshold(condition_set((), x)) == 0


# ---------------------------------------------------------------------------
# property tests
# ---------------------------------------------------------------------------
rationals = st.fractions(min_value=-3, max_value=3, max_denominator=4)


@st.composite
def polys_with_known_roots(draw):
    """Coefficients from chosen roots, and the exact (rhp, imaginary) counts."""
    reals = draw(st.lists(st.one_of(rationals, st.just(Fraction(0))), max_size=4))
    pairs = draw(st.lists(st.tuples(st.one_of(rationals, st.just(Fraction(0))),
                                    st.fractions(min_value=Fraction(1, 4), max_value=3, max_denominator=4)),
                          max_size=3))
    assume(reals or pairs)
    p = sp.Integer(draw(st.sampled_from([1, 2, -1])))
    for r in reals:
        p *= s - sp.Rational(r)
    for a, b in pairs:
        p *= (s - sp.Rational(a)) ** 2 + sp.Rational(b) ** 2
    rhp = sum(r > 0 for r in reals) + 2 * sum(a > 0 for a, _ in pairs)
    imag = sum(r == 0 for r in reals) + 2 * sum(a == 0 for a, _ in pairs)
    return sp.Poly(p, s).all_coeffs(), rhp, imag


@pytest.mark.slow
@SETTINGS
@given(polys_with_known_roots())
def test_exact_counts_match_constructed_roots(case):
    coeffs, rhp, imag = case
    t = routh_table(coeffs)
    assert (t.rhp_roots, t.imaginary_roots) == (rhp, imag)
    assert t.hurwitz == (rhp == 0 and imag == 0) == is_hurwitz(coeffs)
    if imag == 0:                      # the epsilon method is valid off the axis
        assert t.sign_changes == rhp
    if imag:
        assert not t.regular
    n_rhp, _, decided = numpy_counts(coeffs, tol=1e-4)
    if imag == 0 and decided:          # the construction itself, checked by numpy
        assert n_rhp == rhp


small_int_polys = st.lists(st.integers(-3, 3), min_size=2, max_size=9).filter(lambda c: c[0] != 0)


@pytest.mark.slow
@SETTINGS
@given(small_int_polys)
def test_random_integer_polys_against_numpy(coeffs):
    t = routh_table(coeffs)
    assert t.hurwitz == is_hurwitz(coeffs)
    n_rhp, n_imag, decided = numpy_counts(coeffs, tol=1e-3)   # repeated roots: numpy error
    if decided:
        assert t.imaginary_roots == 0
        assert t.rhp_roots == n_rhp
        assert t.hurwitz == (n_rhp == 0)
    assert 0 <= t.rhp_roots + t.imaginary_roots <= t.degree


@SETTINGS
@given(st.lists(st.floats(0.05, 5.0), min_size=1, max_size=8), st.lists(st.floats(-1, 1), min_size=0, max_size=8))
def test_float_coefficients_against_numpy(mags, noise):
    coeffs = [1.0] + [m + (noise[i] if i < len(noise) else 0.0) for i, m in enumerate(mags)]
    n_rhp, n_imag, decided = numpy_counts(coeffs, tol=1e-7)
    assume(decided)
    assert is_hurwitz(coeffs) == (n_rhp == 0)


@pytest.mark.slow
@SETTINGS
@given(st.integers(1, 4), st.integers(1, 4), st.integers(1, 4), st.fractions(0, 12, max_denominator=8))
def test_symbolic_conditions_agree_with_numeric_verdicts(a, b, c, kval):
    kq = sp.Rational(kval)
    assume(kq > 0)
    st_k = _quartic_gain_set(a, b, c)
    p = s**4 + a * s**3 + b * s**2 + _K * s + c
    expected = is_hurwitz(sp.Poly(p.subs(_K, kq), s))
    assert bool(st_k.contains(kq)) == expected


_K = sp.Symbol("k")


@lru_cache(maxsize=None)
def _quartic_gain_set(a, b, c):
    p = s**4 + a * s**3 + b * s**2 + _K * s + c
    return condition_set(hurwitz_conditions(p, s, [_K > 0]), _K)
