"""A generic sampled-data closed loop for controllers written in Python.

    run(model, controller, x0, u0, reference, reference_rate, duration, dt) -> ClosedLoopRun

:func:`flatnr.sim.simulate.simulate` runs an NR :class:`~flatnr.control.laws.Law` as one
compiled CasADi loop; this module runs *any* controller that implements the
:class:`Controller` protocol (an NR law through :class:`LawController`, or the
baselines of :mod:`flatnr.control.baselines`: NMPC, cascaded PID, feedback
linearisation) in a plain Python loop, so that each update can be timed.

The loop, with sample time ``dt`` and ``t_k = k dt``, ``k = 0 .. K-1``:

1. ``u_k = controller.update(t_k, x_k, reference, reference_rate)``, timed
   alone: wall time by :func:`time.perf_counter` and CPU time by
   :func:`time.process_time` (the whole process, so solver helper threads
   count).  The time spent inside the reference functions during the update
   is timed too and kept apart (``ref_wall_s``, ``ref_cpu_s``): evaluating a
   reference in numpy costs 20-80 us a call, more than an NR step, and
   belongs to the trajectory generator, not to the controller.  The metrics
   below report the controller's own time (update minus reference) unless
   asked to include the reference;
2. the plant holds :func:`flatnr.sim.loop.applied_input` of ``u_k`` -- the
   sampled loop's input semantics, as in :func:`flatnr.sim.simulate.simulate`:
   ``u_{k-1}`` with ``input_delay=1``, clipped to the model's input bounds when
   ``saturate=True`` or to ``actuator_limits`` -- over ``[t_k, t_k + dt)`` and is
   integrated by :func:`flatnr.core.plant.plant_rk4` with :data:`PLANT_SUBSTEPS` = 16
   classical RK4 steps per interval, the model file's dynamics at
   ``plant_params`` -- never a controller's internal model or predictor;
3. a state that is non-finite or beyond :data:`BLOWUP` in magnitude, or a NaN
   from the controller, stops the run: the rest of ``x``, ``y`` and ``u`` is NaN,
   ``status`` is -1 from that step and ``diverged`` is set.

The result is a :class:`ClosedLoopRun`, the :class:`flatnr.sim.simulate.Simulation`
of the run with the update timings.

``reference(times)`` maps an array of times to an array ``(len(times), m)``
of the tracked outputs' reference, so a controller may look ahead (a
predictor at ``t + T``, an MPC over its whole horizon).
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import casadi as ca
import numpy as np

from flatnr.core.casadi_bridge import jit_function
from flatnr.control.laws import Law
from flatnr.core.plant import input_bounds, output_function, parameter_vector, plant_rk4
from flatnr.sim.loop import BLOWUP, applied_input, bounded, no_limits
from flatnr.sim.simulate import Simulation

__all__ = ["BLOWUP", "PLANT_SUBSTEPS", "ClosedLoopRun", "Controller", "LawController", "RefFn", "compute_us_max",
           "compute_us_median", "cpu_us_median", "rmse", "rmse_per_output", "run"]

#: RK4 steps per controller interval for the plant
PLANT_SUBSTEPS = 16

RefFn = Callable[[np.ndarray], np.ndarray]


@runtime_checkable
class Controller(Protocol):
    """What :func:`run` needs of a controller.

    ``output_names`` (optional attribute) names the tracked outputs the
    reference is for; without it they are the model's ``outputs``.
    """

    def reset(self, x0: np.ndarray, u0: np.ndarray) -> None:
        """Start from the plant state ``x0`` with ``u0`` as the last applied input."""

    def update(self, t: float, x: np.ndarray, ref_fn: RefFn, rate_fn: RefFn | None = None) -> np.ndarray:
        """The input to apply on ``[t, t + dt)`` for the measured state ``x``."""


# ----------------------------------------------------------------------------
# an NR law as a controller
# ----------------------------------------------------------------------------
class LawController:
    """A :class:`flatnr.control.laws.Law` as a :class:`Controller`: one ``law.step`` per update.

    The step gets ``ref(t + T)`` (followed by ``r'(t + T)`` for ``predictor_ff``,
    from ``rate_fn``).  ``alpha``, ``horizon`` and ``dt`` default to the law's
    (the model file's ``[controller]``); ``dt`` must equal the loop's sample
    time.  The step is specialised once to a CasADi function of ``(z, x, ref)``
    with every other argument fixed and called through CasADi's buffer
    interface (numpy arrays bound once), the cheapest call from Python: a few
    microseconds of overhead plus CasADi's SX virtual machine, which runs the
    quadrotor's predictor step (about 10^4 operations) in some 75 us.
    ``compiled=True`` JIT-compiles the step with the system C compiler
    (CasADi ``jit``, compiler ``shell``, ``-O2``; a few seconds once, then
    about 4 us for the same step) -- the same arithmetic as generated C.

    Attributes
    ----------
    status : int
        The last step's status (:data:`flatnr.control.laws.STATUS`).
    statuses : list of int
        Every status since :meth:`reset`.
    """

    def __init__(self, law: Law, alpha=None, horizon: float | None = None, dt: float | None = None,
                 params=None, compiled: bool = False):
        if law.model is None:
            raise ValueError("LawController needs a law built from a model (law.model is None)")
        d = law.defaults
        self.law = law
        self.model = law.model
        self.alpha = np.broadcast_to(np.asarray(d["alpha"] if alpha is None else alpha, float),
                                     d["alpha"].shape).copy()
        self.horizon = float(d["T"] if horizon is None else horizon)
        self.dt = float(d["dt"] if dt is None else dt)
        self.params = np.asarray(d["p"] if params is None else params, float)
        self.output_names = tuple(law.output_names)
        self.feedforward = law.kind == "predictor_ff"
        z = ca.SX.sym("z", law.nz)
        x = ca.SX.sym("x", law.step.size1_in(1))
        ref = ca.SX.sym("ref", law.step.size1_in(2))
        z_next, u, status = law.step(z, x, ref, self.params, self.alpha, self.horizon, self.dt,
                                     np.asarray(law.umin, float), np.asarray(law.umax, float))
        outs = [ca.vertcat(z_next, u, status)]
        step = jit_function("nr_update", [z, x, ref], outs) if compiled else \
            ca.Function("nr_update", [z, x, ref], outs)
        # evaluated through CasADi's buffer interface: the arguments and the result are numpy
        # arrays bound once, which avoids the ~25 us per argument of converting numpy to DM
        self._step = step
        self._nz, self._m = law.nz, law.m
        self._z = np.zeros(law.nz)
        self._x = np.zeros(x.numel())
        self._ref = np.zeros(ref.numel())
        self._out = np.zeros(step.size1_out(0))
        self._buf, self._eval = step.buffer()
        for i, a in enumerate((self._z, self._x, self._ref)):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(self._out))
        self.status = 0
        self.statuses: list[int] = []

    @property
    def z(self) -> np.ndarray:
        """The controller state (a copy)."""
        return self._z.copy()

    def reset(self, x0, u0) -> None:
        self._z[:] = self.law.initial_state(np.asarray(x0, float), np.asarray(u0, float), self.params)
        self.status = 0
        self.statuses = []

    def update(self, t, x, ref_fn, rate_fn=None) -> np.ndarray:
        ahead = np.array([t + self.horizon])
        m_ref = self._ref.size // 2 if self.feedforward else self._ref.size
        self._ref[:m_ref] = np.asarray(ref_fn(ahead), float).ravel()
        if self.feedforward:
            if rate_fn is None:
                raise ValueError("the feedforward law (predictor_ff) needs the reference rate (reference_rate)")
            self._ref[m_ref:] = np.asarray(rate_fn(ahead), float).ravel()
        self._x[:] = x
        self._eval()
        self._z[:] = self._out[:self._nz]
        self.status = int(self._out[-1])
        self.statuses.append(self.status)
        return self._out[self._nz:self._nz + self._m].copy()


# ----------------------------------------------------------------------------
# the loop
# ----------------------------------------------------------------------------
@dataclass(frozen=True, kw_only=True)
class ClosedLoopRun(Simulation):
    """A sampled closed-loop run of :func:`run`: a :class:`flatnr.sim.simulate.Simulation` with timings.

    The trajectory fields are the simulation's (``t``, ``x``, ``z``, ``y``, ``ref`` with
    ``K + 1`` rows, ``u``, ``u_applied``, ``status`` with ``K``; ``diverged``,
    ``diverged_at``, ``error``, ``rmse``).  ``z`` is the controller state when the
    controller exposes one (``LawController.z``), else it has no columns; ``status`` is
    the controller's ``statuses`` when it keeps them, else 0, and -1 from the step
    where the run diverged.  After a divergence the remaining rows are NaN.

    Attributes
    ----------
    wall_s, cpu_s : numpy.ndarray
        Wall and CPU seconds of each ``update`` call alone (``K`` rows).
    ref_wall_s, ref_cpu_s : numpy.ndarray
        The part of them spent evaluating the reference (see :attr:`controller_wall_s`).
    controller : str
        The controller's class name.
    info : dict
        The controller's per-update statistics when it keeps any (``statuses`` of a
        :class:`LawController`, ``stats`` of an NMPC).
    """

    wall_s: np.ndarray
    cpu_s: np.ndarray
    ref_wall_s: np.ndarray
    ref_cpu_s: np.ndarray
    controller: str
    info: dict = field(default_factory=dict)

    @property
    def controller_wall_s(self) -> np.ndarray:
        """Wall seconds of each update without the reference evaluation."""
        return self.wall_s - self.ref_wall_s

    @property
    def controller_cpu_s(self) -> np.ndarray:
        """CPU seconds of each update without the reference evaluation."""
        return self.cpu_s - self.ref_cpu_s


class _TimedReference:
    """A reference function that adds the wall and CPU time of its calls to counters."""

    def __init__(self, fn: RefFn | None):
        self.fn = fn
        self.wall = self.cpu = 0.0

    def __call__(self, times):
        c0, w0 = time.process_time(), time.perf_counter()
        try:
            return self.fn(times)
        finally:
            w1, c1 = time.perf_counter(), time.process_time()
            self.wall += w1 - w0
            self.cpu += c1 - c0


def run(model, controller: Controller, x0, u0, reference: RefFn, reference_rate: RefFn | None,
        duration: float, dt: float, plant_params=None, *, saturate: bool = False, actuator_limits=None,
        input_delay: int = 0) -> ClosedLoopRun:
    """Run ``controller`` on the model's plant for ``duration`` seconds at the sample time ``dt``.

    The input semantics are the loop's (:mod:`flatnr.sim.loop`): the plant holds
    :func:`~flatnr.sim.loop.applied_input` of the controller's output -- one step late with
    ``input_delay=1`` (the first interval holds ``u0``), clipped to the actuator limits.

    Parameters
    ----------
    model : flatnr.Model
        The plant (its dynamics, at ``plant_params``, default the nominal values).
    controller : Controller
        Reset with ``(x0, u0)`` before the first update.
    x0, u0 : array_like
        Initial state and the input held before ``t = 0``.
    reference, reference_rate : callable
        ``times -> (len(times), m)``; the rate may be None (controllers that
        need it then raise).
    saturate : bool, optional
        Clip the input the plant receives to the model's bounds (actuator saturation).
    actuator_limits : tuple of array_like, optional
        ``(lo, hi)`` to clip to instead (not together with ``saturate``).
    input_delay : {0, 1}, optional
        Apply each input one controller step late.

    Returns
    -------
    ClosedLoopRun
        A controller returning NaN ends the run as diverged at that step.
    """
    dt = float(dt)
    steps = round(duration / dt)
    if not (dt > 0 and np.isfinite(dt)) or steps < 1:
        raise ValueError(f"need dt > 0 and a duration of at least one step (dt = {dt}, duration = {duration})")
    own_dt = getattr(controller, "dt", None)
    if own_dt is not None and abs(float(own_dt) - dt) > 1e-9 * dt:
        raise ValueError(f"the controller runs at dt = {own_dt:g} s, the loop at dt = {dt:g} s; make them equal")
    if input_delay not in (0, 1):
        raise ValueError(f"input_delay must be 0 or 1 step, not {input_delay!r}")
    names = tuple(getattr(controller, "output_names", None) or (o.name for o in model.outputs))
    pp = parameter_vector(model) if plant_params is None \
        else np.asarray(plant_params, float)
    plant = plant_rk4(model, dt, PLANT_SUBSTEPS)
    h = output_function(model, names)
    x0, u0 = np.asarray(x0, float).ravel(), np.asarray(u0, float).ravel()
    n, m = model.n, model.m
    lo, hi = _limits(model, m, saturate, actuator_limits)
    t = np.arange(steps + 1) * dt
    X = np.full((steps + 1, n), np.nan)
    U = np.full((steps, m), np.nan)
    UA = np.full((steps, m), np.nan)
    wall, cpu = np.full(steps, np.nan), np.full(steps, np.nan)
    ref_wall, ref_cpu = np.full(steps, np.nan), np.full(steps, np.nan)
    ref_timed = _TimedReference(reference)
    rate_timed = _TimedReference(reference_rate) if reference_rate is not None else None
    X[0] = x0
    controller.reset(x0.copy(), u0.copy())
    Z = _controller_states(controller, steps)
    diverged_at = None
    x, u_prev = x0, u0
    for k in range(steps):
        ref_timed.wall = ref_timed.cpu = 0.0
        if rate_timed is not None:
            rate_timed.wall = rate_timed.cpu = 0.0
        c0, w0 = time.process_time(), time.perf_counter()
        u = controller.update(float(t[k]), x.copy(), ref_timed, rate_timed)
        w1, c1 = time.perf_counter(), time.process_time()
        wall[k], cpu[k] = w1 - w0, c1 - c0
        ref_wall[k] = ref_timed.wall + (rate_timed.wall if rate_timed is not None else 0.0)
        ref_cpu[k] = ref_timed.cpu + (rate_timed.cpu if rate_timed is not None else 0.0)
        U[k] = u = np.asarray(u, float).ravel()
        UA[k] = applied_input(u, u_prev, input_delay, lo, hi)
        u_prev = u
        usable = np.all(np.isfinite(UA[k])) and not np.any(np.isnan(u))
        with np.errstate(invalid="ignore", over="ignore"):
            x_next = plant(x, UA[k], pp).full().ravel() if usable else np.full(n, np.nan)
        if not bounded(x_next):
            diverged_at = float(t[k + 1])
            break
        X[k + 1] = x = x_next
        if Z.shape[1]:
            Z[k + 1] = controller.z
    ok = np.all(np.isfinite(X), axis=1)
    Y = np.full((steps + 1, len(names)), np.nan)
    if ok.any():
        Y[ok] = np.array(h.map(int(ok.sum()))(X[ok].T, pp)).T
    R = np.asarray(reference(t), float).reshape(steps + 1, -1)
    info = _controller_info(controller)
    return ClosedLoopRun(t=t, x=X, u=U, u_applied=UA, y=Y, ref=R, z=Z,
                         status=_statuses(info, steps, None if diverged_at is None else k),
                         wall_s=wall, cpu_s=cpu, ref_wall_s=ref_wall, ref_cpu_s=ref_cpu, output_names=names,
                         controller=type(controller).__name__,
                         integrator=f"rk4, {PLANT_SUBSTEPS} substeps per interval of {dt:g} s", info=info)


def _limits(model, m: int, saturate: bool, actuator_limits) -> tuple[np.ndarray, np.ndarray]:
    """The actuator limits of :func:`run`: the model's bounds, the given ones or none."""
    if saturate and actuator_limits is not None:
        raise ValueError("pass either saturate=True (the model's bounds) or actuator_limits, not both")
    if saturate:
        return tuple(np.array(b, float) for b in input_bounds(model, m))
    if actuator_limits is not None:
        return tuple(np.broadcast_to(np.asarray(b, float), (m,)).copy() for b in actuator_limits)
    return no_limits(m)


def _controller_states(controller, steps: int) -> np.ndarray:
    """``(steps + 1, nz)`` NaN rows for the controller state, row 0 filled (no columns when the
    controller exposes no ``z`` array)."""
    z0 = getattr(controller, "z", None)
    if not isinstance(z0, np.ndarray):
        return np.zeros((steps + 1, 0))
    Z = np.full((steps + 1, z0.size), np.nan)
    Z[0] = z0.ravel()
    return Z


def _statuses(info: dict, steps: int, failed: int | None) -> np.ndarray:
    """Per step: the controller's status when it keeps them (else 0), -1 from the failed step on."""
    status = np.zeros(steps, int)
    kept = info.get("statuses")
    if kept:
        k = min(len(kept), steps)
        status[:k] = np.asarray(kept[:k], int)
    if failed is not None:
        status[failed:] = -1
    return status


def _controller_info(controller) -> dict:
    info = {}
    for key in ("statuses", "stats"):
        value = getattr(controller, key, None)
        if isinstance(value, list):
            info[key] = list(value)
    return info


# ----------------------------------------------------------------------------
# metrics
# ----------------------------------------------------------------------------
def rmse(run_: Simulation, outputs: Sequence[str | int] | None = None, t_from: float = 0.0) -> float:
    """``sqrt(mean_k |e_k|^2)`` over the samples with ``t_k >= t_from`` (``e = r - y`` of the chosen outputs,
    Euclidean norm, outputs in their own units; ``inf`` for a diverged run); :meth:`Simulation.rmse`."""
    return run_.rmse(outputs, t_from)


def rmse_per_output(run_: Simulation, t_from: float = 0.0) -> dict[str, float]:
    """Per output ``sqrt(mean_k e_i^2)`` over ``t_k >= t_from``; :meth:`Simulation.rmse_per_output`."""
    return run_.rmse_per_output(t_from)


def _us(values: np.ndarray, fn) -> float:
    v = values[np.isfinite(values)]
    return float(fn(v) * 1e6) if v.size else float("nan")


def compute_us_median(run_: ClosedLoopRun, include_reference: bool = False) -> float:
    """Median wall time of one ``update`` [microseconds], without the reference evaluation unless asked."""
    return _us(run_.wall_s if include_reference else run_.controller_wall_s, np.median)


def compute_us_max(run_: ClosedLoopRun, include_reference: bool = False) -> float:
    """Largest wall time of one ``update`` [microseconds], without the reference evaluation unless asked."""
    return _us(run_.wall_s if include_reference else run_.controller_wall_s, np.max)


def cpu_us_median(run_: ClosedLoopRun, include_reference: bool = False) -> float:
    """Median CPU time (process, all threads) of one ``update`` [microseconds], without the reference
    evaluation unless asked."""
    return _us(run_.cpu_s if include_reference else run_.controller_cpu_s, np.median)
