"""Flat reference shaping: the predictor target that makes the desired trajectory a solution of the NR loop.

    shaped_reference(transform, path, horizon, params=None, lead=0.0, method=None, steps=None, outputs=None)
        -> ShapedReference  (value(t), rate(t), state(t), input(t))

Why.  Predictor-based NR drives the held-input prediction ``g(x, u)`` (the
output at ``t + T`` if ``u`` were held) to ``r(t + T)``.  On the desired
trajectory the input is not held, so even perfect tracking has
``g(x*(t), u*(t)) != r(t + T)``: the loop settles off the path, by the
prediction error ``nu1`` of docs/theory.md, "Predictor-based NR" (about ``|u*'| T^3 / 6m`` for a
force-driven body), which ``alpha`` cannot reduce.

The fix uses the flat map.  A flat output's reference ``y_d(t)`` and its
derivatives give the desired state and input through the endogenous map,
``x*(t) = phi(y_d, ..., y_d^(r-1))`` and ``u*(t) = psi(y_d, ..., y_d^(r))``,
and the target handed to the law as "the reference at ``t + T``" is

    target(t + T) = g(x*(t), u*(t + lead)).

With ``lead = 0`` the desired trajectory is an exact solution of the
continuous-time feedforward law (:func:`flatnr.control.laws.predictor_law` with
``feedforward``): at ``x = x*``, ``u = u*`` the error term vanishes and
``(dg/du)^-1 (target' - g_x f) = u*'`` because ``target' = g_x f + g_u u*'``
along the trajectory -- so the tracking error's steady part is gone, not
attenuated (``tests/test_shaping.py`` checks the identity at random times).

Sampling.  The laws step ``u_{k+1} = u_k + dt u'`` and hold ``u_{k+1}`` over
``[t_k, t_k + dt)``.  With ``alpha dt = 1`` and no feedforward that step is one
Newton iteration on ``g(x_k, u) = target`` (the method's name): its fixed point
on the trajectory holds ``u*(t_k + lead)``, and ``lead = dt/2`` makes that the
midpoint of the interval, whose error per step is of third order in ``dt``
(the left end, ``lead = 0``, is of second order).  ``tests/test_shaping.py``
measures both (blimp, ``dt = 0.05`` s: RMSE 2.9e-6 m against 3.2e-5 m).  Not
with the feedforward law: its Euler step already anticipates one sample, and
at ``alpha dt = 1`` it over-corrects (it diverged on the blimp at T = 0.15 s).

The target is one CasADi expression of the time (path, flat map, the law's own
RK4/Euler predictor) and its rate is exact by AD.  Only closed-form flat maps
are supported: a numeric reverse map has no expression to differentiate.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from flatnr.core.casadi_bridge import to_casadi
from flatnr.core.errors import FlatnrError
from flatnr.flat.transform import FlatTransform
from flatnr.control.laws import predictor_function
from flatnr.reference.paths import MAX_ORDER, Path

__all__ = ["ShapedController", "ShapedReference", "newton_design", "shaped_reference"]


@dataclass(frozen=True, eq=False)
class ShapedReference:
    """The shaped target of a predictor NR law, and the desired state and input it comes from.

    ``function(t) -> (target, target_rate, x_star, u_star)`` with
    ``target(t) = g(x*(t - T), u*(t - T + lead))``; ``target_function(t) -> target``
    is the same target alone, all a law without feedforward consumes per update
    (its graph drops the rate's AD: 1,977 of the quadrotor's 4,980 instructions
    remain); ``value``/``rate`` give
    the target at arrays of times (so ``value(t_k + T)`` is what the law
    receives at ``t_k``), ``state``/``input`` the desired ``x*(t)`` and
    ``u*(t)``.
    """

    names: tuple[str, ...]          # the law's tracked outputs
    horizon: float
    lead: float
    path: Path
    function: ca.Function
    target_function: ca.Function

    def _eval(self, function: ca.Function, t, index: int, width: int) -> np.ndarray:
        times = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        if times.size == 0:
            return np.zeros((0, width))
        out = function.map(times.size).call([times.reshape(1, -1)])[index]
        return np.array(out, dtype=float).T.reshape(times.size, width)

    def value(self, t) -> np.ndarray:
        return self._eval(self.target_function, t, 0, len(self.names))

    def rate(self, t) -> np.ndarray:
        return self._eval(self.function, t, 1, len(self.names))

    def state(self, t) -> np.ndarray:
        """The desired state ``x*(t)``."""
        return self._eval(self.function, t + self.horizon, 2, self.function.size1_out(2))

    def input(self, t) -> np.ndarray:
        """The desired input ``u*(t)``."""
        return self._eval(self.function, t + self.horizon - self.lead, 3, self.function.size1_out(3))


def _flag_bindings(transform: FlatTransform, path: Path) -> dict:
    """Each flag symbol ``y_i^(k)`` bound to the path's k-th derivative of output i."""
    names = tuple(c.name for c in transform.channels)
    if tuple(path.names) != names:
        raise FlatnrError(f"model '{transform.model.name}': the path is for {list(path.names)}, "
                          f"the flat outputs are {list(names)} (same names, same order)")
    top = max(c.order for c in transform.channels)
    if top > MAX_ORDER:     # the target's rate is by AD in t, so the flag's own orders suffice
        raise FlatnrError(f"model '{transform.model.name}': flat outputs of order {top} need "
                          f"{top} path derivatives, more than the {MAX_ORDER} built")
    jets = path.jets(top)
    return {sym: jets[k][i] for i, c in enumerate(transform.channels) for k, sym in enumerate(c.flag)}


def shaped_reference(transform: FlatTransform, path: Path, horizon: float, params=None, lead: float = 0.0,
                     method: str | None = None, steps: int | None = None,
                     outputs: Sequence | None = None) -> ShapedReference:
    """The shaped target of the predictor NR law of ``transform.model`` for the flat-output path ``path``.

    ``method``/``steps`` are the law's predictor (default: the model file's),
    ``outputs`` its tracked outputs (default: the model's), ``params`` the
    parameter values (default: nominal).  Raises :class:`FlatnrError` for a
    model that is not flat or whose flat map is not in closed form.
    """
    model = transform.model
    if not transform.flat or not transform.closed_form or transform.state_map is None \
            or transform.input_map is None:
        raise FlatnrError(f"model '{model.name}': reference shaping needs a closed-form flat map "
                          f"({transform.reason or 'the reverse map is numeric'})")
    if not (horizon > 0 and np.isfinite(horizon)):
        raise FlatnrError(f"the horizon must be a positive number of seconds, not {horizon!r}")
    if not np.isfinite(lead):
        raise FlatnrError(f"the input lead must be a finite number of seconds, not {lead!r}")
    p = np.array([q.value for q in model.parameters] if params is None else params, dtype=float)
    cfg = model.controller.predictor
    outputs = model.outputs if outputs is None else outputs
    pred = predictor_function(model, method or cfg.method, steps or cfg.steps, "ad", outputs)

    bindings = _flag_bindings(transform, path)
    bindings.update({q.symbol: ca.SX(float(v)) for q, v in zip(model.parameters, p)})
    missing = set().union(*(e.free_symbols for e in (*transform.state_map, *transform.input_map))) - set(bindings)
    if missing:
        raise FlatnrError(f"model '{model.name}': the flat map depends on {sorted(map(str, missing))}, "
                          "which a reference path cannot supply (a dynamic extension's compensator state?)")
    t = path.t
    x_star = ca.vertcat(*to_casadi(list(transform.state_map), bindings))
    u_star = ca.vertcat(*to_casadi(list(transform.input_map), bindings))
    x_at = ca.substitute(x_star, t, t - horizon)
    u_at = ca.substitute(u_star, t, t - horizon + lead)
    target = pred(x_at, u_at, p, horizon)[0]
    rate = ca.jacobian(target, t)
    function = ca.Function("shaped_reference", [t], ca.cse([target, rate, x_at, u_at]),
                           ["t"], ["target", "target_rate", "x_star", "u_star"])
    # an SX graph keeps only what its outputs reach, so this one drops the rate's AD
    alone = ca.Function("shaped_target", [t], [function(t)[0]], ["t"], ["target"])
    return ShapedReference(tuple(o.name for o in outputs), float(horizon), float(lead), path, function, alone)


def newton_design(transform: FlatTransform, path: Path, horizon: float, dt: float, **options):
    """``(target, alpha)`` of the sampled design above: the target with ``lead = dt/2`` and ``alpha = 1/dt``,
    for the predictor law without feedforward (``options`` go to :func:`shaped_reference`)."""
    return shaped_reference(transform, path, horizon, lead=dt / 2, **options), 1.0 / dt


class ShapedController:
    """A predictor NR controller (a :class:`flatnr.sim.closed_loop.LawController`) fed the shaped target.

    A :class:`flatnr.sim.closed_loop.Controller`: ``update(t, x, ref_fn, rate_fn)``
    ignores ``ref_fn``/``rate_fn`` (the loop's reference, used there for the
    error) and hands the inner controller ``shaped.value``/``shaped.rate``,
    which come from the same path.  The horizons must agree.
    """

    def __init__(self, inner, shaped: ShapedReference):
        if abs(float(inner.horizon) - shaped.horizon) > 1e-12 * shaped.horizon:
            raise ValueError(f"the controller's horizon {inner.horizon:g} s differs from the shaped "
                             f"reference's {shaped.horizon:g} s")
        self.inner, self.shaped = inner, shaped
        self.dt, self.horizon = inner.dt, inner.horizon
        self.output_names = tuple(shaped.path.names)

    def reset(self, x0, u0) -> None:
        self.inner.reset(x0, u0)

    def update(self, t, x, ref_fn=None, rate_fn=None) -> np.ndarray:
        return self.inner.update(t, x, self.shaped.value, self.shaped.rate)
