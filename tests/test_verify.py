"""Closed-loop verification: metrics, verdicts, reports, bad input and speed."""
import json
import time

import numpy as np
import pytest

import flatnr
from flatnr.core.errors import FlatnrError, ModelError
from flatnr.artifacts.plots import response_png
from flatnr.control.laws import law_from_model, with_icbf
from flatnr.reference.references import Step, circle
from flatnr.sim.simulate import Simulation
from flatnr.sim.verify import _metrics, _verdict, verify


@pytest.fixture(scope="module")
def unicycle():
    m = flatnr.load_model("models/unicycle.toml")
    return m, flatnr.derive_transform(m)


# ----------------------------------------------------------------------------
# the definitions, on synthetic runs
# ----------------------------------------------------------------------------
def _sim(err, dt=0.01, u=None):
    t = np.arange(len(err)) * dt
    ref = np.stack([np.linspace(0.0, 10.0, len(t)), np.zeros(len(t))], 1)     # range 10: band 0.2
    y = ref - np.stack([err, np.zeros(len(t))], 1)
    u = np.zeros((len(t) - 1, 1)) if u is None else u
    return Simulation(t=t, x=y.copy(), u=u, y=y, ref=ref, status=np.zeros(len(t) - 1, int), z=u.copy())


def _judge(err, **kw):
    sim = _sim(np.asarray(err, float), **kw)
    mt = _metrics(sim, np.array([20.0]), 0.1, (-1.0,), (1.0,), ("u",), lambda X, U: np.ones(len(X), bool))
    return mt, _verdict(sim, mt)[0]


def test_metric_definitions_on_synthetic_errors():
    t = np.arange(2001) * 0.01                       # 20 s
    mt, verdict = _judge(np.exp(-t))                 # |e| = exp(-t): leaves the band 0.2 at t = ln 5
    assert verdict == "converged" and np.isclose(mt["band"], 0.2)
    assert abs(mt["settling"] - np.log(5)) <= 0.01
    assert np.isclose(mt["rmse"][0], np.sqrt(np.mean(np.exp(-2 * t))))
    assert np.isclose(mt["rmse_all"], mt["rmse"][0])
    # transient: max(5 max(1/alpha, T), 10 % of 20 s) = 2 s
    assert np.isclose(mt["transient"], 2.0) and np.isclose(mt["peak_after"], np.exp(-2.0), rtol=1e-6)
    mt, verdict = _judge(0.5 + 0 * t)                # a constant offset above the band
    assert verdict == "bounded" and mt["settling"] is None
    mt, verdict = _judge(0.01 * np.exp(0.4 * t))     # growing 50-fold between the windows
    assert verdict == "diverged" and mt["final"] > 10 * mt["early"]
    err = 0.01 * np.exp(0.4 * t)
    err[1500:] = np.nan
    assert _judge(err)[1] == "diverged"


def test_saturation_statistics_on_a_synthetic_run():
    u = np.concatenate([np.full(50, 1.0), np.full(25, -1.0), np.full(15, 2.0), np.full(10, 0.995)])[:, None]
    mt, _ = _judge(np.zeros(101), u=u)
    s = mt["inputs"][0]
    assert (s.at_max, s.at_min, s.beyond, s.near, s.max_abs) == (0.65, 0.25, 0.15, 1.0, 2.0)


# ----------------------------------------------------------------------------
# closed loops
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["dnrc", "predictor"])
@pytest.mark.parametrize("reference", ["circle", "lemniscate", "lane_change"])
def test_unicycle_tracks_the_standard_references(unicycle, kind, reference):
    m, tr = unicycle
    v = verify(m, kind, reference, transform=tr)
    assert v.verdict in ("converged", "bounded") and v.exit_code == 0, v.format_text()
    assert v.rmse_overall < 0.02 and v.peak_error_after_transient < 0.05
    assert v.status_counts == {0: 2000} and v.duration == 20.0
    assert v.region_exit is None and all(s.beyond == 0 for s in v.inputs)
    assert v.integrator.startswith("rk4")


def test_quadrotor_predictor_with_icbf_tracks_a_circle():
    q = flatnr.load_model("models/quadrotor.toml")
    v = verify(q, None, "circle")
    assert v.law == "predictor" and v.icbf_gamma == 1.0 and v.verdict in ("converged", "bounded"), v.format_text()
    assert v.final_peak < 0.1 and v.exit_code == 0
    assert all(s.beyond == 0 for s in v.inputs)                        # the I-CBF keeps every input inside


@pytest.mark.parametrize("case", ["dnrc beta < threshold", "cart_pole predictor"])
def test_an_unstable_loop_is_diverged(unicycle, case):
    if case.startswith("dnrc"):
        m, tr = unicycle
        v = verify(m, "dnrc", "circle", duration=10.0, alpha=2.0, horizon=0.2, transform=tr)   # beta = 0.4
        assert "grows" in v.reason or "failed" in v.reason
    else:
        # the cart tracks its reference while the pole falls and spins: caught by the operating region
        v = verify(flatnr.load_model("models/cart_pole.toml"), None, "lane_change", duration=10.0)
        assert v.region_exit is not None and "operating region" in v.reason
    assert v.verdict == "diverged" and v.exit_code == 1
    d = v.to_dict()
    json.dumps(d, allow_nan=False)                                     # NaN -> None: valid JSON
    assert d["verdict"] == "diverged" and d["exit_code"] == 1


def test_an_aggressive_step_with_icbf_saturates(unicycle):
    m, tr = unicycle
    law = with_icbf(law_from_model(m, "dnrc", transform=tr, icbf=False), gamma=100.0)
    v = verify(m, law, "step", duration=6.0)
    v_stats = {s.name: s for s in v.inputs}
    assert v_stats["v"].at_max > 0 and v_stats["omega"].at_max + v_stats["omega"].at_min > 0
    assert all(s.beyond == 0 for s in v.inputs)
    assert np.isclose(v_stats["v"].max_abs, 3.0)
    # the step response: transients counted from the step, then it settles
    assert v.transient >= 1.0 and v.verdict == "converged" and v.settling_time > 1.0


def test_reports_json_text_and_plot(unicycle):
    m, tr = unicycle
    v = verify(m, "dnrc", "lemniscate", transform=tr, duration=5.0)
    d = v.to_dict(series=True)
    text = json.dumps(d, allow_nan=False)
    assert d["reference"]["kind"] == "lemniscate" and d["metrics"]["rmse"].keys() == {"px", "py"}
    assert len(d["series"]["t"]) == 501 and d["inputs"][0]["name"] == "v" and "status_counts" in text
    assert "series" not in v.to_dict()
    out = v.format_text()
    assert "verify unicycle: dnrc law" in out and "verdict: CONVERGED" in out and "px" in out and "omega" in out and "rk4" in out
    png = response_png(v.plot_data())
    assert png.startswith(b"\x89PNG")


def test_csv_reference_sets_the_duration(tmp_path, unicycle):
    m, tr = unicycle
    ref = circle(("px", "py"), (0.0, 0.0), (1.5, 0.0))
    t = np.linspace(0, 6, 121)
    rows = "\n".join(f"{a!r},{x!r},{y!r}" for a, (x, y) in zip(t.tolist(), ref.value(t).tolist()))
    path = tmp_path / "track.csv"
    path.write_text("t,px,py\n" + rows + "\n")
    v = verify(m, "dnrc", str(path), transform=tr)
    assert v.duration == 6.0 and v.reference.kind == "csv" and v.verdict == "converged"
    path.write_text("t,px\n0,1\n1,2\n")
    with pytest.raises(ModelError, match="missing column 'py'"):
        verify(m, "dnrc", str(path), transform=tr)


def test_bad_input_is_a_flatnr_error(unicycle):
    m, tr = unicycle
    with pytest.raises(FlatnrError, match="unknown reference 'spiral'"):
        verify(m, "dnrc", "spiral", transform=tr)
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(FlatnrError, match="duration must be a positive"):
            verify(m, "dnrc", "circle", duration=bad, transform=tr)
    with pytest.raises(FlatnrError, match="x0 needs 3 finite values"):
        verify(m, "dnrc", x0=[0, 0], u0=[1.5, 0], transform=tr)
    with pytest.raises(FlatnrError, match="alpha must be positive"):
        verify(m, "dnrc", alpha=-1.0, transform=tr)
    with pytest.raises(FlatnrError, match="unknown law 'pid'"):
        verify(m, "pid")
    with pytest.raises(FlatnrError, match="outputs"):
        verify(m, "dnrc", Step(("a", "b"), (0, 0)), transform=tr)


def test_sixty_seconds_of_unicycle_circle_is_fast(unicycle):
    m, tr = unicycle
    verify(m, "dnrc", "circle", duration=60.0, transform=tr)          # cold: builds the CasADi graphs
    best = np.inf
    for _ in range(3):
        start = time.perf_counter()
        v = verify(m, "dnrc", "circle", duration=60.0, transform=tr)
        best = min(best, time.perf_counter() - start)
    print(f"\n60 s unicycle circle verified in {best:.3f} s warm: {60.0 / best:.0f}x real time")
    assert v.verdict == "converged" and v.simulation.t.size == 6001


# ----------------------------------------------------------------------------
# the flat-shaped target (--shape)
# ----------------------------------------------------------------------------
def test_shape_removes_most_of_the_predictor_error(unicycle):
    m, tr = unicycle
    plain = verify(m, law="predictor", reference="lemniscate", duration=12.0)
    shaped = verify(m, law="predictor", reference="lemniscate", duration=12.0, transform=tr, shape=True)
    assert shaped.shaped and not plain.shaped
    assert shaped.alpha == (1 / shaped.dt,) * 2
    assert shaped.verdict == "converged"
    assert shaped.rmse_overall < 0.01 * plain.rmse_overall
    assert shaped.to_dict()["shaped"] is True and "flat-shaped target" in shaped.format_text()
    # the recorded error is against the reference, not the target: the target differs from it
    np.testing.assert_allclose(shaped.simulation.ref, plain.simulation.ref)


def test_shape_refusals(unicycle, tmp_path, capsys):
    from flatnr.cli import main
    m, tr = unicycle
    with pytest.raises(FlatnrError, match="choose --law predictor"):
        verify(m, law="dnrc", transform=tr, shape=True)
    with pytest.raises(FlatnrError, match="leave out --alpha"):
        verify(m, law="predictor", alpha=5.0, shape=True)
    table = tmp_path / "ref.csv"
    table.write_text("t,px,py\n0,0,0\n1,1,0\n2,2,1\n")
    with pytest.raises(FlatnrError, match="analytic reference"):
        verify(m, law="predictor", reference=str(table), transform=tr, shape=True)
    assert main(["verify", "models/unicycle.toml", "--shape"]) == 2          # the model's law is dnrc
    err = capsys.readouterr().err
    assert "choose --law predictor" in err and "Traceback" not in err


# ----------------------------------------------------------------------------
# the verdict accounts for the bounds and the region; caps before work
# ----------------------------------------------------------------------------
def test_leaving_the_region_is_its_own_verdict_never_converged():
    t = np.arange(2001) * 0.01
    sim = _sim(np.exp(-t))
    outside = lambda X, U: ~((t > 3.0) & (t < 3.5))                 # noqa: E731 - half a second outside
    mt = _metrics(sim, np.array([20.0]), 0.1, (-1.0,), (1.0,), ("u",), outside)
    verdict, reason = _verdict(sim, mt)
    assert verdict == "left_region" and "leaves the operating region at t = 3.01 s" in reason
    from flatnr.sim.verify import EXIT_CODES
    assert EXIT_CODES[verdict] == 1


def test_inputs_beyond_their_bounds_are_their_own_verdict():
    u = np.full((2000, 1), 0.5)
    u[100:300] = 1.5                                                 # 10 % of the steps beyond max = 1
    mt, verdict = _judge(np.exp(-np.arange(2001) * 0.01), u=u)
    assert verdict == "exceeds_bounds" and mt["inputs"][0].beyond == 0.1


def test_saturation_time_is_in_the_reason():
    u = np.full((2000, 1), 0.5)
    u[100:300] = 1.0                                                 # at the bound for 2 s, not beyond
    sim = _sim(np.exp(-np.arange(2001) * 0.01), u=u)
    mt = _metrics(sim, np.array([20.0]), 0.1, (-1.0,), (1.0,), ("u",), lambda X, U: np.ones(len(X), bool))
    verdict, reason = _verdict(sim, mt)
    assert verdict == "converged" and "u at a bound for 2 s" in reason
    assert np.isclose(mt["inputs"][0].saturation_time, 2.0, atol=0.02)


def test_an_error_growing_from_zero_is_not_inf_times():
    err = np.zeros(2001)
    err[1900:] = 1.0
    mt, verdict = _judge(err)
    sim = _sim(err)
    reason = _verdict(sim, mt)[1]
    assert verdict == "diverged" and "inf" not in reason and "after none (0)" in reason


def _double_integrator(tmp_path, bounds):
    text = open("models/double_integrator.toml").read().replace("min = -5.0, max = 5.0", bounds)
    path = tmp_path / "di.toml"
    path.write_text(text)
    return flatnr.load_model(str(path))


def test_bounds_that_cannot_be_met_are_not_converged(tmp_path):
    """Bounds [0, 5e-324] gave CONVERGED with the RMSE of the +-5 model: the law does not clip."""
    with pytest.raises(ModelError, match="is a subnormal number"):
        _double_integrator(tmp_path, "min = 0.0, max = 5e-324")
    v = verify(_double_integrator(tmp_path, "min = 0.0, max = 1e-6"), duration=5.0)
    assert v.verdict == "exceeds_bounds" and v.exit_code == 1, v.format_text()
    assert v.inputs[0].beyond > 0.5 and "beyond its bounds" in v.reason
    wide = verify(flatnr.load_model("models/double_integrator.toml"), duration=5.0)
    assert wide.verdict == "converged" and wide.inputs[0].beyond == 0


def test_a_flat_law_free_loop_outside_the_region_is_not_converged():
    """verify --law predictor on the (not flat) ball and beam said CONVERGED with 80 % of the samples outside."""
    v = verify(flatnr.load_model("tests/bad_models/ball_beam_flat_law.toml"), law="predictor")
    assert v.verdict in ("left_region", "diverged") and v.exit_code == 1, v.format_text()
    assert v.region_exit is not None and v.verdict != "converged"


def test_the_default_reference_stays_inside_the_region():
    """A plant at rest got a circle of radius 3.18 (1 unit/s) in outputs bounded by |theta| < 1.2."""
    m = flatnr.build_model(
        name="attitude", states={"phi": "", "theta": "", "p": "", "q": ""},
        inputs={"u1": {"min": -5.0, "max": 5.0}, "u2": {"min": -5.0, "max": 5.0}},
        dynamics={"phi": "p", "theta": "q", "p": "u1", "q": "u2"}, flat_outputs={"roll": "phi", "pitch": "theta"},
        assumptions={"region": ["abs(theta) < 1.2"]}, controller={"law": "predictor"})
    v = verify(m)
    assert 0 < v.reference_scale < 0.2 and v.region_exit is None and v.verdict == "converged", v.format_text()
    assert np.max(np.abs(v.simulation.ref[:, 1])) <= 0.6 * (1 + 1e-6)
    assert "to stay inside the operating region" in v.format_text() and v.to_dict()["reference"]["scale"] < 0.2


def test_a_table_that_starts_late_is_refused(tmp_path, unicycle):
    """A table starting at t = 1000 held its first value for 1000 s and ended "DIVERGED ... inf times"."""
    m, tr = unicycle
    path = tmp_path / "late.csv"
    path.write_text("t,px,py\n" + "".join(f"{1000 + i},{i},0\n" for i in range(10)))
    with pytest.raises(FlatnrError, match="the table starts at t = 1000 s, but the run starts at t = 0"):
        verify(m, "dnrc", str(path), transform=tr)


def test_caps_are_checked_before_the_law_is_built(monkeypatch, unicycle):
    import flatnr.sim.verify as sv
    from flatnr.core.errors import LimitError
    m, tr = unicycle
    monkeypatch.setattr(sv, "_law", lambda *a, **k: pytest.fail("built the law before checking the caps"))
    monkeypatch.setattr(sv, "_start", lambda *a, **k: pytest.fail("searched the start before the caps"))
    for kw in ({"duration": 1e9}, {"dt": 1e-12}, {"duration": 1e6, "dt": 1e-300}):
        with pytest.raises(LimitError, match="controller steps; at most 1000000 are simulated"):
            verify(m, "dnrc", **kw)
    text = open("models/double_integrator.toml").read().replace('law = "dnrc"', 'law = "predictor"\n'
                                                                 'predictor = { steps = 5000 }')
    steps = flatnr.build_model(**__import__("tomllib").loads(text))
    with pytest.raises(ModelError, match="5000 steps x 2 states"):
        verify(steps)
