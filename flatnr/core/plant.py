"""The compiled numeric plant: one CasADi view of a model, built once per model.

    plant = plant_of(model)           # cached per model
    plant.f_function                  # (x, u, p) -> x'
    plant.output_function(names)      # (x, p) -> y
    plant.rk4_step(dt, substeps)      # (x, u, p) -> x(t + dt), u held
    plant.cvodes_step(dt)             # the same by CVODES (rtol 1e-10, atol 1e-12)
    plant.linearise(x0, u0)           # (A, B, C) at an operating point
    plant.equilibrium()               # (x, u) with f = 0 inside the region, or None
    plant.straight_start()            # an operating point for plants without equilibria

Everything numeric above the model -- laws, simulation, local analysis,
code generation, references -- starts from a :class:`Plant`, so that the
sympy-to-CasADi translation of ``f`` and ``h`` happens once and no layer
rebuilds it with its own conventions.  The symbols are SX (scalar graphs):
laws embed ``f`` in their predictors and the generated C inlines it.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Sequence

import casadi as ca
import numpy as np
import sympy

from flatnr.core.casadi_bridge import to_casadi
from flatnr.core.jets import jet
from flatnr.core.model import Model, Output
from flatnr.core.region import region_box, region_test, sample_region

__all__ = ["Plant", "plant_of", "sym", "bind", "integrate", "zoh_matrices", "parameter_vector", "input_bounds",
           "plant_step", "plant_rk4", "output_function", "find_equilibrium", "reference_start", "linearisation",
           "Prolongation", "prolongation", "CVODES_RTOL", "CVODES_ATOL"]

CVODES_RTOL, CVODES_ATOL = 1e-10, 1e-12


def sym(name: str, n: int) -> ca.SX:
    """An SX column of ``n`` symbols (an empty 0x1 column for ``n = 0``)."""
    return ca.SX.sym(name, n) if n else ca.SX(0, 1)


def bind(symbols: Sequence[sympy.Symbol], vec: ca.SX) -> dict:
    """``{symbol_i: vec[i]}``: the substitution that to_casadi takes."""
    return {s: vec[i] for i, s in enumerate(symbols)}


def parameter_vector(model: Model) -> np.ndarray:
    """The nominal parameter values in declaration order."""
    return np.array([q.value for q in model.parameters], dtype=float)


def input_bounds(model: Model | None, m: int) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """Declared input bounds as ``(lo, hi)``, ``-inf``/``inf`` where none is declared."""
    if model is None:
        return (-np.inf,) * m, (np.inf,) * m
    lo = tuple(-np.inf if i.min is None else float(i.min) for i in model.inputs)
    hi = tuple(np.inf if i.max is None else float(i.max) for i in model.inputs)
    return lo, hi


def integrate(f_fun: ca.Function, x0, u, p, T, method: str, steps: int):
    """``steps`` fixed steps of forward Euler or classical RK4 of ``x' = f(x, u, p)`` over ``T``, u held.

    Written out here rather than through ``casadi.integrator``: the result is an
    expression graph that laws differentiate and code generation inlines.
    """
    h = T / steps
    xi = x0
    for _ in range(steps):
        if method == "euler":
            xi = xi + h * f_fun(xi, u, p)
        else:
            k1 = f_fun(xi, u, p)
            k2 = f_fun(xi + h / 2 * k1, u, p)
            k3 = f_fun(xi + h / 2 * k2, u, p)
            k4 = f_fun(xi + h * k3, u, p)
            xi = xi + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return xi


def zoh_matrices(A: np.ndarray, B: np.ndarray, f0: np.ndarray, T: float):
    """``e^{AT}`` and ``W = int_0^T e^{As} ds`` (one Van Loan block exponential, scipy)."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n], M[:n, n:] = A, np.eye(n)
    E = expm(M * T)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True, eq=False)      # identity hash: CasADi objects are not comparable
class Plant:
    """``x' = f(x, u, p)`` and the model's outputs as CasADi SX graphs, with their numeric services.

    Attributes
    ----------
    model : Model
    x, u, p : casadi.SX
        State, input and parameter columns (sizes n, m and the parameter count).
    f : casadi.SX
        The vector field in ``x, u, p``.
    p_nominal : numpy.ndarray
        The nominal parameter values.
    umin, umax : tuple of float
        The declared input bounds (``-inf``/``inf`` where none).
    """

    model: Model
    x: ca.SX
    u: ca.SX
    p: ca.SX
    f: ca.SX
    p_nominal: np.ndarray
    umin: tuple[float, ...]
    umax: tuple[float, ...]

    @property
    def n(self) -> int:
        return self.model.n

    @property
    def m(self) -> int:
        return self.model.m

    @property
    def binding(self) -> dict:
        """Model symbols -> the plant's SX entries."""
        return {**bind(self.model.x, self.x), **bind(self.model.u, self.u), **bind(self.model.p, self.p)}

    @cached_property
    def f_function(self) -> ca.Function:
        """``(x, u, p) -> x'``."""
        return ca.Function("f", [self.x, self.u, self.p], [self.f], ["x", "u", "p"], ["xdot"])

    def graphs(self, outputs: Sequence[Output] = ()):
        """``(x, u, p, f, h)``: the plant's symbols, vector field and these outputs' expressions."""
        return self.x, self.u, self.p, self.f, self.output_expr(outputs)

    def output_expr(self, outputs: Sequence[Output]) -> ca.SX:
        """The outputs' expressions in the plant's ``x`` and ``p``."""
        return ca.vertcat(*to_casadi([o.expr for o in outputs], self.binding))

    def outputs_named(self, names: Sequence[str]) -> tuple[Output, ...]:
        """The flat or tracked outputs with these names, in that order."""
        by_name = {o.name: o for o in self.model.flat_outputs + self.model.outputs}
        return tuple(by_name[n] for n in names)

    def output_function(self, names: Sequence[str] | None = None) -> ca.Function:
        """``(x, p) -> y`` for the outputs with these names (default: the tracked outputs)."""
        outputs = self.model.outputs if names is None else self.outputs_named(names)
        return ca.Function("h", [self.x, self.p], [self.output_expr(outputs)], ["x", "p"], ["y"])

    def predicted(self, u, p, T, method: str, steps: int, x0=None):
        """The held-input flow from ``x0`` (default the plant's ``x``) over ``T`` (an SX graph)."""
        return integrate(self.f_function, self.x if x0 is None else x0, u, p, T, method, steps)

    def rk4_step(self, dt: float, substeps: int) -> ca.Function:
        """``(x, u, p) -> x(t + dt)``: ``substeps`` classical RK4 steps (an SX graph, ~1 us per call)."""
        return _rk4_step(self, float(dt), int(substeps))

    def cvodes_step(self, dt: float) -> ca.Function:
        """``(x, u, p) -> x(t + dt)`` with ``u`` held, by CVODES (rtol 1e-10, atol 1e-12)."""
        return _cvodes_step(self, float(dt))

    def linearise(self, x0, u0, p=None, outputs: Sequence[Output] | None = None):
        """``(A, B, C) = (df/dx, df/du, dh/dx)`` at ``(x0, u0)`` (nominal parameters by default)."""
        fn = _linearisation_function(self, None if outputs is None else tuple(outputs))
        return tuple(np.array(v) for v in fn(x0, u0, self.p_nominal if p is None else p))

    def equilibrium(self, seed: int = 0, tries: int = 12):
        """An ``(x, u)`` with ``f(x, u) = 0`` inside the operating region, or None.

        Least squares (scipy) from the region box's centre and random region
        points; accepted when ``|f| < 1e-10``, every region inequality holds and
        f's Jacobian is finite there (the linearisation of every later analysis).
        Starts where f or its Jacobian is not finite (the speed 0 of a drag
        ``c*sqrt(v**2)*v``, whose Jacobian is 0/0 there) are moved to a nearby
        point where both are; Jacobian entries that are not finite along the
        iteration are replaced by central differences.
        """
        from scipy.optimize import least_squares

        model = self.model
        xu = ca.vertcat(self.x, self.u)
        fun = ca.Function("f", [xu, self.p], [self.f, ca.jacobian(self.f, xu)])
        box = region_box(model)
        syms = list(model.x + model.u)
        lo = np.array([box[s].lo for s in syms])
        hi = np.array([box[s].hi for s in syms])
        inside = region_test(model)
        pnom = self.p_nominal
        rng = np.random.default_rng(seed + 1)
        starts = [(lo + hi) / 2]
        pts = sample_region(model, tries, np.random.default_rng(seed))
        starts += [np.array([pts[s][i] for s in syms]) for i in range(tries)]

        def values(v):
            with np.errstate(all="ignore"):
                out = fun(v, pnom)
            return np.array(out[0], dtype=float).ravel(), np.array(out[1], dtype=float)

        def residual(v):
            return values(v)[0]

        def jacobian(v):
            J = values(v)[1]
            bad = ~np.isfinite(J)
            if np.any(bad):
                J = np.where(bad, _central_jacobian(residual, v), J)
                J = np.where(np.isfinite(J), J, 0.0)
            return J

        for s0 in starts:
            s0 = _finite_start(values, s0, lo, hi, rng)
            if s0 is None:
                continue
            with np.errstate(all="ignore"):
                res = least_squares(residual, s0, jac=jacobian, xtol=1e-15, ftol=1e-15, gtol=1e-15)
            if not (np.all(np.isfinite(res.fun)) and np.linalg.norm(res.fun) < 1e-10 and inside(*res.x)
                    and np.all(res.x >= lo - 1e-9) and np.all(res.x <= hi + 1e-9)):
                continue
            v = np.where(np.abs(res.x) < 1e-12, 0.0, res.x)
            fv, Jv = values(v)
            if not (np.all(np.isfinite(fv)) and np.all(np.isfinite(Jv))):
                # the solution sits on a non-smooth point (v = 0 of |v| v): keep the unrounded one when
                # it is smooth, else move along the solution set to a smooth point nearby
                fv, Jv = values(res.x)
                v = res.x
                if not (np.all(np.isfinite(fv)) and np.all(np.isfinite(Jv))):
                    moved = _finite_start(values, res.x, lo, hi, rng)
                    if moved is None:
                        continue
                    again = least_squares(residual, moved, jac=jacobian, xtol=1e-15, ftol=1e-15, gtol=1e-15)
                    v = again.x
                    fv, Jv = values(v)
                    if not (np.all(np.isfinite(fv)) and np.all(np.isfinite(Jv)) and np.linalg.norm(fv) < 1e-10
                            and inside(*v)):
                        continue
            return v[:model.n], v[model.n:]
        return None

    def straight_start(self):
        """The region box's centre for the states and 0 (or mid-range) for the inputs, with the
        inputs moved towards their upper ends until the point satisfies every region inequality
        (e.g. ``v > 0`` for a unicycle, ``wl + wr > 0`` for a differential drive)."""
        model = self.model
        box = region_box(model)
        inside = region_test(model)
        x0 = np.array([(box[s].lo + box[s].hi) / 2 for s in model.x])
        # an input whose range contains 0 is held at 0 (coasting, no steering), others at mid-range
        mid = np.array([0.0 if box[s].lo < 0 < box[s].hi else (box[s].lo + box[s].hi) / 2 for s in model.u])
        top = np.array([box[s].hi for s in model.u])
        for frac in np.linspace(0.0, 0.9, 10):
            u0 = mid + frac * (top - mid)
            if inside(*x0, *u0):
                return x0, u0
        raise ValueError(f"model '{model.name}': no operating point found for the local analysis "
                         "(the region's centre, with the inputs raised, violates the region)")


def _finite_start(values, s0, lo, hi, rng, tries: int = 8):
    """``s0``, or a point near it (inside the box) where f and its Jacobian are finite; None if none is found."""
    f0, J0 = values(s0)
    if np.all(np.isfinite(f0)) and np.all(np.isfinite(J0)):
        return s0
    width = np.maximum(hi - lo, 1e-6)
    for k in range(tries):
        trial = np.clip(s0 + rng.normal(0.0, 1e-3 * 4 ** k, s0.shape) * width, lo, hi)
        f1, J1 = values(trial)
        if np.all(np.isfinite(f1)) and np.all(np.isfinite(J1)):
            return trial
    return None


def _central_jacobian(residual, v, h: float = 1e-7):
    n = v.size
    cols = []
    for i in range(n):
        e = np.zeros(n)
        e[i] = h * max(1.0, abs(v[i]))
        cols.append((residual(v + e) - residual(v - e)) / (2 * e[i]))
    return np.array(cols).T


@lru_cache(maxsize=128)
def plant_of(model: Model) -> Plant:
    """The :class:`Plant` of ``model`` (built once per model and cached)."""
    x, u, p = sym("x", model.n), sym("u", model.m), sym("p", len(model.parameters))
    b = {**bind(model.x, x), **bind(model.u, u), **bind(model.p, p)}
    f = ca.vertcat(*to_casadi(list(model.dynamics), b))
    lo, hi = input_bounds(model, model.m)
    return Plant(model, x, u, p, f, parameter_vector(model), lo, hi)


@lru_cache(maxsize=64)
def _rk4_step(plant: Plant, dt: float, substeps: int) -> ca.Function:
    xi = plant.predicted(plant.u, plant.p, dt, "rk4", substeps)
    return ca.Function("plant_rk4", [plant.x, plant.u, plant.p], [xi], ["x", "u", "p"], ["x_next"])


@lru_cache(maxsize=32)
def _cvodes_step(plant: Plant, dt: float) -> ca.Function:
    pu = ca.vertcat(plant.u, plant.p)
    # a diverging loop makes CVODES fail; callers stop there
    opts = {"abstol": CVODES_ATOL, "reltol": CVODES_RTOL, "max_num_steps": 20000}
    integ = ca.integrator("plant", "cvodes", {"x": plant.x, "p": pu, "ode": plant.f}, 0.0, dt, opts)
    xs, us = ca.MX.sym("x", plant.n), ca.MX.sym("u", plant.m)
    ps = ca.MX.sym("p", plant.p.numel())
    xf = integ(x0=xs, p=ca.vertcat(us, ps))["xf"]
    return ca.Function("plant_step", [xs, us, ps], [xf], ["x", "u", "p"], ["x_next"])


@lru_cache(maxsize=64)
def _linearisation_function(plant: Plant, outputs) -> ca.Function:
    h = plant.output_expr(plant.model.outputs if outputs is None else outputs)
    return ca.Function("lin", [plant.x, plant.u, plant.p],
                       [ca.jacobian(plant.f, plant.x), ca.jacobian(plant.f, plant.u), ca.jacobian(h, plant.x)])


# --- the same services by model, for callers that hold a model rather than its plant -------------
def plant_step(model: Model, dt: float) -> ca.Function:
    """``(x, u, p) -> x(t + dt)`` with ``u`` held, by CVODES (see :meth:`Plant.cvodes_step`)."""
    return plant_of(model).cvodes_step(dt)


def plant_rk4(model: Model, dt: float, substeps: int) -> ca.Function:
    """``(x, u, p) -> x(t + dt)`` by ``substeps`` RK4 steps (see :meth:`Plant.rk4_step`)."""
    return plant_of(model).rk4_step(dt, substeps)


def output_function(model: Model, names: Sequence[str]) -> ca.Function:
    """``(x, p) -> y`` for the outputs (flat or tracked) with these names."""
    return plant_of(model).output_function(names)


def find_equilibrium(model: Model, seed: int = 0, tries: int = 12):
    """An equilibrium ``(x, u)`` inside the region, or None (see :meth:`Plant.equilibrium`)."""
    return plant_of(model).equilibrium(seed, tries)


def reference_start(model: Model):
    """A straight-line operating point (see :meth:`Plant.straight_start`)."""
    return plant_of(model).straight_start()


def linearisation(model: Model, x0, u0, p=None):
    """``(A, B, C)`` of ``model`` (tracked outputs) at ``(x0, u0)`` (see :meth:`Plant.linearise`)."""
    return plant_of(model).linearise(x0, u0, p)


@dataclass(frozen=True, eq=False)
class Prolongation:
    """The plant prolonged by input derivatives, at the nominal parameters (exact values substituted).

    ``z = (x, u, u', ..., u^(order-1))`` with ``z' = (f(x, u), u', ..., u^(order))``: the
    state of the flag map's Jacobians (:mod:`flatnr.flat.structure`) and of the certificate's
    numeric maps (:mod:`flatnr.flat.certificate`).  ``jets[k]`` is the column of ``u^(k)``;
    :meth:`translate` turns sympy expressions in ``x`` and the input jets into SX.
    """

    model: Model
    x: ca.SX
    jets: tuple
    f: ca.SX
    binding: dict

    @property
    def z(self) -> ca.SX:
        return ca.vertcat(self.x, *self.jets[:-1])

    @property
    def zdot(self) -> ca.SX:
        return ca.vertcat(self.f, *self.jets[1:])

    def translate(self, exprs) -> list:
        values = self.model.parameter_values
        return to_casadi([e.subs(values) for e in exprs], self.binding)


def prolongation(model: Model, order: int) -> Prolongation:
    """The prolonged plant with input jets up to ``u^(order)`` (fresh symbols, see :class:`Prolongation`)."""
    x = ca.SX.sym("x", model.n)
    jets = tuple(ca.SX.sym(f"u{k}", model.m) for k in range(order + 1))
    binding = {s: x[i] for i, s in enumerate(model.x)}
    for k in range(order + 1):
        binding.update({jet(u, k): jets[k][j] for j, u in enumerate(model.u)})
    values = model.parameter_values
    f = ca.vertcat(*to_casadi([e.subs(values) for e in model.dynamics], binding))
    return Prolongation(model, x, jets, f, binding)
