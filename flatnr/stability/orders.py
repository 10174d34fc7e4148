"""Closed-form statements for every order r: DNRC has no stable beta for r >= 5, SNRC is Hurwitz iff r <= 4.

Both polynomials have coefficients that are falling factorials of ``r``.  In
descending powers (``a_0`` the leading coefficient), scaled by ``T``:

    DNRC  sigma^(r+1) + beta sum_k r!/k! sigma^k      a_0 = 1,  a_k = beta r(r-1)...(r-k+2)   (k >= 1)
    SNRC  r! sum_k sigma^k/k!                          a_k = r(r-1)...(r-k+1)

and the falling factorial vanishes by itself past the degree, so one formula
in ``r`` holds for every coefficient of every order.  The Hurwitz
determinants ``Delta_k`` (leading principal minors of the Hurwitz matrix)
are therefore polynomials in ``(r, beta)`` valid for all integers ``r`` with
``k <= n`` (the degree).  A polynomial with positive leading coefficient is
Hurwitz iff ``Delta_1, ..., Delta_n > 0`` (Hurwitz's criterion).

* SNRC: ``Delta_3 = -2 r^2 (r-1)(r-2)(r-5)`` is negative for every ``r >= 6``
  and zero for ``r = 5``; so SNRC is not Hurwitz for ``r >= 5``; for
  ``r <= 4`` the exact Routh tables (:func:`flatnr.stability.nrpoly.analyse_channel`)
  show it is.
* DNRC: ``Delta_5 = -16 beta^3 r^2 (r-1)^2 (r-2)(r-3) F(r, beta)`` with
  ``F = (2r - 9) beta^2 - (8r^2 - 56r + 90) beta + 8r^3 - 72r^2 + 202r - 165``.
  The discriminant of ``F`` in ``beta`` is ``-16 (2r - 9)(r^2 - 7r + 15)``, negative
  for ``r > 9/2`` (``r^2 - 7r + 15`` has no real root), and ``F``'s leading
  coefficient ``2r - 9`` is positive there: ``F > 0`` for every real ``beta``, hence
  ``Delta_5 < 0`` for all ``beta > 0`` and every ``r >= 5`` (degree ``r + 1 >= 6 > 5``).

Everything above is derived here with ``r`` and ``beta`` as symbols
(:func:`general_order_proofs`), not typed in: the tests compare the symbolic
determinants with the numeric Hurwitz minors of explicit orders, and the
proofs/ generator prints what this module derives.

The relation to the primary source: Sabry & Notomista state alpha-stability
(stability for all sufficiently large alpha) through the Hurwitz property of
``Q``, the alpha-coefficient of ``alpha Q + P0``; for the flat chain
``Q = sum_k r!/(k! T^(r-k)) s^k`` is the SNRC polynomial up to a factor, so
"alpha-stable" and "SNRC Hurwitz" are the same statement here, and the
result above decides it for every order.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

__all__ = ["r_sym", "falling", "dnrc_coefficient", "snrc_coefficient", "hurwitz_minor", "GeneralOrderProofs",
           "general_order_proofs"]

r_sym = sp.Symbol("r", positive=True, integer=True)
b_sym = sp.Symbol("beta", positive=True)


def falling(x: sp.Expr, k: int) -> sp.Expr:
    """``x (x-1) ... (x-k+1)`` (1 for ``k = 0``)."""
    return sp.Mul(*[x - i for i in range(k)])


def dnrc_coefficient(k: int, r: sp.Expr = r_sym, b: sp.Expr = b_sym) -> sp.Expr:
    """``a_k`` of the scaled DNRC polynomial (descending powers)."""
    return sp.Integer(1) if k == 0 else b * falling(r, k - 1)


def snrc_coefficient(k: int, r: sp.Expr = r_sym) -> sp.Expr:
    """``a_k`` of ``r!`` times the truncated exponential (descending powers)."""
    return falling(r, k)


def hurwitz_minor(coefficient, k: int) -> sp.Expr:
    """``Delta_k``: the ``k``-th leading principal minor of the Hurwitz matrix ``H[i, j] = a_{2j - i}``."""
    M = sp.Matrix(k, k, lambda i, j: coefficient(2 * (j + 1) - (i + 1)) if 0 <= 2 * (j + 1) - (i + 1) else 0)
    return sp.factor(M.det())


@dataclass(frozen=True)
class GeneralOrderProofs:
    """The derived closed forms (all sympy expressions in ``r`` and ``beta``)."""

    snrc_delta3: sp.Expr
    dnrc_delta3: sp.Expr
    dnrc_delta5: sp.Expr
    dnrc_f: sp.Expr                   # the factor F(r, beta) of Delta_5
    dnrc_f_discriminant: sp.Expr      # of F in beta
    snrc_negative_from: int           # Delta_3 < 0 for every integer r >= this
    snrc_zero_at: tuple               # integer orders >= 5 where Delta_3 = 0
    dnrc_f_positive_from: int         # F > 0 for all beta, every integer r >= this

    def statements(self) -> list[str]:
        return [
            f"SNRC: Delta_3(r) = {self.snrc_delta3} < 0 for every integer r >= {self.snrc_negative_from}, "
            f"= 0 at r = {', '.join(map(str, self.snrc_zero_at))}: not Hurwitz for any r >= 5",
            f"DNRC: Delta_5(r, beta) = {self.dnrc_delta5}; its factor F = {self.dnrc_f} has discriminant "
            f"{self.dnrc_f_discriminant} in beta, negative with a positive leading coefficient for every integer "
            f"r >= {self.dnrc_f_positive_from}: Delta_5 < 0 for all beta > 0, so no beta works for any r >= 5",
        ]


def _first_integer_from(expr: sp.Expr, r: sp.Symbol, predicate, start: int = 1, stop: int = 10**6) -> int:
    """Smallest integer ``n >= start`` such that the predicate holds for every real ``r >= n``, found from the
    real roots of ``expr`` (a polynomial in ``r``): past its largest real root the sign is constant."""
    poly = sp.Poly(expr, r)
    roots = [float(x) for x in poly.real_roots()]
    top = max([start - 1] + roots)
    n = int(sp.floor(top)) + 1
    if not predicate(n):
        raise AssertionError(f"{expr} has the wrong sign past its last real root")
    return max(n, start)


@lru_cache(maxsize=1)
def general_order_proofs() -> GeneralOrderProofs:
    """Derive the closed forms in ``r`` and check each step symbolically (raises if one fails)."""
    r, b = sp.Symbol("r", real=True), sp.Symbol("beta", positive=True)
    sn3 = hurwitz_minor(lambda k: snrc_coefficient(k, r), 3)
    dn3 = hurwitz_minor(lambda k: dnrc_coefficient(k, r, b), 3)
    dn5 = hurwitz_minor(lambda k: dnrc_coefficient(k, r, b), 5)
    # split Delta_5 into the beta-free/positive prefactor and the factor quadratic in beta
    prefactor, F = sp.Integer(1), sp.Integer(1)
    for factor, mult in sp.factor_list(dn5)[1]:
        if sp.Poly(factor, b).degree() == 2:
            F = F * factor ** mult
        else:
            prefactor = prefactor * factor ** mult
    prefactor = prefactor * sp.factor_list(dn5)[0]
    Fp = sp.Poly(F, b)
    if Fp.degree() != 2:
        raise AssertionError(f"Delta_5 has no factor quadratic in beta: {dn5}")
    lead, mid, const = Fp.all_coeffs()
    disc = sp.factor(mid ** 2 - 4 * lead * const)
    # F > 0 for all beta once its leading coefficient is positive and its discriminant negative; the prefactor
    # (-16 beta^3 r^2 (r-1)^2 (r-2)(r-3)) is negative for beta > 0 and r > 3, so Delta_5 < 0 there.
    disc_from = _first_integer_from(disc, r, lambda n: disc.subs(r, n) < 0, start=4)
    lead_from = _first_integer_from(lead, r, lambda n: lead.subs(r, n) > 0, start=4)
    pre_r = prefactor.subs(b, 1)
    pre_from = _first_integer_from(sp.expand(pre_r), r, lambda n: pre_r.subs(r, n) < 0, start=4)
    f_from = max(disc_from, lead_from, pre_from)
    sn_from = _first_integer_from(sp.expand(sn3), r, lambda n: sn3.subs(r, n) < 0, start=1)
    zeros = tuple(int(x) for x in sp.Poly(sn3, r).real_roots() if x.is_integer and x >= 5)
    if f_from > 5 or sn_from > 6 or set(range(5, sn_from)) - set(zeros):
        raise AssertionError(f"the general-order argument does not cover every r >= 5 (from {f_from}, {sn_from})")
    rr = r_sym
    return GeneralOrderProofs(sn3.subs(r, rr), dn3.subs(r, rr), dn5.subs(r, rr), F.subs(r, rr),
                              disc.subs(r, rr), sn_from, zeros, f_from)
