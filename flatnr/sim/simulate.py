"""Closed-loop simulation: the original nonlinear plant with an NR law in the loop.

The controller runs at its sample time ``dt`` with sample-and-hold; between
samples the plant is integrated with a checked accuracy, never by the
controller's own predictor: classical RK4 on a fine grid whose local error is
controlled by step doubling (below 1e-10 relative per controller step), or
CasADi's CVODES (rtol 1e-10, atol 1e-12) when that does not succeed.  One controller step plus one plant interval
is a CasADi Function and ``mapaccum`` runs the whole horizon in one call, so a
simulation costs one compiled loop instead of a Python loop of small calls.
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
from flatnr.core.plant import CVODES_ATOL as ATOL, CVODES_RTOL as RTOL, output_function, parameter_vector, plant_rk4, plant_step

__all__ = ["Simulation", "simulate"]

#: local (per controller step) relative error the RK4 run must reach (else CVODES is used)
CHECKED_RTOL = 1e-10
MAX_SUBSTEPS = 64
#: a state beyond this magnitude counts as diverged (the two runs are compared before it)
BLOWUP = 1e6


@dataclass(frozen=True)
class Simulation:
    """Sampled closed-loop trajectory (row ``k`` at ``t[k]``; ``u[k]`` is applied on ``[t[k], t[k+1])``)."""

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    ref: np.ndarray          # reference of the tracked outputs at t (not t+T)
    status: np.ndarray       # the step's status; -1 where the plant integration failed (diverged)
    z: np.ndarray
    integrator: str = ""     # how the plant was integrated, with its error estimate
    u_applied: np.ndarray | None = None   # what the plant received (after delay and actuator limits)

    @property
    def error(self) -> np.ndarray:
        return self.ref - self.y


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
    """Controller step + plant interval; ``substeps = 0`` integrates by CVODES, else by RK4.

    Loop state ``s = [x; z; u_prev]`` (``u_prev``: the input applied in the
    previous interval, for a one-step input delay).  Per step: reference and
    measurement noise; constants: controller and plant parameters, alpha, T,
    the delay flag and the actuator limits (the plant sees the applied input
    clipped to them).
    """
    model = law.model if plant_model is None else plant_model
    plant = plant_step(model, dt) if substeps == 0 else plant_rk4(model, dt, substeps)
    nx, nz, m = model.n, law.nz, law.m
    s = ca.MX.sym("s", nx + nz + m)
    ref = ca.MX.sym("ref", law.step.size1_in(2))
    noise = ca.MX.sym("noise", nx)
    pc = ca.MX.sym("pc", law.step.size1_in(3))
    pp = ca.MX.sym("pp", len(model.parameters))
    a = ca.MX.sym("alpha", law.step.size1_in(4))
    T = ca.MX.sym("T")
    delay = ca.MX.sym("delay")
    lo, hi = ca.MX.sym("act_lo", m), ca.MX.sym("act_hi", m)
    xk, zk, u_prev = s[:nx], s[nx:nx + nz], s[nx + nz:]
    z_next, u, status = law.step(zk, xk + noise, ref, pc, a, T, dt, law.umin, law.umax)
    u_applied = ca.fmin(ca.fmax(ca.if_else(delay > 0.5, u_prev, u), lo), hi)
    x_next = plant(xk, u_applied, pp)
    return ca.Function("cl_step", [s, ref, noise, pc, pp, a, T, delay, lo, hi],
                       [ca.vertcat(x_next, z_next, u), ca.vertcat(u, status, u_applied)])


@lru_cache(maxsize=32)
def _loop(law: Law, dt: float, steps: int, substeps: int = 0, plant_model=None) -> ca.Function:
    return _one_step(law, dt, substeps, plant_model).mapaccum("cl", steps, [0], [0])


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
        states, outs = (np.array(v) for v in _loop(law, dt, steps, n, plant_model)(s0, *args))
        X = np.hstack([s0[:nx, None], states[:nx, :-1]])          # start of every interval
        U = outs[m + 1:, :]                                          # the input the plant received
        with np.errstate(invalid="ignore", over="ignore"):
            ok = (np.isfinite(states[:nx]) & (np.abs(states[:nx]) < BLOWUP)).all(axis=0)
        cut = steps if ok.all() else int(np.argmax(~ok))
        if cut == 0:
            err = 0.0
        else:
            half = np.array(_plant_map(model, dt, n // 2, cut)(X[:, :cut], U[:, :cut], pp))
            full = np.array(_plant_map(model, dt, n, cut)(X[:, :cut], U[:, :cut], pp))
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
            states, outs = _loop(law, dt, steps, 0, plant_model)(s0, *args)
        return np.array(states), np.array(outs)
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
    steps = int(round(duration / dt))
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
    lo, hi = (np.full(law.m, -np.inf), np.full(law.m, np.inf)) if actuator_limits is None else \
        (np.broadcast_to(np.asarray(actuator_limits[0], float), (law.m,)),
         np.broadcast_to(np.asarray(actuator_limits[1], float), (law.m,)))
    z0 = law.initial_state(x0, u0, pc)
    s0 = np.concatenate([x0, z0, u0])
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
                      integrator=method, u_applied=outs[:, m + 1:])
