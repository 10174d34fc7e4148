"""Simulation check of the sampled-data DNRC limits, from both sides of both ends.

For a chain of ``r`` integrators (the flat system itself) the generated law
(:func:`flatnr.control.laws.flat_law`) regulates the plant (RK4 with checked
accuracy, :func:`flatnr.sim.simulate.simulate`) at ``beta = 0.9`` and ``1.1``
times each end of the exact sampled stable set
(:func:`flatnr.stability.sampled.analyse_sampled`).  The loop's measured
growth per step (a least-squares slope of ``log |s_k|`` over the run's second
half, or divergence) must have the sign the exact spectral radius predicts:
decay inside the set, growth outside.  A lower end of 0 (order 1) has no
outside to test there.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import sympy as sp

from flatnr.control.laws import flat_law
from flatnr.core.loader import build_model
from flatnr.flat.derive import derive_transform
from flatnr.sim.simulate import simulate
from flatnr.stability.sampled import analyse_sampled, dnrc_sampled_matrix, exact_ratio

__all__ = ["BoundaryRun", "chain_model", "boundary_runs", "FACTORS"]

FACTORS = (0.9, 1.1)
#: the run lasts this many e-folding times of the slowest mode (at least MIN_STEPS, at most MAX_STEPS)
EFOLDS, MIN_STEPS, MAX_STEPS = 12.0, 200, 40000


@dataclass(frozen=True)
class BoundaryRun:
    """One simulated point next to an end of the sampled stable set."""

    r: int
    delta: float
    end: str                 # "lower" or "upper"
    factor: float            # beta = factor * end
    beta: float
    spectral_radius: float   # exact loop matrix, numerically evaluated
    steps: int
    growth_per_step: float   # measured: slope of log|s_k| (inf when the run diverged)

    @property
    def predicted_stable(self) -> bool:
        return self.spectral_radius < 1.0

    @property
    def measured_stable(self) -> bool:
        return bool(np.isfinite(self.growth_per_step) and self.growth_per_step < 0)

    @property
    def agrees(self) -> bool:
        return self.predicted_stable == self.measured_stable


@lru_cache(maxsize=8)
def chain_model(r: int):
    """``x_1' = x_2, ..., x_r' = u`` with the flat output ``y = x_1``."""
    states = {f"x{i}": f"chain state {i} (y^({i - 1}))" for i in range(1, r + 1)}
    dynamics = {f"x{i}": f"x{i + 1}" for i in range(1, r)}
    dynamics[f"x{r}"] = "u"
    return build_model(name=f"chain{r}", description=f"chain of {r} integrators", states=states,
                       inputs={"u": "top derivative v"}, dynamics=dynamics, flat_outputs={"y": "x1"})


def _growth(states: np.ndarray) -> float:
    norms = np.linalg.norm(states, axis=1)
    if not np.all(np.isfinite(norms)):
        return math.inf
    half = norms[len(norms) // 2:]
    if np.any(half <= 0):
        return -math.inf
    k = np.arange(half.size)
    return float(np.polyfit(k, np.log(half), 1)[0])


def _run(r: int, delta: float, beta_value: float, horizon: float) -> tuple[float, int, float]:
    M = np.array(dnrc_sampled_matrix(r, sp.Float(beta_value, 30), exact_ratio(delta)), dtype=float)
    rho = float(np.max(np.abs(np.linalg.eigvals(M))))
    efold = 1.0 / max(abs(math.log(rho)), 1e-12)
    steps = int(min(MAX_STEPS, max(MIN_STEPS, EFOLDS * efold)))
    law = flat_law(derive_transform(chain_model(r)), "dnrc")
    dt = delta * horizon
    x0 = np.full(r, 1e-3)
    sim = simulate(law, x0, np.zeros(1), lambda t: np.zeros((np.size(t), 1)), steps * dt,
                   alpha=beta_value / horizon, horizon=horizon, dt=dt, integrator="rk4")
    return rho, steps, _growth(np.hstack([sim.x, sim.z[:, :1]]))


def boundary_runs(r: int, delta: float, horizon: float = 1.0) -> tuple[BoundaryRun, ...]:
    """The four runs (two for a lower end of 0) around the sampled DNRC stable set of order ``r``."""
    chan = analyse_sampled(r, delta)
    if chan.limits is None:
        return ()
    lo, hi = chan.limits
    runs = []
    for end, value in (("lower", lo), ("upper", hi)):
        if value <= 0:
            continue
        for f in FACTORS:
            rho, steps, growth = _run(r, delta, f * value, horizon)
            runs.append(BoundaryRun(r, float(delta), end, f, f * value, rho, steps, growth))
    return tuple(runs)
