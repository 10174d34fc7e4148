"""Ground-vehicle scenarios: dynamic bicycle on a curve and a lane change (Shivam et al. 2018),
a platoon of differential-drive robots, the flat-versus-original equivalence (Sabry &
Notomista 2026) and the horizon trade-off of SNRC on the kinematic bicycle."""
from __future__ import annotations

import numpy as np

from flatnr.control.laws import law_from_model
from flatnr.artifacts.plots import curves_png, response_png
from flatnr.core.plant import plant_rk4
from flatnr.sim.simulate import simulate
from flatnr.studies.common import ScenarioResult, curve, model, rmse, scenario, step_time_us, transform

# --- dynamic bicycle ------------------------------------------------------------------------
CURVE_RADIUS = 80.0          # m
LANE = 3.5                   # m, shifted over LANE_TIME seconds from t = 1 s
LANE_TIME = 3.0
TRANSIENT = 2.0              # s: errors are reported after it


def _arc(v: float, radius: float):
    """Straight for 1 s, then a left curve of ``radius`` at speed ``v`` (C1: the heading is continuous)."""
    def pos(t):
        t = np.asarray(t, float)
        s = v * np.maximum(t - 1.0, 0.0)
        ang = s / radius
        x = np.where(t < 1.0, v * t, v * 1.0 + radius * np.sin(ang))
        y = np.where(t < 1.0, 0.0, radius * (1 - np.cos(ang)))
        return np.stack([x, y], 1)

    def vel(t):
        t = np.asarray(t, float)
        ang = v * np.maximum(t - 1.0, 0.0) / radius
        return np.stack([np.where(t < 1.0, v, v * np.cos(ang)), np.where(t < 1.0, 0.0, v * np.sin(ang))], 1)
    return pos, vel


def _lane(v: float):
    """Forward at ``v`` with a quintic-smoothstep shift of LANE metres over [1, 1 + LANE_TIME] s."""
    def shift(t):
        tau = np.clip((np.asarray(t, float) - 1.0) / LANE_TIME, 0, 1)
        return LANE * tau ** 3 * (10 - 15 * tau + 6 * tau ** 2), \
            LANE * 30 * tau ** 2 * (1 - tau) ** 2 / LANE_TIME * ((tau > 0) & (tau < 1))

    def pos(t):
        s, _ = shift(t)
        return np.stack([v * np.asarray(t, float), s], 1)

    def vel(t):
        _, ds = shift(t)
        return np.stack([np.full(np.shape(t), v), ds], 1)
    return pos, vel


def _path_errors(sim, pos, vel, after: float):
    """Lateral error (along the path normal) and heading error (yaw vs path tangent) after ``after``."""
    keep = sim.t >= after
    r, dr = pos(sim.t), vel(sim.t)
    tangent = dr / np.maximum(np.linalg.norm(dr, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], 1)
    lateral = np.sum((sim.y - r) * normal, axis=1)
    heading = np.arctan2(tangent[:, 1], tangent[:, 0])
    psi = sim.x[:, 2]
    dpsi = (psi - heading + np.pi) % (2 * np.pi) - np.pi
    return np.abs(lateral[keep]).max(), np.abs(dpsi[keep]).max()


def _bicycle(kind: str, quick: bool) -> ScenarioResult:
    m = model("dynamic_bicycle")
    law = law_from_model(m, "predictor")
    speeds = (15.0,) if quick else (10.0, 15.0, 20.0)
    duration = 8.0 if kind == "curve" else 6.0
    rows, plots = [], {}
    for v in speeds:
        pos, vel = _arc(v, CURVE_RADIUS) if kind == "curve" else _lane(v)
        x0, u0 = np.array([0, 0, 0, v, 0, 0.0]), np.zeros(2)
        sim = simulate(law, x0, u0, pos, duration, vel)
        lat, head = _path_errors(sim, pos, vel, TRANSIENT if kind == "curve" else 0.5)
        T = law.defaults["T"]
        us = step_time_us("dynamic_bicycle", "predictor", sim.x[:-1:10], pos(sim.t[:-1:10] + T))
        rows.append({"speed_m_s": v, "rmse": rmse(sim.error), "peak_error": float(np.abs(sim.error[sim.t >= 1]).max()),
                     "peak_lateral_error_m": float(lat), "peak_heading_error_deg": float(np.degrees(head)),
                     "max_steer_deg": float(np.degrees(np.abs(sim.u[:, 0]).max())),
                     "compute_us_median": us, "status_ok": bool((sim.status == 0).all())})
        stride = max(1, len(sim.t) // 300)
        plots[f"bicycle-{kind}-{int(v)}"] = response_png(_plot(sim, law, stride))
    claims = [("the lateral error stays below 0.5 m at every speed", all(r["peak_lateral_error_m"] < 0.5 for r in rows))]
    notes = [f"dynamic bicycle (Rajamani; linear tyres), predictor-based NR (RK4, {m.controller.predictor.steps} steps, "
             f"T = {law.defaults['T']:g} s, alpha = {law.defaults['alpha'][0]:g}), position of the centre of gravity tracked; "
             + (f"curve: 1 s straight, then radius {CURVE_RADIUS:g} m; errors after {TRANSIENT:g} s"
                if kind == "curve" else f"lane change: {LANE} m over {LANE_TIME:g} s from t = 1 s"),
             "lateral error: tracking error along the path normal; heading error: yaw minus path tangent"]
    return ScenarioResult(f"bicycle-{kind.replace('_', '-')}", "", tuple(rows), tuple(notes), tuple(claims), plots)


def _plot(sim, law, stride):
    rows = slice(None, None, stride)
    return {"t": sim.t[rows].tolist(),
            "outputs": [{"label": n, "reference": sim.ref[rows, i].tolist(), "values": sim.y[rows, i].tolist()}
                        for i, n in enumerate(law.output_names)],
            "inputs": [{"label": n, "values": sim.u[rows, i].tolist(),
                        "min": None if not np.isfinite(law.umin[i]) else law.umin[i],
                        "max": None if not np.isfinite(law.umax[i]) else law.umax[i]}
                       for i, n in enumerate(law.input_names)]}


@scenario("bicycle-curve", "dynamic bicycle, predictor NR on a constant-radius curve at three speeds")
def bicycle_curve(quick: bool) -> ScenarioResult:
    res = _bicycle("curve", quick)
    return ScenarioResult("bicycle-curve", "dynamic bicycle, predictor NR on a curve", res.rows, res.notes,
                          res.claims, res.plots)


@scenario("bicycle-lane-change", "dynamic bicycle, predictor NR through a lane change at three speeds")
def bicycle_lane_change(quick: bool) -> ScenarioResult:
    res = _bicycle("lane", quick)
    return ScenarioResult("bicycle-lane-change", "dynamic bicycle, predictor NR through a lane change", res.rows,
                          res.notes, res.claims, res.plots)


# --- platoon ----------------------------------------------------------------------------------
def _behind(state: np.ndarray, spacing: float) -> np.ndarray:
    """The point ``spacing`` behind a robot along its heading."""
    return state[:2] - spacing * np.array([np.cos(state[2]), np.sin(state[2])])


@scenario("platoon", "four differential-drive robots, each tracking a point behind the one in front")
def platoon(quick: bool) -> ScenarioResult:
    """The leader tracks a circle; robot i tracks the point SPACING behind robot i-1 along its
    heading, predicted T ahead from that point's velocity (a backward difference of the measured
    predecessor pose: what robot i can measure)."""
    m = model("differential_drive")
    law = law_from_model(m, "dnrc", transform=transform("differential_drive"))
    spacing, radius, speed = 0.6, 3.0, 0.5
    duration = 20.0 if quick else 40.0
    dt, T = law.defaults["dt"], law.defaults["T"]
    p = law.defaults["p"]
    plant = plant_rk4(m, dt, 8)
    f_rw = {q.name: q.value for q in m.parameters}
    w = speed / radius
    leader_ref = lambda t: np.array([radius * np.sin(w * t), radius * (1 - np.cos(w * t))])   # noqa: E731
    wheel = speed / f_rw.get("rw", 0.05)
    xs = [np.array([-i * spacing - 0.3 * i, 0.2 * (-1) ** i, 0.0]) for i in range(4)]
    zs = [law.initial_state(x, np.array([wheel, wheel])) for x in xs]
    steps = int(round(duration / dt))
    err = np.zeros((steps, 4))
    gap = np.zeros((steps, 3))
    xs_prev = None                       # the states one step earlier (for the tracking points' velocity)
    for k in range(steps):
        t = k * dt
        states = [x.copy() for x in xs]
        for i in range(4):
            if i == 0:
                ref = leader_ref(t + T)
                now = leader_ref(t)
            else:
                a = states[i - 1]
                point = _behind(a, spacing)
                # the tracking point's own velocity, by a backward difference over one step (the
                # predecessor's velocity alone would miss the point's swing when the predecessor turns)
                vel = (point - _behind(xs_prev[i - 1], spacing)) / dt if xs_prev is not None else np.zeros(2)
                ref = point + T * vel
                now = point
            z_next, u, st = law.run_step(zs[i], states[i], ref)
            zs[i] = z_next
            xs[i] = np.array(plant(states[i], u, p)).ravel()
            err[k, i] = np.linalg.norm(states[i][:2] - now)
        for i in range(1, 4):
            gap[k, i - 1] = abs(np.linalg.norm(states[i - 1][:2] - states[i][:2]) - spacing)
        xs_prev = states
    late = slice(int(0.75 * steps), None)
    rows = []
    for i in range(4):
        rows.append({"robot": i, "role": "leader" if i == 0 else f"follows {i - 1}",
                     "rmse": rmse(err[:, i]), "peak_error": float(err[late, i].max()),
                     "initial_error": float(err[0, i]),
                     "spacing_error_final": None if i == 0 else float(gap[late, i - 1].max()),
                     "compute_us_median": None})
    us = step_time_us("differential_drive", "dnrc", np.array([xs[0]] * 200),
                      np.array([leader_ref(t) for t in np.arange(200) * dt]))
    for r in rows:
        r["compute_us_median"] = us
    claims = [("every tracking-point error shrinks below 2 cm in the last quarter of the run",
               all(r["peak_error"] < 0.02 for r in rows)),
              ("every spacing error converges below 2 cm", all(r["spacing_error_final"] < 0.02 for r in rows[1:]))]
    notes = [f"differential drive, flat DNRC (T = {T:g} s, alpha = {law.defaults['alpha'][0]:g}); leader on a circle "
             f"of radius {radius:g} m at {speed:g} m/s; desired spacing {spacing:g} m behind the predecessor along its "
             "heading, that point predicted T ahead (linearly) from its velocity, a backward difference of the "
             "predecessor's measured pose; the followers' remaining error is that extrapolation's, about "
             "|point''| T^2 / 2"]
    t = np.arange(steps) * dt
    series = [curve(f"robot {i}: tracking-point error", t, err[:, i], colour=i) for i in range(4)]
    series += [curve(f"robot {i}: spacing error", t, gap[:, i - 1], dashed=True, colour=i) for i in range(1, 4)]
    plot = curves_png({"title": "platoon: tracking-point and spacing errors", "ylabel": "[m]", "log": True,
                       "series": series})
    return ScenarioResult("platoon", "four differential-drive robots in a platoon", tuple(rows), tuple(notes),
                          tuple(claims), {"platoon-errors": plot})


# --- flat vs original -------------------------------------------------------------------------
def _equivalence(name: str, quick: bool) -> ScenarioResult:
    m = model(name)
    flat = law_from_model(m, "dnrc", transform=transform(name), icbf=False)
    orig = law_from_model(m, "predictor", icbf=False)
    configs = ((20.0, 0.2),) if quick else ((20.0, 0.2), (10.0, 0.5), (40.0, 0.1))
    speed = 1.5 if name == "unicycle" else 4.0
    radius = 4.0 if name == "unicycle" else 15.0
    w = speed / radius
    ref = lambda t: np.stack([radius * np.sin(w * t), radius * (1 - np.cos(w * t))], 1)   # noqa: E731
    x0, u0 = np.array([0.0, 0.3, 0.0]), np.array([speed, 0.0])
    rows, series = [], []
    for alpha, T in configs:
        a = simulate(flat, x0, u0, ref, 20.0, alpha=alpha, horizon=T)
        b = simulate(orig, x0, u0, ref, 20.0, alpha=alpha, horizon=T)
        gap = np.linalg.norm(a.y - b.y, axis=1)
        k = len(series) // 2
        series += [curve(f"alpha = {alpha:g}, T = {T:g} s: |y_flat - y_original|", a.t, gap, colour=k),
                   curve(f"alpha = {alpha:g}, T = {T:g} s: tracking error (original)", b.t, b.error, dashed=True,
                         colour=k)]
        rows.append({"alpha": alpha, "T": T, "rmse_flat": rmse(a.error), "rmse": rmse(b.error),
                     "peak_error": float(np.linalg.norm(b.error, axis=1)[len(b.t) // 2:].max()),
                     "max_output_gap_m": float(gap.max()), "gap_after_5s_m": float(gap[a.t >= 5].max()),
                     "compute_us_median": step_time_us(name, "dnrc", a.x[:-1:10], ref(a.t[:-1:10] + T),
                                                       alpha=alpha, horizon=T)})
    tol = 0.05 * 0.3
    claims = [(f"the flat and the original-dynamics closed loops agree within {tol:g} m (5 % of the initial "
               "0.3 m offset) after 5 s", all(r["gap_after_5s_m"] < tol for r in rows))]
    notes = [f"{name}: NR in flat coordinates (DNRC with the closed-form reverse map) versus predictor-based NR on the "
             "original dynamics (RK4 predictor, AD Jacobian), same alpha and T; circle of radius "
             f"{radius:g} m at {speed:g} m/s from a 0.3 m offset; gap = |y_flat - y_original|"]
    stem = f"flat-{name.split('_')[-1]}"
    plot = curves_png({"title": f"{name}: flat versus original-dynamics NR", "ylabel": "[m]", "log": True,
                       "series": series})
    return ScenarioResult(stem, "", tuple(rows), tuple(notes), tuple(claims), {f"{stem}-gap": plot})


@scenario("flat-unicycle", "NR in flat coordinates versus NR on the original unicycle dynamics")
def flat_unicycle(quick: bool) -> ScenarioResult:
    r = _equivalence("unicycle", quick)
    return ScenarioResult("flat-unicycle", "flat NR versus original-dynamics NR, unicycle", r.rows, r.notes, r.claims,
                          r.plots)


@scenario("flat-bicycle", "NR in flat coordinates versus NR on the original kinematic-bicycle dynamics")
def flat_bicycle(quick: bool) -> ScenarioResult:
    r = _equivalence("kinematic_bicycle", quick)
    return ScenarioResult("flat-bicycle", "flat NR versus original-dynamics NR, kinematic bicycle", r.rows,
                          r.notes, r.claims, r.plots)


# --- horizons ---------------------------------------------------------------------------------
@scenario("bicycle-horizons", "kinematic bicycle, SNRC with several horizons: error versus input transients")
def bicycle_horizons(quick: bool) -> ScenarioResult:
    from flatnr.sim.verify import verify
    m = model("kinematic_bicycle")
    horizons = (0.2, 1.0) if quick else (0.1, 0.2, 0.5, 1.0, 2.0)
    rows, series = [], []
    for T in horizons:
        v = verify(m, law="snrc", reference="lane_change", duration=10.0, horizon=T, transform=transform("kinematic_bicycle"))
        sim = v.simulation
        steer = sim.u[:, 1]
        series.append(curve(f"T = {T:g} s", sim.t[:-1], steer))
        rows.append({"T": T, "rmse": v.rmse_overall, "peak_error": v.peak_error_after_transient,
                     "max_steer_rad": float(np.abs(steer).max()),
                     "max_steer_rate_rad_s": float(np.abs(np.diff(steer)).max() / sim.t[1]),
                     "steer_saturated_frac": float(np.mean(np.abs(steer) >= 0.6 - 1e-9)),
                     "compute_us_median": step_time_us("kinematic_bicycle", "snrc", sim.x[:-1:10],
                                                       v.reference.value(sim.t[:-1:10] + T), horizon=T)})
    err = [r["rmse"] for r in rows]
    rate = [r["max_steer_rate_rad_s"] for r in rows]
    claims = [("a longer horizon gives a larger tracking error", all(a <= b for a, b in zip(err, err[1:]))),
              ("a shorter horizon gives sharper input transients", all(a >= b for a, b in zip(rate, rate[1:])))]
    notes = ["kinematic bicycle, flat SNRC (alpha -> infinity), lane change of flatnr verify at the initial speed; "
             "steering bound 0.6 rad"]
    plot = curves_png({"title": "kinematic bicycle, SNRC lane change: steering per horizon",
                       "ylabel": "delta [rad]", "series": series})
    return ScenarioResult("bicycle-horizons", "kinematic bicycle, SNRC horizon trade-off", tuple(rows), tuple(notes),
                          tuple(claims), {"bicycle-horizons-steering": plot})
