"""The generic sampled-data closed loop (flatnr.sim.closed_loop)."""
from pathlib import Path

import numpy as np
import pytest

import flatnr
from flatnr.sim.closed_loop import (
    PLANT_SUBSTEPS,
    ClosedLoopRun,
    Controller,
    LawController,
    compute_us_max,
    compute_us_median,
    cpu_us_median,
    rmse,
    rmse_per_output,
    run,
)
from flatnr.control.laws import law_from_model
from flatnr.core.plant import reference_start
from flatnr.reference.references import Circle, make_reference
from flatnr.sim.simulate import Simulation, simulate

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def unicycle():
    model = flatnr.load_model(MODELS / "unicycle.toml")
    return model, law_from_model(model)


def test_law_controller_reproduces_simulate(unicycle):
    model, law = unicycle
    x0, u0 = reference_start(model)
    ref = make_reference("circle", model, law, x0, u0)
    sim = simulate(law, x0, u0, ref.value, 10.0, ref.rate)
    ctrl = LawController(law)
    assert isinstance(ctrl, Controller)
    out = run(model, ctrl, x0, u0, ref.value, ref.rate, 10.0, law.defaults["dt"])
    assert isinstance(out, ClosedLoopRun) and isinstance(out, Simulation) and not out.diverged
    assert out.z.shape == sim.z.shape and np.max(np.abs(out.z - sim.z)) < 1e-8 and np.all(out.status == 0)
    assert out.t.shape == sim.t.shape and out.u.shape == sim.u.shape
    assert np.max(np.abs(out.x - sim.x)) < 1e-8
    assert np.max(np.abs(out.u - sim.u)) < 1e-8
    assert np.max(np.abs(out.y - sim.y)) < 1e-8
    assert np.max(np.abs(out.ref - sim.ref)) < 1e-12
    assert set(ctrl.statuses) == {0}
    assert out.output_names == law.output_names
    assert str(PLANT_SUBSTEPS) in out.integrator
    assert rmse(out) == pytest.approx(float(np.sqrt(np.mean(np.sum(sim.error ** 2, axis=1)))), rel=1e-6)


def test_compute_times_are_recorded(unicycle):
    model, law = unicycle
    x0, u0 = reference_start(model)
    ref = make_reference("circle", model, law, x0, u0)
    out = run(model, LawController(law), x0, u0, ref.value, ref.rate, 1.0, law.defaults["dt"])
    k = len(out.t) - 1
    for series in (out.wall_s, out.cpu_s, out.ref_wall_s, out.ref_cpu_s):
        assert series.shape == (k,) and np.all(np.isfinite(series))
    assert np.all(out.wall_s > 0) and np.all(out.ref_wall_s > 0)
    assert np.all(out.controller_wall_s > 0)          # the reference time is a part of the update
    assert 0 < compute_us_median(out) <= compute_us_max(out)
    assert compute_us_median(out, include_reference=True) > compute_us_median(out)
    assert cpu_us_median(out) >= 0
    per = rmse_per_output(out)
    assert set(per) == set(law.output_names)


def test_feedforward_law_gets_the_rate():
    model = flatnr.load_model(MODELS / "blimp.toml")
    law = law_from_model(model, "predictor_ff")
    x0 = np.zeros(model.n)
    x0[2] = 1.0
    u0 = np.array([0.0, 0.0, 0.005, 0.0])
    ref = Circle(("px", "py", "pz", "ppsi"), (0, 0, 1, 0), 3.0, center=(0, 1.0), radius=1.0, omega=0.3,
                 phase=-np.pi / 2)
    with pytest.raises(ValueError, match="reference rate"):
        run(model, LawController(law), x0, u0, ref.value, None, 1.0, 0.05)
    out = run(model, LawController(law), x0, u0, ref.value, ref.rate, 20.0, 0.05)
    assert not out.diverged and rmse(out) < 0.05


class _Runaway:
    """Pushes a double integrator ever harder: the plant leaves any bound."""

    output_names = None

    def reset(self, x0, u0):
        self.k = 0

    def update(self, t, x, ref_fn, rate_fn=None):
        self.k += 1
        return np.array([10.0 ** (2 * self.k)])


def test_divergence_stops_the_run():
    model = flatnr.load_model(MODELS / "double_integrator.toml")
    ref = lambda t: np.zeros((np.size(t), 1))
    out = run(model, _Runaway(), np.zeros(model.n), np.zeros(model.m), ref, None, 1.0, 0.01)
    assert out.diverged and out.diverged_at is not None and out.diverged_at < 0.2
    k = round(out.diverged_at / 0.01)
    assert np.all(np.isfinite(out.x[:k])) and np.all(np.isnan(out.x[k:]))
    assert np.all(np.isnan(out.y[k:])) and np.all(np.isnan(out.u[k:]))
    assert rmse(out) == float("inf")
    assert np.all(out.status[:k - 1] == 0) and np.all(out.status[k - 1:] == -1)     # the failed step on


def test_a_nan_from_the_controller_ends_the_run_even_when_saturated():
    model = flatnr.load_model(MODELS / "double_integrator.toml")

    class Broken:
        def reset(self, x0, u0):
            self.k = 0

        def update(self, t, x, ref_fn, rate_fn=None):
            self.k += 1
            return np.array([np.nan if self.k == 3 else 0.1])

    ref = lambda t: np.zeros((np.size(t), 1))
    out = run(model, Broken(), np.zeros(model.n), np.zeros(model.m), ref, None, 0.1, 0.01, saturate=True)
    assert out.diverged and out.diverged_at == pytest.approx(0.03) and out.status.tolist()[:4] == [0, 0, -1, -1]


def test_saturation_clips_what_the_plant_receives():
    model = flatnr.load_model(MODELS / "double_integrator.toml")
    hi = model.inputs[0].max

    class Big:
        def reset(self, x0, u0):
            pass

        def update(self, t, x, ref_fn, rate_fn=None):
            return np.array([10 * hi])

    ref = lambda t: np.zeros((np.size(t), 1))
    out = run(model, Big(), np.zeros(model.n), np.zeros(model.m), ref, None, 0.1, 0.01, saturate=True)
    assert np.all(out.u == 10 * hi) and np.all(out.u_applied == hi)
    late = run(model, Big(), np.zeros(model.n), np.array([0.5 * hi]), ref, None, 0.1, 0.01,
               actuator_limits=([-hi], [0.8 * hi]), input_delay=1)
    assert late.u_applied[0] == 0.5 * hi and np.all(late.u_applied[1:] == 0.8 * hi)      # u0, then clipped u
    with pytest.raises(ValueError, match="not both"):
        run(model, Big(), np.zeros(model.n), np.zeros(model.m), ref, None, 0.1, 0.01, saturate=True,
            actuator_limits=([-1], [1]))


def test_bad_arguments():
    model = flatnr.load_model(MODELS / "double_integrator.toml")
    ref = lambda t: np.zeros((np.size(t), 1))
    with pytest.raises(ValueError):
        run(model, _Runaway(), np.zeros(model.n), np.zeros(model.m), ref, None, 0.001, 0.01)
    with pytest.raises(ValueError, match="input_delay"):
        run(model, _Runaway(), np.zeros(model.n), np.zeros(model.m), ref, None, 0.1, 0.01, input_delay=2)


@pytest.mark.slow
def test_compiled_law_controller_matches(unicycle):
    model, law = unicycle
    x0, u0 = reference_start(model)
    ref = make_reference("circle", model, law, x0, u0)
    a = run(model, LawController(law), x0, u0, ref.value, ref.rate, 2.0, 0.01)
    b = run(model, LawController(law, compiled=True), x0, u0, ref.value, ref.rate, 2.0, 0.01)
    assert np.max(np.abs(a.x - b.x)) < 1e-9
