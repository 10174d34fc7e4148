"""Closed-form solution of the flag equations for states and inputs.

The flag equations  y_i^(k) = Phi_i^k(x, u, u', ...)  (plus, once a state is
known as x_j = phi_j(flag), the dynamics  d/dt phi_j = f_j(x, u)) are solved by
repeatedly applying four model-independent moves to a pool of equations:

1. linear: a set of k equations affine in the same k unknowns with known
   coefficients (the usual case for positions, velocities and the top inputs);
2. pair: two equations whose unknown parts are A sin(th) and A cos(th) for an
   unknown angle th and a factor A of known sign on the operating region give
   th = atan2(.,.) and the new equation A = +-hypot(.,.) (heading, attitude);
3. monomials: k equations that are linear in k products of unknown-dependent
   factors (T*sin(th)*cos(ph), ...) are solved for those products, which become
   new single-product equations for the other moves;
4. univariate: one equation in one unknown is handed to sympy.solve under a
   time limit; the branch that reproduces the operating region's samples wins.

Every decision (linearity, non-singularity, identities, signs, branches) is
tested numerically at random points; nothing here is trusted on its own: the
certificate (flatnr.flat.certificate) proves the final maps symbolically.
sympy.solve is never run on the whole system (it returns half-angle forms with
artificial singularities and does not finish on the quadrotor).
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import casadi
import numpy as np
import sympy

from flatnr.core.casadi_bridge import to_casadi
from flatnr.core.timeout import SAFETY_SECONDS, attempt

Point = Mapping[sympy.Symbol, float]
TRIG = (sympy.sin, sympy.cos)
_DEBUG = False
PAIR_MAX_OPS = 120


@dataclass(frozen=True)
class FlagProblem:
    """The equations to solve and the data to judge candidate solutions.

    ``equations`` are expressions equal to zero, in the unknowns (states and
    input jets), flag symbols and parameters. ``state_dynamics`` maps each state
    to f_j; ``flag_derivative`` is the total derivative along the flag.
    ``manifold`` are consistent sample points (states, input jets, parameters
    and the flag values they produce); ``generic`` are unrelated random points
    for identity tests.
    """

    equations: tuple[tuple[sympy.Expr, str], ...]
    unknowns: frozenset
    targets: tuple[sympy.Symbol, ...]
    state_dynamics: Mapping[sympy.Symbol, sympy.Expr]
    flag_derivative: Callable[[sympy.Expr], sympy.Expr | None]
    manifold: tuple[Point, ...]
    generic: tuple[Point, ...]
    angles: frozenset = frozenset()


@dataclass(frozen=True)
class Step:
    """One move of the solver, for the derivation log shown to users."""

    move: str
    solved: tuple[str, ...]
    using: tuple[str, ...]


@dataclass(frozen=True)
class FlagSolution:
    solved: Mapping[sympy.Symbol, sympy.Expr]
    steps: tuple[Step, ...]
    complete: bool
    missing: tuple[str, ...]


@dataclass
class _Eq:
    expr: sympy.Expr
    origin: str
    normalized: bool = False


# --- numeric helpers ---------------------------------------------------------------

def _values(expr: sympy.Expr, points: Sequence[Point]) -> np.ndarray:
    """Values of ``expr`` at the points (NaN where undefined), evaluated through CasADi.

    sympy's own evaluation (xreplace + N, or lambdify's printer) dominated the
    solver's run time on the quadrotor; CasADi builds and evaluates the graph in
    microseconds. Values are real: complex intermediate results come out NaN.
    """
    syms = sorted(expr.free_symbols, key=str)
    try:
        vec = casadi.SX.sym("v", len(syms))
        (out,) = to_casadi([expr], {s: vec[i] for i, s in enumerate(syms)})
        fn = casadi.Function("f", [vec], [out])
        args = np.array([[float(pt[s]) for s in syms] for pt in points]).T.reshape(len(syms), len(points))
        with np.errstate(all="ignore"):
            vals = np.array(fn.map(len(points))(args)).ravel()
    except (KeyError, TypeError, ValueError, NotImplementedError, RuntimeError):
        return np.full(len(points), complex("nan"))
    return vals.astype(complex)


def _is_zero(expr: sympy.Expr, points: Sequence[Point]) -> bool:
    """Numerically identically zero at every point (relative to the size of its terms)."""
    if expr == 0:
        return True
    val = _values(expr, points)
    terms = sympy.Add.make_args(expr)
    scale = np.ones(len(points))
    if len(terms) > 1:
        scale = np.maximum(scale, np.abs(_values(sympy.Add(*[sympy.Abs(t) for t in terms]), points)))
    return bool(np.all(np.isfinite(val)) and np.all(np.abs(val) <= 1e-9 * scale))


def nice(expr: sympy.Expr, seconds: float = SAFETY_SECONDS, budget: int = 80, large: int = 250) -> sympy.Expr:
    """The shortest of a few simplifications, bounded by size (and a safety time limit).

    sympy.simplify is only tried up to ``budget`` operations and cancel up to
    ``large``: above those sizes they dominate the run time (seconds per map on
    the PVTOL) without shortening the maps.
    """
    ops = sympy.count_ops(expr)
    candidates = [expr]
    fns = [sympy.factor_terms]
    if ops <= large:
        fns.insert(0, sympy.cancel)
    if ops <= budget:
        fns.append(sympy.simplify)
    for fn in fns:
        out = attempt(seconds, fn, expr)
        if out is not None:
            candidates.append(out)
    return min(candidates, key=lambda e: (sympy.count_ops(e), len(str(e))))


def _wrap(diff: float) -> float:
    return (diff + np.pi) % (2 * np.pi) - np.pi


def _matches(expr: sympy.Expr, target: sympy.Symbol, points: Sequence[Point], angle: bool) -> bool:
    vals = _values(expr, points)
    true = np.array([float(pt[target]) for pt in points])
    if not np.all(np.isfinite(vals)) or np.any(np.abs(vals.imag) > 1e-9):
        return False
    diff = vals.real - true
    if angle:
        diff = _wrap(diff)
    return bool(np.all(np.abs(diff) <= 1e-7 * np.maximum(1.0, np.abs(true))))


# --- the solver -------------------------------------------------------------------------

class _Work:
    """Mutable working state of one solve (kept private; the API is solve_flag())."""

    def __init__(self, problem: FlagProblem):
        self.pb = problem
        self.pool = [_Eq(e, o) for e, o in problem.equations]
        self.solved: dict[sympy.Symbol, sympy.Expr] = {}
        self.steps: list[Step] = []
        self.differentiated: set[sympy.Symbol] = set()
        self.failed: set = set()   # (move, equations, ...) already tried without success
        self.linear_cache: dict = {}

    def unknowns(self, expr: sympy.Expr) -> set:
        return (expr.free_symbols & self.pb.unknowns) - set(self.solved)

    def record(self, move: str, assignments: Mapping[sympy.Symbol, sympy.Expr], used: Sequence[_Eq]) -> None:
        for sym, val in assignments.items():
            self.solved[sym] = val
        # keep earlier solutions in terms of the flag only
        sub = dict(assignments)
        for sym in list(self.solved):
            if sym not in sub and self.solved[sym].free_symbols & set(sub):
                self.solved[sym] = self.solved[sym].xreplace(sub)
        self.steps.append(Step(move, tuple(str(s) for s in assignments), tuple(e.origin for e in used)))
        self.pool = [e for e in self.pool if e not in used]
        self.substitute()

    def substitute(self) -> None:
        keep, seen = [], set()
        for eq in self.pool:
            expr = eq.expr.xreplace(self.solved) if eq.expr.free_symbols & set(self.solved) else eq.expr
            if not self.unknowns(expr):
                continue  # now a relation among flag entries only (satisfied identically when flat)
            if expr in seen or -expr in seen:
                continue  # the same equation reached twice (e.g. from the flag and from d/dt of a state)
            seen.add(expr)
            keep.append(_Eq(expr, eq.origin, eq.normalized and expr == eq.expr))
        self.pool = keep

    def add_dynamics_equations(self) -> bool:
        added = False
        for sym, phi in list(self.solved.items()):
            if sym in self.differentiated or sym not in self.pb.state_dynamics:
                continue
            self.differentiated.add(sym)
            dphi = self.pb.flag_derivative(phi)
            if dphi is None:
                continue
            expr = (dphi - self.pb.state_dynamics[sym]).xreplace(self.solved)
            if self.unknowns(expr):
                self.pool.append(_Eq(expr, f"d/dt {sym}"))
                added = True
        self.substitute()
        return added

    def done(self) -> bool:
        return all(t in self.solved for t in self.pb.targets)


def solve_flag(problem: FlagProblem, max_rounds: int = 200) -> FlagSolution:
    """Solve the flag equations for the targets (states and inputs) in closed form."""
    work = _Work(problem)
    work.substitute()
    moves = (_linear, _monomials, _pair, _univariate)
    for _ in range(max_rounds):
        if work.done():
            break
        if any(move(work) for move in moves):
            work.add_dynamics_equations()
            continue
        if not work.add_dynamics_equations():
            break
    missing = tuple(str(t) for t in problem.targets if t not in work.solved)
    if missing and _DEBUG:
        for e in work.pool: print("POOL", e.origin, sympy.count_ops(e.expr), work.unknowns(e.expr), e.expr if sympy.count_ops(e.expr) < 80 else "")
    return FlagSolution(dict(work.solved), tuple(work.steps), not missing, missing)


def _subsets(pool: list[_Eq], key, max_size: int = 4):
    """Subsets of equations whose union of keys has as many members as the subset."""
    keyed = [(eq, key(eq)) for eq in sorted(pool, key=lambda e: sympy.count_ops(e.expr))]
    keyed = [(eq, k) for eq, k in keyed if k and len(k) <= max_size]  # simplest equations first
    for size in range(1, max_size + 1):
        for combo in itertools.combinations(keyed, size):
            union = set().union(*(k for _, k in combo))
            if len(union) == size:
                yield [eq for eq, _ in combo], sorted(union, key=str)


def _nonsingular(matrix: sympy.Matrix, points: Sequence[Point]) -> bool:
    rows, cols = matrix.shape
    vals = np.array([[_values(e, points) if e.free_symbols else np.full(len(points), complex(e))
                      for e in row] for row in matrix.tolist()])          # (rows, cols, points)
    if not np.all(np.isfinite(vals)):
        return False
    for k in range(len(points)):
        sv = np.linalg.svd(vals[:, :, k], compute_uv=False)
        if sv[-1] <= 1e-9 * max(sv[0], 1e-300):
            return False
    return True


def _solve_linear(A: sympy.Matrix, b: sympy.Matrix) -> sympy.Matrix:
    """``A^-1 b`` by the adjugate: ``adj(A) b / det(A)``.

    Why not ``LUsolve``: LU without pivoting divides by ``A[0, 0]`` and then by
    the Schur complements, which may vanish where ``A`` is regular -- the
    quadrotor's body-rate system divides by ``sin(phi)``, zero at hover, and the
    flat map then looked singular at hover.  With the adjugate the only
    denominator is ``det(A)``, which vanishes exactly where the system is
    singular.  The systems here have at most a few unknowns.
    """
    if A.shape == (1, 1):
        return sympy.Matrix([b[0] / A[0, 0]])
    det = nice(A.det(method="berkowitz"))
    return (A.adjugate() * b) / det


def _linear(work: _Work) -> bool:
    """Solve k equations affine in k unknowns with known coefficients."""
    def linear_unknowns(eq: _Eq):
        # pool equations never contain solved unknowns, so the answer per expression is stable
        if eq.expr not in work.linear_cache:
            unk = work.unknowns(eq.expr)
            work.linear_cache[eq.expr] = None if any(work.unknowns(sympy.diff(eq.expr, u)) for u in unk) else unk
        return work.linear_cache[eq.expr]

    for eqs, unk in _subsets(work.pool, linear_unknowns):
        exprs = [e.expr for e in eqs]
        A = sympy.Matrix([[sympy.diff(e, u) for u in unk] for e in exprs])
        if not _nonsingular(A, work.pb.generic[:3]):
            continue
        b = -sympy.Matrix([e.xreplace({u: 0 for u in unk}) for e in exprs])
        sol = _solve_linear(A, b)
        work.record("linear", {u: nice(v) for u, v in zip(unk, sol)}, eqs)
        return True
    return False


def _angles(work: _Work, expr: sympy.Expr) -> set:
    """Unknown angles th that enter ``expr`` only through sin(th) and cos(th)."""
    out = set()
    for th in work.unknowns(expr):
        trig = {a for a in expr.atoms(*TRIG) if a.args[0] == th}
        if not trig:
            continue
        masked = expr.xreplace({a: sympy.Dummy() for a in trig})
        if th not in masked.free_symbols:
            out.add(th)
    return out


def _canonical(expr: sympy.Expr, th: sympy.Symbol):
    """expr as P0(C) + S*P1(C) with S = sin(th), C = cos(th); returns (expr_SC, S, C)."""
    S, C = sympy.Dummy("S"), sympy.Dummy("C")
    e = sympy.expand(sympy.expand_trig(expr).xreplace({sympy.sin(th): S, sympy.cos(th): C}))
    poly = sympy.Poly(e, S)
    out = sympy.Integer(0)
    for (k,), coeff in poly.terms():
        out += coeff * S ** (k % 2) * (1 - C ** 2) ** (k // 2)
    return sympy.expand(out), S, C


def _split_known(expr: sympy.Expr, unknown: set, extra: Sequence[sympy.Symbol]):
    known, rest = [], []
    block = set(unknown) | set(extra)
    for term in sympy.Add.make_args(expr):
        (rest if term.free_symbols & block else known).append(term)
    return sympy.Add(*known), sympy.Add(*rest)


def _pair(work: _Work) -> bool:
    """Peel th = atan2(.,.) from two equations of the form  G1 + A sin th = 0, G2 + A cos th = 0."""
    # an equation of the form G + A*sin(th) is short; the long top-level equations (jerk, ...) never
    # are, and trying them in pairs was most of the quadrotor's solve time
    pool = [e for e in work.pool if work.unknowns(e.expr) and sympy.count_ops(e.expr) <= PAIR_MAX_OPS]
    for e1, e2 in itertools.combinations(pool, 2):
        if work.unknowns(e1.expr) != work.unknowns(e2.expr):
            continue  # the common factor A carries the same unknowns into both equations
        for th in _angles(work, e1.expr) & _angles(work, e2.expr):
            key = ("pair", e1.expr, e2.expr, th)
            if key in work.failed:
                continue
            if _try_pair(work, e1, e2, th):
                return True
            work.failed.add(key)
    return False


def _try_pair(work: _Work, e1: _Eq, e2: _Eq, th: sympy.Symbol) -> bool:
    try:
        c1, S, C = _canonical(e1.expr, th)
        c2, S2, C2 = _canonical(e2.expr, th)
    except sympy.PolynomialError:
        return False  # th also sits in a denominator or under a root: not this pattern
    c2 = c2.xreplace({S2: S, C2: C})
    unk = work.unknowns(e1.expr) | work.unknowns(e2.expr)
    G1, H1 = _split_known(c1, unk, (S, C))
    G2, H2 = _split_known(c2, unk, (S, C))
    if G1 == 0 and G2 == 0:
        return False
    # make each unknown part primitive (T*cos(th)*cos(ph)/m and T*sin(th)*cos(ph) share A = T*cos(ph)
    # only once the known factor 1/m is divided out)
    (G1, H1), (G2, H2) = _primitive(G1, H1, unk | {S, C}), _primitive(G2, H2, unk | {S, C})
    t = sympy.Dummy("t")
    trig = {S: sympy.sin(t), C: sympy.cos(t)}
    generic = [{**pt, t: sympy.Float(np.random.default_rng(i).uniform(-3, 3))} for i, pt in enumerate(work.pb.generic[:4])]
    for orient, sigma in itertools.product((0, 1), (1, -1)):
        # orient 0: H1 = A sin th, H2 = sigma A cos th;  orient 1: H1 = A cos th, H2 = sigma A sin th
        test = H1 * C - sigma * H2 * S if orient == 0 else H1 * S - sigma * H2 * C
        if not _is_zero(test.xreplace(trig), generic):
            continue
        A_sc, S3, C3 = _canonical((H1 * S + sigma * H2 * C if orient == 0 else H1 * C + sigma * H2 * S).xreplace(
            {S: sympy.sin(th), C: sympy.cos(th)}), th)
        A = A_sc.xreplace({S3: sympy.sin(th), C3: sympy.cos(th)})
        signs = np.sign(_values(A, work.pb.manifold).real)
        if signs.size == 0 or np.any(signs == 0) or len(set(signs.tolist())) != 1:
            continue
        sgn = int(signs[0])
        sin_arg, cos_arg = (-G1, -sigma * G2) if orient == 0 else (-sigma * G2, -G1)
        angle = sympy.atan2(sgn * sin_arg, sgn * cos_arg)
        if not _matches(angle, th, work.pb.manifold, angle=True):
            continue
        angle = sympy.atan2(*_drop_positive_common(nice(sgn * sin_arg), nice(sgn * cos_arg)))
        magnitude = sgn * sympy.sqrt(_sum_of_squares(G1, G2))
        used = [e1, e2]
        work.record("pair", {th: angle}, used)
        factor = nice(A).xreplace(work.solved)
        unk = work.unknowns(factor)
        slope = sympy.diff(factor, next(iter(unk))) if len(unk) == 1 else None
        if slope is not None and not work.unknowns(slope):
            # A is c*u + d for one unknown u (the thrust, the speed): solve it from the magnitude as
            # written, before another equation gives it in a longer form
            (u,) = unk
            work.record("pair", {u: nice((magnitude - factor.xreplace({u: 0})) / slope)}, [])
        elif work.unknowns(factor - magnitude):
            work.pool.append(_Eq(factor - magnitude, f"|{e1.origin}, {e2.origin}|"))
        return True
    return False


def _drop_positive_common(a: sympy.Expr, b: sympy.Expr):
    """atan2(m*a, m*b) = atan2(a, b) for a positive common factor m (a mass, a length)."""
    fa, fb = sympy.Mul.make_args(sympy.factor_terms(a)), sympy.Mul.make_args(sympy.factor_terms(b))
    common = [f for f in fa if f.is_positive and f in fb]
    if not common:
        return a, b
    c = sympy.Mul(*common)
    return sympy.factor_terms(a / c), sympy.factor_terms(b / c)


def _primitive(G: sympy.Expr, H: sympy.Expr, unknown: set):
    """Divide G + H = 0 by the known factor common to all terms of H."""
    content, _ = sympy.factor_terms(H).as_independent(*unknown, as_Add=False)
    if content == 0 or content == 1:
        return G, H
    return sympy.expand(G / content), sympy.expand(H / content)


def _sum_of_squares(a: sympy.Expr, b: sympy.Expr) -> sympy.Expr:
    """a**2 + b**2 in its shortest form: as written, or expanded with cos(psi)**2 + sin(psi)**2 = 1
    removed by trigsimp (the quadrotor's thrust m**2 (x''**2 + y''**2) + (z'' + g)**2)."""
    written = a ** 2 + b ** 2
    candidates = [written, nice(written)]
    total = sympy.expand(written)
    if total.has(sympy.cos):
        # cos(a)**2 -> 1 - sin(a)**2 and expand: exact, and much cheaper than trigsimp
        total = sympy.expand(total.replace(
            lambda e: e.is_Pow and isinstance(e.base, sympy.cos) and e.exp.is_Integer and e.exp >= 2,
            lambda e: (1 - sympy.sin(e.base.args[0]) ** 2) ** (e.exp // 2) * e.base ** (e.exp % 2)))
    candidates.append(sympy.factor_terms(total))
    return min(candidates, key=lambda e: (sympy.count_ops(e), len(str(e))))


def _inverse_candidates(eq: sympy.Expr, w: sympy.Symbol) -> list[sympy.Expr]:
    sols = attempt(2 * SAFETY_SECONDS, sympy.solve, eq, w, default=None)
    if not sols:
        return []
    out = []
    for s in sols if isinstance(sols, list) else [sols]:
        if isinstance(s, dict):
            s = s.get(w)
        if s is None or s.has(sympy.I) or s.has(sympy.RootOf) or s.has(sympy.CRootOf):
            continue
        out.append(s)
    return out


def _univariate(work: _Work) -> bool:
    """One equation, one unknown: sympy.solve under a time limit, branch chosen by the samples."""
    for eq in sorted(work.pool, key=lambda e: sympy.count_ops(e.expr)):
        unk = work.unknowns(eq.expr)
        if len(unk) != 1:
            continue
        (w,) = unk
        for cand in _inverse_candidates(eq.expr, w):
            cand = nice(cand)
            if _matches(cand, w, work.pb.manifold, angle=w in work.pb.angles):
                work.record("univariate", {w: cand}, [eq])
                return True
    return False


def _monomial_form(work: _Work, expr: sympy.Expr) -> dict:
    unk = work.unknowns(expr)
    terms: dict = {}
    for term in sympy.Add.make_args(sympy.expand(expr)):
        coeff, mono = term.as_independent(*unk, as_Add=False)
        terms[mono] = terms.get(mono, 0) + coeff
    return terms


def _monomials(work: _Work) -> bool:
    """Solve k equations for k products of unknown-dependent factors."""
    forms = {id(e): _monomial_form(work, e.expr) for e in work.pool if not e.normalized}

    def monos(eq: _Eq):
        form = forms.get(id(eq))
        return {m for m in form if m != 1} if form else None

    for eqs, mons in _subsets([e for e in work.pool if not e.normalized], monos):
        if len(eqs) < 2 or all(len(monos(e)) == 1 for e in eqs):
            continue  # single-product equations are already in the form the other moves take
        A = sympy.Matrix([[forms[id(e)].get(m, 0) for m in mons] for e in eqs])
        if not _nonsingular(A, work.pb.generic[:3]):
            continue
        b = -sympy.Matrix([forms[id(e)].get(1, 0) for e in eqs])
        sol = _solve_linear(A, b)
        work.pool = [e for e in work.pool if e not in eqs]
        for mono, val in zip(mons, sol):
            work.pool.append(_Eq(mono - nice(val), f"[{', '.join(e.origin for e in eqs)}]", normalized=True))
        work.steps.append(Step("monomials", tuple(str(m) for m in mons), tuple(e.origin for e in eqs)))
        return True
    return False
