"""Jet symbols (derivatives of outputs and inputs) and total time derivatives.

The flag of a flat output y_i is (y_i, y_i', ..., y_i^(k)); its entries are
plain real symbols named ``y_d1``, ``y_d2``, ... (the suffix ``_d<k>`` is
reserved in model names, so these never collide with declared names). Input
derivatives u_j^(k) are named the same way; ``jet(u, 0)`` is the input itself.
"""
from __future__ import annotations

import re
from functools import lru_cache
from typing import Iterable, Mapping

import sympy

_JET = re.compile(r"^(?P<base>[A-Za-z][A-Za-z0-9_]*?)_d(?P<k>[0-9]+)$")


@lru_cache(maxsize=None)
def jet(base: sympy.Symbol | str, k: int) -> sympy.Symbol:
    """The k-th time derivative symbol of ``base`` (k = 0 gives ``base`` itself)."""
    name = base if isinstance(base, str) else base.name
    if k == 0:
        return base if isinstance(base, sympy.Symbol) else sympy.Symbol(name, real=True)
    return sympy.Symbol(f"{name}_d{k}", real=True)


def split_jet(symbol: sympy.Symbol) -> tuple[str, int]:
    """(base name, order) of a jet symbol; order 0 for plain names."""
    match = _JET.match(symbol.name)
    if match:
        return match.group("base"), int(match.group("k"))
    return symbol.name, 0


def derivative_map(states: Iterable[sympy.Symbol], f: Iterable[sympy.Expr],
                   inputs: Iterable[sympy.Symbol], input_order: int,
                   flat: Iterable[sympy.Symbol] = (), flat_order: int = 0) -> dict[sympy.Symbol, sympy.Expr]:
    """Symbol -> its time derivative: x -> f(x, u), u^(k) -> u^(k+1), y^(k) -> y^(k+1).

    Input jets up to ``input_order - 1`` and flag entries up to ``flat_order - 1``
    get a derivative; higher ones are treated as constants of the expression.
    """
    out: dict[sympy.Symbol, sympy.Expr] = dict(zip(states, f))
    for u in inputs:
        for k in range(input_order):
            out[jet(u, k)] = jet(u, k + 1)
    for y in flat:
        for k in range(flat_order):
            out[jet(y, k)] = jet(y, k + 1)
    return out


def total_derivative(expr: sympy.Expr, dmap: Mapping[sympy.Symbol, sympy.Expr]) -> sympy.Expr:
    """d/dt of ``expr`` by the chain rule, with ``dmap`` giving each symbol's derivative."""
    free = expr.free_symbols
    return sympy.Add(*[sympy.diff(expr, s) * d for s, d in dmap.items() if s in free])


