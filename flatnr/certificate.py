"""Certificates of an endogenous transformation: symbolic proof and numeric check.

Symbolic (closed-form maps only): two families of residuals must be zero
identically in the flag,
    (a) forward(reverse(flag)) - flag                       (the maps are inverse)
    (b) d/dt phi(flag) - f(phi(flag), psi(flag))            (the dynamics hold)
Each residual is proved zero by an exact algebraic normal form: every square
root sqrt(b) becomes a symbol s with s**2 = b, every sin/cos of a flag entry a
pair (S, C) with S**2 + C**2 = 1; the numerator of the residual is reduced by
these relations (their leading terms are coprime, so the reduction is a normal
form and zero means proven). sympy.simplify is the fallback, under a time limit.

Numeric: at random points of the operating region, reverse(forward(x, u)) = (x, u)
(which also checks the branches chosen), (a) and (b) hold to 1e-10 (relative to
the size of the values).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy

from .jets import split_jet
from .region import parameter_point, sample_region
from .timeout import attempt

TOLERANCE = 1e-10


@dataclass(frozen=True)
class Residual:
    """One symbolic identity of the certificate."""

    name: str
    proven: bool | None       # None: not attempted (no closed form)
    method: str               # "exact", "algebraic", "simplify" or "unproven"
    numeric_max: float


@dataclass(frozen=True)
class Certificate:
    """Evidence that the transformation is right.

    ``ok`` requires every numeric error below ``tolerance`` and, for closed
    forms, every symbolic residual proven zero.
    """

    residuals: tuple[Residual, ...]
    points: int
    reverse_error: float        # max |reverse(forward(x,u)) - (x,u)|, relative
    forward_error: float        # max over residuals (a)
    dynamics_error: float       # max over residuals (b)
    tolerance: float
    symbolic: bool | None       # None when the reverse map is numeric

    @property
    def numeric_ok(self) -> bool:
        errs = (self.reverse_error, self.forward_error, self.dynamics_error)
        return all(np.isfinite(e) and e < self.tolerance for e in errs)

    @property
    def ok(self) -> bool:
        return self.numeric_ok and self.symbolic is not False


# --- symbolic -----------------------------------------------------------------------------

class _Algebraic:
    """Conversion of an expression to a polynomial in radical and trig symbols with relations."""

    def __init__(self):
        self.roots: dict[sympy.Expr, sympy.Symbol] = {}
        self.square: dict[sympy.Symbol, sympy.Expr] = {}
        self.trig: dict[sympy.Expr, tuple[sympy.Symbol, sympy.Symbol]] = {}
        self.opaque: dict[sympy.Expr, sympy.Symbol] = {}
        self.memo: dict = {}

    def conv(self, e: sympy.Expr) -> sympy.Expr:
        if e in self.memo:
            return self.memo[e]
        out = self._conv(e)
        self.memo[e] = out
        return out

    def _conv(self, e):
        if e.is_Atom:
            return e
        if e.is_Pow:
            base, ex = self.conv(e.base), e.exp
            if ex.is_Integer:
                return base ** ex
            if ex.is_Rational and ex.q == 2:
                return self._root(base) ** ex.p
            return self._opaque(sympy.Pow(base, self.conv(ex), evaluate=False))
        if isinstance(e, (sympy.sin, sympy.cos, sympy.tan)):
            arg = self.conv(e.args[0])
            if arg not in self.trig:
                self.trig[arg] = (sympy.Dummy("S"), sympy.Dummy("C"))
            S, C = self.trig[arg]
            return {sympy.sin: S, sympy.cos: C, sympy.tan: S / C}[type(e)]
        if e.is_Add or e.is_Mul:
            return e.func(*[self.conv(a) for a in e.args])
        return self._opaque(e.func(*[self.conv(a) for a in e.args]))

    def _root(self, base):
        if base not in self.roots:
            s = sympy.Dummy("r")
            self.roots[base] = s
            self.square[s] = base
        return self.roots[base]

    def _opaque(self, e):
        if e not in self.opaque:
            self.opaque[e] = sympy.Dummy("q")
        return self.opaque[e]

    def reduce(self, poly_expr: sympy.Expr) -> sympy.Expr:
        trig_c = {C: S for S, C in self.trig.values()}

        def lower(p):
            if p.is_Pow and p.exp.is_Integer and p.exp >= 2:
                if p.base in self.square:
                    return p.base ** (p.exp % 2) * self.square[p.base] ** (p.exp // 2)
                if p.base in trig_c:
                    return p.base ** (p.exp % 2) * (1 - trig_c[p.base] ** 2) ** (p.exp // 2)
            return p
        current = sympy.expand(poly_expr)
        for _ in range(50):
            nxt = sympy.expand(current.replace(lambda p: p.is_Pow and (p.base in self.square or p.base in trig_c)
                                               and p.exp.is_Integer and p.exp >= 2, lower))
            if nxt == current:
                return current
            current = nxt
        return current


def _algebraic_zero(expr: sympy.Expr) -> bool:
    expr = sympy.expand_trig(expr)
    alg = _Algebraic()
    converted = alg.conv(expr)
    numerator, _ = sympy.fraction(sympy.together(converted))
    return alg.reduce(numerator) == 0


def prove_zero(expr: sympy.Expr, seconds: float = 5.0) -> str:
    """How ``expr`` was proved identically zero: 'exact', 'algebraic', 'simplify' or 'unproven'."""
    if expr == 0:
        return "exact"
    if attempt(seconds, _algebraic_zero, expr, default=False):
        return "algebraic"
    simplified = attempt(seconds, sympy.simplify, expr, default=None)
    if simplified is not None and simplified == 0:
        return "simplify"
    return "unproven"


# --- residual expressions --------------------------------------------------------------------

def residual_expressions(t) -> list[tuple[str, str, sympy.Expr]]:
    """(family, name, expr) of the symbolic residuals (a) and (b) of a closed-form transform."""
    model = t.model
    sub = dict(zip(model.x, t.state_map))
    sub.update(zip(model.u, t.input_map))
    sub.update(t.jet_maps)
    out = []
    for c in t.channels:
        for k, (sym, fwd) in enumerate(zip(c.flag, c.forward)):
            out.append(("forward", _flag_name(sym), fwd.xreplace(sub) - sym))
    from .flatness import flag_derivative
    D = flag_derivative(t.channels)
    for x, phi, f in zip(model.x, t.state_map, model.dynamics):
        out.append(("dynamics", f"d/dt {x}", D(phi) - f.xreplace(sub)))
    return out


def _flag_name(sym: sympy.Symbol) -> str:
    base, k = split_jet(sym)
    return base + "'" * k if k <= 3 else f"{base}^({k})"


# --- numeric -----------------------------------------------------------------------------------

def _lambdify(symbols, exprs):
    return sympy.lambdify(list(symbols), list(exprs), modules="numpy", cse=True)


def _eval(fn, args, n):
    with np.errstate(all="ignore"):
        vals = fn(*args)
    return np.array([np.broadcast_to(np.asarray(v, dtype=float), (n,)) for v in vals])


def _rel(err: np.ndarray, ref: np.ndarray) -> float:
    if err.size == 0:
        return 0.0
    value = np.abs(err) / np.maximum(1.0, np.abs(ref))
    return float(np.max(np.where(np.isfinite(value), value, np.inf)))


def numeric_check(t, points: int = 1000, seed: int = 0):
    """(reverse error, per-residual numeric maxima) at ``points`` region samples."""
    model = t.model
    rng = np.random.default_rng(seed + 7)
    jets = t.input_jets
    sample = sample_region(model, points, rng, jets=jets)
    params = parameter_point(model)
    psyms = list(params)
    pvals = [np.full(points, params[s]) for s in psyms]
    xu = list(model.x) + list(model.u) + list(jets)
    flags = [s for c in t.channels for s in c.flag]
    fwd = _lambdify(xu + psyms, [e for c in t.channels for e in c.forward])
    flag_vals = _eval(fwd, [sample[s] for s in xu] + pvals, points)
    fvals = dict(zip(flags, flag_vals))
    truth = np.array([sample[s] for s in model.x + model.u])
    if t.closed_form:
        rev = _lambdify(flags + psyms, list(t.state_map) + list(t.input_map))
        got = _eval(rev, [fvals[s] for s in flags] + pvals, points)
    residual_max = {}
    if not t.closed_form:
        solved, newton_residual = t.numeric.solve_batch(flag_vals.T)
        got = solved.T
        residual_max[("forward", "Newton residual")] = _rel(newton_residual, flag_vals.T)
    err = got - truth
    reverse_error = _rel(_wrap_angles(t, err), truth)
    if t.closed_form:
        ext = [s for s in t.extended_flag_symbols if s not in fvals]
        ext_vals = _extended_flags(t, ext, sample, xu, psyms, pvals, points)
        fvals.update(ext_vals)
        allflags = flags + ext
        for family, name, expr in residual_expressions(t):
            fn = _lambdify(allflags + psyms, [expr])
            val = _eval(fn, [fvals[s] for s in allflags] + pvals, points)[0]
            residual_max[(family, name)] = _rel(val, np.zeros_like(val) + np.max(np.abs(flag_vals), axis=0))
    return reverse_error, residual_max


def _wrap_angles(t, err):
    from .flatness import _angles
    angles = _angles(t.model)
    for i, s in enumerate(t.model.x + t.model.u):
        if s in angles:
            err[i] = (err[i] + np.pi) % (2 * np.pi) - np.pi
    return err


def _extended_flags(t, ext, sample, xu, psyms, pvals, points):
    """Values of flag entries above r_i (used by some jet maps), from the forward map."""
    if not ext:
        return {}
    from .jets import derivative_map, jet, total_derivative
    model = t.model
    top = max(split_jet(s)[1] for s in ext) + 1
    dmap = derivative_map(model.x, model.dynamics, model.u, top)
    out = {}
    for c in t.channels:
        current = c.forward[-1]
        k = c.order
        while jet(c.output.name, k + 1) in ext:
            current = total_derivative(current, dmap)
            k += 1
            syms = sorted(current.free_symbols, key=str)
            missing = [s for s in syms if s not in sample and s not in psyms]
            for s in missing:  # input derivatives above those sampled: any value is consistent
                sample[s] = np.random.default_rng(k).uniform(-1.0, 1.0, points)
            fn = _lambdify(syms, [current])
            args = [sample[s] if s in sample else pvals[psyms.index(s)] for s in syms]
            out[jet(c.output.name, k)] = _eval(fn, args, points)[0]
    return out


def certify_transform(t, points: int = 1000, seed: int = 0, seconds: float = 5.0) -> Certificate:
    """Run the numeric check and, for closed forms, prove every residual symbolically."""
    reverse_error, residual_max = numeric_check(t, points, seed)
    residuals = []
    if t.closed_form:
        for family, name, expr in residual_expressions(t):
            method = prove_zero(expr, seconds)
            residuals.append(Residual(f"{family}: {name}", method != "unproven", method,
                                      residual_max.get((family, name), float("nan"))))
        symbolic = all(r.proven for r in residuals)
    else:
        symbolic = None
        residuals.append(Residual("forward: Newton residual", None, "unproven",
                                  residual_max[("forward", "Newton residual")]))
    fwd = [r.numeric_max for r in residuals if r.name.startswith("forward")]
    dyn = [r.numeric_max for r in residuals if r.name.startswith("dynamics")]
    return Certificate(tuple(residuals), points, reverse_error, max(fwd, default=0.0), max(dyn, default=0.0),
                       TOLERANCE, symbolic)
