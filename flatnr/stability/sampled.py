"""Sampled-data stability of the flat DNRC and SNRC laws as the controller implements them.

The continuous-time results of :mod:`flatnr.stability.nrpoly` describe the
NR flow ``v' = alpha r!/T^r (ref - yhat)``.  The controller integrates that
flow by forward Euler at its step ``dt`` and holds its output between
samples.  Per flat channel of order ``r`` (a chain ``y^(r) = v``, state
``X = (y, y', ..., y^(r-1))``), one step ``k`` of the loop is

    DNRC   v_k = v_{k-1} + dt alpha r!/T^r (ref - sum_{j<r} T^j/j! X_k^(j) - T^r/r! v_{k-1})
    SNRC   v_k = r!/T^r (ref - sum_{j<r} T^j/j! X_k^(j))
    plant  X_{k+1} = e^{A dt} X_k + (int_0^dt e^{As} ds) B v_k          (v_k held over the step)

(the new ``v`` is applied at once, as in :func:`flatnr.control.laws.flat_law`).
Scaling time by ``T`` shows that the loop depends on ``beta = alpha T`` and
``delta = dt / T`` only; with ``T = 1`` the matrices below are exact in both.

Schur stability of the characteristic polynomial ``p(z)`` is decided by the
bilinear map ``z = (1 + w)/(1 - w)``: ``q(w) = (1 - w)^n p((1 + w)/(1 - w))``
is Hurwitz (with ``deg q = n``) exactly when every root of ``p`` lies inside
the unit circle.  The Routh-Hurwitz conditions of ``q`` in ``beta`` (exact
rational ``delta``) give the stable set as a union of intervals with exact
algebraic ends (:func:`flatnr.stability.nrpoly.condition_set`).  Unlike the
continuous threshold, the sampled set is bounded above: ``alpha dt`` of about
2 is an upper limit, and the lower end moves with ``delta``; as ``delta -> 0``
the lower end tends to the continuous threshold (tested).

Assumptions, stated with every result: the plant *is* the chain of
integrators with ``v`` held (exact for linear flat systems whose input is
``v``); on a nonlinear flat plant the held quantity is ``u``, not ``v``, and
the statement holds up to O(dt) (:mod:`flatnr.analysis.local` measures the
gap); one ``alpha`` per channel (channels decouple).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import sympy as sp

from flatnr.stability.nrpoly import beta, condition_set, set_intervals
from flatnr.stability.routh import hurwitz_conditions, is_hurwitz, routh_table

__all__ = ["z", "w", "delta", "ASSUMPTIONS", "chain_discretisation", "dnrc_sampled_matrix", "snrc_sampled_matrix",
           "characteristic_poly", "bilinear", "SampledChannel", "analyse_sampled", "dnrc_sampled_stable",
           "snrc_sampled_stable", "snrc_delta_set", "exact_ratio"]

z = sp.Symbol("z")
w = sp.Symbol("w")
delta = sp.Symbol("delta", positive=True)

ASSUMPTIONS = ("the controller's forward-Euler update every dt with the new v applied at once and "
               "held until the next sample (zero-order hold); exact for a chain of integrators y^(r) = v, O(dt) "
               "for a nonlinear flat plant (the held quantity is then u); one alpha per channel")


def exact_ratio(value) -> sp.Rational:
    """A float (e.g. ``dt / T``) as the rational its shortest decimal text denotes; sympy numbers unchanged."""
    if isinstance(value, sp.Basic):
        return sp.nsimplify(value) if not value.is_Rational else value
    return sp.Rational(repr(float(value)))


def chain_discretisation(r: int, d: sp.Expr = delta) -> tuple[sp.Matrix, sp.Matrix]:
    """``(e^{A d}, int_0^d e^{As} ds B)`` of the chain ``y^(r) = v`` (``A`` the shift, exact)."""
    Ad = sp.zeros(r, r)
    Bd = sp.zeros(r, 1)
    for i in range(r):
        for j in range(i, r):
            Ad[i, j] = d ** (j - i) / sp.factorial(j - i)
        Bd[i] = d ** (r - i) / sp.factorial(r - i)
    return Ad, Bd


def _gain_row(r: int) -> sp.Matrix:
    """``r!/T^r * T^j/j!`` for ``T = 1``: the weights of the flat prediction."""
    return sp.Matrix([[sp.factorial(r) / sp.factorial(j) for j in range(r)]])


def dnrc_sampled_matrix(r: int, b: sp.Expr = beta, d: sp.Expr = delta) -> sp.Matrix:
    """Loop matrix on ``(X_k, v_{k-1})`` (``T = 1``: ``alpha = beta``, ``dt = delta``)."""
    Ad, Bd = chain_discretisation(r, d)
    g = -d * b * _gain_row(r)                 # v_k = (1 - d b) v_{k-1} + g X_k (+ the reference)
    cv = 1 - d * b
    M = sp.zeros(r + 1, r + 1)
    M[:r, :r] = Ad + Bd * g
    M[:r, r] = Bd * cv
    M[r, :r] = g
    M[r, r] = cv
    return M


def snrc_sampled_matrix(r: int, d: sp.Expr = delta) -> sp.Matrix:
    """Loop matrix on ``X_k`` of the SNRC step (``T = 1``)."""
    Ad, Bd = chain_discretisation(r, d)
    return Ad - Bd * _gain_row(r)


def characteristic_poly(M: sp.Matrix) -> sp.Poly:
    """``det(z I - M)`` as a polynomial in ``z`` (Berkowitz: division-free, exact)."""
    return sp.Poly(M.charpoly(z).as_expr(), z)


def bilinear(p: sp.Poly) -> sp.Poly:
    """``q(w) = (1 - w)^n p((1 + w)/(1 - w))``: Schur ``p`` <=> Hurwitz ``q`` of degree ``n``."""
    n = p.degree()
    coeffs = p.all_coeffs()[::-1]               # a_0 .. a_n
    q = sum(c * (1 + w) ** k * (1 - w) ** (n - k) for k, c in enumerate(coeffs))
    return sp.Poly(sp.expand(q), w)


def _schur(p: sp.Poly) -> bool:
    """Every root of a numeric polynomial strictly inside the unit circle (exact Routh on ``q``)."""
    q = bilinear(p)
    if q.degree() < p.degree():                 # a root at z = -1
        return False
    return bool(is_hurwitz(q.as_expr(), w))


@dataclass(frozen=True)
class SampledChannel:
    """Exact sampled-data facts of one channel of order ``r`` at ``delta = dt / T``.

    Attributes
    ----------
    r : int
    delta : sympy.Rational
    dnrc_poly : sympy.Poly
        ``det(zI - M)`` of the DNRC loop, coefficients polynomial in ``beta``.
    dnrc_bilinear : sympy.Poly
        Its bilinear transform in ``w``.
    conditions : tuple
        Routh-Hurwitz conditions of the transform in ``beta`` (``beta > 0``).
    stable_set : sympy.Set
        Exact set of ``beta > 0`` for which the sampled DNRC loop is Schur stable.
    snrc_poly : sympy.Poly
        The SNRC loop's characteristic polynomial (numeric).
    snrc_stable : bool
        The sampled SNRC loop is Schur stable at this ``delta``.
    """

    r: int
    delta: sp.Rational
    dnrc_poly: sp.Poly
    dnrc_bilinear: sp.Poly
    conditions: tuple
    stable_set: sp.Set
    snrc_poly: sp.Poly
    snrc_stable: bool

    @property
    def intervals(self) -> list:
        """The stable beta intervals (exact ends)."""
        return set_intervals(self.stable_set)

    @property
    def limits(self) -> tuple[float, float] | None:
        """``(lower, upper)`` of the stable beta set as floats (its hull); None when empty."""
        ivals = self.intervals
        if not ivals:
            return None
        return float(sp.N(ivals[0].inf, 20)), float(sp.N(ivals[-1].sup, 20))

    def alpha_limits(self, horizon: float) -> tuple[float, float] | None:
        """The same in ``alpha = beta / T``."""
        lim = self.limits
        return None if lim is None else (lim[0] / horizon, lim[1] / horizon)

    def contains(self, beta_value) -> bool:
        b = exact_ratio(beta_value)
        return any(bool(iv.contains(b)) for iv in self.intervals)


@lru_cache(maxsize=256)
def analyse_sampled(r: int, delta_value) -> SampledChannel:
    """The sampled DNRC stable set in ``beta`` and the SNRC verdict at ``delta = dt/T`` (exact rational)."""
    if int(r) != r or r < 1:
        raise ValueError(f"the order must be a positive integer, not {r!r}")
    d = exact_ratio(delta_value)
    if not d > 0:
        raise ValueError(f"delta = dt/T must be positive, not {delta_value!r}")
    p = characteristic_poly(dnrc_sampled_matrix(int(r), beta, d))
    q = bilinear(p)
    conds = hurwitz_conditions(routh_table(q.as_expr(), w), w, [beta > 0])
    # the leading coefficient (-1)^n p(-1) may vanish at isolated beta: condition_set cuts there, since
    # hurwitz_conditions divides the first column by it (a root at z = -1 is not Schur)
    stable = condition_set(conds, beta, sp.Interval.open(0, sp.oo))
    ps = characteristic_poly(snrc_sampled_matrix(int(r), d))
    return SampledChannel(int(r), d, p, q, conds, stable, ps, _schur(ps))


def dnrc_sampled_stable(r: int, beta_value, delta_value) -> bool:
    """The sampled DNRC loop at one point ``(beta, delta)``, decided exactly (rational arithmetic)."""
    b, d = exact_ratio(beta_value), exact_ratio(delta_value)
    return _schur(characteristic_poly(dnrc_sampled_matrix(int(r), b, d)))


def snrc_sampled_stable(r: int, delta_value) -> bool:
    return _schur(characteristic_poly(snrc_sampled_matrix(int(r), exact_ratio(delta_value))))


@lru_cache(maxsize=16)
def snrc_delta_set(r: int) -> sp.Set:
    """Exact set of ``delta = dt/T > 0`` for which the sampled SNRC loop of order ``r`` is Schur stable."""
    p = characteristic_poly(snrc_sampled_matrix(int(r), delta))
    q = bilinear(p)
    conds = hurwitz_conditions(routh_table(q.as_expr(), w), w, [delta > 0])
    return condition_set(conds, delta, sp.Interval.open(0, sp.oo))
