"""Routh tables, polynomials and conditions as LaTeX and plain strings."""
from __future__ import annotations

import sympy as sp

from flatnr.stability.nrpoly import analyse_channel, beta, s, sigma
from flatnr.stability.routh import routh_table
from flatnr.stability.routh_format import condition_latex, poly_latex, routh_latex, routh_rows


def _body(latex: str) -> list[str]:
    lines = latex.splitlines()
    assert lines[0].startswith(r"\begin{array}{r|") and lines[-1] == r"\end{array}"
    return lines[1:-1]


def test_third_order_table():
    tab = routh_table(s ** 3 + 2 * s ** 2 + 3 * s + 1, s)
    rows = routh_rows(tab)
    assert rows == [["s^3", "1", "3"], ["s^2", "2", "1"], ["s^1", "5/2"], ["s^0", "1"]]
    assert [r[1] for r in rows] == ["1", "2", "5/2", "1"]
    latex = routh_latex(tab)
    assert latex.splitlines()[0] == r"\begin{array}{r|cc}"
    assert _body(latex) == [r"s^{3} & 1 & 3 \\", r"s^{2} & 2 & 1 \\",
                            r"s^{1} & \frac{5}{2} &  \\", r"s^{0} & 1 &  \\"]


def test_row_count_is_degree_plus_one_and_cells_are_padded():
    for coeffs in ([1, 2, 3, 1], [1, 1, 2, 2, 3], [1, 0, 0, 0, -1], [1, 3, 3, 1, 5, 2], [4]):
        tab = routh_table(coeffs)
        body = _body(routh_latex(tab))
        assert len(body) == len(routh_rows(tab)) == tab.degree + 1
        width = (tab.degree // 2) + 1
        assert all(line.count(" & ") == width for line in body)


def test_variable_name_without_gen():
    tab = routh_table([1, 2, 3, 1])              # coefficient list: no gen
    assert tab.gen is None
    assert routh_rows(tab)[0][0] == "s^3" and routh_rows(tab, var="z")[0][0] == "z^3"
    assert routh_latex(tab, var="z").splitlines()[1].startswith("z^{3} & ")


def test_zero_first_column_shows_epsilon():
    tab = routh_table([1, 1, 2, 2, 3])
    assert tab.zero_first_column
    latex = routh_latex(tab)
    assert r"s^{2} & \epsilon & 3 &  \\" in latex.splitlines()
    assert r"\frac{2 \epsilon - 3}{\epsilon}" in latex
    assert routh_rows(tab)[2] == ["s^2", "epsilon", "3"]


def test_zero_row_table():
    tab = routh_table([1, 0, 0, 0, -1])           # s^4 - 1: the s^3 row vanishes
    assert tab.zero_row and tab.zero_rows == (1,)
    rows = routh_rows(tab)
    assert rows[1] == ["s^3", "4", "0"]           # derivative of the auxiliary polynomial s^4 - 1
    assert len(rows) == 5 and rows[-1] == ["s^0", "-1"]


def test_symbolic_beta_table():
    ch = analyse_channel(2)
    rows = routh_rows(ch.routh)
    assert rows == [["sigma^3", "1", "2*beta"], ["sigma^2", "beta", "2*beta"],
                    ["sigma^1", "2*beta - 2"], ["sigma^0", "2*beta"]]
    b = sp.Symbol("beta")                         # a plain sympify would read beta as the Beta function
    assert sp.sympify(rows[2][1], locals={"beta": b}).subs(b, 1) == 0   # the threshold beta = 1
    latex = routh_latex(ch.routh)
    assert r"\sigma^{3} & 1 & 2 \beta \\" in latex and r"\sigma^{1} & 2 \beta - 2 &  \\" in latex
    assert routh_rows(ch.snrc_routh) == [["sigma^2", "1", "2"], ["sigma^1", "2"], ["sigma^0", "2"]]


def test_deterministic():
    tables = [analyse_channel(r).routh for r in (3, 6)]
    assert [routh_latex(t) for t in tables] == [routh_latex(t) for t in tables]
    assert routh_rows(tables[1]) == routh_rows(analyse_channel(6).routh)


def test_poly_latex_orders_by_power():
    assert poly_latex(sp.Integer(3) + s ** 2 - 2 * s, s) == "s^{2} - 2 s + 3"
    assert poly_latex(-s ** 3 + beta * sigma, s) == r"- s^{3} + \beta \sigma"
    assert poly_latex(analyse_channel(2).dnrc_scaled.as_expr(), sigma) == \
        r"\sigma^{3} + \beta \sigma^{2} + 2 \beta \sigma + 2 \beta"
    assert poly_latex(sp.Integer(0), s) == "0"


def test_condition_latex():
    assert condition_latex(beta > 1) == r"\beta > 1"
    assert condition_latex(sp.false) == r"\text{never}"
