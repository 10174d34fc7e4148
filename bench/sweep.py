"""Stability-map throughput: 10,000 ten-second unicycle closed loops on the local executor.

    python bench/sweep.py [--cells N] [--workers K]

Runs a sqrt(N) x sqrt(N) grid of (alpha, T) (one initial condition per
cell, 10 s each at dt = 0.01 s: 1000 controller steps and 4000 RK4 substeps
per run) and prints the wall time, the runs per second and, measured in the
same run, the ratio to one-thread execution and to simulating the same
runs one by one through flatnr.sim.simulate (what a user loop would do).
The issue's bar: 10,000 runs in under 60 s on this 2-core machine.
"""
from __future__ import annotations

import argparse
import os
import time

import numpy as np

from flatnr import load_model
from flatnr.analysis.sweep import run_sweep


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=10_000)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    model = load_model(os.path.join(os.path.dirname(__file__), "..", "models", "unicycle.toml"))
    side = int(round(np.sqrt(args.cells)))
    alphas, horizons = np.geomspace(1, 100, side), np.geomspace(0.05, 1, side)
    run_sweep(model, alphas[:2], horizons[:2], duration=10.0)          # build the CasADi graphs once
    t0 = time.perf_counter()
    res = run_sweep(model, alphas, horizons, duration=10.0, workers=args.workers)
    full = time.perf_counter() - t0
    # side by side, same machine and moment: per-run cost of the batched evaluation with one thread
    # and with all, and of simulating the same runs one by one through flatnr.sim.simulate
    from flatnr.control.laws import law_from_model
    from flatnr.sim.simulate import simulate
    from flatnr.analysis.sweep import _nominal, _run_group, initial_conditions
    law = law_from_model(model, "dnrc", icbf=False)
    x0, u0, ref, rate = _nominal(model, law, 10.0, 0.01)
    ics = initial_conditions(model, np.asarray(x0, float), 1)
    grid = np.geomspace(1, 100, 500)
    cost = {}
    for w in (1, args.workers):
        t0 = time.perf_counter()
        _run_group(law, 0.2, grid, ics, u0, ref, rate, 10.0, 0.01, w)
        cost[w] = (time.perf_counter() - t0) / grid.size
    k = 20
    t0 = time.perf_counter()
    for a in grid[:k]:
        simulate(law, ics[0], u0, ref, 10.0, alpha=a, horizon=0.2)
    loop = (time.perf_counter() - t0) / k
    batched, single = cost[args.workers], cost[1]
    print(f"{res.late.size} runs of 10 s (dt = 0.01 s) in {full:.1f} s: {res.late.size / full:.0f} runs/s "
          f"with {args.workers} threads (bar: under 60 s)")
    print(f"per run: batched {1e3 * batched:.2f} ms, batched one thread {1e3 * single:.2f} ms "
          f"({single / batched:.2f}x), flatnr.sim.simulate one by one {1e3 * loop:.2f} ms ({loop / batched:.1f}x)")
    print(f"agreement with the symbolic verdict: {res.agreement:.4f} over {int(res.compared.sum())} cells")


if __name__ == "__main__":
    main()
