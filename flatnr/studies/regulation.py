"""Regulation and static-map scenarios: DNRC on the cart-pole (Niu et al. 2025) and the
memoryless NR flow against its limsup |r'|/alpha bound."""
from __future__ import annotations

import time

import numpy as np
import sympy

from flatnr.flat.derive import derive_transform
from flatnr.control.laws import flat_law, memoryless_law
from flatnr.core.linearise import linearised_model
from flatnr.stability.nrpoly import analyse_channel
from flatnr.artifacts.plots import curves_png
from flatnr.sim.simulate import simulate
from flatnr.studies.common import ScenarioResult, curve, model, scenario, step_time_us

BAND = 0.02          # all states within this: converged


def _convergence_time(sim) -> float | None:
    ok = np.all(np.abs(sim.x) < BAND, axis=1) & np.all(np.isfinite(sim.x), axis=1)
    if not ok[-1]:
        return None
    bad = np.nonzero(~ok)[0]
    return float(sim.t[bad[-1] + 1]) if bad.size else 0.0


@scenario("cartpole-regulation", "linear flat DNRC regulating the nonlinear cart-pole upright, several horizons")
def cartpole(quick: bool) -> ScenarioResult:
    """The cart-pole is not flat; its linearisation at the upright is (flat output from the
    controllability indices, chain of order 4).  DNRC designed on it at beta = alpha T = 10
    (above the order-4 threshold 3 + 2 sqrt(3)) drives the nonlinear plant."""
    m = model("cart_pole")
    lin = linearised_model(m, np.zeros(4), np.zeros(1))
    law = flat_law(derive_transform(lin), "dnrc")
    beta = 10.0
    thr = analyse_channel(4).beta_threshold
    horizons = (0.3, 1.0) if quick else (0.3, 0.5, 1.0, 2.0)
    angles = (0.1, 0.3) if quick else (0.1, 0.2, 0.3, 0.4)
    samples = 6 if quick else 30
    zero = lambda t: np.zeros((len(t), 1))        # noqa: E731
    rng = np.random.default_rng(0)
    ics = np.column_stack([rng.uniform(-0.5, 0.5, samples), rng.uniform(-0.6, 0.6, samples),
                           np.zeros(samples), rng.uniform(-0.5, 0.5, samples)])
    rows = []
    for T in horizons:
        a = beta / T
        for th in angles:
            sim = simulate(law, [0, th, 0, 0], [0], zero, 15.0, plant=m, alpha=a, horizon=T)
            conv = _convergence_time(sim)
            finite = np.all(np.isfinite(sim.x), axis=1)[:-1]
            us = step_time_us(lin, None, sim.x[:-1][finite][::10], np.zeros((int(finite[::10].sum()), 1)),
                              alpha=a, horizon=T, law=law) if finite.any() else None
            rows.append({"T": T, "alpha": a, "theta0_rad": th, "convergence_time_s": conv,
                         "peak_force_N": float(np.nanmax(np.abs(sim.u))) if np.isfinite(sim.u).any() else None,
                         "rmse": float(np.sqrt(np.nanmean(sim.x[:, 1] ** 2))), "peak_error": float(np.nanmax(np.abs(sim.x[:, 1]))),
                         "compute_us_median": us, "region_of_attraction": None})
        hits = sum(_convergence_time(simulate(law, ic, [0], zero, 15.0, plant=m, alpha=a, horizon=T)) is not None
                   for ic in ics)
        for r in rows:
            if r["T"] == T:
                r["region_of_attraction"] = hits / samples
    conv = {T: [r["convergence_time_s"] for r in rows if r["T"] == T and r["theta0_rad"] == angles[0]][0]
            for T in horizons}
    force = {T: [r["peak_force_N"] for r in rows if r["T"] == T and r["theta0_rad"] == angles[0]][0] for T in horizons}
    hs = sorted(horizons)
    claims = [("a smaller T converges faster", all(conv[a] is not None and conv[b] is not None and conv[a] < conv[b]
                                                  for a, b in zip(hs, hs[1:]) if conv[b] is not None)),
              ("a smaller T needs a larger peak force", all(force[a] > force[b] for a, b in zip(hs, hs[1:])))]
    notes = [f"DNRC on the order-4 linear flat chain at beta = alpha T = {beta:g} > {thr:.4f} (the exact threshold); "
             f"converged: every state within {BAND} of the upright; region of attraction: fraction of {samples} "
             "random initial conditions (p, theta, omega in +-0.5, +-0.6, +-0.5) that converge within 15 s; "
             "the controller is generated (flatnr codegen) from the linearised model"]
    series = [{"label": f"theta0 = {th:g} rad", "x": [r["peak_force_N"] for r in rows if r["theta0_rad"] == th],
               "y": [r["convergence_time_s"] if r["convergence_time_s"] is not None else float("nan")
                     for r in rows if r["theta0_rad"] == th]} for th in angles]
    plot = curves_png({"title": f"cart-pole DNRC, T = {', '.join(f'{T:g}' for T in horizons)} s (right to left)",
                       "xlabel": "peak force [N]", "ylabel": "convergence time [s]", "series": series})
    return ScenarioResult("cartpole-regulation", "cart-pole DNRC regulation: convergence time versus peak input",
                          tuple(rows), tuple(notes), tuple(claims), {"cartpole-tradeoff": plot})


@scenario("memoryless", "NR flow on a static nonlinear map tracking a moving reference")
def memoryless(quick: bool) -> ScenarioResult:
    u1, u2 = sympy.symbols("u1 u2", real=True)
    g = [u1 + u2 ** 3 / 3, u2 + sympy.sin(u1) / 2]
    gf = sympy.lambdify([u1, u2], g)
    w, dt = 1.0, 1e-3
    amp = np.array([1.0, 0.5])
    bound_rate = float(np.hypot(*amp) * w)      # sup |r'| for r = (sin wt, 0.5 cos wt)
    alphas = (5.0, 20.0) if quick else (2.0, 5.0, 10.0, 20.0, 50.0)
    rows, series = [], []
    for k_alpha, a in enumerate(alphas):
        law = memoryless_law(g, [u1, u2], alpha=a, dt=dt)
        z = np.array([0.3, -0.2])
        steps = int(12.0 / dt)
        errs = np.empty(steps)
        times = np.empty(steps)
        for k in range(steps):
            t = k * dt
            r = amp * np.array([np.sin(w * t), np.cos(w * t)])
            t0 = time.perf_counter()
            z, _, _ = law.run_step(z, np.zeros(0), r)
            times[k] = time.perf_counter() - t0
            errs[k] = np.linalg.norm(r - np.array(gf(*z)))
        late = errs[int(6.0 / dt):]
        series += [curve(f"alpha = {a:g}", np.arange(steps) * dt, errs, colour=k_alpha),
                   {"label": f"|r'|/alpha = {bound_rate / a:.3g}", "x": [0.0, steps * dt],
                    "y": [bound_rate / a] * 2, "dashed": True, "colour": k_alpha}]
        rows.append({"alpha": a, "rmse": float(np.sqrt(np.mean(late ** 2))), "peak_error": float(late.max()),
                     "bound_rate_over_alpha": bound_rate / a, "ratio_to_bound": float(late.max() / (bound_rate / a)),
                     "compute_us_median": float(1e6 * np.median(times))})
    claims = [("the measured limsup error stays below limsup |r'| / alpha", all(r["ratio_to_bound"] <= 1.0 for r in rows)),
              ("the error falls as 1/alpha", all(abs(r["ratio_to_bound"] - rows[0]["ratio_to_bound"]) < 0.3
                                                 for r in rows))]
    notes = ["g(u) = (u1 + u2^3/3, u2 + sin(u1)/2), r(t) = (sin t, 0.5 cos t); flow integrated by Euler at dt = 1 ms; "
             "limsup over t in [6, 12] s; compute time: the CasADi step called from Python"]
    plot = curves_png({"title": "memoryless NR: error and its bound", "ylabel": "|r - g(u)|", "log": True,
                       "series": series})
    return ScenarioResult("memoryless", "memoryless NR flow versus its error bound", tuple(rows), tuple(notes),
                          tuple(claims), {"memoryless-error": plot})
