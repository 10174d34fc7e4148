"""Formatting of Routh tables, polynomials and conditions for proofs/ (pure functions).

    routh_latex(table)      -> LaTeX ``array``, one row per power
    routh_rows(table)       -> the same as plain sympy strings (for JSON)
    poly_latex(expr, var)   -> a polynomial in ``var``, highest power first
    condition_latex(cond)   -> one Routh-Hurwitz condition

Everything is deterministic: the output depends only on the expressions.
"""
from __future__ import annotations

import sympy as sp

from flatnr.stability.routh import RouthTable

__all__ = ["condition_latex", "poly_latex", "routh_latex", "routh_rows"]


def _gen(table: RouthTable, var: str) -> sp.Symbol:
    return table.gen if table.gen is not None else sp.Symbol(var)


def _width(table: RouthTable) -> int:
    return max(len(r) for r in table.rows)


def routh_latex(table: RouthTable, var: str = "s") -> str:
    r"""The Routh table as a LaTeX ``\begin{array}{r|cc...}``.

    Parameters
    ----------
    table : RouthTable
    var : str
        Name of the polynomial variable when the table does not know it.

    Returns
    -------
    str
        One line per row ``x^{n-k} & a & b & ... \\``, short rows padded with
        empty cells; ``EPS`` shows as ``\epsilon``.
    """
    g = sp.latex(_gen(table, var))
    n, width = table.degree, _width(table)
    lines = [r"\begin{array}{r|" + "c" * width + "}"]
    for k, row in enumerate(table.rows):
        cells = [sp.latex(x) for x in row] + [""] * (width - len(row))
        lines.append(f"{g}^{{{n - k}}} & " + " & ".join(cells) + r" \\")
    lines.append(r"\end{array}")
    return "\n".join(lines)


def routh_rows(table: RouthTable, var: str = "s") -> list[list[str]]:
    """The Routh table as sympy strings: ``[["s^3", "1", "3"], ...]`` (rows not padded)."""
    g = str(_gen(table, var))
    n = table.degree
    return [[f"{g}^{n - k}"] + [str(x) for x in row] for k, row in enumerate(table.rows)]


def poly_latex(expr: sp.Expr, var: sp.Symbol) -> str:
    """LaTeX of a polynomial in ``var``, highest power first, each coefficient factored."""
    poly = sp.Poly(sp.expand(expr), var)
    out = ""
    for (k,), c in poly.terms():
        c = sp.factor(c)
        neg = c.could_extract_minus_sign()
        if neg:
            c = -c
        term = sp.latex(c * var ** k) if c != 1 or k == 0 else sp.latex(var ** k)
        if not out:
            out = f"- {term}" if neg else term
        else:
            out += f" - {term}" if neg else f" + {term}"
    return out or "0"


def condition_latex(cond: sp.Basic) -> str:
    r"""LaTeX of one condition (``sympy.false`` reads ``\text{never}``)."""
    if cond is sp.false:
        return r"\text{never}"
    return sp.latex(cond)
