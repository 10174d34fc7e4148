"""Tests of the expression parser (flatnr.core.expr)."""
from __future__ import annotations

import functools
import gc
import math
import random
import time
from decimal import Decimal

import pytest
import sympy
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from conftest import time_limit
from flatnr.core.errors import ExpressionError
from flatnr.core.expr import FUNCTIONS, RESERVED_NAMES, parse_condition, parse_expression

NAMES = ["x", "y", "z", "theta", "v", "m", "g", "M", "L", "px_d2"]
SYMS = {n: sympy.Symbol(n) for n in NAMES}  # no assumptions: the slow case for sympy's evaluation
REAL_SYMS = {n: sympy.Symbol(n, real=True) for n in NAMES}  # what flatnr.core.model.make_symbol creates
x, y, z, theta, v, m, g, M, L = (SYMS[n] for n in NAMES[:9])
R = sympy.Rational


def P(text: str) -> sympy.Expr:
    return parse_expression(text, SYMS)


def C(text: str) -> sympy.Basic:
    return parse_condition(text, SYMS)


def floats_in(expr: sympy.Basic) -> set:
    return expr.atoms(sympy.Float)


# ---------------------------------------------------------------- known parses

KNOWN = [
    ("v*cos(theta)", v * sympy.cos(theta)),
    ("-m*g*sin(theta)/(M + m*sin(theta)**2)", -m * g * sympy.sin(theta) / (M + m * sympy.sin(theta) ** 2)),
    ("1 + 2*3", sympy.Integer(7)),
    ("x + y*z", x + y * z),
    ("(x + y)*z", (x + y) * z),
    ("x - y - z", x - y - z),
    ("x / y / z", x / (y * z)),
    ("x / y * z", x * z / y),
    ("x - (y - z)", x - y + z),
    ("-x**2", -(x**2)),
    ("(-x)**2", x**2),
    ("x**-2", x ** -2),
    ("x**-y", x ** (-y)),
    ("2**3**2", sympy.Integer(512)),
    ("x**y**z", x ** (y**z)),
    ("2**-3**2", R(1, 2**9)),
    ("-2**2", sympy.Integer(-4)),
    ("--x", x),
    ("+x", x),
    ("- + - x", x),
    ("-x*y", -x * y),
    ("2*-x", -2 * x),
    ("x*y**2", x * y**2),
    ("0.3", R(3, 10)),
    ("1e-3", R(1, 1000)),
    ("2.5E+2", sympy.Integer(250)),
    ("1.", sympy.Integer(1)),
    (".5", R(1, 2)),
    ("0.1 + 0.2", R(3, 10)),
    ("1e300", sympy.Integer(10) ** 300),
    ("123456789012345678901234567890", sympy.Integer(123456789012345678901234567890)),
    ("0.5*x", x / 2),
    ("2*pi", 2 * sympy.pi),
    ("sqrt(4)", sympy.Integer(2)),
    ("2**0.5", sympy.sqrt(2)),
    ("x**0.5", sympy.sqrt(x)),
    ("hypot(x, y)", sympy.sqrt(x**2 + y**2)),
    ("hypot(3, 4)", sympy.Integer(5)),
    ("atan2(y, x)", sympy.atan2(y, x)),
    ("abs(x) + sign(y)", sympy.Abs(x) + sympy.sign(y)),
    ("exp(1)", sympy.E),
    ("log(x)", sympy.log(x)),
    ("tan(x) + asin(y) + acos(z) + atan(v)", sympy.tan(x) + sympy.asin(y) + sympy.acos(z) + sympy.atan(v)),
    ("sinh(x) * cosh(y) - tanh(z)", sympy.sinh(x) * sympy.cosh(y) - sympy.tanh(z)),
    ("min(x, y)", sympy.Min(x, y)),
    ("max(x, y, z)", sympy.Max(x, y, z)),
    ("max(x, 0)", sympy.Max(x, 0)),
    ("min(1, 2, 0.5)", R(1, 2)),
    ("max(x, x)", x),
    ("if_else(x < 0, -x, x)", sympy.Piecewise((-x, x < 0), (x, True))),
    ("if_else(x < 0 and y >= 1, 1, 2)", sympy.Piecewise((1, sympy.And(x < 0, y >= 1)), (2, True))),
    ("if_else(1 < 2, x, y)", x),
    (" \t x\n+\r\ny ", x + y),
    ("px_d2 + L", SYMS["px_d2"] + L),
    ("((((x))))", x),
]


@pytest.mark.parametrize("text, expected", KNOWN)
def test_known_parses(text, expected):
    result = P(text)
    assert result == expected
    assert not floats_in(result)


CONDITIONS = [
    ("x < 1", sympy.Lt(x, 1)),
    ("x <= 1", sympy.Le(x, 1)),
    ("x > 1", sympy.Gt(x, 1)),
    ("x >= 1", sympy.Ge(x, 1)),
    ("-1 < x < 1", sympy.And(sympy.Lt(-1, x), sympy.Lt(x, 1))),
    ("0 <= x < y <= 2", sympy.And(sympy.Le(0, x), sympy.Lt(x, y), sympy.Le(y, 2))),
    ("x < 1 and y > 2 or not z >= 3",
     sympy.Or(sympy.And(sympy.Lt(x, 1), sympy.Gt(y, 2)), sympy.Not(sympy.Ge(z, 3)))),
    ("x < 1 and (y > 2 or z > 3)", sympy.And(sympy.Lt(x, 1), sympy.Or(sympy.Gt(y, 2), sympy.Gt(z, 3)))),
    ("not (x < 1 or y < 1)", sympy.Not(sympy.Or(sympy.Lt(x, 1), sympy.Lt(y, 1)))),
    ("not not x < 1", sympy.Lt(x, 1)),
    ("(x + 1)*2 < y**2", sympy.Lt(2 * (x + 1), y**2)),
    ("((x < 1))", sympy.Lt(x, 1)),
    ("abs(theta) < pi/2", sympy.Lt(sympy.Abs(theta), sympy.pi / 2)),
    ("x < 0.1", sympy.Lt(x, R(1, 10))),
    ("1 < 2", sympy.true),
]


@pytest.mark.parametrize("text, expected", CONDITIONS)
def test_known_conditions(text, expected):
    assert C(text) == expected


def test_kinds_are_checked():
    with pytest.raises(ExpressionError, match="expected an expression"):
        P("x < 1")
    with pytest.raises(ExpressionError, match="expected a condition"):
        C("x + 1")
    with pytest.raises(ExpressionError, match="needs a condition"):
        P("if_else(x, 1, 2)")
    with pytest.raises(ExpressionError, match="needs a condition"):
        C("x and y < 1")
    with pytest.raises(ExpressionError, match="needs an expression"):
        C("(x < 1) < 2")
    with pytest.raises(ExpressionError, match="needs an expression"):
        P("1 + (x < 1)")


def test_error_positions():
    with pytest.raises(ExpressionError) as info:
        P("x + thta")
    assert info.value.position == 4
    assert "did you mean 'theta'" in info.value.message
    with pytest.raises(ExpressionError) as info:
        P("sin(x) ^ 2")
    assert info.value.position == 7


def test_tables():
    assert set(FUNCTIONS) == {"sin", "cos", "tan", "asin", "acos", "atan", "atan2", "sinh", "cosh", "tanh",
                              "exp", "log", "sqrt", "abs", "sign", "min", "max", "hypot", "if_else"}
    assert set(FUNCTIONS) | {"pi", "e", "E", "I", "oo", "nan", "inf", "zoo", "S", "N"} <= RESERVED_NAMES


def test_reserved_names_are_not_taken_from_symbols():
    assert parse_expression("pi", {"pi": sympy.Symbol("pi")}) == sympy.pi
    with pytest.raises(ExpressionError, match="undeclared name 'e'"):
        parse_expression("e", {"e": sympy.Symbol("e")})


def test_non_str_input_is_type_error():
    with pytest.raises(TypeError):
        parse_expression(b"x", SYMS)
    with pytest.raises(TypeError):
        parse_condition(None, SYMS)


# ---------------------------------------------------------------- random trees vs. Python math

VALUE_SYMS = ["x", "y", "z"]


class Reject(Exception):
    """A generated tree left the safe numeric range for these symbol values."""


def checked(value: float) -> float:
    if not math.isfinite(value) or abs(value) > 1e6:
        raise Reject
    return value


def away_from_zero(value: float) -> float:
    if abs(value) < 1e-6:  # near a discontinuity or a singular derivative float and exact values differ
        raise Reject
    return value


def bounded(value: float, limit: float) -> float:
    if abs(value) > limit:  # e.g. tanh(20) rounds to 1.0 and asin(1.0) loses the difference
        raise Reject
    return value


# (template, python function); arguments that need positivity or boundedness get it by construction
UNARY = [
    ("-({})", lambda t: -t), ("+{}", lambda t: t), ("sin({})", math.sin), ("cos({})", math.cos),
    ("atan({})", math.atan), ("tanh({})", math.tanh), ("abs({})", abs),
    ("log(abs({}) + 1)", lambda t: math.log(abs(t) + 1)),
    ("sqrt(abs({}))", lambda t: math.sqrt(abs(away_from_zero(t)))),
    ("exp(sin({}))", lambda t: math.exp(math.sin(t))),
    ("asin(tanh({}))", lambda t: math.asin(math.tanh(bounded(t, 5)))),
    ("acos(cos({}))", lambda t: math.acos(math.cos(t)) + 0 * away_from_zero(math.sin(t) * 1e-2)),
    ("sinh(atan({}))", lambda t: math.sinh(math.atan(t))),
    ("cosh(sin({}))", lambda t: math.cosh(math.sin(t))),
    ("sign({})", lambda t: math.copysign(1.0, away_from_zero(t))),
]
POWERS = [("2", 2.0), ("3", 3.0), ("-1", -1.0), ("-2", -2.0), ("0.5", 0.5), ("(-0.5)", -0.5),
          ("-0.5", -0.5), ("1.5", 1.5), ("2**-1", 0.5)]
BINARY = [
    ("+", lambda p, q: p + q), ("-", lambda p, q: p - q), ("*", lambda p, q: p * q),
    ("/", lambda p, q: p / away_from_zero(q)), ("min", min), ("max", max), ("hypot", math.hypot),
    ("atan2", lambda p, q: math.atan2(away_from_zero(p), away_from_zero(q))),
]
COMPARES = [("<", lambda p, q: p < q), ("<=", lambda p, q: p <= q), (">", lambda p, q: p > q),
            (">=", lambda p, q: p >= q)]
SPACES = st.sampled_from(["", " ", "  ", "\t", "\n"])


def render_literal(args):
    k, scale, style = args
    value = k / 10**scale
    text = [format(Decimal(k).scaleb(-scale), "f"), f"{k}e-{scale}", f"{k}E-{scale}",
            f"{Decimal(k).scaleb(-scale):E}"][style]
    return text, lambda env: value


def symbol_leaf(name):
    return name, lambda env: env[name]


LEAVES = st.one_of(
    st.sampled_from(VALUE_SYMS).map(symbol_leaf),
    st.just(("pi", lambda env: math.pi)),
    st.tuples(st.integers(1, 999), st.integers(0, 3), st.integers(0, 3)).map(render_literal),
)


def apply_unary(args):
    (template, fn), (text, a) = args
    return template.format(text), lambda env: fn(a(env))


def apply_power(args):
    (k, e), (text, a) = args
    return f"(abs({text}) + 1)**{k}", lambda env: checked((abs(a(env)) + 1) ** e)


def apply_binary(args):
    (op, fn), (a_text, a), (b_text, b), s1, s2 = args
    text = f"{op}({a_text},{s1}{b_text})" if op[0].isalpha() else f"({a_text}){s1}{op}{s2}({b_text})"
    return text, lambda env: checked(fn(a(env), b(env)))


def apply_if_else(args):
    (op, compare), (a_text, a), (b_text, b), (c_text, c) = args

    def value(env):
        left, right = a(env), b(env)
        away_from_zero(left - right)  # float and exact comparison agree away from the boundary
        return c(env) if compare(left, right) else 0.5

    return f"if_else({a_text} {op} {b_text}, {c_text}, 0.5)", value


def maybe_parenthesize(args):
    (text, fn), wrap = args
    return (f"({text})", fn) if wrap == 0 else (text, fn)


@functools.lru_cache(maxsize=None)
def trees(depth: int = 0, allow_if: bool = True):
    """Strategy for (text, fn(env) -> float): a random expression tree rendered as text and as Python math.

    fn raises Reject outside safe numeric ranges. No if_else is generated inside the comparison of an
    if_else (the parser refuses that).
    """
    if depth >= 3:
        return LEAVES
    sub, plain = trees(depth + 1, allow_if), trees(depth + 1, False)
    options = [
        LEAVES,
        st.tuples(st.sampled_from(UNARY), sub).map(apply_unary),
        st.tuples(st.sampled_from(POWERS), sub).map(apply_power),
        st.tuples(st.sampled_from(BINARY), sub, sub, SPACES, SPACES).map(apply_binary),
    ]
    if allow_if:
        options.append(st.tuples(st.sampled_from(COMPARES), plain, plain, sub).map(apply_if_else))
    return st.tuples(st.one_of(options), st.integers(0, 4)).map(maybe_parenthesize)


@st.composite
def decorated(draw, text: str) -> str:
    """Add random whitespace (between tokens) and redundant parentheses around a rendered tree."""
    wraps = draw(st.integers(0, 2))
    text = "(" * wraps + text + ")" * wraps
    gaps = [i + 1 for i, ch in enumerate(text) if ch in "(),"]
    chosen = draw(st.lists(st.sampled_from(gaps), max_size=4)) if gaps else []
    for i in sorted(set(chosen), reverse=True):
        text = text[:i] + draw(SPACES) + text[i:]
    return text


@pytest.mark.parametrize("symbols", [SYMS, REAL_SYMS], ids=["plain", "real"])
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(tree=trees(), env=st.fixed_dictionaries({n: st.floats(0.1, 3.0) for n in VALUE_SYMS}), data=st.data())
def test_random_trees_match_python_math(symbols, tree, env, data):
    text, fn = tree
    try:
        expected = fn(env)
    except (Reject, ValueError, OverflowError, ZeroDivisionError):
        assume(False)
    text = data.draw(decorated(text))
    result = parse_expression(text, symbols)
    assert not floats_in(result)
    got = float(result.subs({symbols[n]: sympy.Float(value) for n, value in env.items()}))
    assert math.isclose(got, expected, rel_tol=1e-9, abs_tol=1e-9), (text, got, expected)


# ---------------------------------------------------------------- robustness: arbitrary and mutated text

def parses_or_raises_expression_error(text: str) -> None:
    for parse in (parse_expression, parse_condition):
        try:
            result = parse(text, SYMS)
        except ExpressionError:
            continue
        assert isinstance(result, sympy.Basic)
        assert not floats_in(result)


@settings(max_examples=400, deadline=None)
@given(st.text(max_size=80))
def test_arbitrary_text_only_raises_expression_error(text):
    parses_or_raises_expression_error(text)


GRAMMAR_ALPHABET = "xyz0123456789.eE+-*/()<>=, ^_sincotaqrlgpmhbdfw\t"


@settings(max_examples=400, deadline=None)
@given(st.text(alphabet=GRAMMAR_ALPHABET, max_size=40))
def test_grammar_like_text_only_raises_expression_error(text):
    parses_or_raises_expression_error(text)


VALID = [
    "-m*g*sin(theta)/(M + m*sin(theta)**2)",
    "v*cos(theta) + x**-2 - 2**3**2",
    "if_else(-1 < x < 1 and not y > 2, hypot(x, y), max(x, y, 0.5))",
    "atan2(y, x) * exp(-1e-3*z) / sqrt(abs(v) + 1)",
    "-1 < x < 1 or (y >= 2 and z <= 3)",
    "min(x, y)**2 + log(1 + x**2) - sign(z)*tanh(L)",
]
MUTATION_CHARS = st.sampled_from(list("()*+-/.,<>=^ 0129exyz_\x00é'\"[]{}@;") + ["**", "__", "sin(", "not "])


@settings(max_examples=400, deadline=None)
@given(text=st.sampled_from(VALID), data=st.data())
def test_mutated_valid_text_only_raises_expression_error(text, data):
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(text)))
        if data.draw(st.booleans()) and text:
            text = text[:i] + text[i + 1:]
        else:
            text = text[:i] + data.draw(MUTATION_CHARS) + text[i:]
    parses_or_raises_expression_error(text)


# ---------------------------------------------------------------- performance

def long_expression(offset: int) -> str:
    """About 5000 characters of model-like terms with distinct coefficients (no sympy cache hits)."""
    terms, i = [], offset
    while True:
        i += 1
        term = f"v*cos(theta)*{i} - m*g*sin(theta)*{i}.5/(M + m*sin(theta)**2)"
        if len(" + ".join(terms + [term])) > 5000:
            return " + ".join(terms)
        terms.append(term)


def timed(fn) -> float:
    gc.collect()  # a full collection of the test process's heap is not the parser's cost
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def test_long_valid_expression_is_fast():
    parse_expression(long_expression(0), SYMS)  # warm sympy's caches and lazy imports
    texts = [long_expression(offset) for offset in (1000, 2000, 3000)]
    assert all(4500 < len(text) <= 5000 for text in texts)
    best = min(timed(lambda: parse_expression(text, SYMS)) for text in texts)
    assert best < time_limit(0.1), f"{best:.3f} s"


def random_short_expression(rng: random.Random, depth: int = 0) -> str:
    if depth >= 2 or rng.random() < 0.3:
        return rng.choice(["x", "y", "z", "theta", "v", "m", "g", "2", "0.5", "pi", "3e-1"])
    r = rng.random()
    if r < 0.5:
        return f"{random_short_expression(rng, depth + 1)} {rng.choice('+-*/')} {random_short_expression(rng, depth + 1)}"
    if r < 0.6:
        return f"{random_short_expression(rng, depth + 1)}**{rng.choice(['2', '-1', '3'])}"
    if r < 0.7:
        return f"-{random_short_expression(rng, depth + 1)}"
    name = rng.choice(["sin", "cos", "exp", "sqrt", "abs", "atan", "tanh", "log"])
    return f"{name}({random_short_expression(rng, depth + 1)})"


def test_thousand_short_expressions_are_fast():
    rng = random.Random(12345)
    texts = [random_short_expression(rng) for _ in range(1000)]
    for text in texts[:50]:  # warm-up
        parse_expression(text, SYMS)

    def parse_all():
        for text in texts:
            try:
                parse_expression(text, SYMS)
            except ExpressionError:
                pass  # e.g. log(0) or 1/(x - x); the point is the time

    elapsed = timed(parse_all)
    assert elapsed < time_limit(1.0), f"{elapsed:.3f} s"
