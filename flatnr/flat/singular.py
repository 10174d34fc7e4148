"""The singular set of a closed-form reverse map.

Collected from the maps' structure: denominators (division by zero), square
roots in denominators (non-differentiable at zero), atan2 at the origin,
logarithms at zero and inverse sine/cosine at +-1. Each condition is given in
flag coordinates and, through the forward map, in the original states and
inputs (e.g. ``px'**2 + py'**2 = 0`` is ``v = 0``).
"""
from __future__ import annotations

import sympy

from flatnr.core.timeout import SAFETY_SECONDS, attempt
from flatnr.flat.transform import Singularity


def _conditions(expr: sympy.Expr):
    for node in sympy.preorder_traversal(expr):
        if node.is_Pow and node.exp.is_negative:
            base = node.base
            if base.is_Pow and base.exp.is_Rational and not base.exp.is_Integer:
                base = base.base
            yield base, "division by zero"
        elif node.is_Pow and node.exp.is_Rational and not node.exp.is_Integer and node.exp.is_positive:
            pass  # a root in a numerator is defined at zero; its derivatives put it in a denominator
        elif isinstance(node, sympy.atan2):
            yield node.args[0] ** 2 + node.args[1] ** 2, "atan2 undefined at the origin"
        elif isinstance(node, sympy.log):
            yield node.args[0], "logarithm of zero"
        elif isinstance(node, (sympy.asin, sympy.acos)):
            yield node.args[0] ** 2 - 1, "inverse sine/cosine at +-1"


def _factors(expr: sympy.Expr):
    """Non-constant factors of ``expr`` that can vanish (positive parameters and constants dropped)."""
    listed = attempt(SAFETY_SECONDS, sympy.factor_list, expr) if expr.is_polynomial() else None
    _, factors = listed if listed is not None else (1, [(expr, 1)])
    for factor, _ in factors:
        if factor.is_number or factor.is_positive:
            continue
        yield factor


def _key(expr: sympy.Expr) -> sympy.Expr:
    expr = sympy.expand(expr)
    lead = sympy.Poly(expr).LC() if expr.is_polynomial() and expr.free_symbols else 1
    return sympy.expand(expr / lead) if lead not in (0, 1) and lead.is_number else expr


def _original(flag_expr: sympy.Expr, forward: dict) -> sympy.Expr | None:
    substituted = flag_expr.xreplace(forward)
    if sympy.count_ops(substituted) > 60:
        return None  # too long to be a readable statement in x and u
    value = attempt(2 * SAFETY_SECONDS, lambda: sympy.factor(sympy.simplify(substituted)), default=None)
    if value is None:
        return None
    # v**2 = 0 is v = 0; drop positive factors
    parts = [b for b, _ in (sympy.factor_list(value)[1] if value.is_polynomial() else [(value, 1)])
             if not (b.is_number or b.is_positive)]
    return sympy.Mul(*parts) if parts else value


def singular_set(t):
    """Tuple of Singularity for a closed-form FlatTransform."""

    maps = list(t.state_map) + list(t.input_map) + [t.jet_maps[s] for s in t.compensator if s in t.jet_maps]
    forward = {s: e for c in t.channels for s, e in zip(c.flag, c.forward)}
    seen, raw, out = set(), set(), []
    for expr in maps:
        for cond, cause in _conditions(expr):
            if cond in raw:
                continue  # the same denominator recurs throughout a map
            raw.add(cond)
            for factor in _factors(cond):
                key = _key(factor)
                if key in seen:
                    continue
                seen.add(key)
                out.append(Singularity(key, _original(key, forward), cause))
    return tuple(out)
