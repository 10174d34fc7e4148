"""Flat reference shaping: the desired trajectory solves the dynamics and the feedforward law, and
the shaped target removes the held-input prediction error from the closed loop."""
import casadi as ca
import numpy as np
import pytest

from flatnr.sim.closed_loop import LawController, rmse, run
from flatnr.core.errors import FlatnrError
from flatnr.flat.derive import derive_transform
from flatnr.control.laws import law_from_model
from flatnr.core.loader import load_model
from flatnr.reference.paths import path, ramp_path_time
from flatnr.control.shaping import ShapedController, shaped_reference


@pytest.fixture(scope="module")
def blimp():
    m = load_model("models/blimp.toml")
    return m, derive_transform(m)


@pytest.fixture(scope="module")
def bicycle():
    m = load_model("models/kinematic_bicycle.toml")
    return m, derive_transform(m)


def blimp_circle(names, speed=0.3, ramp=3.0):
    return path(names, lambda t: [ca.sin(speed * ramp_path_time(t, ramp)),
                                  1 - ca.cos(speed * ramp_path_time(t, ramp)), 1.0, 0.0])


def bicycle_curve(names):
    # forward at 5 m/s with a slow weave: speed stays above the region's 0.5 m/s
    return path(names, lambda t: [5 * t, 2 * ca.sin(0.4 * t)])


def _f(model):
    x = ca.SX.sym("x", model.n)
    u = ca.SX.sym("u", model.m)
    p = [q.value for q in model.parameters]
    from flatnr.core.casadi_bridge import to_casadi
    b = {**{s: x[i] for i, s in enumerate(model.x)}, **{s: u[i] for i, s in enumerate(model.u)},
         **{q.symbol: ca.SX(v) for q, v in zip(model.parameters, p)}}
    return ca.Function("f", [x, u], [ca.vertcat(*to_casadi(list(model.dynamics), b))])


@pytest.mark.parametrize("case", ["blimp", "bicycle"])
def test_desired_trajectory_solves_the_dynamics(case, blimp, bicycle):
    m, tr = blimp if case == "blimp" else bicycle
    names = [c.name for c in tr.channels]
    shaped = shaped_reference(tr, blimp_circle(names) if case == "blimp" else bicycle_curve(names), 0.2)
    f = _f(m)
    t = np.random.default_rng(1).uniform(0.5, 12.0, 20)
    h = 1e-5
    dx = (shaped.state(t + h) - shaped.state(t - h)) / (2 * h)
    for k in range(t.size):
        rhs = np.array(f(shaped.state(t[k:k + 1])[0], shaped.input(t[k:k + 1])[0])).ravel()
        np.testing.assert_allclose(dx[k], rhs, atol=1e-8)


@pytest.mark.parametrize("case", ["blimp", "bicycle"])
def test_desired_trajectory_is_a_solution_of_the_feedforward_law(case, blimp, bicycle):
    """At x = x*(t), u = u*(t) and the shaped target, the law's error term vanishes and its input rate is u*'(t)."""
    m, tr = blimp if case == "blimp" else bicycle
    names = [c.name for c in tr.channels]
    T = 0.3
    shaped = shaped_reference(tr, blimp_circle(names) if case == "blimp" else bicycle_curve(names), T)
    law = law_from_model(m, "predictor_ff", icbf=False)
    pv = law.defaults["p"]
    h = 1e-5
    for t in np.random.default_rng(2).uniform(0.5, 12.0, 10):
        tt = np.array([t])
        x, u = shaped.state(tt)[0], shaped.input(tt)[0]
        ref = np.concatenate([shaped.value(tt + T)[0], shaped.rate(tt + T)[0]])
        rate = np.array(law.rate(u, x, ref, pv, np.full(m.m, 7.0), T)).ravel()
        du = (shaped.input(tt + h)[0] - shaped.input(tt - h)[0]) / (2 * h)
        np.testing.assert_allclose(rate, du, rtol=1e-6, atol=1e-9)


def test_target_rate_is_the_derivative_of_the_target(blimp):
    m, tr = blimp
    shaped = shaped_reference(tr, blimp_circle([c.name for c in tr.channels]), 0.2, lead=0.025)
    t = np.linspace(0.3, 10.0, 25)
    h = 1e-5
    np.testing.assert_allclose(shaped.rate(t), (shaped.value(t + h) - shaped.value(t - h)) / (2 * h), atol=1e-8)


def test_the_target_alone_is_the_full_functions_target_in_a_smaller_graph(blimp):
    m, tr = blimp
    shaped = shaped_reference(tr, blimp_circle([c.name for c in tr.channels]), 0.2, lead=0.025)
    t = np.random.default_rng(3).uniform(0.0, 12.0, 40)
    full = np.array(shaped.function.map(t.size)(t.reshape(1, -1))[0], float).T
    np.testing.assert_array_equal(shaped.value(t), full)      # the same operations, so the same bits
    assert shaped.target_function.n_out() == 1
    assert shaped.target_function.n_instructions() < 0.8 * shaped.function.n_instructions()


@pytest.mark.slow
def test_quadrotor_hover_is_regular():
    """The body rates come from a 2x2 linear solve; solved by LU it divided by sin(phi), zero at hover,
    and the flat map gave NaN there (flatnr.flat.linsolve.solve_linear now uses the adjugate)."""
    m = load_model("models/quadrotor.toml")
    tr = derive_transform(m)
    names = [c.name for c in tr.channels]
    p = path(names, lambda t: [1.5 * ca.sin(ramp_path_time(t, 2.0) / 1.5), 0.0, 1.0, 0.0])
    shaped = shaped_reference(tr, p, 0.1)
    par = {q.name: q.value for q in m.parameters}
    np.testing.assert_allclose(shaped.input(np.array([-1.0, 0.0]))[:, 0], par["mass"] * par["g"])
    np.testing.assert_array_equal(shaped.input(np.array([-1.0, 0.0]))[:, 1:], 0.0)
    assert np.all(np.isfinite(shaped.value(np.arange(0, 10, 0.01))))


@pytest.mark.slow
def test_shaping_removes_the_prediction_error_and_the_midpoint_lead_helps(blimp):
    m, tr = blimp
    names = [c.name for c in tr.channels]
    p = blimp_circle(names)
    T, dt = 0.2, 0.05
    x0 = np.zeros(m.n)
    x0[2] = 1.0
    u0 = np.array([0.0, 0.0, 0.005, 0.0])
    law = law_from_model(m, "predictor", icbf=False)

    def shaped_rmse(lead):
        s = shaped_reference(tr, p, T, lead=lead)
        ctrl = ShapedController(LawController(law, alpha=1 / dt, horizon=T, dt=dt), s)
        return rmse(run(m, ctrl, x0, u0, p.value, p.rate, 15.0, dt))

    raw = rmse(run(m, LawController(law_from_model(m, "predictor_ff", icbf=False), alpha=10.0, horizon=T, dt=dt),
                   x0, u0, p.value, p.rate, 15.0, dt))
    midpoint, left = shaped_rmse(dt / 2), shaped_rmse(0.0)
    assert midpoint < 0.1 * raw
    assert midpoint < 0.5 * left < raw


def test_the_nmpc_grid_predicts_and_tracks_as_the_model_files_predictor(blimp):
    """NMPC's grid (4 RK4 steps over T = 0.2 s, flatnr.studies.aerial.comparison_model) against the
    model file's 8: the shaped targets agree to 1e-11 (one step would not) and the loops' RMSE to 1e-9."""
    from flatnr.studies.aerial import comparison_model
    m, tr = blimp
    p = blimp_circle([c.name for c in tr.channels])
    T, dt = 0.2, 0.05
    x0 = np.zeros(m.n)
    x0[2] = 1.0
    u0 = np.array([0.0, 0.0, 0.005, 0.0])
    coarse = comparison_model(m, T, dt)
    assert coarse.controller.predictor.steps == 4 and m.controller.predictor.steps == 8
    times = np.linspace(1.0, 10.0, 50)
    runs, targets = [], []
    for model in (m, coarse):
        s = shaped_reference(tr, p, T, lead=dt / 2, steps=model.controller.predictor.steps)
        law = law_from_model(model, "predictor", icbf=False)
        runs.append(rmse(run(model, ShapedController(LawController(law, alpha=1 / dt, horizon=T, dt=dt), s),
                             x0, u0, p.value, p.rate, 10.0, dt)))
        targets.append(s.value(times))
    one_step = shaped_reference(tr, p, T, lead=dt / 2, steps=1).value(times)
    assert np.abs(targets[0] - targets[1]).max() < 1e-11 < np.abs(targets[0] - one_step).max()
    assert abs(runs[0] - runs[1]) <= 1e-9 * runs[0]


def test_bad_requests_are_refused(blimp):
    m, tr = blimp
    names = [c.name for c in tr.channels]
    with pytest.raises(FlatnrError, match="same names, same order"):
        shaped_reference(tr, blimp_circle(names[::-1]), 0.2)
    with pytest.raises(FlatnrError, match="positive number of seconds"):
        shaped_reference(tr, blimp_circle(names), 0.0)
    with pytest.raises(FlatnrError, match="input lead"):
        shaped_reference(tr, blimp_circle(names), 0.2, lead=float("nan"))
    dyn = load_model("models/dynamic_bicycle.toml")
    with pytest.raises(FlatnrError, match="closed-form flat map"):
        shaped_reference(derive_transform(dyn), path(["a"], lambda t: [t]), 0.2)
    s = shaped_reference(tr, blimp_circle(names), 0.2)
    with pytest.raises(ValueError, match="horizon"):
        ShapedController(LawController(law_from_model(m, "predictor", icbf=False), horizon=0.3), s)
