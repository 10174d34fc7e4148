"""The sampled closed loop, defined once: plant + controller + sample-and-hold.

    loop = SampledLoop(law, plant_interval, dt)
    loop.function()                   # casadi.Function cl_step (MX graph)
    loop.function("SX")               # the same step as an SX graph (RK4 plants; for fold / map)
    loop.expressions(s, ref, ...)     # the step on the caller's own symbols (inlined)
    loop_state(law, x0, u0, pc)       # s0 = [x0; z0; u0] (also loop.initial_state)
    applied_input(u, u_prev, delay, lo, hi)   # delay, then saturation (numpy or CasADi)
    bounded(x)                        # finite and below BLOWUP

Every closed loop of flatnr is this one: :func:`flatnr.sim.simulate.simulate`
runs ``cl_step`` by ``mapaccum``, :mod:`flatnr.analysis.sweep` folds its SX
form over the grid, :mod:`flatnr.analysis.local` linearises it (delay off, no
actuator limits) and :func:`flatnr.sim.closed_loop.run`, for controllers
written in Python, applies the same input semantics through
:func:`applied_input`.

State layout (one column of length ``n + nz + m``)::

    s = [x; z; u_prev]

``x`` the plant state, ``z`` the controller state, ``u_prev`` the input the
controller returned at the previous sample (the one a one-step delay applies).

Signature::

    cl_step(s, ref, noise, pc, pp, alpha, T, delay, act_lo, act_hi) -> (s_next, out)
    out = [u; status; u_applied]          (2 m + 1)

One sample ``k`` (``t_k = k dt``):

1. the controller measures ``x_k + noise_k`` and steps:
   ``(z_{k+1}, u_k, status_k) = law.step(z_k, x_k + noise_k, ref_k, pc, alpha, T, dt, law.umin, law.umax)``;
2. the plant receives ``u_applied_k = clip(u_prev if delay else u_k, act_lo, act_hi)``
   (:func:`applied_input`);
3. the plant holds it over ``[t_k, t_k + dt)``: ``x_{k+1} = plant(x_k, u_applied_k, pp)``;
4. ``u_prev`` becomes ``u_k`` -- the controller's output, not the clipped one.

``delay`` is a flag (> 0.5: one step late), ``act_lo``/``act_hi`` the actuator
limits (``-inf``/``inf`` for none).  The law's own bounds (``law.umin``,
``law.umax``) stay what the controller is designed for; the actuator limits
are the plant's.  The clip has C ``fmin``/``fmax`` semantics in both forms: a
NaN input becomes the bound (``-inf`` when there is none), so a NaN never
reaches the plant unnoticed as a number -- a Python driver that gets NaN from
its controller treats the update as failed (see :func:`flatnr.sim.closed_loop.run`).
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from flatnr.control.laws import Law

__all__ = ["BLOWUP", "SampledLoop", "applied_input", "bounded", "loop_state", "no_limits"]

#: a state entry beyond this magnitude counts as diverged
BLOWUP = 1e6

_SYMBOLIC = (ca.SX, ca.MX)


def applied_input(u, u_prev, delay, lo, hi):
    """What the plant receives: ``clip(u_prev if delay else u, lo, hi)``.

    Parameters
    ----------
    u, u_prev : array_like or casadi.SX or casadi.MX
        The controller's output now and at the previous sample.
    delay : float or bool or casadi symbol
        One-step input delay when ``> 0.5`` (a number decides at once, a symbol
        at run time through ``if_else``).
    lo, hi : array_like or casadi symbol
        Actuator limits, ``-inf``/``inf`` where none.

    Returns
    -------
    numpy.ndarray or casadi expression
        numpy for numeric arguments, a CasADi expression when ``u`` is symbolic;
        both with ``fmin``/``fmax`` semantics (a NaN entry becomes the bound).
    """
    if isinstance(u, _SYMBOLIC):
        held = ca.if_else(delay > 0.5, u_prev, u) if isinstance(delay, _SYMBOLIC) else \
            (u_prev if float(delay) > 0.5 else u)
        return ca.fmin(ca.fmax(held, lo), hi)
    held = np.asarray(u_prev if float(delay) > 0.5 else u, float)
    return np.fmin(np.fmax(held, np.asarray(lo, float)), np.asarray(hi, float))


def loop_state(law: Law, x0, u0, pc) -> np.ndarray:
    """``s0 = [x0; z0; u0]``: the loop state with the controller state ``z0`` that holds ``u0``."""
    x0, u0 = np.asarray(x0, float).ravel(), np.asarray(u0, float).ravel()
    return np.concatenate([x0, law.initial_state(x0, u0, pc), u0])


def no_limits(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Actuator limits that clip nothing: ``(-inf, inf)`` for each of ``m`` inputs."""
    return np.full(m, -np.inf), np.full(m, np.inf)


def bounded(x, axis=None):
    """Entries finite and below :data:`BLOWUP` in magnitude, all of them (along ``axis``)."""
    x = np.asarray(x, float)
    with np.errstate(invalid="ignore", over="ignore"):
        return (np.isfinite(x) & (np.abs(x) < BLOWUP)).all(axis=axis)


@dataclass(frozen=True, eq=False)      # identity hash: CasADi functions are not comparable
class SampledLoop:
    """One controller step plus one plant interval (see the module doc for layout and order).

    Attributes
    ----------
    law : flatnr.control.laws.Law
        The controller (only ``step``, ``nz``, ``m``, ``umin``, ``umax`` and, for
        :meth:`initial_state`, ``init`` are used).
    plant : casadi.Function
        ``(x, u, p) -> x(t + dt)`` with ``u`` held: :meth:`flatnr.core.plant.Plant.rk4_step`
        or :meth:`~flatnr.core.plant.Plant.cvodes_step` of the simulated model.
    dt : float
        The sample time (the plant interval and the law's ``dt``).
    """

    law: Law
    plant: ca.Function
    dt: float

    @property
    def nx(self) -> int:
        return int(self.plant.size1_in(0))

    @property
    def nz(self) -> int:
        return int(self.law.nz)

    @property
    def m(self) -> int:
        return int(self.law.m)

    @property
    def size(self) -> int:
        """Length of the loop state ``s = [x; z; u_prev]``."""
        return self.nx + self.nz + self.m

    @property
    def sizes(self) -> dict:
        """Lengths of the step's inputs, by name (the signature of the module doc)."""
        st = self.law.step
        return {"s": self.size, "ref": int(st.size1_in(2)), "noise": self.nx, "pc": int(st.size1_in(3)),
                "pp": int(self.plant.size1_in(2)), "alpha": int(st.size1_in(4)), "T": 1, "delay": 1,
                "act_lo": self.m, "act_hi": self.m}

    def initial_state(self, x0, u0, pc) -> np.ndarray:
        """``s0 = [x0; z0; u0]`` (:func:`loop_state`)."""
        return loop_state(self.law, x0, u0, pc)

    def split(self, s):
        """``(x, z, u_prev)`` of a loop state (a column, symbolic or numeric; or the rows of a
        ``(size, K)`` array)."""
        nx, nz = self.nx, self.nz
        return s[:nx], s[nx:nx + nz], s[nx + nz:]

    def split_out(self, out):
        """``(u, status, u_applied)`` of the step's second output."""
        m = self.m
        return out[:m], out[m], out[m + 1:]

    def expressions(self, s, ref, noise, pc, pp, alpha, T, delay, lo, hi):
        """The step on the caller's symbols (SX or MX, numbers where constant): ``(s_next, out)``."""
        xk, zk, u_prev = self.split(s)
        z_next, u, status = self.law.step(zk, xk + noise, ref, pc, alpha, T, self.dt, self.law.umin, self.law.umax)
        u_applied = applied_input(u, u_prev, delay, lo, hi)
        x_next = self.plant(xk, u_applied, pp)
        return ca.vertcat(x_next, z_next, u), ca.vertcat(u, status, u_applied)

    def function(self, symbols: str = "MX") -> ca.Function:
        """``cl_step(s, ref, noise, pc, pp, alpha, T, delay, act_lo, act_hi) -> (s_next, out)``.

        ``symbols="SX"`` builds a scalar graph (cheapest under ``fold``/``map``);
        it needs a plant that evaluates on SX (RK4, not CVODES).
        """
        kind = {"MX": ca.MX, "SX": ca.SX}[symbols]
        names = list(self.sizes)
        args = [kind.sym(name, size) for name, size in self.sizes.items()]
        return ca.Function("cl_step", args, list(self.expressions(*args)), names, ["s_next", "out"])
