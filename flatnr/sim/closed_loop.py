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
2. the plant holds ``u_k`` (clipped to the model's input bounds when
   ``saturate=True``) over ``[t_k, t_k + dt)`` and is integrated by
   :func:`flatnr.core.plant.plant_rk4` with :data:`PLANT_SUBSTEPS` = 16
   classical RK4 steps per interval, the model file's dynamics at
   ``plant_params`` -- never a controller's internal model or predictor;
3. a state that is non-finite or beyond :data:`BLOWUP` in magnitude stops the
   run: the rest of ``x``, ``y`` and ``u`` is NaN and ``diverged`` is set.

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
from flatnr.core.plant import output_function, parameter_vector, plant_rk4

__all__ = ["BLOWUP", "PLANT_SUBSTEPS", "ClosedLoopRun", "Controller", "LawController", "RefFn", "compute_us_max",
           "compute_us_median", "cpu_us_median", "rmse", "rmse_per_output", "run"]

#: RK4 steps per controller interval for the plant
PLANT_SUBSTEPS = 16
#: a state entry beyond this magnitude counts as diverged
BLOWUP = 1e6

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
@dataclass(frozen=True)
class ClosedLoopRun:
    """A sampled closed-loop run.

    ``t``, ``x``, ``y``, ``ref`` have ``K + 1`` rows (``t_k = k dt``); ``u``,
    ``u_applied``, ``wall_s``, ``cpu_s`` have ``K`` rows: ``u[k]`` is what
    the controller returned at ``t_k`` and ``u_applied[k]`` what the plant
    held on ``[t_k, t_{k+1})``.  ``wall_s``/``cpu_s`` are the wall and CPU
    seconds of each ``update`` call alone, ``ref_wall_s``/``ref_cpu_s`` the
    part of them spent evaluating the reference (see :attr:`controller_wall_s`).
    After a divergence (``diverged``, first detected at ``diverged_at``) the
    remaining rows are NaN.  ``info`` holds the controller's per-update
    statistics when it keeps any (``statuses`` of a :class:`LawController`,
    ``stats`` of an NMPC).
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    y: np.ndarray
    ref: np.ndarray
    wall_s: np.ndarray
    cpu_s: np.ndarray
    ref_wall_s: np.ndarray
    ref_cpu_s: np.ndarray
    output_names: tuple[str, ...]
    controller: str
    diverged: bool = False
    diverged_at: float | None = None
    integrator: str = ""
    info: dict = field(default_factory=dict)

    @property
    def controller_wall_s(self) -> np.ndarray:
        """Wall seconds of each update without the reference evaluation."""
        return self.wall_s - self.ref_wall_s

    @property
    def controller_cpu_s(self) -> np.ndarray:
        """CPU seconds of each update without the reference evaluation."""
        return self.cpu_s - self.ref_cpu_s

    @property
    def error(self) -> np.ndarray:
        """``ref - y``, ``(K + 1, m)``."""
        return self.ref - self.y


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


def _model_bounds(model) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array([-np.inf if i.min is None else float(i.min) for i in model.inputs])
    hi = np.array([np.inf if i.max is None else float(i.max) for i in model.inputs])
    return lo, hi


def run(model, controller: Controller, x0, u0, reference: RefFn, reference_rate: RefFn | None,
        duration: float, dt: float, plant_params=None, *, saturate: bool = False) -> ClosedLoopRun:
    """Run ``controller`` on the model's plant for ``duration`` seconds at the sample time ``dt``.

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
    """
    dt = float(dt)
    steps = round(duration / dt)
    if not (dt > 0 and np.isfinite(dt)) or steps < 1:
        raise ValueError(f"need dt > 0 and a duration of at least one step (dt = {dt}, duration = {duration})")
    own_dt = getattr(controller, "dt", None)
    if own_dt is not None and abs(float(own_dt) - dt) > 1e-9 * dt:
        raise ValueError(f"the controller runs at dt = {own_dt:g} s, the loop at dt = {dt:g} s; make them equal")
    names = tuple(getattr(controller, "output_names", None) or (o.name for o in model.outputs))
    pp = parameter_vector(model) if plant_params is None \
        else np.asarray(plant_params, float)
    plant = plant_rk4(model, dt, PLANT_SUBSTEPS)
    h = output_function(model, names)
    x0, u0 = np.asarray(x0, float).ravel(), np.asarray(u0, float).ravel()
    n, m = model.n, model.m
    lo, hi = _model_bounds(model) if saturate else (np.full(m, -np.inf), np.full(m, np.inf))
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
    diverged_at = None
    x = x0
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
        u = np.asarray(u, float).ravel()
        U[k] = u
        UA[k] = np.clip(u, lo, hi)
        with np.errstate(invalid="ignore", over="ignore"):
            x_next = plant(x, UA[k], pp).full().ravel() if np.all(np.isfinite(UA[k])) else np.full(n, np.nan)
            bad = not (np.all(np.isfinite(x_next)) and np.max(np.abs(x_next)) < BLOWUP)
        if bad:
            diverged_at = float(t[k + 1])
            break
        X[k + 1] = x = x_next
    ok = np.all(np.isfinite(X), axis=1)
    Y = np.full((steps + 1, len(names)), np.nan)
    if ok.any():
        Y[ok] = np.array(h.map(int(ok.sum()))(X[ok].T, pp)).T
    R = np.asarray(reference(t), float).reshape(steps + 1, -1)
    return ClosedLoopRun(t=t, x=X, u=U, u_applied=UA, y=Y, ref=R, wall_s=wall, cpu_s=cpu,
                         ref_wall_s=ref_wall, ref_cpu_s=ref_cpu, output_names=names,
                         controller=type(controller).__name__, diverged=diverged_at is not None,
                         diverged_at=diverged_at,
                         integrator=f"rk4, {PLANT_SUBSTEPS} substeps per interval of {dt:g} s",
                         info=_controller_info(controller))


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
def _select(run_: ClosedLoopRun, outputs: Sequence[str | int] | None) -> np.ndarray:
    if outputs is None:
        return np.arange(len(run_.output_names))
    return np.array([run_.output_names.index(o) if isinstance(o, str) else int(o) for o in outputs])


def rmse(run_: ClosedLoopRun, outputs: Sequence[str | int] | None = None, t_from: float = 0.0) -> float:
    """``sqrt(mean_k |e_k|^2)`` over the samples with ``t_k >= t_from`` (``e = r - y`` of the chosen outputs,
    Euclidean norm, outputs in their own units; ``inf`` for a diverged run)."""
    if run_.diverged:
        return float("inf")
    cols = _select(run_, outputs)
    e = run_.error[run_.t >= t_from - 1e-12][:, cols]
    return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))


def rmse_per_output(run_: ClosedLoopRun, t_from: float = 0.0) -> dict[str, float]:
    """Per output ``sqrt(mean_k e_i^2)`` over ``t_k >= t_from``."""
    e = run_.error[run_.t >= t_from - 1e-12]
    return {n: float(np.sqrt(np.nanmean(e[:, i] ** 2))) for i, n in enumerate(run_.output_names)}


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
