"""Baseline controllers (flatnr.control.baselines, flatnr.control.nmpc) on the quadrotor and the blimp."""
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import sympy

import flatnr
from flatnr.control.baselines import (
    CascadedPID,
    FeedbackLinearisation,
    NMPCController,
    reference_derivatives,
)
from flatnr.sim.closed_loop import (
    Controller,
    LawController,
    compute_us_median,
    cpu_us_median,
    rmse,
    run,
)
from flatnr.control.laws import law_from_model
from flatnr.core.plant import plant_of
from flatnr.reference.references import Circle, Step

MODELS = Path(__file__).resolve().parents[1] / "models"


def _quadrotor():
    model = flatnr.load_model(MODELS / "quadrotor.toml")
    x0 = np.zeros(model.n)
    x0[2] = 1.0
    u0 = np.array([9.81, 0.0, 0.0, 0.0])
    # radius 1.5 m at 1 m/s, from hover with a 2 s speed ramp
    ref = Circle(("fx", "fy", "fz", "fpsi"), (0, 0, 1, 0), 2.0, center=(0, 1.5), radius=1.5, omega=1 / 1.5,
                 phase=-np.pi / 2)
    return model, x0, u0, ref


def _blimp():
    model = flatnr.load_model(MODELS / "blimp.toml")
    x0 = np.zeros(model.n)
    x0[2] = 1.0
    u0 = np.array([0.0, 0.0, 0.005, 0.0])       # hover: Fz = -fb
    # radius 1 m at 0.3 m/s, from rest with a 3 s speed ramp
    ref = Circle(("px", "py", "pz", "ppsi"), (0, 0, 1, 0), 3.0, center=(0, 1.0), radius=1.0, omega=0.3,
                 phase=-np.pi / 2)
    return model, x0, u0, ref


@pytest.fixture(scope="module")
def quadrotor():
    return _quadrotor()


@pytest.fixture(scope="module")
def blimp():
    return _blimp()


def _within_bounds(model, u):
    lo = np.array([i.min for i in model.inputs])
    hi = np.array([i.max for i in model.inputs])
    return bool(np.all(u >= lo - 1e-9) and np.all(u <= hi + 1e-9))


def _recorded(out):
    return (np.all(np.isfinite(out.wall_s)) and np.all(out.wall_s > 0) and compute_us_median(out) > 0
            and cpu_us_median(out) >= 0)


# ----------------------------------------------------------------------------
# NMPC
# ----------------------------------------------------------------------------
def test_nmpc_grid():
    model = flatnr.load_model(MODELS / "quadrotor.toml")
    c = NMPCController(model, 0.8, 0.01)
    assert (c.N, c.h) == (20, pytest.approx(0.04))            # 80 samples -> 20 intervals of 4 samples
    blimp_model = flatnr.load_model(MODELS / "blimp.toml")
    c = NMPCController(blimp_model, 1.0, 0.05)
    assert (c.N, c.h) == (20, pytest.approx(0.05))            # T/dt itself
    assert NMPCController(blimp_model, 1.0, 0.05, steps=5).N == 5
    with pytest.raises(ValueError):
        NMPCController(blimp_model, 1.0, 0.05, steps=0)


@pytest.mark.slow
def test_nmpc_tracks_a_circle_on_the_quadrotor(quadrotor):
    model, x0, u0, ref = quadrotor
    cfg = model.controller
    c = NMPCController(model, cfg.horizon, cfg.dt)
    assert isinstance(c, Controller)
    out = run(model, c, x0, u0, ref.value, ref.rate, 3.0, cfg.dt)
    assert not out.diverged
    assert rmse(out) < 0.01
    assert _within_bounds(model, out.u)
    assert _recorded(out)
    assert all(s["success"] for s in c.stats)
    # warm start: the first solve is cold, the others start from the shifted solution in fewer iterations
    assert not c.stats[0]["warm"] and all(s["warm"] for s in c.stats[1:])
    warm = np.median([s["iterations"] for s in c.stats[1:]])
    assert warm < c.stats[0]["iterations"]
    cold = NMPCController(model, cfg.horizon, cfg.dt, warm_start=False)
    run(model, cold, x0, u0, ref.value, ref.rate, 0.3, cfg.dt)
    assert warm < np.median([s["iterations"] for s in cold.stats])


def test_nmpc_tracks_a_circle_on_the_blimp(blimp):
    model, x0, u0, ref = blimp
    cfg = model.controller
    c = NMPCController(model, cfg.horizon, cfg.dt)
    out = run(model, c, x0, u0, ref.value, ref.rate, 15.0, cfg.dt)
    assert not out.diverged
    assert rmse(out) < 0.005
    assert _within_bounds(model, out.u)
    assert _recorded(out)
    warm = np.median([s["iterations"] for s in c.stats[1:]])
    assert warm < c.stats[0]["iterations"]


def test_nmpc_respects_bounds_on_a_large_step(blimp):
    model, x0, u0, _ = blimp
    ref = Step(("px", "py", "pz", "ppsi"), (0, 0, 1, 0), size=(2.0, 1.0, 0.5, 0.5), velocity=(0, 0, 0, 0))
    c = NMPCController(model, 1.0, 0.05)
    out = run(model, c, x0, u0, ref.value, ref.rate, 4.0, 0.05)
    assert not out.diverged and _within_bounds(model, out.u)
    assert np.isclose(np.max(np.abs(out.u[:, 0])), 0.1, atol=1e-6)      # the surge force saturates
    assert all(s["success"] for s in c.stats)


# ----------------------------------------------------------------------------
# cascaded PID
# ----------------------------------------------------------------------------
def test_pid_tracks_a_circle_on_the_quadrotor(quadrotor):
    model, x0, u0, ref = quadrotor
    c = CascadedPID(model)
    assert isinstance(c, Controller)
    out = run(model, c, x0, u0, ref.value, ref.rate, 20.0, model.controller.dt)
    assert not out.diverged
    err = np.linalg.norm(out.error, axis=1)
    assert np.max(err) < 0.15 and np.max(err[out.t > 10]) < 0.1
    assert rmse(out) < 0.08
    assert _within_bounds(model, out.u)
    assert _recorded(out)
    # without the reference rate the derivatives come from finite differences: same loop
    out_fd = run(model, CascadedPID(model), x0, u0, ref.value, None, 5.0, model.controller.dt)
    assert np.max(np.abs(out_fd.y - out.y[:len(out_fd.t)])) < 1e-4


def test_pid_is_for_the_quadrotor(blimp):
    with pytest.raises(ValueError, match="quadrotor"):
        CascadedPID(blimp[0])


# ----------------------------------------------------------------------------
# feedback linearisation
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def fbl(blimp):
    return FeedbackLinearisation(blimp[0], poles=(-2.0, -2.0))


def test_fbl_decoupling_matrix_is_inverted_exactly(fbl, blimp):
    model = blimp[0]
    assert fbl.decoupling.shape == (4, 4)
    assert fbl.decoupling_identity_residual() == sympy.zeros(4, 4)
    assert sympy.simplify(fbl.decoupling_inverse * fbl.decoupling - sympy.eye(4)) == sympy.zeros(4, 4)
    # numerically: u from the law reproduces the commanded output acceleration
    rng = np.random.default_rng(1)
    x = rng.uniform(-0.5, 0.5, model.n)
    r, rd, rdd = rng.normal(size=4), rng.normal(size=4), rng.normal(size=4)
    u = fbl.control(x, r, rd, rdd)
    xs, us, ps, f, h = plant_of(model).graphs(model.outputs)
    yd = ca.jtimes(h, xs, f)                       # free of u: relative degree 2
    derivs = ca.Function("derivs", [xs, us, ps], [h, yd, ca.jtimes(yd, xs, f)])
    y, ydot, yddot = (np.array(v).ravel() for v in derivs(x, u, fbl.params))
    target = rdd + fbl.K1 * (rd - ydot) + fbl.K0 * (r - y)
    assert np.allclose(yddot, target, atol=1e-10)


def test_fbl_tracks_a_circle_on_the_blimp(fbl, blimp):
    model, x0, u0, ref = blimp
    assert isinstance(fbl, Controller)
    out = run(model, fbl, x0, u0, ref.value, ref.rate, 30.0, model.controller.dt)
    assert not out.diverged
    assert rmse(out) < 0.002
    assert _within_bounds(model, out.u)
    assert _recorded(out)


def test_fbl_needs_relative_degree_two(quadrotor):
    with pytest.raises(ValueError, match="relative degree"):
        FeedbackLinearisation(quadrotor[0])


def test_reference_derivatives(blimp):
    ref = blimp[3]
    for t in (0.5, 5.0):
        r, rd, rdd = reference_derivatives(t, ref.value, ref.rate)
        assert np.allclose(r, ref.value([t])[0]) and np.allclose(rd, ref.rate([t])[0])
        _r2, rd2, rdd2 = reference_derivatives(t, ref.value)
        assert np.allclose(rd2, rd, atol=1e-6) and np.allclose(rdd2, rdd, atol=1e-4)


# ----------------------------------------------------------------------------
# the NR law in the same loop
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("system", ["quadrotor", "blimp"])
def test_nr_predictor_tracks_in_the_same_loop(system, quadrotor, blimp):
    model, x0, u0, ref = quadrotor if system == "quadrotor" else blimp
    law = law_from_model(model, "predictor")
    out = run(model, LawController(law), x0, u0, ref.value, ref.rate, 20.0, model.controller.dt)
    assert not out.diverged
    assert rmse(out) < (0.1 if system == "quadrotor" else 0.02)
    assert _recorded(out)


def test_fbl_tracks_with_the_yaw_along_the_path(fbl, blimp):
    """A turning blimp: the body-frame coupling (r*v, -r*u and the rotated forces) is exercised."""
    model = blimp[0]
    R, w = 1.0, 0.3

    def ref(t):
        t = np.atleast_1d(np.asarray(t, float))
        return np.column_stack([R * np.sin(w * t), R * (1 - np.cos(w * t)), np.ones_like(t), w * t])

    def rate(t):
        t = np.atleast_1d(np.asarray(t, float))
        return np.column_stack([R * w * np.cos(w * t), R * w * np.sin(w * t), np.zeros_like(t), np.full_like(t, w)])

    x0 = np.array([0.0, 0.0, 1.0, 0.0, R * w, 0.0, 0.0, w])       # on the path, heading along it
    out = run(model, fbl, x0, [0.0, 0.0, 0.005, 0.0], ref, rate, 25.0, model.controller.dt)
    assert not out.diverged and rmse(out) < 0.002
    assert np.ptp(out.x[:, 3]) > 7.0                                 # it turned more than a full lap


@pytest.mark.slow
def test_compiled_nmpc_matches(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)                    # nothing may be left in the working directory
    model = flatnr.load_model(MODELS / "double_integrator.toml")
    ref = lambda t: np.column_stack([np.sin(np.atleast_1d(t))])
    outs = [run(model, NMPCController(model, 0.5, 0.05, compiled=c), np.zeros(model.n), np.zeros(model.m),
                ref, None, 2.0, 0.05) for c in (False, True)]
    assert np.max(np.abs(outs[0].u - outs[1].u)) < 1e-6
    assert list(tmp_path.iterdir()) == []
