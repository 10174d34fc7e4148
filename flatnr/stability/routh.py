"""Exact Routh-Hurwitz analysis of real polynomials.

Released sympy has no Routh-Hurwitz routine; this module provides one that
works with exact arithmetic (rationals, or rational functions of parameters),
handles both classical special cases, and turns a symbolic table into
simplified stability conditions (:func:`flatnr.stability.nrpoly.condition_set` turns
those into the exact parameter set).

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
        return number_sign(lead[0]) * number_sign(lead[1])
    return number_sign(e)


def number_sign(x: sp.Expr) -> int:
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
    if isinstance(c, (Fraction, int, float)):
        return Fraction(c)
    e = to_exact(c)
    if not e.is_Rational:
        raise TypeError(f"not a rational number: {c!r}")
    return Fraction(int(e.p), int(e.q))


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
    signs = {number_sign(c) for c in poly.coeffs()}
    if len(signs) != 1:
        return 0
    nonvanishing = poly.coeff_monomial(1) != 0 or all(x.is_positive for x in syms)
    return signs.pop() if nonvanishing else 0


def _known_sign(f: sp.Expr, amap: dict) -> int:
    """+1 / -1 if ``f`` has that sign everywhere the assumptions allow, else 0."""
    if f.is_number:
        return number_sign(f)
    free = f.free_symbols
    if len(free) == 1:
        x = next(iter(free))
        lo, hi = _symbol_range(x, amap)
        try:
            poly = sp.Poly(f, x, domain=sp.QQ)
        except (sp.PolificationFailed, sp.CoercionFailed, sp.GeneratorsNeeded):
            poly = None
        root = None if poly is None else _has_root_in(poly, lo, hi, bool(x in amap and amap[x][3]))
        if root:
            return 0
        if root is False:
            return number_sign(sp.sympify(poly.eval(_rational_between(lo, hi))))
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
            up = (number_sign(a) if a.is_number else 0) * sign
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
        s0 = number_sign(coeff) if coeff.is_number else _known_sign(coeff, amap)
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
    poly : sympy.Expr, sympy.Poly, coefficient sequence or RouthTable
        The leading coefficient is required non-zero (the degree is fixed).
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
    table = poly if isinstance(poly, RouthTable) else routh_table(poly, s)
    if not table.regular:
        return (sp.false,)
    lead = table.first_column[0]
    out: dict = {}
    for c in table.first_column[1:]:
        for cond in positivity_conditions(c / lead, assumptions):
            if cond is sp.false:
                return (sp.false,)
            out.setdefault(cond, None)
    if table.degree == 0:                      # a constant: only lead != 0
        out = dict.fromkeys(positivity_conditions(lead * lead, assumptions))
    return _drop_implied(tuple(out))


def _drop_implied(conds: tuple) -> tuple:
    """Drop ``f != 0`` when a strict inequality on a multiple of ``f`` is present."""
    strict = [c.lhs - c.rhs for c in conds if isinstance(c, (sp.StrictGreaterThan, sp.StrictLessThan))]

    def implied(c):
        return isinstance(c, sp.Unequality) and any(sp.fraction(sp.cancel(g / c.lhs))[1].is_number
                                                    for g in strict)
    return tuple(c for c in conds if not implied(c))


def _has_root_in(poly: sp.Poly, lo, hi, closed: bool) -> bool | None:
    """Whether ``poly`` vanishes in ``(lo, hi)`` (``[lo, hi]`` if closed), by
    Sturm counts; None when an end is irrational."""
    ends = [e for e in (lo, hi) if e not in (sp.oo, -sp.oo)]
    if not all(e.is_Rational for e in ends):
        return None
    at_ends = sum(1 for e in ends if poly.eval(e) == 0)
    if closed and at_ends:
        return True
    inside = poly.count_roots(None if lo == -sp.oo else lo, None if hi == sp.oo else hi)
    return bool(inside - at_ends > 0)


def _rational_between(lo, hi) -> sp.Rational:
    """A rational point of ``(lo, hi)`` for rational or infinite ends."""
    if lo == -sp.oo:
        return sp.S.Zero if hi == sp.oo else hi - 1
    return lo + 1 if hi == sp.oo else (lo + hi) / 2
