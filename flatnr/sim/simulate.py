"""Closed-loop simulation: the original nonlinear plant with an NR law in the loop.

The controller runs at its sample time ``dt`` with sample-and-hold; between
samples the plant is integrated with a checked accuracy, never by the
controller's own predictor: classical RK4 on a fine grid whose local error is
controlled by step doubling (below 1e-10 relative per controller step), or
CasADi's CVODES (rtol 1e-10, atol 1e-12) when that does not succeed.  One controller step plus one
plant interval is the loop's step (:class:`flatnr.sim.loop.SampledLoop`: noise, one-step delay and
actuator limits as documented there) and ``mapaccum`` runs it 2,000 steps per call, so a
simulation costs a few compiled loops instead of a Python loop of small calls, and a time limit
is honoured between them.
"""
from __future__ import annotations

import contextlib
import io
import os
import sys
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable

import casadi as ca
import numpy as np

from flatnr.control.laws import Law
from flatnr.core.errors import LimitError
from flatnr.core.plant import CVODES_ATOL as ATOL, CVODES_RTOL as RTOL, output_function, parameter_vector, plant_rk4, plant_step
from flatnr.sim.loop import BLOWUP, SampledLoop, bounded, loop_state, no_limits

__all__ = ["BLOWUP", "MAX_MEMORY", "MAX_STEPS", "Simulation", "check_run_size", "run_memory",
           "simulate"]

#: local (per controller step) relative error the RK4 run must reach (else CVODES is used)
CHECKED_RTOL = 1e-10
MAX_SUBSTEPS = 64
#: at most this many controller steps (duration / dt) in one simulation
MAX_STEPS = 1_000_000
#: the estimated memory of one simulation (:func:`run_memory`) may not exceed this [bytes]
MAX_MEMORY = 2 * 1024 ** 3


def run_memory(steps: int, n: int, m: int, nz: int | None = None, nref: int | None = None) -> int:
    """Estimated peak memory of a simulation of ``steps`` controller steps [bytes].

    Per step the run holds the loop state ``[x; z; u_prev]`` and the outputs ``[u; status; u_applied]``
    about four times over (CasADi's result, its numpy copy, the error check's halves, the
    transposed record), the reference ahead and now, the noise and the outputs: 8 bytes each.
    ``nz`` defaults to ``n + m`` (a generous controller state), ``nref`` to ``2 m``.
    """
    nz = n + m if nz is None else nz
    nref = 2 * m if nref is None else nref
    per_step = 4 * (n + nz + m) + 4 * (2 * m + 1) + 2 * nref + 2 * n + 2 * m
    return 8 * int(steps) * per_step


def check_run_size(duration: float, dt: float, n: int, m: int, nz: int | None = None, nref: int | None = None,
                   what: str = "the simulation", advice: str = "shorten --duration or raise --dt") -> int:
    """The number of controller steps of ``duration`` at ``dt``; :class:`LimitError` beyond :data:`MAX_STEPS`
    or :data:`MAX_MEMORY` (checked before any work, so that a huge duration or a tiny ``dt`` is a message
    and never a MemoryError)."""
    try:
        ratio = float(duration) / float(dt)
    except (ZeroDivisionError, OverflowError, TypeError, ValueError):
        ratio = float("inf")
    if not ratio < MAX_STEPS + 0.5:
        shown = "more than 1e300" if not np.isfinite(ratio) else f"{ratio:.4g}"
        raise LimitError(f"{what}: {duration:g} s at dt = {dt:g} s is {shown} controller steps; at most "
                         f"{MAX_STEPS} are simulated (the cap on steps per run): {advice}")
    steps = int(round(ratio))
    need = run_memory(steps, n, m, nz, nref)
    if need > MAX_MEMORY:
        raise LimitError(f"{what}: {steps} steps of a loop with {n} states and {m} inputs need about "
                         f"{need / 2 ** 20:.0f} MiB; at most {MAX_MEMORY // 2 ** 20} MiB per run (the memory cap): "
                         f"{advice}")
    return steps


@dataclass(frozen=True)
class Simulation:
    """A sampled closed-loop run: what :func:`simulate` and :func:`flatnr.sim.closed_loop.run` return.

    Row ``k`` is the sample at ``t[k] = k dt``.  ``t``, ``x``, ``z``, ``y``, ``ref``
    have ``K + 1`` rows; ``u``, ``u_applied`` and ``status`` have ``K``: ``u[k]`` is
    what the controller returned at ``t[k]`` and ``u_applied[k]`` what the plant held
    on ``[t[k], t[k+1])`` (after the delay and the actuator limits,
    :func:`flatnr.sim.loop.applied_input`).

    Attributes
    ----------
    t : numpy.ndarray
    x, z : numpy.ndarray
        Plant and controller states (``z`` has no columns for a controller without one).
    u, u_applied : numpy.ndarray
    y, ref : numpy.ndarray
        The tracked outputs and their reference at ``t`` (not ``t + T``).
    status : numpy.ndarray of int
        The controller's status per step (:data:`flatnr.control.laws.STATUS`); -1 from the
        step whose plant interval failed or left :data:`flatnr.sim.loop.BLOWUP` (diverged).
    integrator : str
        How the plant was integrated, with its error estimate.
    output_names : tuple of str
        Names of the columns of ``y`` and ``ref``.
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ref: np.ndarray
    status: np.ndarray
    z: np.ndarray
    integrator: str = ""
    u_applied: np.ndarray | None = None
    output_names: tuple[str, ...] = ()

    @property
    def error(self) -> np.ndarray:
        """``ref - y``, ``(K + 1, len(output_names))``."""
        return self.ref - self.y

    @property
    def outputs(self) -> dict[str, np.ndarray]:
        """The columns of ``y`` by output name."""
        return {name: self.y[:, i] for i, name in enumerate(self.output_names)}

    @property
    def diverged(self) -> bool:
        """Whether a plant interval failed (``status == -1`` somewhere)."""
        return bool(np.any(self.status == -1))

    @property
    def diverged_at(self) -> float | None:
        """The first sample time whose state is missing (the end of the failed interval), or None."""
        failed = np.flatnonzero(self.status == -1)
        return float(self.t[failed[0] + 1]) if failed.size else None

    def columns(self, outputs=None) -> np.ndarray:
        """Column indices of these outputs (names or indices; None: all)."""
        if outputs is None:
            return np.arange(self.y.shape[1])
        return np.array([self.output_names.index(o) if isinstance(o, str) else int(o) for o in outputs], int)

    def rmse(self, outputs=None, t_from: float = 0.0) -> float:
        """``sqrt(mean_k |e_k|^2)`` over the samples with ``t_k >= t_from`` (``e = ref - y`` of the chosen
        outputs, Euclidean norm, outputs in their own units); ``inf`` for a diverged run."""
        if self.diverged:
            return float("inf")
        e = self.error[self.t >= t_from - 1e-12][:, self.columns(outputs)]
        return float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))

    def rmse_per_output(self, t_from: float = 0.0) -> dict[str, float]:
        """Per output ``sqrt(mean_k e_i^2)`` over ``t_k >= t_from`` (NaN samples left out)."""
        e = self.error[self.t >= t_from - 1e-12]
        return {n: float(np.sqrt(np.nanmean(e[:, i] ** 2))) for i, n in enumerate(self.output_names)}


@contextlib.contextmanager
def _quiet():
    """Silence CasADi/CVODES diagnostics (printed at C level) while a diverging run fails."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    null = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(null, 1)
        os.dup2(null, 2)
        with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
            yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved + [null]:
            os.close(fd)


@lru_cache(maxsize=32)
def _one_step(law: Law, dt: float, substeps: int = 0, plant_model=None) -> ca.Function:
    """The loop's step (:class:`flatnr.sim.loop.SampledLoop`, MX) with the plant integrated by CVODES
    (``substeps = 0``) or by ``substeps`` RK4 steps."""
    model = law.model if plant_model is None else plant_model
    plant = plant_step(model, dt) if substeps == 0 else plant_rk4(model, dt, substeps)
    return SampledLoop(law, plant, dt).function("MX")


@lru_cache(maxsize=32)
def _loop(law: Law, dt: float, steps: int, substeps: int = 0, plant_model=None) -> ca.Function:
    return _one_step(law, dt, substeps, plant_model).mapaccum("cl", steps, [0], [0])


#: controller steps per CasADi call. A time limit (flatnr.core.timeout) fires only between calls into
#: CasADi, never inside one, so a run is evaluated in chunks of this many steps: a 400,000-step run with
#: --timeout 0.5 stopped after 8-16 s as one call. The numbers are those of one call (the same step
#: function, in the same order); 2,000 steps of the costliest bundled loop take about 0.1 s.
CHUNK_STEPS = 2000


def _accumulate(law: Law, dt: float, s0, args: tuple, substeps: int, plant_model):
    """(states, outs) of the loop over every step of ``args`` (references and noise one column per
    step, the other arguments constant), :data:`CHUNK_STEPS` steps per call."""
    refs, noise, *const = args
    steps = refs.shape[1]
    states, outs, s = [], [], s0
    for a in range(0, steps, CHUNK_STEPS):
        b = min(a + CHUNK_STEPS, steps)
        st, out = (np.array(v) for v in _loop(law, dt, b - a, substeps, plant_model)(s, refs[:, a:b], noise[:, a:b],
                                                                                        *const))
        states.append(st)
        outs.append(out)
        s = st[:, -1]
    return np.hstack(states), np.hstack(outs)


def _plant_ends(model, dt: float, substeps: int, X, U, pp) -> np.ndarray:
    """The plant integrated over every interval from X with U held, :data:`CHUNK_STEPS` per call."""
    count = X.shape[1]
    return np.hstack([np.array(_plant_map(model, dt, substeps, min(CHUNK_STEPS, count - a))(
        X[:, a:a + CHUNK_STEPS], U[:, a:a + CHUNK_STEPS], pp)) for a in range(0, count, CHUNK_STEPS)])


def _run_checked(law: Law, dt: float, s0, args: tuple, rtol: float, plant_model=None):
    """RK4 on a fine grid with local error control by step doubling.

    The loop runs with ``n`` RK4 substeps per controller step; then every
    interval of that run is integrated again from its start with ``n/2`` and
    ``n`` substeps (one batched call each) and the two ends compared: the
    difference bounds the local error (about 16 times the ``n``-substep
    error).  If it exceeds ``rtol`` anywhere, ``n`` doubles.  Controlling the
    local error, as adaptive integrators do, keeps the check meaningful for
    loops that amplify small differences (unstable or chaotic ones), where two
    whole runs would never agree.

    Why not CVODES here: a CasADi integrator call costs 40-100 us of set-up per
    controller step whatever the plugin, which caps a 60 s run at dt = 0.01 s
    near 100x real time; the RK4 graph costs about 1 us per step.  A loop
    that diverges (a state beyond :data:`BLOWUP`) is returned with NaN from
    there (status -1).  Returns None when no ``n`` up to :data:`MAX_SUBSTEPS`
    passes (a stiff or non-smooth plant); the caller then falls back to CVODES.
    """
    model, m = (law.model if plant_model is None else plant_model), law.m
    nx, steps = model.n, args[0].shape[1]
    pp = args[3]
    n = 4
    while n <= MAX_SUBSTEPS:
        states, outs = _accumulate(law, dt, s0, args, n, plant_model)
        X = np.hstack([s0[:nx, None], states[:nx, :-1]])          # start of every interval
        U = outs[m + 1:, :]                                          # the input the plant received
        ok = bounded(states[:nx], axis=0)
        cut = steps if ok.all() else int(np.argmax(~ok))
        if cut == 0:
            err = 0.0
        else:
            half = _plant_ends(model, dt, n // 2, X[:, :cut], U[:, :cut], pp)
            full = _plant_ends(model, dt, n, X[:, :cut], U[:, :cut], pp)
            with np.errstate(invalid="ignore", over="ignore"):
                err = float(np.nanmax(np.abs(half - full) / (1.0 + np.abs(full))))
        if err <= rtol:
            if cut < steps:
                states[:, cut:] = np.nan
                outs[:, cut:] = np.nan
            return states, outs, err / 15.0, n
        n *= 2
    return None


@lru_cache(maxsize=64)
def _plant_map(model, dt: float, substeps: int, count: int) -> ca.Function:
    return plant_rk4(model, dt, substeps).map(count)


def _run(law: Law, dt: float, s0, args: tuple, plant_model=None):
    """CVODES: all steps in one call; if the plant integration fails (the loop diverged), step
    by step up to the failure and NaN after it."""
    refs, noise, *const = args
    steps = refs.shape[1]
    try:
        with _quiet():
            return _accumulate(law, dt, s0, args, 0, plant_model)
    except RuntimeError:
        pass
    one = _one_step(law, dt, 0, plant_model)
    states = np.full((s0.size, steps), np.nan)
    outs = np.full((2 * law.m + 1, steps), np.nan)
    s = s0
    with _quiet():
        for k in range(steps):
            try:
                nxt, out = one(s, refs[:, k], noise[:, k], *const)
            except RuntimeError:
                break
            s = np.array(nxt).ravel()
            states[:, k], outs[:, k] = s, np.array(out).ravel()
    return states, outs


def simulate(law: Law, x0, u0, reference: Callable[[np.ndarray], np.ndarray], duration: float,
             reference_rate: Callable[[np.ndarray], np.ndarray] | None = None, *,
             alpha=None, horizon=None, dt=None, params=None, plant_params=None,
             integrator: str = "auto", noise_std=None, noise_seed: int = 0, input_delay: int = 0,
             actuator_limits=None, plant=None, target=None) -> Simulation:
    """Simulate ``duration`` seconds of the closed loop from ``x0`` with the controller holding ``u0``.

    ``reference(t)`` maps an array of times to an array (len(t), m) of the
    tracked outputs' reference; the controller gets ``reference(t_k + T)``
    (and ``reference_rate(t_k + T)`` for the feedforward law).
    ``plant_params`` (default: the controller's) allows model mismatch;
    ``noise_std`` (scalar or per state) adds Gaussian measurement noise to the
    state the controller sees (seeded by ``noise_seed``); ``input_delay=1``
    applies each input one step late; ``actuator_limits=(lo, hi)`` clips the
    input the plant receives.  ``plant`` (a model with the same states and
    inputs) replaces the law's own model as the simulated plant, e.g. a law
    designed on a linearisation driving the nonlinear plant.
    ``target`` (an object with ``value``/``rate`` like
    :class:`flatnr.control.shaping.ShapedReference`) replaces ``reference`` as what the
    controller receives (``target.value(t_k + T)``); ``reference`` still
    defines the recorded error.
    ``integrator``: ``"cvodes"`` (rtol 1e-10, atol 1e-12), ``"rk4"`` (local
    error control by step doubling, see :func:`_run_checked`) or ``"auto"``
    (rk4, falling back to cvodes when that does not succeed).
    """
    if integrator not in ("auto", "rk4", "cvodes"):
        raise ValueError(f"integrator must be 'auto', 'rk4' or 'cvodes', not {integrator!r}")
    d = law.defaults
    alpha = d["alpha"] if alpha is None else np.broadcast_to(np.asarray(alpha, float), d["alpha"].shape)
    T = d["T"] if horizon is None else float(horizon)
    dt = d["dt"] if dt is None else float(dt)
    pc = d["p"] if params is None else np.asarray(params, float)
    if plant_params is not None:
        pp = np.asarray(plant_params, float)
    elif plant is not None:
        pp = parameter_vector(plant)
    else:
        pp = pc
    if not (np.isfinite(duration) and duration > 0 and np.isfinite(dt) and dt > 0):
        raise ValueError(f"duration and dt must be positive and finite, not {duration!r} and {dt!r}")
    steps = check_run_size(duration, dt, law.model.n, law.m, law.nz, int(law.step.size1_in(2)))
    if steps < 1:
        raise ValueError(f"duration {duration} is shorter than one controller step dt = {dt}")
    t = np.arange(steps + 1) * dt
    given, given_rate = (reference, reference_rate) if target is None else (target.value, target.rate)
    r_ahead = np.atleast_2d(np.asarray(given(t[:-1] + T), float).reshape(steps, -1))
    if law.kind == "predictor_ff":
        if given_rate is None:
            raise ValueError("the feedforward law needs reference_rate")
        rd = np.asarray(given_rate(t[:-1] + T), float).reshape(steps, -1)
        r_ahead = np.hstack([r_ahead, rd])
    if input_delay not in (0, 1):
        raise ValueError(f"input_delay must be 0 or 1 step, not {input_delay!r}")
    x0, u0 = np.asarray(x0, float), np.asarray(u0, float)
    nx = law.model.n
    noise = np.zeros((nx, steps))
    if noise_std is not None:
        std = np.broadcast_to(np.asarray(noise_std, float), (nx,))
        noise = np.random.default_rng(noise_seed).normal(size=(steps, nx)).T * std[:, None]
    lo, hi = no_limits(law.m) if actuator_limits is None else \
        (np.broadcast_to(np.asarray(actuator_limits[0], float), (law.m,)),
         np.broadcast_to(np.asarray(actuator_limits[1], float), (law.m,)))
    s0 = loop_state(law, x0, u0, pc)
    args = (r_ahead.T, noise, pc, pp, alpha, T, float(input_delay), lo, hi)
    if plant is not None and (plant.n != law.model.n or plant.m != law.m):
        raise ValueError(f"plant '{plant.name}' has {plant.n} states and {plant.m} inputs; the law needs "
                         f"{law.model.n} and {law.m}")
    checked = None if integrator == "cvodes" else _run_checked(law, dt, s0, args, CHECKED_RTOL, plant)
    if checked is not None:
        states, outs, err, substeps = checked
        method = f"rk4, {substeps} substeps per controller step (local error by step doubling ~{err:.1e})"
    elif integrator == "rk4":
        raise ValueError(f"RK4 with up to {MAX_SUBSTEPS} substeps per step did not reach {CHECKED_RTOL:g}; "
                         "use the cvodes integrator")
    else:
        states, outs = _run(law, dt, s0, args, plant)
        method = f"cvodes (rtol {RTOL:g}, atol {ATOL:g})"
    states = np.hstack([s0[:, None], states]).T
    outs = outs.T
    h = output_function(law.model, law.output_names)
    y = np.array(h.map(steps + 1)(states[:, :nx].T, pc)).T      # the law's output definitions
    ref_now = np.asarray(reference(t), float).reshape(steps + 1, -1)
    m = law.m
    return Simulation(t=t, x=states[:, :nx], z=states[:, nx:nx + law.nz], u=outs[:, :m], y=y, ref=ref_now,
                      status=np.where(np.isfinite(outs[:, m]), outs[:, m], -1).astype(int),
                      integrator=method, u_applied=outs[:, m + 1:], output_names=tuple(law.output_names))
