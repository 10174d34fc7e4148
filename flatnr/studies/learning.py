"""Data-driven NR: an EDMD (Koopman) predictor against the model-based predictor (Zhou 2023)."""
from __future__ import annotations

import numpy as np

from flatnr.control.koopman import fit_edmd, koopman_law
from flatnr.control.laws import predictor_law
from flatnr.artifacts.plots import curves_png
from flatnr.reference.references import ramp_time
from flatnr.sim.simulate import simulate
from flatnr.studies.common import ScenarioResult, curve, model, scenario, step_time_us

#: EDMD is fitted near the operating conditions of each reference: with z+ = Az + Bu, dg/du is an
#: average over the data (see flatnr.control.koopman), so a region much wider than the task biases it
CRANE_REGION = ["abs(theta) < 0.05", "abs(omega) < 0.1", "abs(vl) < 0.3", "abs(vc) < 0.5", "l > 2", "l < 4"]
DRIVE_REGION = ["abs(theta) < 0.6", "wl > 0", "wr > 0", "wl < 10", "wr < 10"]


def _vdp_ref(t):
    return np.sin(0.5 * np.asarray(t, float))[:, None]


def _crane_ref(t, R=0.3, w=2 * np.pi / 20):
    s = ramp_time(np.asarray(t, float), 4.0)[0]
    return np.stack([R * (1 - np.cos(w * s)), -3 + R * np.sin(w * s)], 1)


def _drive_ref(t, v=0.25, A=0.2, w=0.4):
    t = np.asarray(t, float)
    return np.stack([-1.5 + v * t, A * np.sin(w * t)], 1)


_TH0, _V0 = np.arctan2(0.2 * 0.4, 0.25), np.hypot(0.25, 0.2 * 0.4)
CASES = {
    "van_der_pol": ({}, _vdp_ref, [0.0, 0.5], [0.0], 20.0),
    "overhead_crane": ({"input_scale": 0.3, "region": CRANE_REGION}, _crane_ref, [0, 3, 0, 0, 0, 0], [0, 0], 30.0),
    "differential_drive": ({"region": DRIVE_REGION}, _drive_ref, [-1.5, 0, _TH0], [_V0 / 0.05] * 2, 12.0),
}


@scenario("koopman", "EDMD (Koopman) predictor NR versus the model-based predictor NR")
def koopman(quick: bool) -> ScenarioResult:
    rows, series = [], []
    for name, (fit_kw, ref, x0, u0, duration) in CASES.items():
        m = model(name)
        edmd = fit_edmd(m, samples=800 if quick else 2000, **fit_kw)
        skip = round(2.0 / m.controller.dt)
        for label, law in (("koopman", koopman_law(m, edmd)), ("model-based", predictor_law(m))):
            sim = simulate(law, x0, u0, ref, duration)
            series.append(curve(f"{name}, {label}", sim.t, sim.error, dashed=label != "koopman",
                                colour=len(series) // 2))
            err = np.linalg.norm(sim.error[skip:], axis=1)
            T = law.defaults["T"]
            us = step_time_us(m, None, sim.x[:-1:20], ref(sim.t[:-1:20] + T), law=law)
            rows.append({"system": name, "predictor": label, "dictionary": edmd.dictionary_name if label == "koopman"
                         else "-", "lifted_dim": edmd.nz if label == "koopman" else None,
                         "one_step_mse": edmd.test_mse if label == "koopman" else None,
                         "mse": float(np.mean(err ** 2)), "rmse": float(np.sqrt(np.mean(err ** 2))),
                         "peak_error": float(err.max()), "mean_abs_u": float(np.mean(np.abs(sim.u))),
                         "compute_us_median": us})
    pairs = [(rows[i], rows[i + 1]) for i in range(0, len(rows), 2)]
    claims = [("Koopman NR tracks every system (peak error below 1 cm or 0.01)",
               all(k["peak_error"] < 1e-2 for k, _ in pairs)),
              ("with about the same input effort as the model-based predictor (mean |u| within 25 %)",
               all(abs(k["mean_abs_u"] - b["mean_abs_u"]) < 0.25 * b["mean_abs_u"] for k, b in pairs))]
    notes = ["EDMD: dictionary chosen per model (poly3 for Van der Pol; states, squares, products and sin/cos of the "
             "angles otherwise), z+ = A z + B u by ridge least squares on CVODES snapshots, y = C z by exact selection; "
             "predictor over N = T / dt_data steps with u held, dg/du = C sum A^j B constant",
             "crane and differential drive fitted on a region near the task (dg/du is an average over the data)",
             "errors from t = 2 s; the model-based predictor is flatnr's RK4 predictor NR"]
    plot = curves_png({"title": "Koopman (solid) and model-based (dashed) NR: tracking error",
                       "ylabel": "|r - y|", "log": True, "series": series})
    return ScenarioResult("koopman", "Koopman/EDMD predictor NR versus model-based predictor NR", tuple(rows),
                          tuple(notes), tuple(claims), {"koopman-error": plot})
