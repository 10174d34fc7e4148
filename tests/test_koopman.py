"""EDMD (Koopman) predictor and the data-driven NR law built on it (flatnr.control.koopman).

Figures measured when these tests were written (seed 0, 2000 snapshots, default
dt_data = T/4, alpha and T from the model files; tracking after the first 2 s):

| model (reference) | dictionary | held-out one-step MSE (rel.) | tracking MSE koopman / predictor | max error | mean abs(u) |
|---|---|---|---|---|---|
| van der Pol (sinusoid) | poly3 (10) | 3.0e-5 (7.2e-4) | 7.0e-7 / 1.9e-8 | 1.3e-3 / 2.7e-4 | 0.542 / 0.541 |
| overhead crane (circle) | trig (34) | 1.2e-6 (1.9e-3) | 2.6e-9 / 1.4e-9 | 1.9e-4 / 1.8e-4 | 0.0187 / 0.0186 |
| differential drive (sinusoid) | trig (13) | 9.3e-7 (2.5e-3) | 7.4e-8 / 1.5e-9 | 4.8e-4 / 5.5e-5 | 5.123 / 5.123 |

Tracking MSE: mean of |r - y|^2 over t >= 2 s; "rel.": over the mean squared one-step increment.
"""
import numpy as np
import pytest
import sympy
from scipy.linalg import expm

import flatnr
from flatnr.control.koopman import (
    angle_states,
    dictionary_exprs,
    fit_edmd,
    koopman_law,
    koopman_predictor,
)
from flatnr.control.laws import STEP_INPUTS, linearised_law, predictor_function, predictor_law
from flatnr.core.model import Output
from flatnr.reference.references import ramp_time
from flatnr.sim.simulate import simulate

#: the crane is fitted near the hanging load (see flatnr.control.koopman: dg/du is an average over the data)
CRANE_REGION = ["abs(theta) < 0.05", "abs(omega) < 0.1", "abs(vl) < 0.3", "abs(vc) < 0.5", "l > 2", "l < 4"]
#: the differential drive near the forward heading and speeds of the reference
DRIVE_REGION = ["abs(theta) < 0.6", "wl > 0", "wr > 0", "wl < 10", "wr < 10"]


def _vdp_ref(t):
    return np.sin(0.5 * np.asarray(t, float))[:, None]


def _crane_ref(t, R=0.3, w=2 * np.pi / 20):
    s = ramp_time(np.asarray(t, float), 4.0)[0]            # from rest, smoothly
    return np.stack([R * (1 - np.cos(w * s)), -3 + R * np.sin(w * s)], 1)


def _drive_ref(t, v=0.25, A=0.2, w=0.4):
    t = np.asarray(t, float)
    return np.stack([-1.5 + v * t, A * np.sin(w * t)], 1)


_TH0, _V0 = np.arctan2(0.2 * 0.4, 0.25), np.hypot(0.25, 0.2 * 0.4)
# name: fit options, reference, x0, u0, duration, dictionary, held-out MSE bound, tracking bound (max |e|)
CASES = {
    "van_der_pol": ({}, _vdp_ref, [0.0, 0.5], [0.0], 20.0, "poly3", 1e-4, 5e-3),
    "overhead_crane": ({"input_scale": 0.3, "region": CRANE_REGION}, _crane_ref, [0, 3, 0, 0, 0, 0], [0, 0],
                       30.0, "trig", 1e-5, 1e-3),
    "differential_drive": ({"region": DRIVE_REGION}, _drive_ref, [-1.5, 0, _TH0], [_V0 / 0.05] * 2, 12.0,
                           "trig", 1e-5, 3e-3),
}


@pytest.fixture(scope="module")
def fits():
    out = {}
    for name, (kw, *_rest) in CASES.items():
        model = flatnr.load_model(f"models/{name}.toml")
        out[name] = (model, fit_edmd(model, **kw))
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_held_out_one_step_error_is_small(fits, name):
    model, e = fits[name]
    dictionary, mse_bound = CASES[name][5], CASES[name][6]
    assert e.dictionary_name == dictionary
    assert e.dictionary[0] == 1 and e.dictionary[1:1 + model.n] == model.x
    assert e.test_mse < mse_bound
    assert e.test_rel < 2e-2                     # far better than x+ = x
    assert e.test_mse < 3 * e.train_mse          # no overfitting
    assert all(e.output_exact)                   # states, l sin(theta), l cos(theta): in the span
    assert np.array_equal(e.A[0], np.eye(e.nz)[0]) and not e.B[0].any()


def _tracking(sim, skip):
    err = np.linalg.norm(sim.error[skip:], axis=1)
    return float(np.mean(err ** 2)), float(err.max()), float(np.mean(np.abs(sim.u)))


@pytest.mark.parametrize("name", list(CASES))
def test_koopman_nr_tracks_like_the_model_based_predictor(fits, name):
    model, e = fits[name]
    _, ref, x0, u0, duration, _, _, bound = CASES[name]
    law = koopman_law(model, e)
    assert law.kind == "koopman" and law.step.name_in() == STEP_INPUTS
    koop = simulate(law, x0, u0, ref, duration)
    base = simulate(predictor_law(model), x0, u0, ref, duration)
    skip = round(2.0 / model.controller.dt)
    (mse_k, max_k, u_k), (mse_b, max_b, u_b) = _tracking(koop, skip), _tracking(base, skip)
    assert np.isfinite(koop.x).all() and (koop.status == 0).all()
    assert max_k < bound
    assert max_k < 25 * max_b and mse_k < 500 * mse_b
    assert abs(u_k - u_b) < 0.25 * u_b           # about the same effort


def test_crane_gain_is_an_average_over_the_data():
    # over the whole region (|theta| < 0.7, 1 < l < 5) dxL/dac averages ac sin(theta)^2 and g/l: several
    # times the predictor's at the hanging load; near it, close (why CRANE_REGION narrows the data)
    model = flatnr.load_model("models/overhead_crane.toml")
    x0, u0, T = np.array([0, 3.0, 0, 0, 0, 0]), np.zeros(2), model.controller.horizon
    true = np.array(predictor_function(model)(x0, u0, [9.81], T)[1])[0, 0]
    gain = {}
    for label, region in (("all", ()), ("near", CRANE_REGION)):
        e = fit_edmd(model, samples=800, region=region)
        gain[label] = np.array(koopman_predictor(e, 4)(x0, u0)[1])[0, 0]
    assert gain["all"] > 3 * true
    assert abs(gain["near"] - true) < 0.2 * true


@pytest.mark.parametrize("name", ["van_der_pol", "overhead_crane"])
def test_dg_du_is_the_derivative_of_the_lifted_predictor(fits, name):
    model, e = fits[name]
    N = 4
    pred = koopman_predictor(e, N)
    G = np.array(pred(np.zeros(model.n), np.zeros(model.m))[1])
    S = sum(np.linalg.matrix_power(e.A, j) for j in range(N))
    assert np.allclose(G, e.C @ S @ e.B, rtol=1e-12, atol=1e-15)
    rng = np.random.default_rng(5)
    X = fits[name][1].x_train[:5]
    h = 1e-3
    for x in X:
        u = rng.uniform(-1, 1, model.m)
        fd = np.column_stack([(e.predict(x, u + h * d, N) - e.predict(x, u - h * d, N)) / (2 * h)
                              for d in np.eye(model.m)])
        assert np.allclose(fd, G, rtol=1e-7, atol=1e-10 * np.abs(G).max())
        assert np.allclose(np.array(pred(x, u)[0]).ravel(), e.predict(x, u, N), rtol=1e-12, atol=1e-12)
    # the law's rate is (dg/du)^-1 alpha (r - g) with this g and dg/du
    law = koopman_law(model, e)
    x, u = X[0], rng.uniform(-1, 1, model.m)
    ref = e.predict(x, u, N) + 0.01
    alpha = law.defaults["alpha"]
    rate = np.array(law.rate(u, x, ref, law.defaults["p"], alpha, law.defaults["T"])).ravel()
    assert np.allclose(G @ rate, alpha * (ref - e.predict(x, u, N)), rtol=1e-9, atol=1e-12)


def test_exact_on_a_linear_model():
    # double integrator, the states as dictionary: EDMD recovers the exact ZOH discretisation and the
    # Koopman law is then the linearised law (RK4 data are exact here: the solutions are quadratics)
    m = flatnr.load_model("models/double_integrator.toml")
    assert dictionary_exprs(m, "auto")[0] == "linear"
    h = 0.05
    Ad, Bd = np.array([[1, h], [0, 1]]), np.array([[h * h / 2], [h]])
    assert np.allclose(expm(np.array([[0, 1], [0, 0]]) * h), Ad)
    for integrator in ("rk4", "cvodes"):
        e = fit_edmd(m, "linear", samples=200, dt_data=h, integrator=integrator, substeps=1)
        assert np.abs(e.A[1:, 1:] - Ad).max() < 1e-9 and np.abs(e.A[1:, 0]).max() < 1e-9
        assert np.abs(e.B[1:] - Bd).max() < 1e-9
        assert e.test_mse < 1e-18
    e = fit_edmd(m, "linear", samples=200, dt_data=h, integrator="rk4", substeps=1)
    koop, lin = koopman_law(m, e), linearised_law(m, np.zeros(2), np.zeros(1))
    assert koop.defaults["T"] == pytest.approx(lin.defaults["T"])
    rng = np.random.default_rng(2)
    for _ in range(30):
        x, u, ref = rng.normal(size=2) * 2, rng.normal(size=1) * 2, rng.normal(size=1) * 2
        zk, uk, sk = koop.run_step(u, x, ref)
        zl, ul, sl = lin.run_step(u, x, ref)
        assert sk == sl == 0
        assert np.allclose(uk, ul, rtol=1e-8, atol=1e-8) and np.allclose(zk, zl, rtol=1e-8, atol=1e-8)
        # the step's T input is ignored (N fixed when the law was built), like the linearised law's
        assert np.array_equal(koop.run_step(u, x, ref, horizon=0.7)[1], uk)


def test_fitting_is_deterministic_given_the_seed():
    m = flatnr.load_model("models/van_der_pol.toml")
    a, b = fit_edmd(m, samples=300, seed=7), fit_edmd(m, samples=300, seed=7)
    c = fit_edmd(m, samples=300, seed=8)
    for f in ("A", "B", "C", "x_train"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    assert a.test_mse == b.test_mse and a.train_mse == b.train_mse
    assert not np.array_equal(a.A, c.A)


def test_status_codes_hold_and_clip_the_last_input(fits):
    model, e = fits["van_der_pol"]
    law = koopman_law(model, e)
    x, ref = np.array([0.1, 0.2]), np.array([0.3])
    for bad_x, bad_ref in ((np.array([np.nan, 0.2]), ref), (x, np.array([np.inf]))):
        z, u, status = law.run_step(np.array([25.0]), bad_x, bad_ref)
        assert status == 1
        assert u[0] == z[0] == 10.0                 # held, clipped to the input bound
    assert law.run_step(np.array([0.0]), x, ref)[2] == 0
    assert law.initial_state(x, [1.5]).tolist() == [1.5]


def test_dictionaries_and_errors():
    crane = flatnr.load_model("models/overhead_crane.toml")
    vdp = flatnr.load_model("models/van_der_pol.toml")
    assert [str(s) for s in angle_states(crane)] == ["theta"] and angle_states(vdp) == ()
    name, exprs = dictionary_exprs(crane, "trig")
    l, theta = crane.symbols["l"], crane.symbols["theta"]
    assert name == "trig" and {sympy.sin(theta), l * sympy.cos(theta)} <= set(exprs)
    assert len(dictionary_exprs(vdp, "poly2")[1]) == 6
    x1 = vdp.symbols["x1"]
    name, exprs = dictionary_exprs(vdp, lambda m: [x1, sympy.exp(-x1 ** 2)])
    assert name == "custom" and exprs == (1, x1, vdp.symbols["x2"], sympy.exp(-x1 ** 2))
    with pytest.raises(ValueError, match="states only"):
        dictionary_exprs(vdp, lambda m: [vdp.symbols["u"]])
    with pytest.raises(ValueError, match="dictionary must be"):
        dictionary_exprs(vdp, "poly9")
    with pytest.raises(ValueError, match="input_scale"):
        fit_edmd(vdp, samples=50, input_scale=0.0)
    with pytest.raises(ValueError, match="integrator"):
        fit_edmd(vdp, samples=50, integrator="euler")
    with pytest.raises(ValueError, match="dt_data"):
        fit_edmd(vdp, samples=50, dt_data=-1.0)
    e = fit_edmd(vdp, samples=50, dt_data=0.05)
    x2 = vdp.symbols["x2"]
    C, exact = e.output_matrix([Output("s", x1 + 2 * x2), Output("q", sympy.sin(x1))])
    assert exact == (True, False) and np.allclose(C[0], [0, 1, 2, 0, 0, 0, 0, 0, 0, 0], atol=1e-9)
    with pytest.raises(ValueError, match="shorter than the data step"):
        koopman_law(vdp, e, horizon=0.02)
    with pytest.raises(ValueError, match="not 'overhead_crane'"):
        koopman_law(crane, e)
    with pytest.raises(ValueError, match="as many tracked outputs"):
        koopman_law(vdp, e, outputs=vdp.outputs * 2)
