"""The one sampled loop (flatnr.sim.loop): its semantics by hand, and its four drivers agreeing."""
import casadi as ca
import numpy as np
import pytest

import flatnr
from flatnr.analysis.local import _closed_loop_map
from flatnr.analysis.sweep import _fold
from flatnr.control.laws import Law, law_from_model
from flatnr.core.plant import plant_rk4, plant_step
from flatnr.sim.closed_loop import PLANT_SUBSTEPS, ClosedLoopRun, LawController, run
from flatnr.sim.loop import BLOWUP, SampledLoop, applied_input, bounded, no_limits
from flatnr.sim.simulate import Simulation, simulate

DT = 0.1


def _toy_law() -> Law:
    """``u = alpha (ref - x)``, the state ``z`` is the last output; bounds (-5, 5) the law never reaches."""
    z, x, ref, p, a, T, dt, lo, hi = (ca.SX.sym(n) for n in ("z", "x", "ref", "p", "a", "T", "dt", "lo", "hi"))
    u = a * (ref - x)
    step = ca.Function("step", [z, x, ref, p, a, T, dt, lo, hi], [u, u, ca.SX(0)])
    init = ca.Function("init", [x, z, p], [z])
    return Law("toy", None, ("z",), ("u",), ("y",), ("r",), ("p",), step, init, None, (-5.0,), (5.0,), None,
               {"p": np.zeros(1), "alpha": np.ones(1), "T": 1.0, "dt": DT}, "toy")


def _toy_loop() -> SampledLoop:
    x, u, p = ca.SX.sym("x"), ca.SX.sym("u"), ca.SX.sym("p")
    return SampledLoop(_toy_law(), ca.Function("plant", [x, u, p], [x + DT * u]), DT)      # x' = u, exact


def _two_steps(loop, symbols, delay, noise=(0.0, 0.0)):
    """Two samples from x = 0 holding u0 = 0.5, ref = 1, alpha = 2, actuator limits (-1, 0.8)."""
    f = loop.function(symbols).mapaccum("cl", 2, [0], [0])
    s0 = loop.initial_state([0.0], [0.5], [0.0])
    states, outs = f(s0, np.ones((1, 2)), np.array([noise]), 0.0, 0.0, 2.0, 1.0, float(delay), -1.0, 0.8)
    return np.array(states), np.array(outs)


@pytest.mark.parametrize("symbols", ["MX", "SX"])
def test_delay_and_saturation_by_hand(symbols):
    loop = _toy_loop()
    assert loop.size == 3 and loop.initial_state([0.0], [0.5], [0.0]).tolist() == [0.0, 0.5, 0.5]
    # delay: step 0 applies u0 = 0.5 (x1 = 0.05) and remembers u = 2 unclipped; step 1 applies
    # clip(2) = 0.8 (x2 = 0.13) while the controller asks for 2 (1 - 0.05) = 1.9
    states, outs = _two_steps(loop, symbols, delay=1)
    assert np.allclose(states[:, 0], [0.05, 2.0, 2.0], atol=1e-15)
    assert np.allclose(states[:, 1], [0.13, 1.9, 1.9], atol=1e-15)
    assert np.allclose(outs[:, 0], [2.0, 0.0, 0.5]) and np.allclose(outs[:, 1], [1.9, 0.0, 0.8])
    # no delay: both steps apply clip(u) = 0.8
    states, outs = _two_steps(loop, symbols, delay=0)
    assert np.allclose(states[0], [0.08, 0.16], atol=1e-15) and np.allclose(outs[2], [0.8, 0.8])
    assert np.allclose(states[2], [2.0, 2 * (1 - 0.08)], atol=1e-15)
    # the controller sees x + noise, the plant integrates x itself
    states, _ = _two_steps(loop, symbols, delay=1, noise=(0.0, 0.05))
    assert np.allclose(states[:, 1], [0.13, 1.8, 1.8], atol=1e-15)


def test_numpy_and_casadi_inputs_agree():
    rng = np.random.default_rng(0)
    u, prev = rng.normal(size=6) * 3, rng.normal(size=6) * 3
    u[1], u[2], prev[3] = np.nan, np.inf, -np.inf
    lo, hi = np.array([-1, -np.inf, -1, -1, -np.inf, 0]), np.array([1, np.inf, 2, 1, np.inf, 0.5])
    us, ps, ds, ls, hs = (ca.MX.sym(n, k) for n, k in (("u", 6), ("p", 6), ("d", 1), ("l", 6), ("h", 6)))
    sym = ca.Function("a", [us, ps, ds, ls, hs], [applied_input(us, ps, ds, ls, hs)])
    for delay in (0, 1):
        mine = applied_input(u, prev, delay, lo, hi)
        assert np.array_equal(mine, np.array(sym(u, prev, delay, lo, hi)).ravel(), equal_nan=True)
        # a numeric flag picks the branch when the graph is built: the same values
        fixed = ca.Function("b", [us, ps, ls, hs], [applied_input(us, ps, float(delay), ls, hs)])
        assert np.array_equal(mine, np.array(fixed(u, prev, lo, hi)).ravel(), equal_nan=True)
    held = applied_input(u, prev, 1, lo, hi)
    assert held[3] == -1 and held[0] == np.clip(prev[0], -1, 1)
    now = applied_input(u, prev, 0, lo, hi)
    assert now[1] == -np.inf and now[2] == 2           # fmin/fmax: NaN becomes the bound, inf is clipped
    assert np.all(applied_input(u, prev, 0, *no_limits(6))[[0, 2, 3, 4, 5]] == u[[0, 2, 3, 4, 5]])
    assert bounded([1.0, -2.0]) and not bounded([1.0, 2 * BLOWUP]) and not bounded([np.nan])
    assert bounded(np.array([[1.0, np.inf], [0.0, 0.0]]), axis=0).tolist() == [True, False]


@pytest.fixture(scope="module")
def unicycle():
    m = flatnr.load_model("models/unicycle.toml")
    return m, law_from_model(m, "dnrc", transform=flatnr.derive_transform(m))


def _circle(t):
    return np.stack([2 * np.cos(0.5 * t), 2 * np.sin(0.5 * t)], 1)


X0, U0 = np.array([2.3, -0.2, np.pi / 2]), np.array([1.0, 0.5])
DURATION = 3.0


def test_the_four_drivers_run_the_same_loop(unicycle):
    model, law = unicycle
    d = law.defaults
    dt, T, p, alpha = d["dt"], d["T"], d["p"], d["alpha"]
    steps = int(round(DURATION / dt))
    t = np.arange(steps + 1) * dt
    ahead = _circle(t[:-1] + T)
    # simulate (CVODES) against the local analysis' map, iterated: the same step, the same numbers
    sim = simulate(law, X0, U0, _circle, DURATION, integrator="cvodes")
    G = _closed_loop_map(law, dt)
    s = [np.concatenate([X0, law.initial_state(X0, U0, p)])]
    for k in range(steps):
        s.append(np.array(G(s[-1], ahead[k], p, alpha, T)[0]).ravel())
    s = np.array(s)
    assert np.max(np.abs(s[:, :model.n] - sim.x)) < 1e-12 and np.max(np.abs(s[:, model.n:] - sim.z)) < 1e-12
    # and its Jacobian is the loop's, restricted to [x; z]
    full = SampledLoop(law, plant_step(model, dt), dt).function()
    sm = ca.MX.sym("s", model.n + law.nz)
    lo, hi = no_limits(law.m)
    nxt = full(ca.vertcat(sm, np.zeros(law.m)), ahead[0], np.zeros(model.n), p, p, alpha, T, 0, lo, hi)[0]
    J = ca.Function("J", [sm], [ca.jacobian(nxt[:model.n + law.nz], sm)])
    assert np.allclose(np.array(J(s[0])), np.array(G(s[0], ahead[0], p, alpha, T)[1]), rtol=1e-8, atol=1e-10)
    # closed_loop.run (a Python loop, RK4 with PLANT_SUBSTEPS) and the sweep's fold (SX, same RK4)
    out = run(model, LawController(law), X0, U0, _circle, None, DURATION, dt)
    checked = simulate(law, X0, U0, _circle, DURATION, integrator="rk4")
    assert np.max(np.abs(out.x - checked.x)) < 1e-8 and np.max(np.abs(out.z - checked.z)) < 1e-8
    assert np.max(np.abs(out.x - sim.x)) < 1e-6              # RK4 with 16 substeps against CVODES
    w = np.ones((1, steps))
    loop = SampledLoop(law, plant_rk4(model, dt, PLANT_SUBSTEPS), dt)
    s0 = np.concatenate([loop.initial_state(X0, U0, p), np.zeros(3)])        # [x; z; u_prev] + the metrics
    early, late, sse = np.array(_fold(law, dt, steps, PLANT_SUBSTEPS)(s0, ahead.T, _circle(t[:-1]).T, w, w, p,
                                                                      alpha, T)).ravel()
    err = np.linalg.norm(out.error[:-1], axis=1)
    assert sse == pytest.approx(np.sum(err ** 2), rel=1e-10) and early == pytest.approx(err.max(), rel=1e-10)


def test_python_and_compiled_loops_share_delay_and_saturation(unicycle):
    model, law = unicycle
    limits = ([-1.0, -0.4], [1.0, 0.4])
    sim = simulate(law, X0, U0, _circle, DURATION, input_delay=1, actuator_limits=limits)
    out = run(model, LawController(law), X0, U0, _circle, None, DURATION, law.defaults["dt"], input_delay=1,
              actuator_limits=limits)
    first = np.clip(U0, *limits)                           # u0 = (1, 0.5), held and clipped
    assert np.array_equal(out.u_applied[0], first) and np.array_equal(sim.u_applied[0], first)
    assert np.array_equal(out.u_applied[1:], np.clip(out.u[:-1], *limits))
    assert np.abs(out.u[:, 1]).max() > 0.4                  # the limits act
    assert np.max(np.abs(out.x - sim.x)) < 1e-7 and np.max(np.abs(out.u_applied - sim.u_applied)) < 1e-7


def test_one_result_type(unicycle):
    model, law = unicycle
    sim = simulate(law, X0, U0, _circle, 1.0)
    out = run(model, LawController(law), X0, U0, _circle, None, 1.0, law.defaults["dt"])
    assert isinstance(out, ClosedLoopRun) and isinstance(out, Simulation)
    for r in (sim, out):
        assert r.output_names == law.output_names and set(r.outputs) == set(law.output_names)
        assert np.array_equal(r.outputs[law.output_names[1]], r.y[:, 1])
        assert not r.diverged and r.diverged_at is None and np.all(r.status == 0)
        assert r.rmse(t_from=0.5) < r.rmse() and r.rmse([0]) <= r.rmse()
        assert r.z.shape == (len(r.t), law.nz) and r.u.shape == (len(r.t) - 1, law.m)
    assert out.rmse() == pytest.approx(sim.rmse(), rel=1e-6)
