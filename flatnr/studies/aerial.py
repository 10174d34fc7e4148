"""Aerial scenarios: the quadrotor with I-CBF input limits against a cascaded PID
(Morales-Cuadrado et al. 2024), and NR against nonlinear MPC on the quadrotor and a
miniature blimp (Morales-Cuadrado et al. 2025) -- NMPC both on the reference alone and given
the flat feedforward the shaped NR law uses (desired state and input, terminal cost)."""
from __future__ import annotations

from dataclasses import replace

import casadi as ca
import numpy as np

from flatnr.control.baselines import CascadedPID, FeedbackLinearisation
from flatnr.sim.closed_loop import LawController, compute_us_max, compute_us_median, cpu_us_median, rmse, run
from flatnr.control.laws import law_from_model, linearised_law, with_icbf
from flatnr.control.nmpc import NMPCController, shooting_intervals
from flatnr.artifacts.plots import curves_png
from flatnr.reference.paths import Path, path, ramp_path_time
from flatnr.control.shaping import ShapedController, newton_design, shaped_reference
from flatnr.sim.simulate import simulate
from flatnr.studies.common import ScenarioResult, compiled_timing, curve, model, scenario, step_time_us, step_timing, transform
from flatnr.studies.common import rmse as array_rmse

RAMP = 2.0          # s: every path starts from hover with a smooth speed ramp
#: weights of the NMPC given the flat feedforward: state tracking, terminal state, input about u*
NMPC_FF = {"Qx": 1.0, "P": 10.0, "R": 1e-2}
Z0 = 1.0            # m: hover height


def _path(kind: str, speed: float, names) -> Path:
    """A path in (x, y, z, yaw) starting at (0, 0, Z0, 0) from rest, as a :class:`flatnr.reference.paths.Path`."""
    R = 1.5
    w = speed / R
    height = 0.5 if kind == "short lemniscate" else 2.0

    def build(t):
        s = ramp_path_time(t, RAMP)
        if kind == "horizontal circle":
            return [R * ca.sin(w * s), R * (1 - ca.cos(w * s)), Z0, 0.0]
        if kind == "vertical circle":
            return [R * ca.sin(w * s), 0.0, Z0 + R * (1 - ca.cos(w * s)), 0.0]
        # vertical lemniscate of Gerono, short or tall
        return [R * ca.sin(w * s), 0.0, Z0 + height * ca.sin(2 * w * s) / 2, 0.0]
    return path(names, build, f"{kind} at {speed:g} m/s")


def _hover(m):
    x0 = np.zeros(m.n)
    x0[2] = Z0
    g = {q.name: q.value for q in m.parameters}
    return x0, np.array([g["mass"] * g["g"], 0.0, 0.0, 0.0])


@scenario("quadrotor-icbf", "quadrotor with I-CBF input limits: hover-linearised and RK4 predictors versus cascaded PID")
def quadrotor_icbf(quick: bool) -> ScenarioResult:
    m = model("quadrotor")
    x0, u0 = _hover(m)
    gamma = m.controller.icbf_gamma or 1.0
    laws = {"NR, RK4 predictor + I-CBF": law_from_model(m, "predictor"),
            "NR, linearised hover (ZOH) + I-CBF": with_icbf(linearised_law(m, x0, u0), gamma)}
    paths = ("horizontal circle", "short lemniscate") if quick else \
        ("horizontal circle", "vertical circle", "short lemniscate", "tall lemniscate")
    duration = 12.0 if quick else 20.0
    dt = m.controller.dt
    rows, plots = [], {}
    for kind in paths:
        ref = _path(kind, 1.0, [o.name for o in m.outputs])
        value, rate = ref.value, ref.rate
        curves = []
        for label, law in laws.items():
            sim = simulate(law, x0, u0, value, duration, rate)
            curves.append(curve(label, sim.t, sim.error))
            T = law.defaults["T"]
            lo, hi = np.array(law.umin), np.array(law.umax)
            inside = bool(np.all((sim.u >= lo - 1e-9) & (sim.u <= hi + 1e-9)))
            rows.append({"path": kind, "controller": label, "rmse": array_rmse(sim.error),
                         "peak_error": float(np.linalg.norm(sim.error, axis=1)[sim.t > RAMP].max()),
                         "inputs_within_bounds": inside,
                         "compute_us_median": step_time_us(m, None, sim.x[:-1:10], value(sim.t[:-1:10] + T), law=law)})
        row, loop = _shaped_icbf_row(m, laws["NR, RK4 predictor + I-CBF"], ref, kind, x0, u0, duration)
        rows.append(row)
        curves.append(curve(SHAPED_ICBF, loop.t, loop.error))
        pid = run(m, CascadedPID(m), x0, u0, value, rate, duration, dt)
        curves.append(curve("cascaded PID", pid.t, pid.error, dashed=True))
        plots[f"quadrotor-icbf-{kind.replace(' ', '-')}"] = curves_png(
            {"title": f"quadrotor, {kind}: tracking error", "ylabel": "|r - y| [m]", "log": True, "series": curves})
        rows.append({"path": kind, "controller": "cascaded PID", "rmse": rmse(pid),
                     "peak_error": float(np.linalg.norm(pid.error, axis=1)[pid.t > RAMP].max()),
                     "inputs_within_bounds": bool(np.all((pid.u >= np.array(laws["NR, RK4 predictor + I-CBF"].umin) - 1e-9)
                                                          & (pid.u <= np.array(laws["NR, RK4 predictor + I-CBF"].umax) + 1e-9))),
                     "compute_us_median": compute_us_median(pid)})
    nr = [r for r in rows if r["controller"] == "NR, RK4 predictor + I-CBF"]
    shaped = [r for r in rows if r["controller"] == SHAPED_ICBF]
    pids = [r for r in rows if r["controller"] == "cascaded PID"]
    claims = [("the I-CBF keeps every NR input inside its bounds",
               all(r["inputs_within_bounds"] for r in rows if r["controller"].startswith("NR"))),
              ("NR with the RK4 predictor stays within a factor 2 of the cascaded PID's RMSE on every path",
               all(a["rmse"] <= 2.0 * b["rmse"] for a, b in zip(nr, pids))),
              ("NR with the flat-shaped target and one Newton step per sample beats the cascaded PID on every path",
               all(a["rmse"] < b["rmse"] for a, b in zip(shaped, pids)))]
    better = [a["path"] for a, b in zip(nr, pids) if a["rmse"] < b["rmse"]]
    worse = [a["path"] for a, b in zip(nr, pids) if a["rmse"] >= b["rmse"]]
    notes = [f"quadrotor (thrust + body rates), paths at 1 m/s from hover with a {RAMP:g} s speed ramp, radius 1.5 m; "
             "lemniscates of Gerono in the vertical plane, 0.5 m (short) and 2 m (tall) high; yaw held at 0",
             f"NR: T = {m.controller.horizon:g} s, alpha = {m.controller.alpha[0]:g}, I-CBF gamma = {gamma:g}; "
             "the linearised predictor is exact for the hover linearisation with zero-order hold",
             "cascaded PID: position -> velocity -> attitude -> body rates, gains near PX4's defaults "
             "(flatnr.control.baselines.CascadedPID); NR compute time from the generated controller",
             f"NR (RK4) has the lower RMSE on: {', '.join(better) or 'none'}; the PID on: {', '.join(worse) or 'none'} "
             "(NR on r(t + T) settles off the path: a lag of about |r'|/alpha plus the held-input prediction "
             "error nu1 (docs/theory.md, Predictor-based NR), which alpha cannot reduce)",
             f"{SHAPED_ICBF}: the same law and horizon with alpha = 1/dt (its Euler step is one Newton iteration "
             "per sample) and the target g(x*(t), u*(t + dt/2)) from the flat map along the path "
             "(flatnr.control.shaping); compute time: generated controller plus the compiled shaped target (the "
             "target alone: this law has no feedforward, so it never asks for the target's rate)"]
    return ScenarioResult("quadrotor-icbf", "quadrotor: I-CBF NR predictors versus cascaded PID", tuple(rows),
                          tuple(notes), tuple(claims), plots)


SHAPED_ICBF = "NR, RK4 predictor, flat-shaped target, Newton step + I-CBF"


def _shaped_nr(m, law, ref: Path, T: float, dt: float, x0, u0, duration: float, every: int):
    """The predictor ``law`` on the flat-shaped target, one Newton step per sample (:func:`newton_design`):
    the closed loop, alpha, and the per-update times of the generated step and of the compiled shaped
    target (every ``every``-th sample replayed), each ``{"median_us", "max_us", "cpu_median_us"}``.  The
    target alone is timed (``target_function``): a law without feedforward never asks for its rate."""
    target, alpha = comparison_design(m, ref, T, dt)
    loop = run(m, ShapedController(LawController(law, alpha=alpha, horizon=T, dt=dt), target), x0, u0,
               ref.value, ref.rate, duration, dt)
    ahead = loop.t[:-1:every] + T
    step = step_timing(m, None, loop.x[:-1:every], target.value(ahead), law=law, alpha=alpha, horizon=T, dt=dt)
    return loop, alpha, step, compiled_timing(target.target_function, ahead)


def _shaped_icbf_row(m, law, ref, kind, x0, u0, duration):
    loop, _, step, shaping = _shaped_nr(m, law, ref, law.defaults["T"], law.defaults["dt"], x0, u0, duration, 10)
    lo, hi = np.array(law.umin), np.array(law.umax)
    return {"path": kind, "controller": SHAPED_ICBF, "rmse": rmse(loop),
            "peak_error": float(np.linalg.norm(loop.error, axis=1)[loop.t > RAMP].max()),
            "inputs_within_bounds": bool(np.all((loop.u >= lo - 1e-9) & (loop.u <= hi + 1e-9))),
            "compute_us_median": step["median_us"] + shaping["median_us"]}, loop


def _blimp_start(m):
    x0 = np.zeros(m.n)
    x0[2] = Z0
    return x0, np.array([0.0, 0.0, 0.005, 0.0])      # hover: Fz balances the net weight


def _blimp_path(names, speed=0.3) -> Path:
    R = 1.0
    w = speed / R

    def build(t):
        s = ramp_path_time(t, 3.0)
        return [R * ca.sin(w * s), R * (1 - ca.cos(w * s)), Z0, 0.0]
    return path(names, build, f"horizontal circle of {R:g} m at {speed:g} m/s")


def comparison_system(name: str):
    """Model, start (state, input) and path of one nmpc-comparison system (``quadrotor`` or ``blimp``)."""
    return _system(name)


def comparison_model(m, T: float, dt: float):
    """``m`` with the NR predictor on NMPC's grid: RK4, one step per shooting interval of
    :class:`NMPCController` (its default: one RK4 step per interval, one interval per sample over the
    horizon ``T``), so that both integrate the same model the same way.
    At these horizons that is as accurate as the model files' 8 steps: the blimp's shaped targets agree
    to 1e-12, and the shaped loops' RMSE changed by under 3e-11 relative in every configuration
    (tests/test_shaping.py)."""
    predictor = replace(m.controller.predictor, method="rk4", steps=shooting_intervals(T, dt))
    return replace(m, controller=replace(m.controller, predictor=predictor))


def comparison_design(m, ref: Path, T: float, dt: float):
    """:func:`newton_design` ``(target, alpha)`` for the predictor law of ``m`` -- with ``m``'s predictor,
    also where ``m`` is a :func:`comparison_model` and not the bundled model its flat map comes from."""
    cfg = m.controller.predictor
    return newton_design(transform(m.name), ref, T, dt, method=cfg.method, steps=cfg.steps)


def _system(name: str):
    """Model, start (state, input) and path of one nmpc-comparison system."""
    m = model(name)
    names = [o.name for o in m.outputs]
    if name == "quadrotor":
        x0, u0 = _hover(m)
        return m, x0, u0, _path("horizontal circle", 1.0, names)
    x0, u0 = _blimp_start(m)
    return m, x0, u0, _blimp_path(names)


def _nr_rows(system: str, T: float, alpha_raw: float, dt: float, duration: float):
    """The NR row (flat-shaped target, one Newton step per sample), the NMPC row and the error curves of
    one configuration."""
    m, x0, u0, ref = _system(system)
    value, rate = ref.value, ref.rate
    grid = comparison_model(m, T, dt)
    nr, alpha, step, shaping = _shaped_nr(grid, law_from_model(grid, "predictor", icbf=False), ref, T, dt, x0, u0,
                                          duration, 5)
    raw = run(m, LawController(law_from_model(grid, "predictor_ff", icbf=False), alpha=alpha_raw, horizon=T,
                               dt=dt), x0, u0, value, rate, duration, dt)
    mpc = run(m, NMPCController(m, T, dt), x0, u0, value, rate, duration, dt)
    # the same flat feedforward NR gets: x*(t), u*(t) along the path, tracked over the horizon, terminal cost
    feedforward = shaped_reference(transform(m.name), ref, T)
    mpc_ff = run(m, NMPCController(m, T, dt, feedforward=feedforward, Qx=NMPC_FF["Qx"], P=NMPC_FF["P"],
                                   R=NMPC_FF["R"]), x0, u0, value, rate, duration, dt)
    r_nr = {"system": system, "controller": "nr", "T": T, "alpha": alpha, "dt": dt, "rmse": rmse(nr),
            "peak_error": float(np.linalg.norm(nr.error, axis=1).max()),
            "compute_us_median": step["median_us"] + shaping["median_us"],
            "compute_us_max": step["max_us"] + shaping["max_us"],
            "cpu_us_median": step["cpu_median_us"] + shaping["cpu_median_us"],
            "step_us_median": step["median_us"], "shaping_us_median": shaping["median_us"],
            "rmse_unshaped": rmse(raw), "alpha_unshaped": alpha_raw}
    r_mpc = {"system": system, "controller": "nmpc", "T": T, "alpha": None, "dt": dt, "rmse": rmse(mpc),
             "peak_error": float(np.linalg.norm(mpc.error, axis=1).max()),
             "compute_us_median": compute_us_median(mpc), "compute_us_max": compute_us_max(mpc),
             "cpu_us_median": cpu_us_median(mpc)}
    r_ff = {"system": system, "controller": "nmpc_ff", "T": T, "alpha": None, "dt": dt, "rmse": rmse(mpc_ff),
            "peak_error": float(np.linalg.norm(mpc_ff.error, axis=1).max()),
            "compute_us_median": compute_us_median(mpc_ff), "compute_us_max": compute_us_max(mpc_ff),
            "cpu_us_median": cpu_us_median(mpc_ff)}
    r_nr["nmpc_time_over_nr"] = r_mpc["compute_us_median"] / r_nr["compute_us_median"]
    r_nr["rmse_over_nmpc"] = r_nr["rmse"] / r_mpc["rmse"]
    r_nr["unshaped_rmse_over_nmpc"] = r_nr["rmse_unshaped"] / r_mpc["rmse"]
    r_nr["nmpc_ff_time_over_nr"] = r_ff["compute_us_median"] / r_nr["compute_us_median"]
    r_nr["nmpc_ff_time_over_nr_step"] = r_ff["compute_us_median"] / r_nr["step_us_median"]
    r_nr["rmse_over_nmpc_ff"] = r_nr["rmse"] / r_ff["rmse"]
    curves = [curve("NR, flat-shaped target", nr.t, nr.error),
              curve(f"NR unshaped (feedforward law, alpha = {alpha_raw:g})", raw.t, raw.error),
              curve("NMPC", mpc.t, mpc.error, dashed=True),
              curve("NMPC with the flat feedforward", mpc_ff.t, mpc_ff.error, dashed=True)]
    return r_nr, r_mpc, r_ff, curves


@scenario("nmpc-comparison", "NR versus nonlinear MPC (IPOPT) and feedback linearisation on a quadrotor and a blimp")
def nmpc_comparison(quick: bool) -> ScenarioResult:
    """Same model, horizon and sample time for NR and NMPC.  NR is the predictor law with the
    flat-shaped target (:mod:`flatnr.control.shaping`) and one Newton step per sample; its update time is the
    generated controller's plus the compiled shaping function's, NMPC's the warm-started IPOPT solve.
    NMPC runs twice: on the reference alone, and given the flat feedforward (``nmpc_ff``: the desired
    state and input over the horizon and a terminal cost, the information the shaped NR law has).
    The feedforward predictor law on the raw reference (the unshaped design) is measured alongside."""
    duration = {"quadrotor": 12.0 if quick else 20.0, "blimp": 25.0 if quick else 40.0}
    configs = [("quadrotor", 0.1, 30.0, 0.01), ("blimp", 0.2, 10.0, 0.05)]
    if not quick:       # the shorter horizon where NMPC loses the path and NR does not
        configs = [("quadrotor", 0.05, 40.0, 0.01)] + configs[:1] + [("blimp", 0.15, 10.0, 0.05)] + configs[1:]
    rows, curves = [], {}
    for system, T, alpha_raw, dt in configs:
        r_nr, r_mpc, r_ff, curves[system, T] = _nr_rows(system, T, alpha_raw, dt, duration[system])
        rows += [r_nr, r_mpc, r_ff]
    m, x0, u0, ref = _system("blimp")
    fbl = run(m, FeedbackLinearisation(m), x0, u0, ref.value, ref.rate, duration["blimp"], 0.05)
    plots = {}
    for (system, T), series in curves.items():
        if system == "blimp":
            series = [*series, curve("feedback linearisation", fbl.t, fbl.error, dashed=True)]
        plots[f"nmpc-comparison-{system}-T{T:g}"] = curves_png(
            {"title": f"{system}, T = {T:g} s: tracking error", "ylabel": "|r - y| [m]", "log": True,
             "series": series})
    rows.append({"system": "blimp", "controller": "fbl", "T": None, "alpha": None, "dt": 0.05, "rmse": rmse(fbl),
                 "peak_error": float(np.linalg.norm(fbl.error, axis=1).max()),
                 "compute_us_median": compute_us_median(fbl), "compute_us_max": compute_us_max(fbl),
                 "cpu_us_median": cpu_us_median(fbl)})
    nr_rows = [r for r in rows if r["controller"] == "nr"]
    claims = [("NR's median update (controller step plus shaping) is at least 100 times faster than NMPC's "
               "on both systems", all(r["nmpc_time_over_nr"] >= 100 for r in nr_rows)),
              ("NR's RMSE is at most 1.5 times NMPC's in every configuration",
               all(r["rmse_over_nmpc"] <= 1.5 for r in nr_rows)),
              ("NR's RMSE is at most 1.2 times that of NMPC given the same flat feedforward (state and input "
               "references, terminal cost) in every configuration", all(r["rmse_over_nmpc_ff"] <= 1.2 for r in nr_rows)),
              ("NR's update (controller step plus shaping) is at least 200 times faster than that of NMPC given "
               "the flat feedforward in every configuration", all(r["nmpc_ff_time_over_nr"] >= 200 for r in nr_rows)),
              ("the flat-shaped target lowers NR's RMSE against the unshaped feedforward law in every configuration",
               all(r["rmse"] < r["rmse_unshaped"] for r in nr_rows))]
    bar = "; ".join(f"{r['system']} T = {r['T']:g} s: {r['rmse_over_nmpc']:.3g}x shaped, "
                    f"{r['unshaped_rmse_over_nmpc']:.3g}x unshaped" for r in nr_rows)
    fair = "; ".join(f"{r['system']} T = {r['T']:g} s: RMSE {r['rmse_over_nmpc_ff']:.3g}x, update "
                     f"{r['nmpc_ff_time_over_nr']:.0f}x faster with the shaping, {r['nmpc_ff_time_over_nr_step']:.0f}x "
                     "the step alone" for r in nr_rows)
    slow = [f"{r['system']} T = {r['T']:g} s" for r in nr_rows if r["nmpc_ff_time_over_nr"] < 1000]   # issue 16's goal
    notes = [f"NR RMSE over NMPC RMSE per configuration: {bar}",
             f"NR against NMPC given the same flat feedforward (x*, u* tracked over the horizon, Qx = "
             f"{NMPC_FF['Qx']:g}, terminal P = {NMPC_FF['P']:g}, input weight R = {NMPC_FF['R']:g} about u*): {fair}. "
             "The goal of 1000x less compute per update is missed where the update with the shaping is under "
             f"1000x faster ({', '.join(slow) or 'nowhere'}): there NMPC's problem is small (the blimp's 4 states) "
             "and NR's update is timed from Python, dominated by the calls (the generated step through its "
             "extension, the shaping function through CasADi's buffer interface); bench/codegen_speed.py times "
             "both in C (the target printed as the controller's core is, with shared trigonometry)",
             "NR: the predictor law (RK4 on NMPC's grid: T/dt steps over T) with alpha = 1/dt, so that its Euler step "
             "u_k+1 = u_k + dt u' is one Newton iteration per sample on g(x_k, u) = target, and the flat-shaped "
             "target g(x*(t), u*(t + dt/2)) in place of r(t + T) (flatnr.control.shaping: x*, u* from the flat map along "
             "the path: the desired trajectory is then a fixed point of the sampled loop up to the hold's error, "
             "which the dt/2 lead makes third order in dt per step by holding the interval's midpoint input). Unshaped: the feedforward predictor law on r(t + T) at alpha_unshaped, "
             "whose error is the held-input prediction error nu1 (about |u*'| T^3 / 6m) plus its Euler lag",
             "NMPC: multiple shooting with RK4 of the same model over the same horizon and sample time, IPOPT, "
             "warm-started from the shifted previous solution (flatnr.control.nmpc); cost: output tracking over the horizon "
             "plus an input-rate penalty, on the reference's values only (no flat feedforward, no terminal cost). "
             "At the shorter horizons NMPC loses the path. NMPC with the flat feedforward: the same solver and grid, "
             "the cost also tracks x*(t) and u*(t) from the flat map along the path "
             "(flatnr.control.shaping.shaped_reference, lead 0) and weighs the last node's state error by P",
             "compute: NR's step is the generated controller (C through its CPython extension) replaying the loop's states and "
             "targets, plus the shaped target alone (what a law without feedforward consumes; its rate is not "
             "evaluated) compiled by the system C compiler (trajectory generation, which "
             "could be tabulated offline: counted anyway); NMPC and FBL: the Python update, reference evaluation "
             "excluded",
             "blimp: models/blimp.toml (GT-MAB-like 4-DOF model, see its description for the source)"]
    return ScenarioResult("nmpc-comparison", "NR versus NMPC and feedback linearisation", tuple(rows), tuple(notes),
                          tuple(claims), plots)
