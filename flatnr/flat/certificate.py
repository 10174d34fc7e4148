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


import casadi
import numpy as np
import sympy

from flatnr.core.casadi_bridge import to_casadi
from flatnr.core.jets import jet, split_jet
from flatnr.core.region import sample_region
from flatnr.core.plant import prolongation
from flatnr.core.timeout import SAFETY_SECONDS, attempt
from flatnr.flat.transform import Certificate, Residual, angle_variables, flag_derivative

TOLERANCE = 1e-10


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
        # one symbol per radicand, whatever its printed form: (a + b)**2 + c and a**2 + 2*a*b + ... agree
        base = self.reduce(base)  # normal form modulo the relations known so far (trig included)
        # sqrt(m**2 * X) = m * sqrt(X) for positive factors, so both forms share sqrt(X)
        content, rest = [], []
        for factor in sympy.Mul.make_args(sympy.factor_terms(base)):
            (content if factor.is_positive else rest).append(factor)
        if content and rest:
            outer = self.conv(sympy.sqrt(sympy.Mul(*content)))
            return outer * self._root(sympy.expand(sympy.Mul(*rest)))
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
    numerator, _ = sympy.fraction(sympy.together(alg.conv(expr)))
    for _ in range(4):
        reduced = alg.reduce(numerator)
        if reduced == 0:
            return True
        # lowering powers can leave rational sub-terms (parameters in denominators, ...);
        # bring them over one denominator again and reduce the new numerator
        numerator, _ = sympy.fraction(sympy.cancel(sympy.together(reduced)))
    return False


def prove_zero(expr: sympy.Expr, seconds: float = 3 * SAFETY_SECONDS) -> str:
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
    """(family, name, expr) of the residuals to prove for a closed-form transform.

    The level-0 residuals h(phi(flag)) - y of (a) and the dynamics residuals (b).
    The higher levels of (a) follow from them by the chain rule, because the
    input-derivative maps are defined as d^k/dt^k psi along the flag
    (d/dt h(phi) = h_x(phi) d/dt phi = h_x(phi) f(phi, psi), and so on); they are
    checked numerically (numeric_check).
    """
    model = t.model
    sub = dict(zip(model.x, t.state_map))
    sub.update(zip(model.u, t.input_map))
    out = []
    for c in t.channels:
        out.append(("forward", _flag_name(c.flag[0]), c.forward[0].xreplace(sub) - c.flag[0]))
    D = flag_derivative(t.channels)
    for x, phi, f in zip(model.x, t.state_map, model.dynamics):
        out.append(("dynamics", f"d/dt {x}", D(phi) - f.xreplace(sub)))
    return out


def _flag_name(sym: sympy.Symbol) -> str:
    base, k = split_jet(sym)
    return base + "'" * k if k <= 3 else f"{base}^({k})"


# --- numeric -----------------------------------------------------------------------------------

def _rel(err: np.ndarray, ref: np.ndarray) -> float:
    if err.size == 0:
        return 0.0
    value = np.abs(err) / np.maximum(1.0, np.abs(ref))
    return float(np.max(np.where(np.isfinite(value), value, np.inf)))


def _wrap_angles(t, err):
    angles = angle_variables(t.model)
    for i, s in enumerate(t.model.x + t.model.u):
        if s in angles:
            err[i] = (err[i] + np.pi) % (2 * np.pi) - np.pi
    return err


class _NumericMaps:
    """CasADi graphs of the forward map (to any flag order) and of the reverse map.

    Everything numeric runs on CasADi (sympy's lambdify of the large maps took
    most of the check's time); derivatives along the plant and along the flag
    are ``jtimes`` on those graphs, so input-derivative maps need no symbolic work.
    """

    def __init__(self, t, extra: int):
        model = t.model
        values = model.parameter_values
        top = max(c.order for c in t.channels) + extra
        pro = prolongation(model, top)
        self.x, self.jets, f, z, zdot = pro.x, list(pro.jets), pro.f, pro.z, pro.zdot
        self.levels = []          # per channel: list of SX flag entries up to r_i + extra
        for c in t.channels:
            chain = pro.translate(c.forward)
            for _ in range(extra):
                chain.append(casadi.jtimes(chain[-1], z, zdot))
            self.levels.append(chain)
        self.xu_in = casadi.vertcat(self.x, *self.jets)
        self.flag_fn = casadi.Function("flag", [self.xu_in], [casadi.vertcat(*[e for ch in self.levels for e in ch])])
        # reverse map in flag symbols (with entries up to r_i + extra)
        self.y = [[casadi.SX.sym(f"y{i}_{k}") for k in range(c.order + extra + 1)] for i, c in enumerate(t.channels)]
        ybind = {}
        for c, ys in zip(t.channels, self.y):
            for k, sym in enumerate(ys):
                ybind[jet(c.output.name, k) if k else c.flag[0]] = sym
        self.yvec = casadi.vertcat(*[e for ys in self.y for e in ys])
        yshift = casadi.vertcat(*[e for ys in self.y for e in ys[1:] + [casadi.SX(0)]])
        self.phi = casadi.vertcat(*to_casadi([e.subs(values) for e in t.state_map], ybind))
        self.psi = casadi.vertcat(*to_casadi([e.subs(values) for e in t.input_map], ybind))
        self.D = lambda e: casadi.jtimes(e, self.yvec, yshift)
        jets_num = [self.psi]
        for _ in range(top):
            jets_num.append(self.D(jets_num[-1]))
        # forward(reverse(y)): substitute x = phi(y), u^(k) = D^k psi(y) into the forward chains
        subst = casadi.Function("fwd", [self.xu_in], [casadi.vertcat(*[e for ch in self.levels for e in ch])])
        rev_xu = casadi.vertcat(self.phi, *jets_num)
        self.fr_fn = casadi.Function("fr", [self.yvec], [subst(rev_xu) - self.yvec])
        self.rev_fn = casadi.Function("rev", [self.yvec], [casadi.vertcat(self.phi, self.psi)])
        fbind = casadi.Function("f", [self.xu_in], [f])
        self.dyn_fn = casadi.Function("dyn", [self.yvec], [self.D(self.phi) - fbind(rev_xu)])
        self.order_mask = np.array([k <= c.order for c, ys in zip(t.channels, self.y) for k in range(len(ys))])
        self.top = top


def numeric_check(t, points: int = 1000, seed: int = 0):
    """(reverse error, forward error, dynamics error) at ``points`` samples of the operating region."""
    model = t.model
    rng = np.random.default_rng(seed + 7)
    sample = sample_region(model, points, rng)
    if not t.closed_form:
        return _numeric_only(t, sample, rng, points)
    extra = 1 + max((split_jet(s)[1] for s in t.input_jets), default=0)
    maps = _NumericMaps(t, extra)
    xu = np.vstack([np.array([sample[s] for s in model.x]), np.array([sample[s] for s in model.u]),
                    rng.uniform(-1.0, 1.0, (model.m * maps.top, points))])
    flags = np.array(maps.flag_fn.map(points)(xu))
    truth = xu[: model.n + model.m]
    got = np.array(maps.rev_fn.map(points)(flags))
    reverse_error = _rel(_wrap_angles(t, got - truth), truth)
    fr = np.array(maps.fr_fn.map(points)(flags))[maps.order_mask]
    forward_error = _rel(fr, flags[maps.order_mask])
    dyn = np.array(maps.dyn_fn.map(points)(flags))
    dynamics_error = _rel(dyn, np.max(np.abs(flags), axis=0)[None, :] + 0 * dyn)
    return reverse_error, forward_error, dynamics_error


def _numeric_only(t, sample, rng, points):
    model = t.model
    jets = t.input_jets
    values = model.parameter_values
    syms = list(model.x) + list(model.u) + list(jets)
    vec = casadi.SX.sym("z", len(syms))
    bind = {s: vec[i] for i, s in enumerate(syms)}
    fwd = casadi.Function("fwd", [vec], [casadi.vertcat(*to_casadi(
        [e.subs(values) for c in t.channels for e in c.forward], bind))])
    z = np.vstack([np.array([sample[s] for s in model.x + model.u]), rng.uniform(-1.0, 1.0, (len(jets), points))])
    flags = np.array(fwd.map(points)(z))
    solved, residual = t.numeric.solve_batch(flags.T)
    truth = z[: model.n + model.m]
    reverse_error = _rel(_wrap_angles(t, solved.T - truth), truth)
    return reverse_error, _rel(residual, flags.T), 0.0


def certify_transform(t, points: int = 1000, seed: int = 0, seconds: float = 3 * SAFETY_SECONDS) -> Certificate:
    """Run the numeric check and, for closed forms, prove the residuals symbolically."""
    reverse_error, forward_error, dynamics_error = numeric_check(t, points, seed)
    residuals = []
    if t.closed_form:
        for family, name, expr in residual_expressions(t):
            method = prove_zero(expr, seconds)
            residuals.append(Residual(f"{family}: {name}", method != "unproven", method))
        symbolic = all(r.proven for r in residuals)
    else:
        symbolic = None
    return Certificate(tuple(residuals), points, reverse_error, forward_error, dynamics_error,
                       TOLERANCE, symbolic)
