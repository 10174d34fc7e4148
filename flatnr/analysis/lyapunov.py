"""Lyapunov certificate of the feedforward NR law and the asymptotic error bound.

Feedforward law (DESIGN.md 1.2), with ``e = r(t+T) - g(x, u)``:

    u' = (dg/du)^-1 [ alpha e + r'(t+T) - (dg/dx) f(x, u) ]

Under perfect prediction ``e' = r'(t+T) - g_x f - g_u u' = -alpha e``, so
``V = |e|^2 / 2`` has ``V' = -2 alpha V``.  :func:`lyapunov_certificate`
checks this twice, in ways that can fail:

* symbolically, in the model's dimensions with generic ``f`` and a generic
  predictor (``f`` and the Jacobians of ``g`` at the point are free symbols):
  ``det(g_u) (V' + 2 alpha V)`` with the law substituted through the
  adjugate expands to zero;
* numerically, for the configured predictor (RK4 or Euler, AD Jacobians)
  through the very CasADi rate function the controller uses, at random points
  of the operating region.

:func:`error_bound` evaluates ``limsup |r - y| <= nu1 + nu2 / alpha`` for the
plain predictor law: ``nu1`` is the largest prediction error
``|h(x(t+T)) - g(x, u)|`` over sampled region points whose held-input
trajectory ends inside the region (true ``x(t+T)`` by CVODES), ``nu2`` the largest output rate ``|h_x f|`` in the region (a bound on
``|r'|`` for any reference the plant can follow there).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import sympy

from flatnr.control.laws import Law, predictor_function, predictor_law
from flatnr.core.plant import plant_of, plant_step
from flatnr.core.model import Model
from flatnr.core.region import region_test, sample_region
from flatnr.core.timeout import time_limit

__all__ = ["LyapunovCertificate", "ErrorBound", "lyapunov_certificate", "error_bound"]

#: points where dg/du is this ill-conditioned are skipped (the law is not defined there)
MAX_COND = 1e6


@dataclass(frozen=True)
class LyapunovCertificate:
    """``V' = -2 alpha V`` for the feedforward law, checked symbolically and numerically."""

    statement: str
    symbolic: bool | None          # None: not attempted / timed out
    symbolic_note: str
    numeric_max_residual: float    # max |e' + alpha e| / ((1 + |alpha e| + |r'|) cond(g_u))
    points: int
    tolerance: float

    @property
    def proved(self) -> bool:
        return bool(self.symbolic) and self.numeric_max_residual <= self.tolerance


@dataclass(frozen=True)
class ErrorBound:
    """``limsup |r - y| <= nu1 + nu2 / alpha`` evaluated from samples."""

    nu1: float
    nu2: float
    alpha: float
    points: int                    # sampled points whose prediction stays in the region

    @property
    def bound(self) -> float:
        return self.nu1 + self.nu2 / self.alpha


def _symbolic_check(model: Model, timeout: float, gain=1) -> tuple[bool | None, str]:
    """``V' + 2 alpha V == 0`` for generic ``f`` and a generic predictor at a point, in the model's dimensions.

    ``g``'s Jacobians are generic symbols ``gu_ij``, ``gx_ij`` (any predictor
    with an invertible ``dg/du``; perfect prediction means ``g`` is the exact
    flow, whose Jacobians have no closed form), ``e`` generic, ``u'`` the law
    by the adjugate; ``det(g_u) (V' + 2 alpha V)`` must expand to zero.
    """
    n, m = model.n, model.m
    a = sympy.Symbol("alpha", positive=True)
    Gu = sympy.Matrix(m, m, lambda i, j: sympy.Symbol(f"gu_{i}{j}", real=True))
    Gx = sympy.Matrix(m, n, lambda i, j: sympy.Symbol(f"gx_{i}{j}", real=True))
    e = sympy.Matrix(sympy.symbols(f"e0:{m}", real=True))
    rd = sympy.Matrix(sympy.symbols(f"rT_d0:{m}", real=True))
    # the identity is linear in f: generic entries f_i prove it for every vector field (and keep
    # the expansion polynomial and small; the model's f with trig functions makes it ~10x slower)
    f = sympy.Matrix(sympy.symbols(f"f0:{n}", real=True))
    try:
        with time_limit(timeout):
            # the law's u' = adj(g_u) rhs / det(g_u); everything is multiplied by det(g_u)
            # so the identity is polynomial and expand() decides it
            det = Gu.det(method="berkowitz")
            rhs = gain * a * e + rd - Gx * f            # gain != 1 only in the test that it can fail
            w_det = Gu.adjugate() * rhs
            e_dot_det = det * (rd - Gx * f) - Gu * w_det     # det * (r'(t+T) - g_x x' - g_u u')
            residual_det = (e.T * e_dot_det)[0] + a * det * (e.T * e)[0]   # det * (V' + 2 alpha V)
            ok = sympy.expand(residual_det) == 0
    except Exception as exc:                             # timeout
        return None, f"symbolic check not completed ({type(exc).__name__})"
    return ok, (f"proved for any predictor with invertible dg/du and any f ({n} states, {m} inputs)"
                if ok else "FAILED: V' + 2 alpha V does not cancel to zero")


def lyapunov_certificate(model: Model, points: int = 200, seed: int = 0, timeout: float = 20.0,
                         tolerance: float = 1e-10) -> LyapunovCertificate:
    """Check ``V' = -2 alpha V`` for the feedforward law (see module doc)."""
    sym_ok, note = _symbolic_check(model, timeout)
    law = predictor_law(model, feedforward=True)
    pred = predictor_function(model, model.controller.predictor.method, model.controller.predictor.steps)
    f_fun = plant_of(model).f_function
    rng = np.random.default_rng(seed)
    pts = sample_region(model, points, rng)
    p = law.defaults["p"]
    T = law.defaults["T"]
    worst, skipped = 0.0, 0
    m = model.m
    for i in range(points):
        x = np.array([pts[s][i] for s in model.x])
        u = np.array([pts[s][i] for s in model.u])
        a = rng.uniform(0.5, 50.0, m)
        g, Gu, Gx = (np.array(v) for v in pred(x, u, p, T))
        if np.linalg.cond(Gu) > MAX_COND:
            skipped += 1
            continue
        r = g.ravel() + rng.normal(0, 0.1, m)
        rd = rng.normal(0, 1.0, m)
        rate = np.array(law.rate(u, x, np.concatenate([r, rd]), p, a, T)).ravel()
        e = r - g.ravel()
        e_dot = rd - Gx @ np.array(f_fun(x, u, p)).ravel() - Gu @ rate
        scale = (1 + np.linalg.norm(a * e) + np.linalg.norm(rd)) * np.linalg.cond(Gu)
        res = np.linalg.norm(e_dot + a * e) / scale   # relative to what a backward-stable solve achieves
        worst = max(worst, float(res))
    return LyapunovCertificate("V = |r(t+T) - g|^2/2 satisfies dV/dt = -2 alpha V (perfect prediction)",
                               sym_ok, note, worst, points - skipped, tolerance)


def error_bound(law: Law, points: int = 200, seed: int = 0, alpha: float | None = None) -> ErrorBound:
    """``nu1``, ``nu2`` and ``nu1 + nu2 / alpha`` for a predictor law (see module doc)."""
    model = law.model
    if law.kind not in ("predictor", "predictor_ff"):
        raise ValueError("the error bound is stated for the predictor laws")
    cfg = model.controller.predictor
    pred = predictor_function(model, cfg.method, cfg.steps)
    T, p = law.defaults["T"], law.defaults["p"]
    exact = plant_step(model, T)
    xs, us, ps, f, h = plant_of(model).graphs(model.outputs)
    h_fun = ca.Function("h", [xs, ps], [h])
    rate = ca.Function("ydot", [xs, us, ps], [ca.jacobian(h, xs) @ f])
    pts = sample_region(model, points, np.random.default_rng(seed))
    nu1 = nu2 = 0.0
    used = 0
    inside = region_test(model)
    for i in range(points):
        x = np.array([pts[s][i] for s in model.x])
        u = np.array([pts[s][i] for s in model.u])
        x_end = np.array(exact(x, u, p)).ravel()
        if not inside(*x_end, *u):
            continue                    # the held input leaves the operating region within T
        used += 1
        y_true = np.array(h_fun(x_end, p)).ravel()
        g = np.array(pred(x, u, p, T)[0]).ravel()
        nu1 = max(nu1, float(np.linalg.norm(y_true - g)))
        nu2 = max(nu2, float(np.linalg.norm(np.array(rate(x, u, p)).ravel())))
    a = float(np.min(law.defaults["alpha"])) if alpha is None else float(alpha)
    return ErrorBound(nu1, nu2, a, used)
