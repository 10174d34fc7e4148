"""Newton-Raphson (NR) control laws as discrete-time CasADi step functions.

Every law is a :class:`Law`: one controller step at the sample time ``dt``,

    step(z, x, ref, p, alpha, T, dt, umin, umax) -> (z_next, u, status)

with ``z`` the controller state, ``x`` the measured plant state, ``ref`` the
reference at ``t + T`` (followed by ``r'(t + T)`` for the feedforward law),
``p`` the model parameters, ``alpha`` one speedup per tracked output, ``T``
the horizon.  ``u`` is the input to apply until the next step.  The last
``m`` entries of ``z`` are always the last applied input; when ``status`` is
non-zero the step holds it (clipped to the input bounds; a non-finite one is
replaced by the safe input: mid-range of finite bounds, else 0 clipped to them)
and ``z`` is left unchanged.  Status codes (:data:`STATUS`): 0 ok, 1 non-finite
or out-of-range state or reference (``|x|``, ``|ref|`` above
:data:`MAX_MAGNITUDE`), 2 singular Jacobian dg/du, 3 singular flat
transformation, 4 non-finite or out-of-range result.  The law does not clip a
successful input to the bounds: the analysis (exact conditions, local
linearisation, sweeps) is of the unsaturated law and saturation is the
actuator's (:mod:`flatnr.sim.loop`).  Codes 5 (saturated) and 6 (invalid
run-time parameters) are the generated controllers' own: they clip and check
what the law takes as given (:mod:`flatnr.artifacts.codegen`).

The same functions feed the closed-loop analysis (:mod:`flatnr.stability`),
the simulations and code generation.  Laws (DESIGN.md section 1):

* :func:`memoryless_law` -- ``u' = alpha (dg/du)^-1 (r - g(u))`` for ``y = g(u)``;
* :func:`predictor_law` -- predictor by integrating the plant over ``T`` with
  ``u`` held (Euler or RK4, fixed steps), Jacobian by AD through the steps or
  by the sensitivity ODE; ``feedforward=True`` adds ``r'(t+T) - g_x f``;
* :func:`linearised_law` -- the same with the plant linearised at an
  operating point and zero-order hold: ``dg/du`` constant, computed offline;
* :func:`flat_law` -- DNRC / SNRC on the flat chains, mapped to the inputs by
  the reverse map, with the compensator states of a dynamic extension;
* :func:`with_icbf` -- integral control barrier functions for the input
  bounds, composable with any of the above.

The controller's own ODE ``u' = ...`` is integrated by forward Euler at
``dt`` (``u_{k+1} = u_k + dt u'``) and the new input is applied at once.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from math import factorial
from typing import Sequence

import casadi as ca
import numpy as np
import sympy

from flatnr.core.casadi_bridge import to_casadi
from flatnr.core.plant import bind as _bind, input_bounds as _bounds, integrate as _integrate, parameter_vector, plant_of, sym as _sym, zoh_matrices as _zoh_matrices
from flatnr.flat.transform import FlatTransform
from flatnr.core.jets import jet
from flatnr.core.model import Model

__all__ = ["MAX_MAGNITUDE", "STATUS", "Law", "memoryless_law", "predictor_law", "linearised_law", "flat_law",
           "with_icbf", "law_from_model", "predictor_function", "LAWS"]

STATUS = {0: "ok", 1: "non-finite or out-of-range state or reference", 2: "singular Jacobian dg/du",
          3: "singular flat transformation", 4: "non-finite or out-of-range result",
          5: "saturated: input clipped to the bounds (state updated with the clipped input)",
          6: "invalid run-time parameters (alpha, horizon, dt > 0, umin <= umax, finite)"}
#: largest magnitude of a measured state, reference, controller state or input entry the laws accept
#: (status 1 beyond it for x and ref, 4 for the results): one absurd value never enters z
MAX_MAGNITUDE = 1e12
#: the laws :func:`law_from_model` builds from the model alone; every law name (koopman too), the
#: commands that take it and its builder: :mod:`flatnr.core.lawnames`, :mod:`flatnr.control.registry`
LAWS = ("dnrc", "snrc", "predictor", "predictor_ff", "linearised")
#: |det(dg/du)| below this times the product of its row norms counts as singular.
SINGULAR_RATIO = 1e-10
#: a singular-set expression of the flat map below this (absolute) counts as singular.
SINGULAR_FLAT = 1e-9
#: flag levels above r + 1 that compensator maps may name (bound to zero)
MAX_EXTRA_LEVELS = 4


@dataclass(frozen=True, eq=False)   # identity hash: functions are not comparable
class Law:
    """One NR controller: a discrete-time step and its initial state.

    Attributes
    ----------
    kind : str
        ``memoryless``, ``predictor``, ``predictor_ff``, ``linearised``, ``dnrc`` or ``snrc``.
    model : Model or None
    state_names, input_names, output_names, ref_names, parameter_names : tuple of str
    step : casadi.Function
        ``(z, x, ref, p, alpha, T, dt, umin, umax) -> (z_next, u, status)``; the bounds
        (``-inf``/``inf`` for none) are run-time inputs, like every other parameter.
    init : casadi.Function
        ``(x, u0, p) -> z0``, the controller state that holds ``u0``.
    rate : casadi.Function or None
        ``(z, x, ref, p, alpha, T) -> u'`` for the laws whose state is the input.
    umin, umax : tuple of float
        The model's input bounds (``-inf``/``inf`` when not declared), the default for ``step``.
    icbf_gamma : float or None
    defaults : dict
        ``p``, ``alpha``, ``T``, ``dt`` from the model file.
    description : str
    orders : tuple of int
        Chain orders of a flat law (empty otherwise).
    raw : casadi.Function
        ``step`` without the final selection: ``z_new``, ``u_new`` as computed and the
        status; the caller holds the last input when the status is non-zero (generated C
        does, with a branch instead of evaluating both sides).
    """

    kind: str
    model: Model | None
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    output_names: tuple[str, ...]
    ref_names: tuple[str, ...]
    parameter_names: tuple[str, ...]
    step: ca.Function
    init: ca.Function
    rate: ca.Function | None
    umin: tuple[float, ...]
    umax: tuple[float, ...]
    icbf_gamma: float | None
    defaults: dict
    description: str
    orders: tuple[int, ...] = ()
    raw: ca.Function | None = None

    @property
    def m(self) -> int:
        return len(self.input_names)

    @property
    def nz(self) -> int:
        return len(self.state_names)

    def run_step(self, z, x, ref, alpha=None, horizon=None, dt=None, p=None):
        """Numeric step with the defaults filled in: ``(z_next, u, status)`` as numpy."""
        d = self.defaults
        out = self.step(z, x, ref, d["p"] if p is None else p, d["alpha"] if alpha is None else alpha,
                        d["T"] if horizon is None else horizon, d["dt"] if dt is None else dt,
                        self.umin, self.umax)
        return np.array(out[0]).ravel(), np.array(out[1]).ravel(), int(out[2])

    def initial_state(self, x, u0, p=None) -> np.ndarray:
        return np.array(self.init(x, u0, self.defaults["p"] if p is None else p)).ravel()


# ----------------------------------------------------------------------------
# shared pieces
# ----------------------------------------------------------------------------
def finite_flag(v: ca.SX) -> ca.SX:
    """1 when every entry is finite (NaN and +-inf compare false with ``< inf``)."""
    ok = ca.SX(1)
    for i in range(v.numel()):
        ok = ca.logic_and(ok, ca.fabs(v[i]) < ca.inf)
    return ok


def bounded_flag(v: ca.SX) -> ca.SX:
    """1 when every entry is at most :data:`MAX_MAGNITUDE` in magnitude (NaN and inf are not)."""
    ok = ca.SX(1)
    for i in range(v.numel()):
        ok = ca.logic_and(ok, ca.fabs(v[i]) <= MAX_MAGNITUDE)
    return ok


def _clip(u: ca.SX, umin: ca.SX, umax: ca.SX) -> ca.SX:
    return ca.fmin(ca.fmax(u, umin), umax)


def _held(u_last: ca.SX, umin: ca.SX, umax: ca.SX) -> ca.SX:
    """``u_last`` clipped; an entry that is not finite (or absurd) is replaced by the safe input:
    mid-range of finite bounds, else 0 clipped to them (``fmax(NaN, -inf)`` would give ``-inf``)."""
    out = []
    for i in range(u_last.numel()):
        lo, hi = umin[i], umax[i]
        both = ca.logic_and(ca.fabs(lo) < ca.inf, ca.fabs(hi) < ca.inf)
        safe = ca.if_else(both, 0.5 * lo + 0.5 * hi, _clip(ca.SX(0), lo, hi))
        out.append(_clip(ca.if_else(ca.fabs(u_last[i]) <= MAX_MAGNITUDE, u_last[i], safe), lo, hi))
    return ca.vertcat(*out) if out else ca.SX(0, 1)


def guarded(z, z_new, u_new, u_last, checks, umin, umax):
    """Status from ``checks`` (code, ok-flag) in order, then 4 for a non-finite or out-of-range
    result; on failure hold ``u_last`` clipped (never a non-finite value)."""
    finite_out = ca.logic_and(bounded_flag(z_new), bounded_flag(u_new))
    status = ca.SX(0)
    for code, ok in reversed(list(checks) + [(4, finite_out)]):
        status = ca.if_else(ok, status, code)
    good = status == 0
    held = _held(u_last, umin, umax)
    return ca.if_else(good, z_new, ca.vertcat(z[:-u_last.numel()], held) if z.numel() > u_last.numel()
                      else held), ca.if_else(good, u_new, held), status


STEP_INPUTS = ["z", "x", "ref", "p", "alpha", "T", "dt", "umin", "umax"]
STEP_OUTPUTS = ["z_next", "u", "status"]


def step_function(name: str, args: list, outs: list) -> ca.Function:
    # the pieces are translated separately (forward maps, reverse map, singular set): common
    # subexpressions across them (e.g. px'^2 + py'^2) are merged here
    outs = ca.cse([ca.SX(o) for o in outs])
    return ca.Function(name, args, outs, STEP_INPUTS, STEP_OUTPUTS)


def _functions(name: str, args: list, z, z_new, u_new, u_last, checks, lo, hi) -> tuple[ca.Function, ca.Function]:
    """The guarded step and its raw form (``z_new``, ``u_new`` and the status, no selection).

    Before the law's own ``checks``: status 1 when the measured state ``args[1]`` or the reference
    ``args[2]`` exceeds :data:`MAX_MAGNITUDE` (one absurd measurement never reaches ``z``).
    """
    in_range = ca.logic_and(bounded_flag(args[1]), bounded_flag(args[2]))
    z_out, u_out, st = guarded(z, z_new, u_new, u_last, [(1, in_range), *checks], lo, hi)
    return (step_function(name, args, [z_out, u_out, st]),
            step_function(name + "_raw", args, [z_new, u_new, st]))


def _nonsingular(G: ca.SX) -> ca.SX:
    norms = ca.SX(1)
    for i in range(G.size1()):
        norms = norms * ca.norm_2(G[i, :])
    return ca.logic_and(ca.fabs(ca.det(G)) > SINGULAR_RATIO * norms, norms > 0)


def law_defaults(model: Model, m_out: int) -> dict:
    cfg = model.controller
    return {"p": parameter_vector(model),
            "alpha": np.array(cfg.alpha_per_output(m_out), dtype=float),
            "T": float(cfg.horizon), "dt": float(cfg.dt)}


# ----------------------------------------------------------------------------
# memoryless NR
# ----------------------------------------------------------------------------
def memoryless_law(g: Sequence[sympy.Expr], u: Sequence[sympy.Symbol], alpha=1.0, dt=0.01,
                   bounds: tuple | None = None) -> Law:
    """NR flow ``u' = alpha (dg/du)^-1 (r - g(u))`` for a static map ``y = g(u)``.

    The step takes ``x`` of size 0 and ``ref = r(t)``; ``T`` is ignored.
    """
    m = len(u)
    if len(g) != m:
        raise ValueError(f"memoryless NR needs as many outputs as inputs (got {len(g)} and {m})")
    uu, z, x, ref = _sym("u", m), _sym("z", m), _sym("x", 0), _sym("ref", m)
    p, a, T, dt_ = _sym("p", 0), _sym("alpha", m), _sym("T", 1), _sym("dt", 1)
    gv = ca.vertcat(*to_casadi(list(g), _bind(u, uu)))
    G = ca.jacobian(gv, uu)
    rate_expr = ca.solve(G, a * (ref - gv))
    rate_z = ca.substitute(rate_expr, uu, z)
    Gz = ca.substitute(G, uu, z)
    umin, umax = bounds if bounds is not None else ((-np.inf,) * m, (np.inf,) * m)
    lo, hi = _sym("umin", m), _sym("umax", m)
    z_new = z + dt_ * rate_z
    step, raw = _functions("memoryless_step", [z, x, ref, p, a, T, dt_, lo, hi], z, z_new, z_new, z,
                           [(1, finite_flag(ref)), (2, _nonsingular(Gz))], lo, hi)
    init = ca.Function("memoryless_init", [x, uu, p], [uu], ["x", "u0", "p"], ["z0"])
    rate = ca.Function("memoryless_rate", [z, x, ref, p, a, T], [rate_z],
                       ["z", "x", "ref", "p", "alpha", "T"], ["rate"])
    names = tuple(str(s) for s in u)
    return Law("memoryless", None, names, names, tuple(f"g{i}" for i in range(m)),
               tuple(f"r_g{i}" for i in range(m)), (), step, init, rate, tuple(umin), tuple(umax), None,
               {"p": np.zeros(0), "alpha": np.full(m, float(alpha)), "T": 0.0, "dt": float(dt)},
               "memoryless NR flow u' = alpha (dg/du)^-1 (r - g(u))", raw=raw)


# ----------------------------------------------------------------------------
# predictor-based NR on the original dynamics
# ----------------------------------------------------------------------------
def predictor_function(model: Model, method: str = "rk4", steps: int = 8,
                       jacobian: str = "ad", outputs=None) -> ca.Function:
    """``(x, u, p, T) -> (g, dg/du, dg/dx)``: the plant integrated over ``T`` with ``u`` held.

    ``jacobian="ad"`` differentiates through the integrator steps;
    ``"sensitivity"`` integrates ``S' = f_x S + f_u`` (and ``f_x`` for ``x``)
    alongside with the same method.  For explicit Runge-Kutta methods the two
    coincide up to round-off (differentiation commutes with the scheme); the
    tests check it.
    """
    if method not in ("euler", "rk4"):
        raise ValueError(f"predictor method must be 'euler' or 'rk4', not {method!r}")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"predictor steps must be a positive integer, not {steps!r}")
    outputs = model.outputs if outputs is None else outputs
    x, u, p, f, h = plant_of(model).graphs(outputs)
    T = ca.SX.sym("T")
    f_fun = ca.Function("f", [x, u, p], [f])
    h_fun = ca.Function("h", [x, p], [h])
    if jacobian == "ad":
        xi = _integrate(f_fun, x, u, p, T, method, steps)
        g = h_fun(xi, p)
        Gu, Gx = ca.jacobian(g, u), ca.jacobian(g, x)
    elif jacobian == "sensitivity":
        n, m = model.n, model.m
        w = ca.SX.sym("w", n + n * (n + m))
        xi_, S_ = w[:n], ca.reshape(w[n:], n, n + m)
        fx, fu = ca.jacobian(f, x), ca.jacobian(f, u)
        fx_xi, fu_xi = ca.substitute(fx, x, xi_), ca.substitute(fu, x, xi_)
        S_dot = fx_xi @ S_ + ca.horzcat(ca.DM.zeros(n, n), fu_xi)
        aug = ca.Function("aug", [w, u, p], [ca.vertcat(f_fun(xi_, u, p), ca.reshape(S_dot, -1, 1))])
        # S = [dxi/dx, dxi/du]; dxi/dx(0) = I, dxi/du(0) = 0; S' = f_x S + [0, f_u]
        w0 = ca.vertcat(x, ca.reshape(ca.horzcat(ca.DM.eye(n), ca.DM.zeros(n, m)), -1, 1))
        wT = _integrate(aug, w0, u, p, T, method, steps)
        xi, S = wT[:n], ca.reshape(wT[n:], n, n + m)
        g = h_fun(xi, p)
        Hx = ca.substitute(ca.jacobian(h, x), x, xi)
        Gx, Gu = Hx @ S[:, :n], Hx @ S[:, n:]
    else:
        raise ValueError(f"jacobian must be 'ad' or 'sensitivity', not {jacobian!r}")
    return ca.Function("predictor", [x, u, p, T], [g, Gu, Gx], ["x", "u", "p", "T"], ["g", "dg_du", "dg_dx"])


def _check_square(model: Model, outputs) -> None:
    if len(outputs) != model.m:
        raise ValueError(f"model '{model.name}': NR needs as many tracked outputs as inputs "
                         f"({len(outputs)} outputs, {model.m} inputs)")


def predictor_law(model: Model, method: str | None = None, steps: int | None = None,
                  jacobian: str = "ad", feedforward: bool = False, outputs=None) -> Law:
    """Predictor-based NR on the original nonlinear dynamics (Wardi et al. 2019).

    ``u' = (dg/du)^-1 diag(alpha) (r(t+T) - g(x, u))``; with ``feedforward``
    ``u' = (dg/du)^-1 [diag(alpha) (r(t+T) - g) + r'(t+T) - (dg/dx) f(x, u)]``
    and ``ref`` carries ``r(t+T)`` followed by ``r'(t+T)``.
    """
    outputs = model.outputs if outputs is None else outputs
    _check_square(model, outputs)
    cfg = model.controller.predictor
    method, steps = method or cfg.method, steps or cfg.steps
    pred = predictor_function(model, method, steps, jacobian, outputs)
    m = model.m
    x, u, p, f, _ = plant_of(model).graphs(outputs)
    z = _sym("z", m)
    ref = _sym("ref", 2 * m if feedforward else m)
    a, T, dt_ = _sym("alpha", m), _sym("T", 1), _sym("dt", 1)
    g, Gu, Gx = pred(x, z, p, T)
    err = a * (ref[:m] - g)
    if feedforward:
        err = err + ref[m:] - Gx @ ca.substitute(f, u, z)
    rate_z = ca.solve(Gu, err)
    z_new = z + dt_ * rate_z
    checks = [(1, ca.logic_and(finite_flag(x), finite_flag(ref))), (2, _nonsingular(Gu))]
    umin, umax = _bounds(model, m)
    lo, hi = _sym("umin", m), _sym("umax", m)
    kind = "predictor_ff" if feedforward else "predictor"
    step, raw = _functions(f"{kind}_step", [z, x, ref, p, a, T, dt_, lo, hi], z, z_new, z_new, z, checks, lo, hi)
    rate = ca.Function(f"{kind}_rate", [z, x, ref, p, a, T], [rate_z], ["z", "x", "ref", "p", "alpha", "T"], ["rate"])
    init = ca.Function(f"{kind}_init", [x, u, p], [u], ["x", "u0", "p"], ["z0"])
    onames = tuple(o.name for o in outputs)
    refs = tuple(f"{o}(t+T)" for o in onames) + (tuple(f"{o}'(t+T)" for o in onames) if feedforward else ())
    desc = (f"predictor-based NR{' with feedforward' if feedforward else ''}: plant integrated over T by "
            f"{method} ({steps} steps), dg/du by {'AD through the steps' if jacobian == 'ad' else 'the sensitivity ODE'}")
    return Law(kind, model, model.input_names, model.input_names, onames, refs,
               tuple(q.name for q in model.parameters), step, init, rate, umin, umax, None,
               law_defaults(model, m), desc, raw=raw)


def linearised_law(model: Model, x0, u0, horizon: float | None = None, outputs=None) -> Law:
    """NR with the plant linearised at ``(x0, u0)`` and a zero-order hold (exact for the linear model).

    ``g = h(x0) + C [e^{AT} (x - x0) + W (B (u - u0) + f(x0, u0))]`` with
    ``W = int_0^T e^{As} ds``; ``dg/du = C W B`` is constant and computed here,
    offline, at the nominal parameters and ``horizon`` (the step's ``T``
    input is then ignored).
    """
    outputs = model.outputs if outputs is None else outputs
    _check_square(model, outputs)
    m = model.m
    x, u, p, f, h = plant_of(model).graphs(outputs)
    pnom = law_defaults(model, m)["p"]
    T_val = float(model.controller.horizon if horizon is None else horizon)
    x0, u0 = np.asarray(x0, float), np.asarray(u0, float)
    lin = ca.Function("lin", [x, u, p], [f, ca.jacobian(f, x), ca.jacobian(f, u), h, ca.jacobian(h, x)])
    f0, A, B, h0, C = (np.array(v) for v in lin(x0, u0, pnom))
    E, W = _zoh_matrices(A, B, f0.ravel(), T_val)
    J = C @ W @ B
    if abs(np.linalg.det(J)) <= SINGULAR_RATIO * np.prod(np.linalg.norm(J, axis=1)):
        raise ValueError(f"model '{model.name}': dg/du = C W B of the linearisation is singular at the operating point")
    Jinv = np.linalg.inv(J)
    z, ref = _sym("z", m), _sym("ref", m)
    a, T, dt_ = _sym("alpha", m), _sym("T", 1), _sym("dt", 1)
    g = ca.DM(h0) + ca.DM(C) @ (ca.DM(E) @ (x - ca.DM(x0)) + ca.DM(W) @ (ca.DM(B) @ (z - ca.DM(u0)) + ca.DM(f0)))
    rate_z = ca.DM(Jinv) @ (a * (ref - g))
    z_new = z + dt_ * rate_z
    umin, umax = _bounds(model, m)
    lo, hi = _sym("umin", m), _sym("umax", m)
    step, raw = _functions("linearised_step", [z, x, ref, p, a, T, dt_, lo, hi], z, z_new, z_new, z,
                           [(1, ca.logic_and(finite_flag(x), finite_flag(ref)))], lo, hi)
    rate = ca.Function("linearised_rate", [z, x, ref, p, a, T], [rate_z], ["z", "x", "ref", "p", "alpha", "T"], ["rate"])
    init = ca.Function("linearised_init", [x, u, p], [u], ["x", "u0", "p"], ["z0"])
    d = law_defaults(model, m)
    d["T"] = T_val
    onames = tuple(o.name for o in outputs)
    return Law("linearised", model, model.input_names, model.input_names, onames,
               tuple(f"{o}(t+T)" for o in onames), tuple(q.name for q in model.parameters), step, init, rate,
               umin, umax, None, d, f"NR on the model linearised at the operating point with ZOH, T = {T_val:g} s fixed", raw=raw)


# ----------------------------------------------------------------------------
# flat DNRC / SNRC
# ----------------------------------------------------------------------------
def _compensator_exprs(t: FlatTransform) -> list[sympy.Expr]:
    """Each compensator variable as a function of the flag."""
    by_input = dict(zip(t.model.u, t.input_map))
    out = []
    for c in t.compensator:
        if c in by_input:
            out.append(by_input[c])
        elif c in t.jet_maps:
            out.append(t.jet_maps[c])
        else:
            raise ValueError(f"no flag expression for the compensator variable {c}")
    return out


def flat_law(t: FlatTransform, kind: str = "dnrc") -> Law:
    """DNRC or SNRC on the flat chains ``y_i^(r_i) = v_i``, mapped to the inputs by ``psi``.

    Per channel with ``K = r!/T^r`` and ``yhat = sum_{k<r} T^k/k! y^(k) + T^r/r! v``:
    DNRC ``v' = alpha K (r(t+T) - yhat)`` (``v`` a controller state),
    SNRC ``v = K (r(t+T) - sum_{k<r} T^k/k! y^(k))``.
    The flat state ``y^(k), k < r`` is computed from ``x`` and the compensator
    state ``c`` (the inputs and input derivatives a dynamic extension keeps);
    ``u = psi(flag)``; ``c`` is advanced to its value at the flag predicted
    one step ahead (chains integrated exactly over ``dt`` with ``v`` held),
    which is ``c + dt c'`` to first order.  Controller state: ``(c, v, u_last)``
    for DNRC, ``(c, u_last)`` for SNRC.
    """
    if kind not in ("dnrc", "snrc"):
        raise ValueError(f"flat law must be 'dnrc' or 'snrc', not {kind!r}")
    if not t.flat:
        raise ValueError(f"model '{t.model.name}' is not flat with its declared outputs: {t.reason}")
    if not t.closed_form:
        raise ValueError(f"model '{t.model.name}': flat laws need a closed-form reverse map "
                         "(only a numeric one was found); use the predictor law")
    model = t.model
    m, orders = len(t.channels), t.orders
    ncomp = len(t.compensator)
    x, p = _sym("x", model.n), _sym("p", len(model.parameters))
    nz = ncomp + (m if kind == "dnrc" else 0) + model.m
    z, ref = _sym("z", nz), _sym("ref", m)
    a, T, dt_ = _sym("alpha", m), _sym("T", 1), _sym("dt", 1)
    c = z[:ncomp]
    u_last = z[nz - model.m:]
    base = {**_bind(model.x, x), **_bind(model.p, p), **_bind(t.compensator, c)}
    # flat state from the measurement: forward maps of levels k < r
    levels = [to_casadi(list(ch.forward[:-1]), base) for ch in t.channels]
    v_new, yhat_terms = [], []
    for i, (ch, ys) in enumerate(zip(t.channels, levels)):
        r = ch.order
        K = factorial(r) / T ** r
        free = sum(T ** k / factorial(k) * ys[k] for k in range(r))
        if kind == "dnrc":
            v_i = z[ncomp + i]
            yhat = free + T ** r / factorial(r) * v_i
            v_new.append(v_i + dt_ * a[i] * K * (ref[i] - yhat))
        else:
            v_new.append(K * (ref[i] - free))
        yhat_terms.append(free)
    flag_now, flag_next = {}, {}
    for i, (ch, ys, v) in enumerate(zip(t.channels, levels, v_new)):
        r = ch.order
        # over the next step y^(r) = v moves at w = v' (DNRC) or is held (SNRC): a Taylor polynomial
        w = (v - z[ncomp + i]) / dt_ if kind == "dnrc" else ca.SX(0)
        full = list(ys) + [v, w]
        for k in range(r + 1):
            flag_now[ch.flag[k]] = full[k]
        for k in range(r + 2):
            flag_next[jet(ch.output.name, k)] = sum(dt_ ** j / factorial(j) * full[k + j] for j in range(r + 2 - k))
        flag_now[jet(ch.output.name, r + 1)] = w
        for k in range(r + 2, r + 2 + MAX_EXTRA_LEVELS):     # maps may name higher levels; they are 0 here
            flag_next[jet(ch.output.name, k)] = flag_now[jet(ch.output.name, k)] = ca.SX(0)
    params = _bind(model.p, p)
    u_new = ca.vertcat(*to_casadi(list(t.input_map), {**flag_now, **params}))
    comp_exprs = _compensator_exprs(t)
    c_new = ca.vertcat(*to_casadi(comp_exprs, {**flag_next, **params})) if ncomp else ca.SX(0, 1)
    sing = [s.flag_expr for s in t.singular]
    ok_flat = ca.SX(1)
    for e in to_casadi(sing, {**flag_now, **params}):
        ok_flat = ca.logic_and(ok_flat, ca.fabs(e) > SINGULAR_FLAT)
    z_new = ca.vertcat(c_new, *(v_new if kind == "dnrc" else []), u_new)
    umin, umax = _bounds(model, model.m)
    lo, hi = _sym("umin", model.m), _sym("umax", model.m)
    checks = [(1, ca.logic_and(finite_flag(ca.vertcat(x, z)), finite_flag(ref))), (3, ok_flat)]
    step, raw = _functions(f"{kind}_step", [z, x, ref, p, a, T, dt_, lo, hi], z, z_new, u_new, u_last, checks, lo, hi)
    # initial state: compensator inputs from u0 (their derivatives 0), v from the top level
    u0 = _sym("u0", model.m)
    init_b = {**_bind(model.x, x), **_bind(model.p, p), **_bind(model.u, u0)}
    c0 = [init_b.get(s, ca.SX(0)) for s in t.compensator]
    zero_jets = {s: ca.SX(0) for s in t.input_jets if s not in init_b}
    v0 = to_casadi([ch.forward[-1] for ch in t.channels], {**init_b, **zero_jets}) if kind == "dnrc" else []
    init = ca.Function(f"{kind}_init", [x, u0, p], [ca.vertcat(*c0, *v0, u0)], ["x", "u0", "p"], ["z0"])
    names = tuple(str(s) for s in t.compensator)
    if kind == "dnrc":
        names += tuple(f"v_{ch.name}" for ch in t.channels)
    names += tuple(f"{n}_last" for n in model.input_names)
    onames = tuple(ch.name for ch in t.channels)
    desc = (f"flat {kind.upper()} on chains of orders {', '.join(map(str, orders))}, inputs from the reverse map"
            + (f", compensator {', '.join(map(str, t.compensator))}" if ncomp else ""))
    return Law(kind, model, names, model.input_names, onames, tuple(f"{o}(t+T)" for o in onames),
               tuple(q.name for q in model.parameters), step, init, None, umin, umax, None,
               law_defaults(model, m), desc, orders, raw=raw)


# ----------------------------------------------------------------------------
# integral control barrier functions
# ----------------------------------------------------------------------------
def with_icbf(law: Law, gamma: float) -> Law:
    """Keep every input in ``[umin, umax]`` by integral control barrier functions.

    With the law's nominal input rate ``phi`` (for an algebraic law,
    ``(u_nom - u_last)/dt``), per input ``z_max = gamma (umax - u) - phi``,
    ``z_min = gamma (umin - u) - phi`` and the rate applied is
    ``phi + min(0, z_max) + max(0, z_min)``, i.e. ``phi`` clamped to
    ``[gamma (umin - u), gamma (umax - u)]``.  This is DESIGN.md's rule
    (``min(0, z_max)`` above mid-range, ``max(0, z_min)`` below) whenever one
    barrier is active, and it also keeps the lower barrier during a step that
    starts above mid-range.  With ``gamma dt <= 1`` the Euler step
    ``u + dt rate`` stays in the bounds (checked at every step: ``dt`` is a
    run-time input; a larger ``gamma dt`` is clamped to 1).
    """
    if not (gamma > 0 and np.isfinite(gamma)):
        raise ValueError(f"icbf gamma must be a positive number, not {gamma!r}")
    m = law.m
    z = _sym("z", law.nz)
    x = _sym("x", law.step.size1_in(1))
    ref = _sym("ref", law.step.size1_in(2))
    p = _sym("p", law.step.size1_in(3))
    a, T, dt_ = _sym("alpha", law.step.size1_in(4)), _sym("T", 1), _sym("dt", 1)
    lo_b, hi_b = _sym("umin", m), _sym("umax", m)
    z_nom, u_nom, st = law.step(z, x, ref, p, a, T, dt_, lo_b, hi_b)
    u_last = z[law.nz - m:]
    g_dt = ca.fmin(gamma * dt_, 1)          # gamma*dt, capped so one step cannot leave the bounds
    # infinite bounds give -inf/inf limits: no constraint
    du = ca.fmin(ca.fmax(u_nom - u_last, g_dt * (lo_b - u_last)), g_dt * (hi_b - u_last))   # dt * clamped rate
    u_safe = ca.if_else(st == 0, u_last + du, u_nom)
    z_next = ca.vertcat(z_nom[:law.nz - m], u_safe)
    step = step_function(f"{law.kind}_icbf_step", [z, x, ref, p, a, T, dt_, lo_b, hi_b], [z_next, u_safe, st])
    raw_z, raw_u, raw_st = law.raw(z, x, ref, p, a, T, dt_, lo_b, hi_b)
    raw_du = ca.fmin(ca.fmax(raw_u - u_last, g_dt * (lo_b - u_last)), g_dt * (hi_b - u_last))
    raw = step_function(f"{law.kind}_icbf_step_raw", [z, x, ref, p, a, T, dt_, lo_b, hi_b],
                         [ca.vertcat(raw_z[:law.nz - m], u_last + raw_du), u_last + raw_du, raw_st])
    return replace(law, step=step, raw=raw, icbf_gamma=float(gamma),
                   description=law.description + f"; input bounds by I-CBF (gamma = {gamma:g})")


# ----------------------------------------------------------------------------
# from a model file's [controller] section
# ----------------------------------------------------------------------------
def law_from_model(model: Model, kind: str | None = None, transform: FlatTransform | None = None,
                   operating_point=None, icbf: bool | None = None, horizon: float | None = None) -> Law:
    """The law a model's ``[controller]`` section (or ``kind``) asks for, I-CBF included.

    Parameters
    ----------
    model : Model
    kind : str, optional
        One of :data:`LAWS` (default the model's law); the koopman law needs
        an EDMD fit: :func:`flatnr.control.registry.build_law` builds every law.
    transform : FlatTransform, optional
        For ``dnrc`` / ``snrc`` (derived when not given).
    operating_point : (x0, u0), optional
        Required by ``linearised``.
    icbf : bool, optional
        Wrap in :func:`with_icbf` (default: when the model file gives ``icbf``).
    horizon : float, optional
        The fixed horizon of ``linearised`` (default the model's); the other
        laws take ``T`` at run time.

    Returns
    -------
    Law

    Raises
    ------
    ValueError
        For a name outside :data:`LAWS` (the message lists them).
    """
    kind = kind or model.controller.law
    if kind in ("dnrc", "snrc"):
        if transform is None:
            from flatnr.flat.derive import derive_transform
            transform = derive_transform(model)
        law = flat_law(transform, kind)
    elif kind in ("predictor", "predictor_ff"):
        law = predictor_law(model, feedforward=kind == "predictor_ff")
    elif kind == "linearised":
        if operating_point is None:
            raise ValueError("the linearised law needs an operating point (x0, u0)")
        law = linearised_law(model, *operating_point, horizon=horizon)
    elif kind == "koopman":
        raise ValueError("the koopman law needs an EDMD fit: build it with flatnr.control.registry.build_law "
                         "or flatnr.control.koopman.koopman_law")
    else:
        raise ValueError(f"unknown law {kind!r}; choose one of {', '.join(LAWS)}")
    gamma = model.controller.icbf_gamma
    if icbf is None:
        icbf = gamma is not None
    if icbf:
        law = with_icbf(law, gamma if gamma is not None else 1.0)
    return law
