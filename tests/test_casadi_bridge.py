"""Tests of flatnr.core.casadi_bridge: sympy -> CasADi translation.

Reference values come from ``sympy.lambdify(modules="numpy")`` (or plain
Python ``math`` where numpy's lambdify cannot compile the expression).
"""
from __future__ import annotations

from conftest import time_limit
import itertools
import math
import operator
import shutil
import subprocess
import time
import functools
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest
import sympy as sp
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flatnr.core.casadi_bridge import (
    C_WARNING_PRAGMAS,
    UnboundSymbolError,
    casadi_function,
    codegen_options,
    generate_c,
    lambdify_casadi,
    to_casadi,
)

X, Y, Z = SYMS = sp.symbols("x y z")
GCC = shutil.which("gcc")
CFLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]


def points(low, high, n=200, dim=3, seed=0):
    return np.random.default_rng(seed).uniform(low, high, size=(n, dim))


def both(expr, pts, symbols=SYMS):
    """Evaluate ``expr`` at ``pts`` through CasADi and through numpy lambdify."""
    cas = lambdify_casadi(symbols, [expr])(pts)[:, 0]
    with np.errstate(all="ignore"):
        ref = sp.lambdify(symbols, expr, modules="numpy")(*pts.T)
    return cas, np.broadcast_to(np.asarray(ref, dtype=float), cas.shape)


def assert_rel(cas, ref, rtol=1e-13):
    np.testing.assert_array_equal(np.isnan(cas), np.isnan(ref))
    ok = ~np.isnan(ref)
    err = np.abs(cas[ok] - ref[ok])
    assert np.all(err <= rtol * np.abs(ref[ok]) + 1e-300), f"max rel err {np.max(err / np.abs(ref[ok]))}"


# --------------------------------------------------------------------------- smooth functions

SMOOTH = [
    (sp.sin(X), -10, 10), (sp.cos(X), -10, 10), (sp.tan(X), -1.5, 1.5),
    (sp.asin(X), -0.99, 0.99), (sp.acos(X), -0.99, 0.99), (sp.atan(X), -20, 20),
    (sp.sinh(X), -5, 5), (sp.cosh(X), -5, 5), (sp.tanh(X), -5, 5),
    (sp.asinh(X), -20, 20), (sp.acosh(X), 1.01, 20), (sp.atanh(X), -0.99, 0.99),
    (sp.exp(X), -20, 20), (sp.log(X), 1e-3, 1e3),
    (sp.sqrt(X), 1e-3, 1e3), (1 / sp.sqrt(X), 1e-3, 1e3), (X ** sp.Rational(3, 2), 1e-3, 1e3),
    (X ** sp.Rational(-5, 2), 0.1, 10), (X ** sp.Rational(1, 3), 1e-3, 1e3),
    (X ** sp.Rational(-2, 7), 1e-3, 1e3), (X ** sp.Float(2.5), 0.1, 10), (X ** Y, 0.1, 3),
    (X ** 2, -3, 3), (X ** 3, -3, 3), (X ** -3, 0.2, 3), (X ** 7, -2, 2), (X ** -1, 0.1, 3),
    (X / Y, 0.5, 3), (-X / Y, 0.5, 3), (2 * X / 3, -3, 3), (sp.Rational(1, 3) * X + Y, 0.1, 1),
    (sp.pi * X + sp.E, 0, 1), (sp.Float("0.1") * X * Y * Z, -3, 3),
    (sp.exp(-X ** 2) * sp.sin(3 * Y) / (1 + Z ** 2), -2, 2),
    (sp.sqrt(X ** 2 + Y ** 2 + 1) * sp.log(1 + Z ** 2), -2, 2),
    (sp.atan(Y / (1 + Z ** 2)) * sp.cosh(X) ** 2, -2, 2),
]


@pytest.mark.parametrize("expr, low, high", SMOOTH, ids=[str(e[0]) for e in SMOOTH])
def test_smooth_functions_match_numpy(expr, low, high):
    assert_rel(*both(expr, points(low, high)))


@pytest.mark.parametrize("expr, low, high", SMOOTH, ids=[str(e[0]) for e in SMOOTH])
def test_jacobian_matches_sympy_diff(expr, low, high):
    xs = ca.vertcat(*[ca.SX.sym(str(s)) for s in SYMS])
    value = to_casadi([expr], dict(zip(SYMS, ca.vertsplit(xs))))[0]
    jac = ca.Function("grad", [xs], [ca.jacobian(value, xs).T]).map(200)
    pts = points(low, high, seed=7)
    cas = jac(pts.T).full().T  # (200, 3)
    with np.errstate(all="ignore"):
        ref = np.column_stack([np.broadcast_to(
            np.asarray(sp.lambdify(SYMS, sp.diff(expr, s), "numpy")(*pts.T), dtype=float), (200,))
            for s in SYMS])
    np.testing.assert_allclose(cas, ref, rtol=1e-12, atol=1e-13 * np.max(np.abs(ref)))


@pytest.mark.parametrize("n", range(-9, 10))
def test_integer_powers_of_negative_bases(n):
    bases = np.array([-2.5, -1.1, -0.3, 0.7, 3.0])
    cas = lambdify_casadi([X], [X ** n])(bases[:, None])[:, 0]
    assert_rel(cas, np.array([b ** n for b in bases]), rtol=1e-15)


def test_power_special_cases():
    assert lambdify_casadi([X], [X ** 3])([-2.5])[0, 0] == -15.625
    half = lambdify_casadi([X], [X ** sp.Rational(3, 2), sp.sqrt(X), X ** sp.Rational(1, 3)])
    assert np.all(np.isnan(half([-1.0])))  # real semantics, as numpy
    f = casadi_function("p", [("x", [X])], [("y", [X ** 3, X ** -2, X ** 0.5])])
    assert "pow" not in str(f)  # integer/half-integer powers need no pow()


# --------------------------------------------------------------------------- switches

def grid(values, dim=3):
    return np.array(list(itertools.product(values, repeat=dim)), dtype=float)


SWITCH = grid([-1.0, -1e-12, 0.0, 1e-12, 1.0])
NON_SMOOTH = [
    sp.Piecewise((X ** 2, X < 0), (sp.sin(X), X < 1e-12), (1 / (1 + X), True)),
    sp.Piecewise((X, X <= 0), (2 * X, Y > 0), (-Z, Y >= 0)),  # may fall through (NaN)
    sp.Piecewise((1, sp.And(X > 0, Y > 0, Z < 1)), (2, sp.Or(X > 0, sp.Not(Y > 0))), (3, True)),
    sp.Piecewise((1, sp.Eq(X, Y)), (2, sp.Ne(X, Z)), (3, True)),
    sp.Min(X, Y, Z), sp.Max(X, Y, sp.Rational(1, 2) * Z, 1e-12), sp.Min(X, sp.Max(Y, Z)),
    sp.Abs(X - Y), sp.sign(X), sp.sign(X - Y) * Z,
    sp.Heaviside(X), sp.Heaviside(X, 0), sp.Heaviside(X - Y, 1),
    sp.floor(1e12 * X), sp.ceiling(1e12 * X), sp.floor(X + Y + 1),
    sp.Piecewise((X, X > 0)),
]


@pytest.mark.parametrize("expr", NON_SMOOTH, ids=[str(e) for e in NON_SMOOTH])
def test_switching_functions_on_both_sides(expr):
    cas, ref = both(expr, SWITCH)
    assert_rel(cas, ref, rtol=1e-15)
    finite = cas[~np.isnan(cas)]
    assert len(np.unique(finite)) > 1  # the grid really crosses a switch


def test_comparison_boundaries():
    f = lambdify_casadi([X], [sp.Piecewise((1, X < 0), (2, True)), sp.Piecewise((1, X <= 0), (2, True)),
                              sp.Piecewise((1, X > 0), (2, True)), sp.Piecewise((1, X >= 0), (2, True))])
    np.testing.assert_array_equal(f([[-1e-300], [0.0], [1e-300]]),
                                  [[1, 1, 2, 2], [2, 1, 2, 1], [2, 2, 1, 1]])


def test_relationals_and_booleans_as_values():
    rels = [X < Y, X <= Y, X > Y, X >= Y, sp.Eq(X, Y), sp.Ne(X, Y), sp.And(X < Y, Y < Z),
            sp.Or(X < Y, Y < Z), sp.Not(X < Y)]
    pts = grid([-1.0, 0.0, 1.0])
    cas = lambdify_casadi(SYMS, rels)(pts)
    ref = np.column_stack([sp.lambdify(SYMS, r, "numpy")(*pts.T) for r in rels]).astype(float)
    np.testing.assert_array_equal(cas, ref)
    assert [float(ca.evalf(v)) for v in to_casadi([sp.true, sp.false, 3, 0.5], {})] == [1, 0, 3, 0.5]


def test_atan2_all_quadrants():
    ys, xs = np.meshgrid([-2.0, -1e-8, 0.0, 1e-8, 3.0], [-2.0, -1e-8, 1e-8, 3.0])
    pts = np.column_stack([ys.ravel(), xs.ravel()])
    rng = np.random.default_rng(3)
    pts = np.vstack([pts, rng.uniform(-5, 5, (400, 2))])
    cas = lambdify_casadi([Y, X], [sp.atan2(Y, X)])(pts)[:, 0]
    np.testing.assert_array_equal(cas, np.arctan2(pts[:, 0], pts[:, 1]))
    quadrants = {(np.sign(a), np.sign(b)) for a, b in pts}
    assert {(1, 1), (1, -1), (-1, -1), (-1, 1)} <= quadrants


# --------------------------------------------------------------------------- random trees

def _positive(a):
    return a ** 2 + 1


UNARY = [sp.sin, sp.cos, sp.atan, sp.tanh, sp.exp, sp.Abs, sp.asinh,
         lambda a: sp.sqrt(_positive(a)), lambda a: sp.log(_positive(a)),
         lambda a: 1 / _positive(a), lambda a: _positive(a) ** sp.Rational(-3, 2)]
LEAVES = st.one_of(st.sampled_from(SYMS), st.integers(-3, 3).map(sp.Integer),
                   st.sampled_from([sp.Rational(1, 2), sp.Rational(-2, 3), sp.Float(0.25), sp.pi]))


def _extend(children):
    return st.one_of(
        st.builds(lambda f, a: f(a), st.sampled_from(UNARY), children),
        st.builds(operator.add, children, children),
        st.builds(operator.sub, children, children),
        st.builds(operator.mul, children, children),
        st.builds(lambda a, b: a / _positive(b), children, children),
        st.builds(operator.pow, children, st.integers(2, 4)),
        st.builds(sp.Min, children, children),
        st.builds(sp.Max, children, children),
    )


EXPRESSIONS = st.recursive(LEAVES, _extend, max_leaves=14)


@lru_cache(maxsize=None)
def _numeric(cls):
    t = sp.Dummy("t")
    return sp.lambdify(t, cls(t), "numpy"), sp.lambdify(t, sp.diff(cls(t), t), "numpy")


def magnitude(expr, env):
    """Value and running-error magnitude S of ``expr`` (first-order analysis).

    S bounds how much the rounding of every intermediate result can move
    the final value (relative to eps): |value| plus, for each operation, its
    sensitivity times the operands' S.  Both CasADi and numpy results are
    within a small multiple of eps*S of the exact value, whatever the order
    of operations, so |casadi - numpy| <= 1e-13 * S is a fair test even where
    a sum cancels.
    """
    if expr.is_Symbol:
        v = env[expr]
        return v, np.abs(v)
    if expr.is_Number or isinstance(expr, sp.NumberSymbol):
        return float(expr), abs(float(expr))
    parts = [magnitude(a, env) for a in expr.args]
    vals, mags = [p[0] for p in parts], [p[1] for p in parts]
    if expr.is_Add:
        return sum(vals), sum(mags)
    if expr.is_Mul:
        return math.prod(vals), math.prod(mags)
    if isinstance(expr, (sp.Min, sp.Max)):
        fn = np.minimum if isinstance(expr, sp.Min) else np.maximum
        return functools.reduce(fn, vals), functools.reduce(np.maximum, mags)
    if expr.is_Pow and expr.exp.is_Number:
        b, e = vals[0], float(expr.exp)
        v = b ** e
        return v, np.abs(v) + np.abs(e * b ** (e - 1)) * mags[0]
    if isinstance(expr, sp.Abs):
        return np.abs(vals[0]), mags[0]
    f, df = _numeric(type(expr))
    v = f(vals[0])
    return v, np.abs(v) + np.abs(df(vals[0])) * mags[0]


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(EXPRESSIONS)
def test_random_expression_trees(expr):
    pts = points(-1.5, 1.5, n=64, seed=11)
    cas, ref = both(expr, pts)
    with np.errstate(all="ignore"):
        _, mag = magnitude(expr, dict(zip(SYMS, pts.T)))
    mag = np.broadcast_to(mag, cas.shape)
    ok = np.isfinite(ref) & np.isfinite(mag)
    np.testing.assert_array_equal(np.isfinite(cas[ok]), True)
    assert np.all(np.abs(cas[ok] - ref[ok]) <= 1e-13 * mag[ok]), str(expr)


# --------------------------------------------------------------------------- size and sharing

def test_deep_nested_sin_converts_fast():
    expr = X
    for _ in range(5000):  # sympy itself recurses when evaluating such depth
        expr = sp.sin(expr, evaluate=False)
    start = time.perf_counter()
    f = casadi_function("deep", [("x", [X])], [("y", [expr])])
    assert time.perf_counter() - start < time_limit(2.0)
    ref = 0.7
    for _ in range(5000):
        ref = math.sin(ref)
    assert float(f(0.7)) == pytest.approx(ref, rel=1e-13)


def test_deep_mixed_chain_converts_without_recursion_error():
    expr = X
    for i in range(2500):  # depth 5000: alternating Add and cos
        expr = sp.cos(sp.Add(expr, Y, evaluate=False), evaluate=False)
    start = time.perf_counter()
    value = to_casadi([expr], {X: ca.SX(0.3), Y: ca.SX(0.1)})[0]
    assert time.perf_counter() - start < time_limit(2.0)
    ref = 0.3
    for _ in range(2500):
        ref = math.cos(ref + 0.1)
    assert float(ca.evalf(value)) == pytest.approx(ref, rel=1e-13)


def test_sum_of_5000_terms_converts_fast():
    # unevaluated construction: sympy's own canonicalisation of 5000 terms takes ~10 s
    terms = [sp.Mul(i, X ** (i % 5), sp.sin(sp.Mul(i, Y, evaluate=False), evaluate=False),
                    evaluate=False) for i in range(1, 5001)]
    expr = sp.Add(*terms, evaluate=False)
    assert len(expr.args) == 5000
    start = time.perf_counter()
    f = casadi_function("big", [("v", [X, Y])], [("y", [expr])])
    assert time.perf_counter() - start < time_limit(2.0)
    x, y = 0.9, 0.37
    parts = [i * x ** (i % 5) * math.sin(i * y) for i in range(1, 5001)]
    assert abs(float(f([x, y])) - math.fsum(parts)) <= 1e-13 * sum(map(abs, parts))


def _tree_size(expr, memo=None):
    memo = {} if memo is None else memo
    if expr not in memo:
        memo[expr] = 1 + sum(_tree_size(a, memo) for a in expr.args)
    return memo[expr]


def test_repeated_subexpression_is_shared():
    shared = (X + Y) ** 2
    expr = sp.Add(*[sp.sin(i * X) * shared for i in range(1, 101)])
    assert _tree_size(expr) > 100 * _tree_size(shared)
    for cse in (True, False):
        f = casadi_function("rep", [("v", [X, Y])], [("y", [expr])], cse=cse)
        ops = [f.instruction_id(k) for k in range(f.n_instructions())]
        assert ops.count(ca.OP_SQ) == 1 and ops.count(ca.OP_ADD) == 100  # 1 for x+y, 99 for the sum
        assert f.n_instructions() < 0.6 * _tree_size(expr)


def test_instruction_count_grows_with_dag_not_tree():
    counts, sizes = [], []
    expr = (X + Y) ** 2
    for _ in range(24):  # tree size roughly triples per level
        expr = sp.sin(expr) + expr * sp.cos(expr)
        f = casadi_function("nest", [("v", [X, Y])], [("y", [expr])], cse=False)
        counts.append(f.n_instructions())
        sizes.append(_tree_size(expr))
    steps = np.diff(counts)
    assert steps.min() == steps.max()  # exactly linear in the depth
    assert sizes[-1] > 1e10 and counts[-1] < 200


def test_casadi_cse_merges_what_translation_duplicates():
    exprs = [X ** 2 + Y, X ** 6 * Y, X ** 10 - Y]  # each power builds its own x*x
    plain = casadi_function("f", [("v", [X, Y])], [("y", exprs)], cse=False)
    merged = casadi_function("f", [("v", [X, Y])], [("y", exprs)], cse=True)
    assert merged.n_instructions() < plain.n_instructions()
    np.testing.assert_array_equal(plain([1.3, -0.4]), merged([1.3, -0.4]))


# --------------------------------------------------------------------------- API

def test_casadi_function_groups_and_names():
    a, b = sp.symbols("a b")
    f = casadi_function("ctrl", [("state", [X, Y]), ("param", [a]), ("none", [])],
                        [("u", [a * X + Y, sp.sin(X)]), ("v", [b ** 0]), ("w", [])])
    assert f.name_in() == ["state", "param", "none"] and f.name_out() == ["u", "v", "w"]
    assert [f.size_in(i) for i in range(3)] == [(2, 1), (1, 1), (0, 1)]
    assert [f.size_out(i) for i in range(3)] == [(2, 1), (1, 1), (0, 1)]
    u, v, _ = f([0.5, 2.0], 3.0, ca.DM(0, 1))
    np.testing.assert_allclose(u.full().ravel(), [3.5, math.sin(0.5)], rtol=1e-15)
    assert float(v) == 1.0


def test_casadi_function_rejects_bad_inputs():
    with pytest.raises(ValueError, match="x"):
        casadi_function("f", [("a", [X]), ("b", [X])], [("y", [X])])
    with pytest.raises(TypeError):
        casadi_function("f", [("a", [X + 1])], [("y", [X])])
    with pytest.raises(ValueError, match="symbol y is not bound"):
        casadi_function("f", [("a", [X])], [("y", [X + Y])])


def test_lambdify_shapes():
    f = lambdify_casadi([X, Y], [X + Y, X * Y, sp.Integer(2)])
    assert f(np.ones((7, 2))).shape == (7, 3)
    np.testing.assert_array_equal(f([1.0, 2.0]), [[3.0, 2.0, 2.0]])
    assert f(np.zeros((0, 2))).shape == (0, 3)
    with pytest.raises(ValueError, match="shape"):
        f(np.ones((3, 3)))
    assert isinstance(f.function, ca.Function)
    strided = np.arange(12.0).reshape(6, 2)[::2]  # not C-contiguous
    np.testing.assert_array_equal(f(strided)[:, 1], strided[:, 0] * strided[:, 1])
    constant = lambdify_casadi([], [sp.pi, sp.Integer(3)])
    np.testing.assert_array_equal(constant(np.zeros((4, 0))), [[math.pi, 3.0]] * 4)


def test_lambdify_many_points_is_fast():
    expr = sp.exp(-X ** 2) * sp.sin(3 * Y) / (1 + Z ** 2) + sp.Piecewise((X, X > Y), (Y, True))
    f = lambdify_casadi(SYMS, [expr, sp.diff(expr, X)])
    pts = points(-2, 2, n=20_000)
    f(pts[:10])
    start = time.perf_counter()
    out = f(pts)
    assert time.perf_counter() - start < time_limit(1.0)
    assert_rel(out[:, 0], sp.lambdify(SYMS, expr, "numpy")(*pts.T))


def test_bindings_may_bind_non_symbols():
    t = sp.Symbol("t")
    q = sp.Function("q")(t)
    qd = sp.Derivative(q, t)
    values = to_casadi([q ** 2 + 3 * qd], {q: ca.SX(2.0), qd: ca.SX(1.0)})
    assert float(ca.evalf(values[0])) == 7.0
    with pytest.raises(TypeError):
        to_casadi([X], {X: 1.0})


@pytest.mark.parametrize("expr, match", [
    (sp.nan, "NaN"), (sp.zoo, "ComplexInfinity"), (sp.oo * X, "Infinity"),
    (X - sp.oo, "Infinity"), (sp.I * X, "ImaginaryUnit"), (X / sp.Integer(0), "ComplexInfinity"),
    (sp.Integer(10) ** 400 * X, "overflows"), (X + sp.Symbol("w"), "symbol w"),
])
def test_invalid_values_raise_value_error(expr, match):
    with pytest.raises(ValueError, match=match):
        to_casadi([expr], {X: ca.SX.sym("x")})


def test_unbound_symbol_error_names_the_symbol():
    w = sp.Symbol("w")
    with pytest.raises(UnboundSymbolError) as info:
        to_casadi([sp.sin(X) + w], {X: ca.SX.sym("x")})
    assert info.value.symbol == w and isinstance(info.value, (ValueError, KeyError))
    assert str(info.value).startswith("symbol w is not bound")


@pytest.mark.parametrize("expr, match", [
    (sp.Derivative(sp.sin(X) * sp.Function("f")(X), X), "Derivative"),
    (sp.Function("f")(X) + 1, "undefined function f"),
    (sp.gamma(X), "gamma"), (sp.Integral(X, X), "Integral"), (sp.Mod(X, 3), "Mod"),
    (sp.Xor(X > 0, X < 1), "Xor"),
])
def test_unsupported_nodes_raise_not_implemented(expr, match):
    with pytest.raises(NotImplementedError, match=match):
        to_casadi([expr], {X: ca.SX.sym("x")})


# --------------------------------------------------------------------------- C code generation

def _kitchen_sink():
    a = sp.Symbol("a")
    exprs = [sp.sin(X) * a + X ** 3 - Y ** -2 + sp.sqrt(1 + Z ** 2) + X ** Y * sp.Rational(1, 3),
             sp.Piecewise((X, X > Y), (sp.Min(Y, Z, a), sp.And(Z > 0, sp.Not(a < 0)))),
             sp.atan2(Y, X) + sp.Abs(X) * sp.sign(Y) + sp.Heaviside(Z) + sp.floor(X) + sp.ceiling(Y),
             sp.Max(X, Y) + sp.exp(-a ** 2) + sp.log(1 + X ** 2) + sp.tanh(Y) + X ** sp.Rational(1, 3)]
    f = casadi_function("sink", [("s", [X, Y, Z]), ("p", [a])], [("u", exprs)])
    s = ca.SX.sym("s", 3)
    jac = ca.Function("sink_jac", [s, ca.SX.sym("p")], [ca.jacobian(f(s, 0.5), s)], ["s", "p"], ["J"])
    return f, jac


def _compile(source, tmp_path, extra=()):
    return subprocess.run([GCC, *CFLAGS, *extra, "-c", str(source), "-o", str(tmp_path / "out.o")],
                          capture_output=True, text=True)


@pytest.mark.skipif(GCC is None, reason="gcc not installed")
@pytest.mark.parametrize("which", [0, 1])
def test_generated_c_compiles_warning_free(tmp_path, which):
    fn = _kitchen_sink()[which]
    source, header = generate_c(fn, tmp_path)
    assert source.read_text().startswith(C_WARNING_PRAGMAS) and header.exists()
    result = _compile(source, tmp_path, ["-pedantic"])
    assert result.returncode == 0 and result.stderr == "", result.stderr


@pytest.mark.skipif(GCC is None, reason="gcc not installed")
def test_without_pragma_only_unused_parameter_warnings(tmp_path):
    """Documents the finding of codegen_options(): the pragma is what is needed."""
    fn = _kitchen_sink()[0]
    generator = ca.CodeGenerator("plain.c", codegen_options())
    generator.add(fn)
    generator.generate(str(tmp_path) + "/")
    result = subprocess.run([GCC, *CFLAGS[:-1], "-c", str(tmp_path / "plain.c"), "-o",
                             str(tmp_path / "plain.o")], capture_output=True, text=True)
    flags = {line.rsplit("[", 1)[-1].rstrip("]") for line in result.stderr.splitlines() if "[-W" in line}
    assert result.returncode == 0 and flags <= {"-Wunused-parameter"}


@pytest.mark.skipif(GCC is None, reason="gcc not installed")
def test_generated_c_runs_and_matches(tmp_path):
    fn = _kitchen_sink()[0]
    source, _ = generate_c(fn, tmp_path)
    main = tmp_path / "main.c"
    main.write_text(f"""#include <stdio.h>
#include "sink.h"
int main(void) {{
  const casadi_real s[3] = {{0.7, -1.3, 2.1}}, p[1] = {{-0.4}};
  casadi_real u[4];
  casadi_int iw[{max(1, fn.sz_iw())}];
  casadi_real w[{max(1, fn.sz_w())}];
  const casadi_real* arg[2] = {{s, p}};
  casadi_real* res[1] = {{u}};
  if (sink(arg, res, iw, w, 0)) return 1;
  for (int i = 0; i < 4; ++i) printf("%.17g\\n", u[i]);
  return 0;
}}
""")
    exe = tmp_path / "main"
    build = subprocess.run([GCC, *CFLAGS, str(main), str(source), "-lm", "-o", str(exe)],
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    c_values = [float(v) for v in subprocess.run([str(exe)], capture_output=True, text=True,
                                                 check=True).stdout.split()]
    expected = fn([0.7, -1.3, 2.1], -0.4).full().ravel()
    np.testing.assert_allclose(c_values, expected, rtol=1e-14)
