"""Lyapunov certificate of the feedforward NR law and the asymptotic tracking bound.

Feedforward law (docs/theory.md, "Predictor-based NR"), one speedup per output ``A = diag(alpha_i)``,
``e = r(t+T) - g(x, u)``:

    u' = (dg/du)^-1 [ A e + r'(t+T) - (dg/dx) f(x, u) ]

Under perfect prediction (the exact model: ``g`` is the plant's own flow with
``u`` held) ``e' = r'(t+T) - g_x f - g_u u' = -A e``, so ``V = |e|^2 / 2`` has

    V' = -e^T A e <= -2 min(alpha) V          (equality for a scalar alpha)

:func:`lyapunov_certificate` checks the identity ``V' = -e^T A e`` twice, in
ways that can fail:

* symbolically, in the model's dimensions with generic ``f``, a generic
  predictor (the Jacobians of ``g`` at the point are free symbols) and one
  symbol per ``alpha_i``: ``det(g_u) (V' + e^T A e)`` with the law substituted
  through the adjugate expands to zero; the inequality is then
  ``sum_i (alpha_i - min alpha) e_i^2 >= 0``;
* numerically, for the configured predictor (RK4 or Euler, AD Jacobians)
  through the very CasADi rate function the controller uses, at random points
  of the operating region, with random per-output ``alpha``.

Scope, printed with the certificate: the statement is for the continuous-time
law and an exact model.  The controller steps it by forward Euler
(``u_{k+1} = u_k + dt u'``); to first order in ``dt`` each output's error
then contracts by ``1 - alpha_i dt`` per step, a decrease of ``V`` iff
``0 < alpha_i dt < 2`` for every output (:meth:`LyapunovCertificate.euler_condition`);
the second-order remainder (the curvature of ``g`` along a step) is not
bounded here, so the Euler-stepped decrease is a necessary condition checked
at the chosen point, not a proof.

:func:`tracking_bound` evaluates ``limsup |r - y| <= nu1 + nu2 / min(alpha)``
for the plain predictor law along a closed-loop run: with
``w = r'(t+T) - g_x f`` the law gives ``e' = w - A e``, so
``limsup |e| <= sup |w| / min(alpha) = nu2 / min(alpha)`` (``g_u``
invertible along the run); and ``r(t+T) - y(t+T) = e + (g(x, u) - y(t+T))``,
whose second term is the closed-loop prediction error, ``nu1``.  Both are
taken over the run's second half (the limsup), on samples whose state stays
in the operating region over ``[t, t+T]``; the counts and the exclusions are
reported, and no number is printed when too few samples remain.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sympy

from flatnr.control.laws import Law, predictor_function, predictor_law
from flatnr.core.plant import plant_of
from flatnr.core.model import Model
from flatnr.core.region import region_test, sample_region
from flatnr.core.timeout import time_limit

__all__ = ["LyapunovCertificate", "ErrorBound", "lyapunov_certificate", "tracking_bound", "STATEMENT",
           "ASSUMPTIONS"]

#: points where dg/du is this ill-conditioned are skipped (the law is not defined there)
MAX_COND = 1e6


STATEMENT = ("V = |r(t+T) - g|^2/2 satisfies dV/dt = -e^T diag(alpha) e <= -2 min(alpha) V for the feedforward law")
ASSUMPTIONS = ("continuous-time law, exact model (perfect prediction), dg/du invertible; one alpha per output "
               "(V' = -2 alpha V for a scalar alpha); the Euler-stepped controller: first-order decrease iff "
               "0 < alpha_i dt < 2 for every output (necessary, not proved)")
#: a bound is printed only when at least this many samples of the run's second half are usable
MIN_SAMPLES = 20


@dataclass(frozen=True)
class LyapunovCertificate:
    """``V' = -e^T diag(alpha) e <= -2 min(alpha) V`` for the feedforward law, checked symbolically and numerically."""

    statement: str
    symbolic: bool | None          # None: not attempted / timed out
    symbolic_note: str
    numeric_max_residual: float    # max |e' + A e| / ((1 + |A e| + |r'|) cond(g_u))
    points: int
    tolerance: float
    assumptions: str = ASSUMPTIONS

    @property
    def proved(self) -> bool:
        return bool(self.symbolic) and self.numeric_max_residual <= self.tolerance

    @staticmethod
    def euler_condition(alphas, dt: float) -> bool:
        """First-order decrease of ``V`` under the Euler-stepped law: ``0 < alpha_i dt < 2`` for every output."""
        a = np.atleast_1d(np.asarray(alphas, float)) * float(dt)
        return bool(np.all((a > 0) & (a < 2)))


@dataclass(frozen=True)
class ErrorBound:
    """``limsup |r - y| <= nu1 + nu2 / min(alpha)`` along one closed-loop run, or why it is not computed.

    ``nu1``/``nu2`` are None when fewer than :data:`MIN_SAMPLES` samples are usable (``note`` says why).
    """

    nu1: float | None
    nu2: float | None
    alpha: float
    points: int                    # samples used (second half of the run, inside the region over [t, t+T])
    total: int = 0                 # samples in the second half
    excluded: int = 0              # of those, outside the region or without t + T in the run
    measured: float | None = None  # max |r - y| over the same samples (should not exceed the bound)
    note: str = ""

    @property
    def bound(self) -> float | None:
        return None if self.nu1 is None else self.nu1 + self.nu2 / self.alpha

    @property
    def holds(self) -> bool | None:
        """The measured error is within the bound (None when either is missing)."""
        if self.bound is None or self.measured is None:
            return None
        return self.measured <= self.bound * (1 + 1e-9) + 1e-12


def _symbolic_check(model: Model, timeout: float, gain=1) -> tuple[bool | None, str]:
    """``V' + 2 alpha V == 0`` for generic ``f`` and a generic predictor at a point, in the model's dimensions:
    ``e' = -diag(alpha) e`` identically, hence ``V' = e^T e' = -e^T diag(alpha) e``.

    ``g``'s Jacobians are generic symbols ``gu_ij``, ``gx_ij`` (any predictor
    with an invertible ``dg/du``; perfect prediction means ``g`` is the exact
    flow, whose Jacobians have no closed form), ``e`` generic, ``u'`` the law
    by the adjugate; ``det(g_u) (e' + diag(alpha) e)`` must expand to zero.
    """
    n, m = model.n, model.m
    A = sympy.diag(*sympy.symbols(f"alpha0:{m}", positive=True))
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
            det, adj = _expanded_det_adjugate(Gu)
            rhs = gain * A * e + rd - Gx * f            # gain != 1 only in the test that it can fail
            # expanded stage by stage (g_u adj(g_u) first, from expanded cofactors): expanding the whole
            # product at once built ~20,000 terms before they cancelled (19 s for 5 inputs)
            gu_adj = (Gu * adj).applyfunc(sympy.expand)
            e_dot_det = (det * (rd - Gx * f) - gu_adj * rhs).applyfunc(sympy.expand)  # det (r'(t+T) - g_x x' - g_u u')
            # det * (e' + diag(alpha) e) = 0 entry by entry: the error dynamics themselves, which give
            # V' = e^T e' = -e^T diag(alpha) e (cheaper than the scalar, whose expansion has m times the terms)
            ok = all(sympy.expand(v) == 0 for v in e_dot_det + det * (A * e))
    except Exception as exc:                             # timeout
        return None, f"symbolic check not completed ({type(exc).__name__})"
    return ok, (f"proved for any predictor with invertible dg/du, any f and any alpha_i > 0 ({n} states, "
                f"{m} inputs)" if ok else "FAILED: V' + e^T diag(alpha) e does not cancel to zero")


def _expanded_det_adjugate(M: sympy.Matrix) -> tuple[sympy.Expr, sympy.Matrix]:
    """``det(M)`` and ``adj(M)`` of a matrix of distinct symbols as expanded polynomials, by Laplace
    expansion with every minor computed once (``2^m`` minors instead of sympy's nested cofactor forms)."""
    m = M.shape[0]
    memo: dict = {}

    def minor(rows: tuple, cols: tuple) -> sympy.Expr:
        if not rows:
            return sympy.Integer(1)
        key = (rows, cols)
        if key not in memo:
            terms = [(-1) ** j * M[rows[0], c] * minor(rows[1:], cols[:j] + cols[j + 1:]) for j, c in enumerate(cols)]
            memo[key] = sympy.expand(sympy.Add(*terms))
        return memo[key]

    full = tuple(range(m))
    det = minor(full, full)
    adj = sympy.Matrix(m, m, lambda i, j: (-1) ** (i + j) * minor(full[:j] + full[j + 1:], full[:i] + full[i + 1:]))
    return det, adj


def lyapunov_certificate(model: Model, points: int = 200, seed: int = 0, timeout: float = 20.0,
                         tolerance: float = 1e-10) -> LyapunovCertificate:
    """Check ``V' = -e^T diag(alpha) e`` for the feedforward law (see module doc)."""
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
    return LyapunovCertificate(STATEMENT, sym_ok, note, worst, points - skipped, tolerance)


def tracking_bound(law: Law, sim, reference_rate, alpha=None, horizon: float | None = None) -> ErrorBound:
    """``nu1``, ``nu2`` and ``nu1 + nu2 / min(alpha)`` along the closed-loop run ``sim`` (see module doc).

    Parameters
    ----------
    law : Law
        The plain predictor law the run used.
    sim : flatnr.sim.simulate.Simulation
        The run (states, inputs, outputs and the reference at the sample times).
    reference_rate : callable
        ``t -> r'(t)`` of the run's reference (``(len(t), m)``).
    alpha, horizon : optional
        The values the run used (default the law's).
    """
    model = law.model
    if law.kind not in ("predictor", "predictor_ff"):
        raise ValueError("the tracking bound is stated for the predictor laws")
    cfg = model.controller.predictor
    pred = predictor_function(model, cfg.method, cfg.steps)
    d = law.defaults
    T = float(d["T"] if horizon is None else horizon)
    alphas = np.broadcast_to(np.asarray(d["alpha"] if alpha is None else alpha, float), d["alpha"].shape)
    a_min = float(np.min(alphas))
    p = d["p"]
    f_fun = plant_of(model).f_function
    t, x, u, y, ref = sim.t, sim.x, sim.u, sim.y, sim.ref
    steps = len(t) - 1                                # u[k] acts on [t_k, t_k+1); the last row has no input
    held = u[np.minimum(np.arange(len(t)), steps - 1)]           # the input acting at each sample time
    good = np.all(np.isfinite(x), axis=1) & region_test(model)(*x.T, *held.T)   # one vectorised test
    bad_before = np.concatenate([[0], np.cumsum(~good)])          # bad_before[i]: bad samples in [0, i)
    half = range(steps // 2, steps)
    used, excluded = [], 0
    for k in half:
        j = np.searchsorted(t, t[k] + T - 1e-12)
        if j >= len(t) or bad_before[j + 1] > bad_before[k]:      # a sample in [k, j] not finite or outside
            excluded += 1
            continue
        used.append(k)
    if len(used) < MIN_SAMPLES:
        return ErrorBound(None, None, a_min, len(used), len(half), excluded,
                          note=f"not computed: {len(used)} of {len(half)} samples of the run's second half stay in "
                               f"the operating region over [t, t + T] (at least {MIN_SAMPLES} needed)")
    nu1 = nu2 = measured = 0.0
    rates = np.asarray(reference_rate(t + T), float).reshape(len(t), -1)
    for k in used:
        g, _, Gx = (np.array(v) for v in pred(x[k], u[k], p, T))
        y_ahead = np.array([np.interp(t[k] + T, t, y[:, i]) for i in range(y.shape[1])])
        nu1 = max(nu1, float(np.linalg.norm(g.ravel() - y_ahead)))
        wk = rates[k] - Gx @ np.array(f_fun(x[k], u[k], p)).ravel()
        nu2 = max(nu2, float(np.linalg.norm(wk)))
        measured = max(measured, float(np.linalg.norm(ref[k] - y[k])))
    return ErrorBound(nu1, nu2, a_min, len(used), len(half), excluded, measured,
                      note=f"{len(used)} of {len(half)} samples of the run's second half ({excluded} excluded: the "
                           "state leaves the region within T, or t + T is past the run); continuous-time bound, "
                           "the Euler step adds O(dt)")
