"""Jet symbols and total derivatives."""
from __future__ import annotations

import sympy

from flatnr.core.jets import derivative_map, jet, split_jet, total_derivative


def test_names_round_trip():
    assert split_jet(jet("px", 3)) == ("px", 3)
    assert split_jet(sympy.Symbol("theta")) == ("theta", 0)
    assert jet("v", 2) is jet("v", 2)


def test_total_derivative_along_the_dynamics():
    x, th, v, w = sympy.symbols("x theta v omega", real=True)
    dmap = derivative_map([x, th], [v * sympy.cos(th), w], [v, w], 1)
    d = total_derivative(v * sympy.cos(th), dmap)
    assert sympy.simplify(d - (jet(v, 1) * sympy.cos(th) - v * w * sympy.sin(th))) == 0
