"""Exact Routh-Hurwitz analysis of real polynomials.

Released sympy has no Routh-Hurwitz routine; this module provides one that
works with exact arithmetic (rationals, or rational functions of parameters),
handles both classical special cases, and turns a symbolic table into
simplified stability conditions and the exact parameter set satisfying them.

Arithmetic is carried out in a sympy polynomial domain (``QQ``,
``QQ(beta, ...)``, or ``EX`` as a last resort).  Field elements of
``QQ(...)`` are always stored in lowest terms, so every entry is cancelled as
it is produced and entries stay small.

Special cases
-------------
(a) *Zero in the first column, rest of the row non-zero*: the zero is replaced
    by a positive infinitesimal ``epsilon`` (``EPS``) and the table is
    continued over ``QQ(epsilon)``; first-column signs are the signs of the
    limits ``epsilon -> 0+`` (lowest-order Laurent coefficients).  This gives
    the right-half-plane count whenever the polynomial has no roots on the
    imaginary axis (a perturbation argument); with imaginary-axis roots it
    may not, so the exact counts below never rely on it.
(b) *All-zero row*: the auxiliary polynomial built from the row above is
    recorded and its derivative replaces the zero row.  The auxiliary
    polynomial is even or odd, its roots are symmetric about the origin, so
    the polynomial has imaginary-axis roots or mirrored pairs.

Either special case means the polynomial is *not* Hurwitz: a Hurwitz
polynomial has a regular table with a first column of one strict sign.

Exact root counts
-----------------
For rational coefficients, ``rhp_roots`` and ``imaginary_roots`` are exact and
do not depend on the epsilon argument: with ``E``, ``O`` the even and odd
parts of ``p`` and ``g = gcd(E, O) = gcd(p(s), p(-s))``, ``h = p / g`` has no
imaginary-axis roots and no mirrored pairs (its table is then valid, also with
epsilon), while ``g`` is even or odd; writing ``g = s**k G(s**2)``, ``g`` has
``k + 2 * #{negative real roots of G}`` imaginary-axis roots and the rest of
its roots split evenly between the half planes.
"""
from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from functools import lru_cache
from numbers import Number
from typing import Iterable, Sequence

import sympy as sp
from sympy.polys.constructor import construct_domain

EPS = sp.Symbol("epsilon", positive=True)
"""The positive infinitesimal used for a zero in the first column."""


@dataclass(frozen=True)
class RouthTable:
    """An exact Routh table and what it says.

    Attributes
    ----------
    coeffs : tuple of sympy.Expr
        Polynomial coefficients, highest power first (floats made exact).
    gen : sympy.Symbol or None
        The polynomial variable, when known.
    rows : tuple of tuple of sympy.Expr
        Row ``k`` belongs to ``s**(n-k)``; may contain ``EPS``.
    first_column : tuple of sympy.Expr
        First entry of every row.
    zero_first_column : bool
        Special case (a) occurred (a zero was replaced by ``EPS``).
    zero_row : bool
        Special case (b) occurred (an all-zero row was replaced).
    zero_first_column_rows, zero_rows : tuple of int
        Indices of the rows where (a), respectively (b), occurred.
    auxiliary : tuple of sympy.Expr
        Auxiliary polynomials (in ``gen``, or ``s``) of the zero rows.
    numeric : bool
        All coefficients are numbers.
    first_column_signs : tuple of int or None
        Signs of the first column (limits ``EPS -> 0+``), numeric case only.
    sign_changes : int or None
        Sign changes in ``first_column_signs`` (the classical RHP count).
    rhp_roots : int or None
        Exact number of roots with ``Re s > 0`` (multiplicity counted);
        None when it cannot be decided exactly (symbolic or irrational
        coefficients in a special case).
    imaginary_roots : int or None
        Exact number of roots with ``Re s = 0``.
    hurwitz : bool or None
        All roots in ``Re s < 0`` (strict); None for symbolic coefficients.
    """

    coeffs: tuple
    gen: sp.Symbol | None
    rows: tuple
    first_column: tuple
    zero_first_column: bool
    zero_row: bool
    zero_first_column_rows: tuple
    zero_rows: tuple
    auxiliary: tuple
    numeric: bool
    first_column_signs: tuple | None
    sign_changes: int | None
    rhp_roots: int | None
    imaginary_roots: int | None
    hurwitz: bool | None

    @property
    def degree(self) -> int:
        """Degree of the polynomial."""
        return len(self.coeffs) - 1

    @property
    def regular(self) -> bool:
        """Neither special case occurred."""
        return not (self.zero_first_column or self.zero_row)


# ----------------------------------------------------------------------------
# input normalisation
# ----------------------------------------------------------------------------
def to_exact(c) -> sp.Expr:
    """Sympify ``c`` and replace every float by the exact rational it denotes."""
    if isinstance(c, float):
        return sp.Rational(Fraction(c))
    e = sp.sympify(c)
    floats = e.atoms(sp.Float)
    return e.xreplace({f: sp.Rational(f) for f in floats}) if floats else e


def _coefficients(p, s=None) -> tuple[tuple, sp.Symbol | None]:
    """Coefficients (highest power first, leading non-zero) and the variable."""
    if isinstance(p, sp.Poly):
        if s is None:
            if len(p.gens) != 1:
                raise ValueError(f"Poly has generators {p.gens}; pass s")
            s = p.gens[0]
        p = p.as_expr()
    if isinstance(p, (list, tuple)) or (hasattr(p, "ndim") and getattr(p, "ndim") == 1):
        coeffs = [to_exact(c) for c in p]
    else:
        expr = to_exact(p)
        if s is None:
            free = expr.free_symbols
            if len(free) != 1:
                raise ValueError("routh_table: pass the polynomial variable s")
            s = next(iter(free))
        coeffs = sp.Poly(expr, s).all_coeffs()
    while coeffs and coeffs[0] == 0:
        coeffs = coeffs[1:]
    if not coeffs:
        raise ValueError("the zero polynomial has no Routh table")
    return tuple(coeffs), s


# ----------------------------------------------------------------------------
# the table
# ----------------------------------------------------------------------------
def _row_length(n: int, k: int) -> int:
    return (n - k) // 2 + 1


def _build_rows(coeffs: Sequence[sp.Expr]) -> dict:
    """Run the Routh recursion in an exact domain; return raw results."""
    n = len(coeffs) - 1
    dom, elems = construct_domain(list(coeffs), field=True)
    zero = dom.zero
    rows = [list(elems[0::2]), list(elems[1::2])]
    if n == 0:
        rows = rows[:1]
    rows = [r + [zero] * (_row_length(n, k) - len(r)) for k, r in enumerate(rows)]
    zfc, zrows, aux_rows = [], [], []
    for k in range(1, n + 1):
        if all(x == zero for x in rows[k]):
            m = n - k + 1                       # power of the row above
            above = rows[k - 1]
            aux_rows.append((m, list(above), dom))
            rows[k] = [c * dom.convert(m - 2 * i) for i, c in enumerate(above)][: _row_length(n, k)]
            zrows.append(k)
        if rows[k][0] == zero:
            if not zfc:
                new = dom.unify(sp.QQ.frac_field(EPS))
                rows = [[new.convert_from(x, dom) for x in r] for r in rows]
                dom, zero = new, new.zero
            rows[k][0] = dom.from_sympy(EPS)
            zfc.append(k)
        if k == n:
            break
        a = rows[k - 1] + [zero]
        b = rows[k] + [zero]
        rows.append([(b[0] * a[i + 1] - a[0] * b[i + 1]) / b[0] for i in range(_row_length(n, k + 1))])
    return {"rows": rows, "dom": dom, "zfc": zfc, "zrows": zrows, "aux": aux_rows}


def _limit_sign(e: sp.Expr) -> int:
    """Sign of ``lim_{EPS -> 0+} e`` for a non-zero numeric rational function of EPS."""
    if EPS in e.free_symbols:
        num, den = sp.fraction(sp.cancel(sp.together(e)))
        lead = []
        for part in (num, den):
            terms = sp.Poly(part, EPS).terms()
            lead.append(min(terms, key=lambda t: t[0][0])[1])
        return _number_sign(lead[0]) * _number_sign(lead[1])
    return _number_sign(e)


def _number_sign(x: sp.Expr) -> int:
    """Sign (-1, 0 or 1) of a real sympy number."""
    if x.is_zero:
        return 0
    if x.is_positive:
        return 1
    if x.is_negative:
        return -1
    v = sp.N(x, 50)
    if v == 0:
        raise ValueError(f"cannot decide the sign of {x}")
    return 1 if v > 0 else -1


def _sign_changes(signs: Sequence[int]) -> int:
    return sum(1 for a, b in zip(signs, signs[1:]) if a != b)


def _classical_changes(coeffs: Sequence[sp.Expr]) -> int:
    """Sign changes of a numeric table (epsilon limits), without the extras."""
    raw = _build_rows(coeffs)
    return _sign_changes([_limit_sign(raw["dom"].to_sympy(r[0])) for r in raw["rows"]])


def _exact_counts(coeffs: Sequence[sp.Expr]) -> tuple[int, int]:
    """Exact (right-half-plane, imaginary-axis) root counts, rational coefficients."""
    x = sp.Dummy("x")
    p = sp.Poly(list(coeffs), x, domain=sp.QQ)
    n = p.degree()
    asc = p.all_coeffs()[::-1]
    even = sp.Poly([c if i % 2 == 0 else 0 for i, c in enumerate(asc)][::-1], x, domain=sp.QQ)
    odd = sp.Poly([c if i % 2 == 1 else 0 for i, c in enumerate(asc)][::-1], x, domain=sp.QQ)
    g = even.gcd(odd)
    d = g.degree()
    if d <= 0:
        return _classical_changes(p.all_coeffs()), 0
    h = p.exquo(g)
    rhp_h = _classical_changes(h.all_coeffs()) if h.degree() > 0 else 0
    gc = g.all_coeffs()[::-1]                   # ascending
    k = next(i for i, c in enumerate(gc) if c != 0)
    big_g = sp.Poly(gc[k::2][::-1], x, domain=sp.QQ)  # g = x**k * G(x**2)
    neg = sum(mult * sp.Poly(f, x).count_roots(None, 0) for f, mult in big_g.sqf_list()[1])
    imag = k + 2 * neg
    if (d - imag) % 2 or rhp_h + (d - imag) // 2 > n:
        raise AssertionError("inconsistent root count")  # cannot happen
    return rhp_h + (d - imag) // 2, imag


def routh_table(p, s: sp.Symbol | None = None) -> RouthTable:
    """Exact Routh table of a real polynomial.

    Parameters
    ----------
    p : sequence of coefficients (highest power first), sympy.Poly or sympy.Expr
        Coefficients may be numbers (floats are converted to the exact
        rational they denote) or sympy expressions in parameters.
    s : sympy.Symbol, optional
        The polynomial variable; needed for an expression with parameters.

    Returns
    -------
    RouthTable
        Rows, first column, special-case flags and, for numeric
        coefficients, the sign changes, exact root counts and the verdict.

    Examples
    --------
    >>> routh_table([1, 1, 2, 2, 3]).zero_first_column
    True
    >>> routh_table([1, 0, 0, 0, -1]).zero_row, routh_table([1, 3, 3, 1]).hurwitz
    (True, True)
    """
    coeffs, gen = _coefficients(p, s)
    raw = _build_rows(coeffs)
    dom = raw["dom"]
    rows = tuple(tuple(dom.to_sympy(x) for x in r) for r in raw["rows"])
    first = tuple(r[0] for r in rows)
    var = gen if gen is not None else sp.Symbol("s")
    aux = tuple(sum(d.to_sympy(c) * var ** (m - 2 * i) for i, c in enumerate(r)) for m, r, d in raw["aux"])
    numeric = all(c.is_number for c in coeffs)
    special = bool(raw["zfc"] or raw["zrows"])
    signs = changes = rhp = imag = hurwitz = None
    if numeric:
        signs = tuple(_limit_sign(c) for c in first)
        changes = _sign_changes(signs)
        hurwitz = not special and changes == 0
        if not special:
            rhp, imag = changes, 0
        elif all(c.is_Rational for c in coeffs):
            rhp, imag = _exact_counts(coeffs)
    return RouthTable(coeffs=coeffs, gen=gen, rows=rows, first_column=first,
                      zero_first_column=bool(raw["zfc"]), zero_row=bool(raw["zrows"]),
                      zero_first_column_rows=tuple(raw["zfc"]), zero_rows=tuple(raw["zrows"]),
                      auxiliary=aux, numeric=numeric, first_column_signs=signs,
                      sign_changes=changes, rhp_roots=rhp, imaginary_roots=imag, hurwitz=hurwitz)


# ----------------------------------------------------------------------------
# fast numeric verdict
# ----------------------------------------------------------------------------
def _fraction(c) -> Fraction:
    if isinstance(c, (Fraction, int)):
        return Fraction(c)
    if isinstance(c, float):
        return Fraction(c)
    e = sp.sympify(c)
    if e.is_Rational:
        return Fraction(int(e.p), int(e.q))
    if e.is_Float:
        return Fraction(sp.Rational(e).p, sp.Rational(e).q)
    raise TypeError(f"not a rational number: {c!r}")


def is_hurwitz(p, s: sp.Symbol | None = None) -> bool:
    """Whether a polynomial with numeric coefficients is (strictly) Hurwitz.

    Exact Routh recursion on ``fractions.Fraction``; any special case means
    "not Hurwitz", so no epsilon or auxiliary polynomial is needed.
    Irrational coefficients fall back to :func:`routh_table`.

    Parameters
    ----------
    p : sequence of numbers (highest power first), sympy.Poly or sympy.Expr
    s : sympy.Symbol, optional

    Returns
    -------
    bool
    """
    if isinstance(p, (list, tuple)) and all(isinstance(c, (int, float, Fraction)) for c in p):
        raw = list(p)
    else:
        raw = list(_coefficients(p, s)[0])
    try:
        c = [_fraction(x) for x in raw]
    except TypeError:
        table = routh_table(raw)
        if table.hurwitz is None:
            raise ValueError("is_hurwitz needs numeric coefficients; use hurwitz_conditions") from None
        return table.hurwitz
    while c and c[0] == 0:
        c = c[1:]
    if not c:
        raise ValueError("the zero polynomial")
    if c[0] < 0:
        c = [-x for x in c]
    if any(x <= 0 for x in c):
        return False
    a, b = c[0::2], c[1::2]
    while b:
        if b[0] <= 0:
            return False
        a_ext, b_ext = a + [Fraction(0)], b + [Fraction(0)]
        nxt = [(b[0] * a_ext[i + 1] - a[0] * b_ext[i + 1]) / b[0] for i in range(len(a) - 1)]
        a, b = b, nxt
    return True


# ----------------------------------------------------------------------------
# symbolic conditions
# ----------------------------------------------------------------------------
def _assumption_map(assumptions) -> dict:
    """Map each constrained symbol to ``(lower, upper, substitution, closed)``.

    Accepts symbols (meaning positive) and relationals ``x > c``, ``x >= c``,
    ``x < c``, ``x <= c`` with a numeric ``c``.
    """
    out = {}
    for a in assumptions or ():
        if a is sp.true or a is True:           # e.g. ``beta > 0`` for a positive symbol
            continue
        if isinstance(a, sp.Symbol):
            a = sp.Gt(a, 0, evaluate=False)
        if not isinstance(a, sp.core.relational.Relational):
            raise ValueError(f"unsupported assumption {a!r}")
        lhs, rhs = a.lhs, a.rhs
        if not isinstance(lhs, sp.Symbol):
            lhs, rhs, a = rhs, lhs, a.reversed
        if not isinstance(lhs, sp.Symbol) or not rhs.is_number:
            raise ValueError(f"assumptions must compare a symbol with a number: {a}")
        strict = isinstance(a, (sp.StrictGreaterThan, sp.StrictLessThan))
        d = sp.Dummy(positive=True) if strict else sp.Dummy(nonnegative=True)
        if isinstance(a, (sp.StrictGreaterThan, sp.GreaterThan)):
            out[lhs] = (rhs, sp.oo, rhs + d, not strict)
        elif isinstance(a, (sp.StrictLessThan, sp.LessThan)):
            out[lhs] = (-sp.oo, rhs, rhs - d, not strict)
        else:
            raise ValueError(f"unsupported assumption {a}")
    return out


def _symbol_range(x: sp.Symbol, amap: dict):
    """Open range known for ``x``: from the assumptions or its own assumptions."""
    if x in amap:
        return amap[x][0], amap[x][1]
    if x.is_positive:
        return sp.S.Zero, sp.oo
    if x.is_negative:
        return -sp.oo, sp.S.Zero
    return -sp.oo, sp.oo


def _coefficient_sign(g: sp.Expr) -> int:
    """+1 / -1 when ``g`` is a polynomial in non-negative symbols whose
    coefficients all have that sign (and which cannot vanish), else 0."""
    syms = sorted(g.free_symbols, key=str)
    if not all(x.is_nonnegative for x in syms):
        return 0
    try:
        poly = sp.Poly(g, *syms, domain=sp.QQ)
    except (sp.PolificationFailed, sp.CoercionFailed, sp.GeneratorsNeeded):
        return 0
    signs = {_number_sign(c) for c in poly.coeffs()}
    if len(signs) != 1:
        return 0
    nonvanishing = poly.coeff_monomial(1) != 0 or all(x.is_positive for x in syms)
    return signs.pop() if nonvanishing else 0


def _known_sign(f: sp.Expr, amap: dict) -> int:
    """+1 / -1 if ``f`` has that sign everywhere the assumptions allow, else 0."""
    if f.is_number:
        return _number_sign(f)
    free = f.free_symbols
    if len(free) == 1:
        x = next(iter(free))
        lo, hi = _symbol_range(x, amap)
        try:
            poly = sp.Poly(f, x, domain=sp.QQ)
        except (sp.PolificationFailed, sp.CoercionFailed, sp.GeneratorsNeeded):
            poly = None
        if poly is not None:
            closed = x in amap and amap[x][3]
            if _real_roots_in(poly, lo, hi) or (closed and poly.eval(amap[x][0] if lo != -sp.oo else hi) == 0):
                return 0
            return _number_sign(poly.eval(_sample(lo, hi)))
    g = sp.expand(f.xreplace({x: v[2] for x, v in amap.items()}))
    quick = _coefficient_sign(g)
    if quick:
        return quick
    if g.is_positive:
        return 1
    if g.is_negative:
        return -1
    return 0


def _linear_form(f: sp.Expr, sign: int) -> sp.Basic:
    """``sign * f > 0`` as a relational, solved for the symbol when linear."""
    free = f.free_symbols
    if len(free) == 1:
        x = next(iter(free))
        poly = sp.Poly(f, x)
        if poly.degree() == 1:
            a, b = poly.all_coeffs()
            bound = -b / a
            up = (_number_sign(a) if a.is_number else 0) * sign
            if up > 0:
                return sp.Gt(x, bound, evaluate=False)
            if up < 0:
                return sp.Lt(x, bound, evaluate=False)
    return sp.Gt(f, 0, evaluate=False) if sign > 0 else sp.Lt(f, 0, evaluate=False)


def positivity_conditions(expr: sp.Expr, assumptions: Iterable = ()) -> tuple:
    """Simplified conditions equivalent to ``expr > 0`` under the assumptions.

    The numerator and denominator are factored; factors of known sign are
    removed (flipping the sign for negative ones), squared factors become
    ``f != 0``, and what remains is one relational on the product.

    Parameters
    ----------
    expr : sympy.Expr
        A rational function of the parameters.
    assumptions : iterable
        Symbols (positive) or relationals ``x > c`` etc.

    Returns
    -------
    tuple
        Empty when always true, ``(sympy.false,)`` when never true,
        otherwise sympy relationals.
    """
    amap = _assumption_map(assumptions)
    num, den = sp.fraction(sp.cancel(sp.together(to_exact(expr))))
    sign, odd, even = 1, [], []
    for part in (num, den):
        coeff, factors = sp.factor_list(part)
        s0 = _number_sign(coeff) if coeff.is_number else _known_sign(coeff, amap)
        if s0 == 0:
            factors = [(coeff, 1)] + list(factors)
        else:
            sign *= s0
        for f, mult in factors:
            ks = _known_sign(f, amap)
            if ks:
                sign *= ks ** mult
            elif mult % 2:
                odd.append(f)
            else:
                even.append(f)
    if sign == 0:
        return (sp.false,)
    conds = [sp.Ne(f, 0, evaluate=False) for f in even]
    if odd:
        prod = sp.Mul(*odd) if len(odd) > 1 else sp.expand(odd[0])
        conds.insert(0, _linear_form(prod, sign))
    elif sign < 0:
        return (sp.false,)
    return tuple(c for c in conds if c is not sp.true)


def hurwitz_conditions(poly, s: sp.Symbol | None = None, assumptions: Iterable = ()) -> tuple:
    """Conditions on the parameters for a polynomial to be Hurwitz.

    The first column of the exact Routh table (divided by the leading
    coefficient, i.e. normalised positive) must be positive.  This is exact
    for every parameter value, not only generically: where all first-column
    entries are positive, the numeric table is the symbolic one evaluated.
    A special case in the symbolic table (an entry identically zero) means
    the polynomial is Hurwitz for no parameter value.

    Parameters
    ----------
    poly : sympy.Expr, sympy.Poly or coefficient sequence
    s : sympy.Symbol, optional
        The polynomial variable.
    assumptions : iterable
        Symbols known positive or relationals such as ``beta > 0``.

    Returns
    -------
    tuple
        Simplified sympy relationals, duplicates and trivially true ones
        dropped; ``()`` means always Hurwitz, ``(sympy.false,)`` never.
    """
    table = routh_table(poly, s)
    if not table.regular:
        return (sp.false,)
    lead = table.first_column[0]
    out: dict = {}
    for c in table.first_column[1:]:
        for cond in positivity_conditions(c / lead, assumptions):
            if cond is sp.false:
                return (sp.false,)
            out.setdefault(cond, None)
    if not lead.is_number:                     # lead != 0 (implied for degree >= 1)
        for cond in positivity_conditions(lead * lead, assumptions):
            out.setdefault(cond, None)
    return tuple(out)


# ----------------------------------------------------------------------------
# exact parameter sets
# ----------------------------------------------------------------------------
def _sort_key(x) -> float:
    return _approx(x) if x not in (sp.oo, -sp.oo) else float(x)


def _sample(lo, hi) -> sp.Rational:
    """A rational number strictly between ``lo`` and ``hi``."""
    if lo == -sp.oo and hi == sp.oo:
        return sp.S.Zero
    if hi == sp.oo:
        return sp.floor(sp.N(lo, 30)) + 1
    if lo == -sp.oo:
        return sp.ceiling(sp.N(hi, 30)) - 1
    return sp.Rational((sp.N(lo, 60) + sp.N(hi, 60)) / 2)


@lru_cache(maxsize=4096)
def _factor_real_roots(f: sp.Poly) -> tuple:
    """Exact real roots of an irreducible factor: radicals if sympy finds
    real ones, otherwise ``CRootOf``; floats only for irrational coefficients."""
    if f.degree() <= 0:
        return ()
    if f.domain.is_QQ or f.domain.is_ZZ:
        n_real = f.count_roots()
        if n_real == 0:
            return ()
        if f.degree() <= 2:
            return tuple(r for r in sp.roots(f, multiple=True) if r.is_real)
        if f.degree() <= 4 and n_real < f.degree():   # all real: casus irreducibilis
            found = [r for r in sp.roots(f, multiple=True)
                     if not r.has(sp.I) and abs(sp.im(sp.N(r, 30))) < sp.Float("1e-20")]
            if len(found) == n_real:
                return tuple(found)
        return tuple(f.real_roots())
    if f.degree() <= 2:
        return tuple(r for r in sp.roots(f, multiple=True) if sp.im(sp.N(r, 30)) == 0)
    return tuple(sp.Float(sp.re(r), 30) for r in f.nroots(n=30) if abs(sp.im(r)) < 1e-25)


@lru_cache(maxsize=4096)
def _approx(x: sp.Expr) -> float:
    """Float value of a real number (cached: radicals and CRootOf are slow)."""
    return float(x) if x.is_Rational else float(sp.re(sp.N(x, 20)))


def _is_less(a, b) -> bool:
    """Exact ``a < b`` for distinct-or-equal real algebraic numbers (cheap first)."""
    d = _approx(b) - _approx(a)
    if abs(d) > 1e-9 * (1 + abs(_approx(a))):
        return d > 0
    diff = b - a
    if diff.is_zero or sp.simplify(diff) == 0:
        return False
    return bool(sp.N(diff, 60) > 0)


def _real_roots_in(poly: sp.Poly, lo, hi) -> list:
    """Distinct real roots of ``poly`` strictly between ``lo`` and ``hi``."""
    pts = []
    for f, _ in poly.factor_list()[1]:
        for r in _factor_real_roots(sp.Poly(f, poly.gens[0])):
            if (lo == -sp.oo or _is_less(lo, r)) and (hi == sp.oo or _is_less(r, hi)):
                pts.append(r)
    return pts


def _holds(cond, x: sp.Symbol, value) -> bool:
    v = cond.subs(x, value)
    if v in (sp.true, sp.false):
        return bool(v)
    if isinstance(v, sp.core.relational.Relational):
        d = _number_sign(v.lhs - v.rhs)
        return {sp.StrictGreaterThan: d > 0, sp.StrictLessThan: d < 0,
                sp.GreaterThan: d >= 0, sp.LessThan: d <= 0,
                sp.Unequality: d != 0, sp.Equality: d == 0}[type(v)]
    raise ValueError(f"cannot evaluate condition {cond} at {x} = {value}")


def condition_set(conditions: Iterable, x: sp.Symbol, domain: sp.Interval | None = None) -> sp.Set:
    """Exact subset of ``domain`` (default ``(0, oo)``) where all conditions hold.

    Every condition must be a relational between rational functions of ``x``
    (as produced by :func:`hurwitz_conditions`).  The real zeros and poles of
    all of them split the domain into open intervals on which each condition
    has a constant truth value, decided at a rational sample point.  The
    split points themselves are excluded, which is right for strict
    conditions and ``!=``.

    Returns
    -------
    sympy.Set
        A union of open intervals with exact endpoints (radicals or CRootOf).
    """
    conditions = tuple(conditions)
    domain = sp.Interval.open(0, sp.oo) if domain is None else domain
    if any(c is sp.false for c in conditions):
        return sp.EmptySet
    if any(isinstance(c, (sp.GreaterThan, sp.LessThan, sp.Equality)) for c in conditions):
        raise ValueError("condition_set handles strict inequalities and != only")
    lo, hi = domain.inf, domain.sup
    cuts: list = []
    for c in conditions:
        num, den = sp.fraction(sp.cancel(sp.together(c.lhs - c.rhs)))
        for part in (num, den):
            if x in part.free_symbols:
                cuts.extend(_real_roots_in(sp.Poly(part, x), lo, hi))
    uniq: list = []
    for r in sorted(cuts, key=_sort_key):
        if not uniq or _is_less(uniq[-1], r):
            uniq.append(r)
    ends = [lo] + uniq + [hi]
    pieces = [sp.Interval.open(a, b) for a, b in zip(ends, ends[1:])
              if all(_holds(c, x, _sample(a, b)) for c in conditions)]
    return sp.Union(*pieces) if pieces else sp.EmptySet


def set_intervals(st: sp.Set) -> list:
    """The intervals of a union of intervals (empty list for the empty set)."""
    if st is sp.EmptySet:
        return []
    return list(st.args) if isinstance(st, sp.Union) else [st]


def upper_threshold(st: sp.Set, lo=sp.S.Zero):
    """Infimum ``b`` with ``(b, oo)`` inside ``st``; None if there is none.

    ``lo`` is returned when the whole ``(lo, oo)`` is in the set.
    """
    ivals = set_intervals(st)
    if not ivals or ivals[-1].sup != sp.oo:
        return None
    b = ivals[-1].inf
    return lo if b == lo else b
