"""Nonlinear model predictive control (NMPC) as a :class:`flatnr.sim.closed_loop.Controller` baseline.

    NMPCController(model, horizon_T, dt, steps=None, Q=..., R=..., dR=..., warm_start=True)

At every update (sample time ``dt``) the controller solves, by IPOPT through
CasADi, the multiple-shooting problem over the horizon ``T`` split into ``N``
intervals of length ``h = T / N``:

    min   sum_{k=1..N} |Q^(1/2) (h(X_k) - r(t + k h))|^2
        + sum_{k=0..N-1} R |S^-1 (U_k - u_nom)|^2 + dR |S^-1 (U_k - U_{k-1})|^2
    s.t.  X_0 = x(t),  X_{k+1} = F(X_k, U_k),  umin <= U_k <= umax,

and with a flat feedforward (``feedforward=``: the desired state and input ``x*(t)``, ``u*(t)``
of the path through the flat map, :func:`flatnr.control.shaping.shaped_reference`) the input
term tracks ``u*`` at the interval's midpoint ``t + (k + 1/2) h`` instead of ``u_nom`` (the held
input closest to the desired one), and the cost gains the state terms
``sum_{k=1..N-1} Qx |X_k - x*(t + k h)|^2 + P |X_N - x*(t + T)|^2`` (a terminal cost): the same
information the shaped NR law gets.

with ``U_{-1}`` the input applied last, ``u_nom`` the input the controller was
reset with (a hover or trim input: ``R`` keeps the inputs near it; the
default is ``R = 0``, ``dR = 1e-3``, ``Q = 1``), ``S = diag(umax - umin)`` (1 for an unbounded input)
so that ``R`` and ``dR`` weigh inputs relative to their ranges, and ``F`` the
model's own dynamics integrated over ``h`` by ``rk4_steps`` classical RK4
steps (default 1: one step of 0.04 s or 0.05 s on the bundled quadrotor and
blimp grids, finer than the NR predictor's 8 steps over the whole horizon;
the exact Hessian of 4 steps per interval costs 4 times as much per IPOPT
iteration).  ``U_0`` is applied for ``dt``.

The grid: by default ``N = T/dt`` (the NR law's horizon at the NR law's
sample time), but at most :data:`MAX_INTERVALS` = 20 intervals; a longer
``T/dt`` uses the coarsest grid with at most 20 intervals whose length is a
whole number of samples (quadrotor ``T = 0.8`` s, ``dt = 0.01`` s: 80
samples, so 20 intervals of 0.04 s = 4 samples; blimp ``T = 0.5`` s,
``dt = 0.05`` s: ``N = T/dt = 10`` intervals of one sample).  Why: the
IPOPT iteration cost grows with the number of intervals (the KKT system is
``N (n + m)`` wide, the exact Hessian is evaluated per interval) and a
0.04 s grid resolves the quadrotor's motion over its 0.8 s horizon well
(the plant's own time scales are the 0.15 s of its attitude, far longer);
``steps=N`` overrides it.

Warm start (``warm_start=True``): the previous primal solution and both
multipliers are shifted by ``dt`` along the time grid (linear interpolation of
the state nodes, the input of the interval that then covers the node, the
last node and interval held at the end), ``X_0`` is set to the measurement, and
IPOPT starts from them with ``warm_start_init_point`` and a small initial
barrier parameter.  The first solve (and ``warm_start=False``) starts from the
measured state held over the horizon and the last applied input.
"""
from __future__ import annotations

import math
import os
import tempfile

import casadi as ca
import numpy as np

from flatnr.core.plant import input_bounds, parameter_vector, plant_of

__all__ = ["IPOPT_OPTIONS", "MAX_INTERVALS", "NMPCController", "shooting_intervals"]

MAX_INTERVALS = 20
#: IPOPT options of every solve (silent; the solver's defaults otherwise, tolerance 1e-6)
IPOPT_OPTIONS = {"ipopt.print_level": 0, "ipopt.sb": "yes", "print_time": False, "ipopt.tol": 1e-6,
                 "ipopt.max_iter": 200}
WARM_OPTIONS = {"ipopt.warm_start_init_point": "yes", "ipopt.mu_init": 1e-8,
                "ipopt.warm_start_bound_push": 1e-6, "ipopt.warm_start_mult_bound_push": 1e-6,
                "ipopt.warm_start_slack_bound_push": 1e-6}


def shooting_intervals(horizon: float, dt: float, steps: int | None = None) -> int:
    """The number of shooting intervals ``N`` of :class:`NMPCController`: ``steps`` when given, else one
    per sample over the horizon, or the largest divisor of that count that keeps ``N`` at most
    :data:`MAX_INTERVALS`."""
    if steps is not None:
        if not (isinstance(steps, int) and steps >= 1):
            raise ValueError(f"steps must be a positive integer, not {steps!r}")
        return steps
    samples = max(1, round(horizon / dt))
    if samples <= MAX_INTERVALS:
        return samples
    per = math.ceil(samples / MAX_INTERVALS)
    while samples % per:
        per += 1
    return samples // per


def _weights(value, size: int, name: str) -> np.ndarray:
    w = np.broadcast_to(np.asarray(value, float), (size,)).copy()
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError(f"{name} must be non-negative and finite, got {value!r}")
    return w


class NMPCController:
    """Multiple-shooting NMPC of the model's tracked outputs (see the module docstring).

    Parameters
    ----------
    model : flatnr.Model
        The controller's model (the same dynamics as the plant; ``params``
        overrides its parameter values for a mismatch study).
    horizon_T : float
        Prediction horizon [s].
    dt : float
        Sample time: one solve per ``dt`` [s]; also the warm-start shift.
    steps : int, optional
        Number of shooting intervals ``N`` (default: see :func:`shooting_intervals`).
    Q : float or array, optional
        Output weights (one per tracked output), default 1.
    R : float or array, optional
        Weights of ``(u - u_nom)`` relative to the input ranges, default 0: the cost is output
        tracking plus the input-rate penalty (any R > 0 biases the tracking wherever the reference
        needs inputs away from ``u_nom``, e.g. the centripetal force on a circle).
    dR : float or array, optional
        Weights of the input increments relative to the input ranges, default 1e-3.
    warm_start : bool, optional
    rk4_steps : int, optional
        Classical RK4 steps per shooting interval (default 1).
    compiled : bool, optional
        JIT-compile the NLP's functions (cost, constraints, their derivatives, the Hessian of the
        Lagrangian) with the system C compiler (CasADi ``jit``, ``shell``, ``-O1``): slower to
        build (seconds to a minute), faster per iteration; IPOPT's own work is unchanged.
    outputs : sequence of Output, optional
        Tracked outputs (default ``model.outputs``).
    feedforward : object with ``state(times)`` and ``input(times)``, optional
        The desired state and input along the path (a
        :class:`flatnr.control.shaping.ShapedReference`): tracked by the input term, the state
        terms ``Qx`` over the horizon and the terminal cost ``P``.
    Qx, P : float or array, optional
        State and terminal weights with a feedforward (defaults 1 and 10).

    Attributes
    ----------
    stats : list of dict
        Per solve: ``iterations`` (IPOPT's), ``success``, ``return_status``, ``warm``.
    """

    def __init__(self, model, horizon_T: float, dt: float, steps: int | None = None, Q=1.0, R=0.0, dR=1e-3,
                 warm_start: bool = True, outputs=None, params=None, rk4_steps: int = 1,
                 compiled: bool = False, ipopt_options: dict | None = None, feedforward=None, Qx=1.0, P=10.0):
        if not (horizon_T > 0 and dt > 0):
            raise ValueError(f"horizon_T and dt must be positive (got {horizon_T}, {dt})")
        self.model = model
        outs = tuple(model.outputs if outputs is None else outputs)
        self.output_names = tuple(o.name for o in outs)
        self.horizon = float(horizon_T)
        self.dt = float(dt)
        self.N = N = shooting_intervals(self.horizon, self.dt, steps)
        self.h = self.horizon / N
        if not (isinstance(rk4_steps, int) and rk4_steps >= 1):
            raise ValueError(f"rk4_steps must be a positive integer, not {rk4_steps!r}")
        self.substeps = rk4_steps
        self.warm_start = bool(warm_start)
        n, m, ny = model.n, model.m, len(outs)
        self.n, self.m, self.ny = n, m, ny
        self.params = parameter_vector(model) if params is None \
            else np.asarray(params, float)
        self.Q, self.R, self.dR = _weights(Q, ny, "Q"), _weights(R, m, "R"), _weights(dR, m, "dR")
        self.feedforward = feedforward
        self.Qx, self.P = (_weights(Qx, n, "Qx"), _weights(P, n, "P")) if feedforward is not None \
            else (np.zeros(n), np.zeros(n))
        self.umin, self.umax = (np.array(b, float) for b in input_bounds(model, m))
        rng = self.umax - self.umin
        self.scale = np.where(np.isfinite(rng) & (rng > 0), rng, 1.0)

        x, u, p, f, hy = plant_of(model).graphs(outs)
        f_fun = ca.Function("f", [x, u, p], [f])
        h_fun = ca.Function("h", [x, p], [hy])
        dh = self.h / self.substeps
        xi = x
        for _ in range(self.substeps):
            k1 = f_fun(xi, u, p)
            k2 = f_fun(xi + dh / 2 * k1, u, p)
            k3 = f_fun(xi + dh / 2 * k2, u, p)
            k4 = f_fun(xi + dh * k3, u, p)
            xi = xi + dh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        F = ca.Function("F", [x, u, p], [xi])

        X = [ca.SX.sym(f"X{k}", n) for k in range(N + 1)]
        U = [ca.SX.sym(f"U{k}", m) for k in range(N)]
        x_meas, u_prev, u_nom = ca.SX.sym("x_meas", n), ca.SX.sym("u_prev", m), ca.SX.sym("u_nom", m)
        refs = ca.SX.sym("refs", ny, N)
        x_ff, u_ff = ca.SX.sym("x_ff", n, N), ca.SX.sym("u_ff", m, N)      # x*(t + k h), k = 1..N; u*(t + k h), k = 0..N-1
        pp = ca.SX.sym("p", len(model.parameters)) if model.parameters else ca.SX(0, 1)
        Qd, Rd, dRd = ca.DM(self.Q), ca.DM(self.R), ca.DM(self.dR)
        Qxd, Pd = ca.DM(self.Qx), ca.DM(self.P)
        inv_s = ca.DM(1.0 / self.scale)
        cost = 0
        g = [X[0] - x_meas]
        last = u_prev
        for k in range(N):
            g.append(X[k + 1] - F(X[k], U[k], pp))
            e = h_fun(X[k + 1], pp) - refs[:, k]
            du = (U[k] - last) * inv_s
            dn = (U[k] - (u_ff[:, k] if feedforward is not None else u_nom)) * inv_s
            cost += ca.dot(Qd * e, e) + ca.dot(Rd * dn, dn) + ca.dot(dRd * du, du)
            if feedforward is not None:
                ex = X[k + 1] - x_ff[:, k]
                cost += ca.dot((Pd if k == N - 1 else Qxd) * ex, ex)
            last = U[k]
        w = []
        for k in range(N):
            w += [X[k], U[k]]
        w.append(X[N])
        nlp = {"x": ca.vertcat(*w), "f": cost, "g": ca.vertcat(*g),
               "p": ca.vertcat(x_meas, u_prev, u_nom, ca.vec(refs), ca.vec(x_ff), ca.vec(u_ff), pp)}
        opts = dict(IPOPT_OPTIONS)
        opts.update(ipopt_options or {})
        if compiled:
            with tempfile.TemporaryDirectory(prefix="flatnr-nmpc-jit-") as folder:
                opts.update({"jit": True, "compiler": "shell", "jit_cleanup": False, "jit_name": "flatnr_nmpc",
                             "jit_options": {"flags": ["-O1"], "verbose": False, "cleanup": False,
                                             "directory": folder + os.sep}})
                self._build(nlp, opts)
                # nlpsol also leaves a copy of each generated C file (a random name) in the working
                # directory: remove exactly those
                for name in os.listdir(folder):
                    if name.startswith("flatnr_nmpc") and name.endswith(".c") and os.path.isfile(name):
                        os.remove(name)
        else:
            self._build(nlp, opts)
        # bounds on w: inputs bounded, states free
        self.nw = N * (n + m) + n
        lbw, ubw = np.full(self.nw, -np.inf), np.full(self.nw, np.inf)
        for k in range(N):
            lbw[k * (n + m) + n:(k + 1) * (n + m)] = self.umin
            ubw[k * (n + m) + n:(k + 1) * (n + m)] = self.umax
        self._lbw, self._ubw = lbw, ubw
        self._ng = (N + 1) * n
        self.stats: list[dict] = []
        self._prev = None
        self._u_last = np.zeros(m)
        self._u_nom = np.zeros(m)

    def _build(self, nlp: dict, opts: dict) -> None:
        self._solver_cold = ca.nlpsol("nmpc", "ipopt", nlp, opts)
        self._solver_warm = ca.nlpsol("nmpc_warm", "ipopt", nlp, {**opts, **WARM_OPTIONS}) \
            if self.warm_start else self._solver_cold

    # --- Controller protocol ---------------------------------------------------
    def reset(self, x0, u0) -> None:
        self._u_last = np.clip(np.asarray(u0, float).ravel(), self.umin, self.umax)
        self._u_nom = self._u_last.copy()
        self._prev = None
        self.stats = []

    def update(self, t, x, ref_fn, rate_fn=None) -> np.ndarray:
        x = np.asarray(x, float).ravel()
        times = t + self.h * np.arange(1, self.N + 1)
        refs = np.asarray(ref_fn(times), float).reshape(self.N, self.ny).T
        if self.feedforward is not None:
            x_ff = np.asarray(self.feedforward.state(times), float).reshape(self.N, self.n)
            u_ff = np.asarray(self.feedforward.input(times - self.h / 2), float).reshape(self.N, self.m)   # midpoints
        else:
            x_ff, u_ff = np.zeros((self.N, self.n)), np.zeros((self.N, self.m))
        p = np.concatenate([x, self._u_last, self._u_nom, refs.ravel(order="F"), x_ff.ravel(), u_ff.ravel(),
                            self.params])
        args = {"p": p, "lbx": self._lbw, "ubx": self._ubw, "lbg": 0.0, "ubg": 0.0}
        warm = self.warm_start and self._prev is not None
        if warm:
            w0, lam_x, lam_g = self._shifted(t, x)
            args.update(x0=w0, lam_x0=lam_x, lam_g0=lam_g)
            solver = self._solver_warm
        else:
            args["x0"] = self._cold_guess(x)
            solver = self._solver_cold
        sol = solver(**args)
        st = solver.stats()
        w = sol["x"].full().ravel()
        u0 = w[self.n:self.n + self.m]
        ok = bool(np.all(np.isfinite(w)))
        self.stats.append({"iterations": int(st.get("iter_count", -1)), "success": bool(st.get("success", False)),
                           "return_status": str(st.get("return_status", "")), "warm": warm})
        if ok:
            self._prev = (t, w, sol["lam_x"].full().ravel(), sol["lam_g"].full().ravel())
            self._u_last = np.clip(u0, self.umin, self.umax)
        else:
            self._prev = None
        return self._u_last.copy()

    def last_solution(self) -> np.ndarray:
        """The last solve's primal solution ``w = (X_0, U_0, X_1, ..., X_N)`` (for tests and plots)."""
        if self._prev is None:
            raise ValueError("no solution yet: call update first")
        return self._prev[1].copy()

    # --- initial guesses -------------------------------------------------------
    def _cold_guess(self, x) -> np.ndarray:
        block = np.concatenate([x, self._u_last])
        return np.concatenate([np.tile(block, self.N), x])

    def _shifted(self, t, x):
        """The previous solution moved ``t - t_prev`` along the grid (primal and both multipliers)."""
        t_prev, w, lam_x, lam_g = self._prev
        n, m, N = self.n, self.m, self.N
        shift = t - t_prev if t > t_prev else self.dt
        s = shift / self.h                               # shift in intervals
        nodes = np.arange(N + 1) + s                     # old-grid coordinates of the new nodes
        xs = np.hstack([w[k * (n + m):k * (n + m) + n] for k in range(N)] + [w[N * (n + m):]]).reshape(N + 1, n)
        us = np.array([w[k * (n + m) + n:(k + 1) * (n + m)] for k in range(N)])
        lg = lam_g.reshape(N + 1, n)
        lxu = np.array([lam_x[k * (n + m) + n:(k + 1) * (n + m)] for k in range(N)])
        grid = np.arange(N + 1)
        xs_new = np.column_stack([np.interp(nodes, grid, xs[:, j]) for j in range(n)])
        lg_new = np.column_stack([np.interp(nodes, grid, lg[:, j]) for j in range(n)])
        idx = np.minimum(np.floor(nodes[:-1] + 1e-9).astype(int), N - 1)
        us_new, lxu_new = us[idx], lxu[idx]
        xs_new[0] = x
        w0 = np.empty(self.nw)
        lx = np.zeros(self.nw)
        for k in range(N):
            w0[k * (n + m):k * (n + m) + n] = xs_new[k]
            w0[k * (n + m) + n:(k + 1) * (n + m)] = us_new[k]
            lx[k * (n + m) + n:(k + 1) * (n + m)] = lxu_new[k]
        w0[N * (n + m):] = xs_new[N]
        return w0, lx, lg_new.ravel()
