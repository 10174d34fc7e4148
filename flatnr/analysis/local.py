"""Local stability of the sampled nonlinear closed loop (plant + controller state).

The loop as implemented -- the original plant integrated over ``dt`` with
the input held, the controller's discrete step; the step of
:class:`flatnr.sim.loop.SampledLoop` that the simulations run, here without
noise, delay or actuator limits -- is a map ``s_{k+1} = G(s_k, ref_k)`` on
``s = [x; z]``.  Linearised at an equilibrium
(or along a reference, see below) its Jacobian's eigenvalues ``mu`` decide
local stability (``|mu| < 1``); ``log(mu)/dt`` are the equivalent
continuous-time poles, compared with the linear prediction:

* flat DNRC / SNRC: the roots of the per-channel polynomials at
  ``beta_i = alpha_i T`` (in flat coordinates the loop *is* the linear chain,
  Niu et al. 2025);
* predictor laws: ``Phi_alpha`` of the plant linearised at the same point
  (:mod:`flatnr.stability.nrpoly`), with the feedforward terms for ``predictor_ff``.

Sampling makes the two differ by O(dt); ``max_mismatch`` reports it.  Modes
with ``mu = 0`` (the held last input, redundant compensator entries) do not
move and are left out of the comparison.

When the plant has no equilibrium in its operating region (a unicycle with
``v > 0``), the loop is linearised along the trajectory the plant follows with
the input held at the region's centre (a straight line for the wheeled
models), with the reference equal to that trajectory.  If the Jacobian is
the same at the start and after the run (translation invariance), the
eigenvalues are exact; otherwise they are frozen-time values and the verdict
uses the growth rate of the Jacobian product along the run instead.
"""
from __future__ import annotations

from dataclasses import dataclass
from math import factorial

import casadi as ca
import numpy as np
from scipy.optimize import linear_sum_assignment

from flatnr.control.laws import Law
from flatnr.core.plant import find_equilibrium, linearisation, output_function, plant_step, reference_start, zoh_matrices
from flatnr.sim.loop import SampledLoop, no_limits

__all__ = ["LocalStability", "local_stability", "flat_prediction", "predictor_prediction",
           "predictor_gains", "phi_eigenvalues"]

DEAD = 1e-9          # |mu| below this: a mode that does not move
CONSTANT_TOL = 1e-6  # relative change of the Jacobian along the reference


@dataclass(frozen=True)
class LocalStability:
    """Linearisation of the sampled closed loop and its comparison with the linear prediction."""

    kind: str                               # "equilibrium" or "reference"
    description: str
    point: tuple                            # ((name, value), ...) of x and u
    multipliers: np.ndarray                 # eigenvalues of the discrete Jacobian
    eigenvalues: np.ndarray                 # log(mu)/dt of the moving modes
    dead_modes: int
    predicted: np.ndarray | None
    predicted_label: str
    max_mismatch: float | None
    constant: bool
    growth_rate: float | None               # from the Jacobian product when not constant
    fixed_point_residual: float
    stable: bool

    @property
    def spectral_radius(self) -> float:
        return float(np.max(np.abs(self.multipliers))) if self.multipliers.size else 0.0


def _closed_loop_map(law: Law, dt: float) -> ca.Function:
    """``G(s, ref, p, alpha, T) -> (s_next, dG/ds)`` on ``s = [x; z]``.

    The loop's step (:class:`flatnr.sim.loop.SampledLoop`, the plant by CVODES) without
    noise, delay or actuator limits, controller and plant at the same parameters ``p``.
    With the delay off the held last input ``u_prev`` does not enter the step, so the
    map is restricted to ``[x; z]`` (``u_prev`` fixed at 0).
    """
    model = law.model
    loop = SampledLoop(law, plant_step(model, dt), dt)
    nxz = loop.nx + loop.nz
    s = ca.MX.sym("s", nxz)
    ref = ca.MX.sym("ref", law.step.size1_in(2))
    p = ca.MX.sym("p", law.step.size1_in(3))
    a = ca.MX.sym("a", law.step.size1_in(4))
    T = ca.MX.sym("T")
    lo, hi = no_limits(loop.m)
    full, _ = loop.expressions(ca.vertcat(s, np.zeros(loop.m)), ref, np.zeros(loop.nx), p, p, a, T, 0.0, lo, hi)
    nxt = full[:nxz]
    return ca.Function("G", [s, ref, p, a, T], [nxt, ca.jacobian(nxt, s)])


def _match(actual: np.ndarray, predicted: np.ndarray) -> float:
    if actual.size == 0 or predicted.size == 0:
        return 0.0
    cost = np.abs(actual[:, None] - predicted[None, :])
    i, j = linear_sum_assignment(cost)
    rel = cost[i, j] / np.maximum(1.0, np.abs(predicted[j]))
    return float(rel.max())


def flat_prediction(orders, alphas, horizon: float, kind: str) -> np.ndarray:
    """Poles of the linear flat loop: DNRC ``s^(r+1) + alpha sum r!/(k! T^(r-k)) s^k``, SNRC ``sum (sT)^k/k!``."""
    roots = []
    for r, a in zip(orders, alphas):
        if kind == "dnrc":
            coeffs = [1.0] + [a * factorial(r) / (factorial(k) * horizon ** (r - k)) for k in range(r, -1, -1)]
        else:
            coeffs = [horizon ** k / factorial(k) for k in range(r, -1, -1)]
        roots.extend(np.roots(coeffs))
    return np.array(roots)


def predictor_prediction(A, B, C, alphas, horizon: float, feedforward: bool) -> np.ndarray:
    """Eigenvalues of ``Phi_alpha`` of the linearised plant (per-output ``alpha``; feedforward terms optional)."""
    return phi_eigenvalues(A, B, *predictor_gains(A, B, C, horizon), alphas, feedforward)


def predictor_gains(A, B, C, horizon: float):
    """``K = C e^{AT}`` and ``J = C int_0^T e^{As} ds B`` (one scipy expm)."""
    E, W = zoh_matrices(A, B, np.zeros(A.shape[0]), horizon)
    return C @ E, C @ W @ B


def phi_eigenvalues(A, B, K, J, alphas, feedforward: bool) -> np.ndarray:
    """Eigenvalues of ``[[A, B], [-J^-1 D K, -J^-1 D J]]`` (``D = diag(alpha)``), feedforward terms optional."""
    D = np.diag(alphas)
    Ji = np.linalg.inv(J)
    top = np.hstack([A, B])
    low = -Ji @ np.hstack([D @ K, D @ J])
    if feedforward:
        low = low - Ji @ K @ top
    return np.linalg.eigvals(np.vstack([top, low]))


def _growth_rate(G, traj, refs, p, a, T, dt) -> float:
    """Largest Lyapunov-exponent estimate of the Jacobian product along the trajectory (QR)."""
    Q = np.eye(traj.shape[1])
    total = 0.0
    for s, r in zip(traj[:-1], refs):
        J = np.array(G(s, r, p, a, T)[1])
        Q, R = np.linalg.qr(J @ Q)
        total += np.log(max(abs(R[0, 0]), 1e-300))
    return total / (dt * (len(traj) - 1))


def local_stability(law: Law, alpha=None, horizon=None, dt=None, operating_point=None,
                    duration: float = 2.0) -> LocalStability:
    """Linearise the sampled closed loop at an equilibrium or along a reference (see module doc)."""
    model = law.model
    d = law.defaults
    a = d["alpha"] if alpha is None else np.broadcast_to(np.asarray(alpha, float), d["alpha"].shape).copy()
    T = d["T"] if horizon is None else float(horizon)
    dt = d["dt"] if dt is None else float(dt)
    p = d["p"]
    G = _closed_loop_map(law, dt)
    h = output_function(model, law.output_names)
    eq = operating_point if operating_point is not None else find_equilibrium(model)
    if eq is not None:
        kind = "equilibrium"
        x0, u0 = (np.asarray(v, float) for v in eq)
        z0 = law.initial_state(x0, u0, p)
        s0 = np.concatenate([x0, z0])
        ref = np.array(h(x0, p)).ravel()
        if law.kind == "predictor_ff":
            ref = np.concatenate([ref, np.zeros_like(ref)])
        nxt, J = (np.array(v) for v in G(s0, ref, p, a, T))
        residual = float(np.linalg.norm(nxt.ravel() - s0))
        constant, growth = True, None
        desc = "equilibrium of the plant in the operating region, constant reference"
    else:
        kind = "reference"
        x0, u0 = reference_start(model)
        steps = max(2, int(round(duration / dt)))
        plant = plant_step(model, dt)
        xs = [x0]
        for _ in range(steps):
            xs.append(np.array(plant(xs[-1], u0, p)).ravel())
        xs = np.array(xs)
        y = np.array(h.map(steps + 1)(xs.T, p)).T
        lead = max(1, int(round(T / dt)))
        # reference at t_k + T: the trajectory itself (extended by the plant for the last T seconds)
        ext = [xs[-1]]
        for _ in range(lead):
            ext.append(np.array(plant(ext[-1], u0, p)).ravel())
        y_ext = np.vstack([y, np.array(h.map(lead)(np.array(ext[1:]).T, p)).T])
        refs = y_ext[lead:lead + steps]
        if law.kind == "predictor_ff":
            refs = np.hstack([refs, np.gradient(y_ext, dt, axis=0)[lead:lead + steps]])
        z = law.initial_state(x0, u0, p)
        traj = [np.concatenate([x0, z])]
        for k in range(steps):
            traj.append(np.array(G(traj[-1], refs[k], p, a, T)[0]).ravel())
        traj = np.array(traj)
        J = np.array(G(traj[0], refs[0], p, a, T)[1])
        J_end = np.array(G(traj[-2], refs[-1], p, a, T)[1])
        constant = bool(np.linalg.norm(J_end - J) <= CONSTANT_TOL * max(1.0, np.linalg.norm(J)))
        residual = float(np.abs(traj[:, :model.n] - xs).max())
        growth = None if constant else _growth_rate(G, traj, refs, p, a, T, dt)
        desc = ("along the trajectory with the input held at "
                f"({', '.join(f'{n} = {v:g}' for n, v in zip(model.input_names, u0))}), "
                f"reference = that trajectory, {duration:g} s; "
                + ("Jacobian constant along it (eigenvalues exact)" if constant else
                   "Jacobian varies along it (frozen-time eigenvalues; verdict from the growth rate)"))
    mu = np.linalg.eigvals(J)
    moving = mu[np.abs(mu) > DEAD]
    lam = np.log(moving.astype(complex)) / dt
    if law.kind in ("dnrc", "snrc"):
        predicted = flat_prediction(law.orders, a, T, law.kind)
        label = f"linear flat {law.kind.upper()} (per-channel polynomials)"
    elif law.kind in ("predictor", "predictor_ff", "linearised"):
        A, B, C = linearisation(model, x0, u0, p)
        try:
            predicted = predictor_prediction(A, B, C, a, T, law.kind == "predictor_ff")
            label = "Phi_alpha of the linearised plant (exact prediction)"
        except np.linalg.LinAlgError:
            predicted, label = None, "Phi_alpha undefined (dg/du of the linearisation singular)"
    else:
        predicted, label = None, ""
    mismatch = None if predicted is None else _match(lam, predicted)
    stable = bool(np.max(np.abs(mu)) < 1.0) if constant else bool(growth < 0)
    point = tuple((n, float(v)) for n, v in zip(model.state_names + model.input_names, np.concatenate([x0, u0])))
    return LocalStability(kind, desc, point, mu, lam, int(mu.size - moving.size), predicted, label,
                          mismatch, constant, growth, residual, stable)

