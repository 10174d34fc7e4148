"""Reference trajectories: exact rates, placement at the initial point, CSV tables and their errors."""
import math

import numpy as np
import pytest

import flatnr
from flatnr.core.errors import FlatnrError, ModelError
from flatnr.control.laws import law_from_model
from flatnr.reference.references import (
    DEFAULT_SPEED,
    LANE_WIDTH,
    PERIOD,
    RAMP_TIME,
    STEP_SIZE,
    STEP_TIME,
    STEP_WIDTH,
    Circle,
    LaneChange,
    Lemniscate,
    Sinusoid,
    Step,
    Tabulated,
    circle,
    from_csv,
    initial_motion,
    lane_change,
    lemniscate,
    make_reference,
    ramp_time,
    smoothstep,
    step,
)

T = np.linspace(-0.5, 30.0, 3051)
TWO, ONE, FOUR = ("px", "py"), ("y",), ("fx", "fy", "fz", "fpsi")
# (names, y0, initial rate): a moving planar vehicle, a planar one at rest, a 1-output plant moving and at
# rest, a hovering quadrotor (4 outputs, at rest)
CASES = [(TWO, (1.0, -2.0), (1.2, 0.9)), (TWO, (0.5, 0.5), (0.0, 0.0)), (ONE, (0.3,), (-0.7,)),
         (ONE, (0.0,), (0.0,)), (FOUR, (0.0, 1.0, 2.0, 0.3), (0.0, 0.0, 0.0, 0.0))]
BUILDERS = [circle, lemniscate, lane_change, step]


def _fd(ref, t, h=1e-5):
    return (ref.value(t + h) - ref.value(t - h)) / (2 * h)


@pytest.mark.parametrize("build", BUILDERS, ids=lambda b: b.__name__)
@pytest.mark.parametrize("case", range(len(CASES)))
def test_rate_is_the_derivative_and_the_reference_starts_at_y0(build, case):
    names, y0, v0 = CASES[case]
    ref = build(names, y0, v0)
    assert ref.names == names
    value, rate = ref.value(T), ref.rate(T)
    assert value.shape == rate.shape == (T.size, len(names))
    assert np.all(np.isfinite(value)) and np.all(np.isfinite(rate))
    assert np.abs(rate - _fd(ref, T)).max() < 1e-6
    assert np.allclose(ref.value(0.0)[0], y0, atol=1e-12)
    # a moving plant: the reference leaves y0 with the plant's own rate; at rest it starts at rest
    # (a single output's lane change is a pure shift: no forward motion)
    expected = np.zeros(len(names)) if (build is lane_change and len(names) == 1) else np.array(v0)
    assert np.allclose(ref.rate(0.0)[0], expected, atol=1e-12)
    if len(names) > 2 and build is not step:                         # outputs beyond the plane stay at y0
        assert np.allclose(value[:, 2:], y0[2:])


def test_smoothstep_and_ramp():
    x = np.linspace(-1, 2, 3001)
    s, ds = smoothstep(x)
    assert s[x <= 0].max() == 0 and s[x >= 1].min() == 1 and np.all(np.diff(s) >= 0)
    assert np.isclose(smoothstep(0.5)[0], 0.5)
    h = 1e-6
    assert np.abs(ds - (smoothstep(x + h)[0] - smoothstep(x - h)[0]) / (2 * h)).max() < 1e-6
    t = np.linspace(-1, 5, 601)
    p, dp = ramp_time(t, 2.0)
    assert np.allclose(p[t <= 0], 0) and np.allclose(p[t >= 2], t[t >= 2] - 1.0)
    assert np.allclose(dp[t <= 0], 0) and np.allclose(dp[t >= 2], 1) and np.all(np.diff(p) >= 0)
    assert np.abs(dp - (ramp_time(t + h, 2.0)[0] - ramp_time(t - h, 2.0)[0]) / (2 * h)).max() < 1e-6
    assert np.array_equal(ramp_time(t, 0.0)[0], t)


def test_circle_geometry_matches_the_initial_speed_and_heading():
    v0 = 1.5 * np.array([math.cos(0.7), math.sin(0.7)])
    ref = circle(TWO, (2.0, 3.0), v0)
    assert isinstance(ref, Circle) and ref.ramp == 0
    assert math.isclose(ref.radius, 1.5 * PERIOD / (2 * math.pi))
    y = ref.value(T)
    assert np.allclose(np.hypot(*(y - np.array(ref.center)).T), ref.radius)
    assert np.allclose(np.linalg.norm(ref.rate(T), axis=1), 1.5)     # constant speed = the initial speed
    assert np.allclose(ref.value(PERIOD), [[2.0, 3.0]])               # one lap per PERIOD
    # the hovering quadrotor: default speed along output 1 after the ramp, the others stay put
    q = circle(FOUR, (0, 0, 2, 0.3), (0, 0, 0, 0))
    assert math.isclose(q.radius, DEFAULT_SPEED * PERIOD / (2 * math.pi)) and q.ramp == RAMP_TIME
    late = np.linspace(RAMP_TIME, 40, 100)
    assert np.allclose(np.linalg.norm(q.rate(late)[:, :2], axis=1), DEFAULT_SPEED)
    assert np.allclose(q.value(T)[:, 2:], [2, 0.3])
    assert q.rate(1e-3)[0, 0] > 0                                      # sets off along output 1
    assert "circle" in q.describe() and "ramp" in q.describe()


def test_lemniscate_is_a_closed_figure_eight_through_y0():
    ref = lemniscate(TWO, (1.0, 1.0), (0.0, 2.0))                     # heading north
    assert isinstance(ref, Lemniscate)
    assert np.allclose(ref.value([PERIOD / 2, PERIOD]), [[1.0, 1.0]] * 2, atol=1e-12)   # crosses itself at y0
    v = ref.rate(0.0)[0]
    assert np.allclose(v, [0.0, 2.0])
    y = ref.value(np.linspace(0, PERIOD, 401))
    assert np.ptp(y[:, 0]) > 1 and np.ptp(y[:, 1]) > 1


def test_lane_change_and_step_shapes():
    lc = lane_change(TWO, (0.0, 0.0), (1.5, 0.0))
    assert isinstance(lc, LaneChange)
    y = lc.value([0.0, 1.0, 10.0])
    assert np.allclose(y[:, 0], [0.0, 1.5, 15.0]) and np.allclose(y[:, 1], [0.0, 0.0, LANE_WIDTH])
    one = lane_change(ONE, (0.2,), (0.0,))
    assert np.allclose(one.value([0.0, 20.0])[:, 0], [0.2, 0.2 + LANE_WIDTH])
    st = step(TWO, (1.0, 2.0), (1.5, 0.0))
    assert isinstance(st, Step) and st.onset == STEP_TIME
    t_after = STEP_TIME + STEP_WIDTH
    assert np.allclose(st.value([STEP_TIME])[0], [1.0 + 1.5 * STEP_TIME, 2.0])
    assert np.allclose(st.value([t_after])[0], [1.0 + 1.5 * t_after + STEP_SIZE, 2.0 + STEP_SIZE])
    assert np.abs(st.rate(np.linspace(0, 3, 3001))).max() < 20                       # finite rate


def test_single_output_circle_and_lemniscate_are_sinusoids():
    c, e = circle(ONE, (0.3,), (-0.7,)), lemniscate(ONE, (0.3,), (-0.7,))
    assert isinstance(c, Sinusoid) and isinstance(e, Sinusoid)
    assert math.isclose(c.amplitude * c.omega, -0.7) and math.isclose(e.amplitude * e.omega, -0.7)
    assert math.isclose(e.omega, 2 * c.omega)


def test_reference_validation():
    with pytest.raises(ValueError, match="radius"):
        Circle(TWO, (0, 0), radius=-1.0)
    with pytest.raises(ValueError, match="two outputs"):
        Circle(ONE, (0,), radius=1.0)
    with pytest.raises(ValueError, match="base"):
        Step(TWO, (0.0,))


@pytest.fixture(scope="module")
def unicycle():
    m = flatnr.load_model("models/unicycle.toml")
    return m, law_from_model(m, "predictor")


def test_initial_motion_and_make_reference(unicycle):
    m, law = unicycle
    y0, v0 = initial_motion(m, ("px", "py"), [1.0, 2.0, math.pi / 2], [1.5, 0.0])
    assert np.allclose(y0, [1.0, 2.0]) and np.allclose(v0, [0.0, 1.5], atol=1e-15)
    ref = make_reference("circle", m, law, [0, 0, 0], [1.5, 0])
    assert isinstance(ref, Circle) and np.allclose(ref.rate(0.0), [[1.5, 0.0]])
    with pytest.raises(FlatnrError, match="unknown reference 'square'.*circle, lemniscate, lane_change, step"):
        make_reference("square", m, law, [0, 0, 0], [1.5, 0])
    with pytest.raises(FlatnrError, match="nowhere.csv: reference file not found"):
        make_reference("nowhere.csv", m, law, [0, 0, 0], [1.5, 0])


# ----------------------------------------------------------------------------
# CSV tables
# ----------------------------------------------------------------------------
def _write(path, text):
    path.write_text(text)
    return path


def test_csv_round_trip(tmp_path, unicycle):
    ref = circle(TWO, (0.0, 0.0), (1.5, 0.0))
    t = np.linspace(0, 12, 241)
    y = ref.value(t)
    lines = ["py,t,px,comment"] + [f"{float(b)!r},{float(a)!r},{float(c)!r},x" for a, (c, b) in zip(t, y)]
    path = _write(tmp_path / "ref.csv", "\n".join(lines) + "\n\n")
    tab = from_csv(path, TWO)
    assert isinstance(tab, Tabulated) and tab.duration == 12.0 and tab.names == TWO
    assert np.allclose(tab.value(t), y, atol=1e-12)                  # the nodes exactly
    mid = np.linspace(0.5, 11.5, 200)
    assert np.abs(tab.value(mid) - ref.value(mid)).max() < 1e-5      # a cubic spline in between
    assert np.abs(tab.rate(mid) - ref.rate(mid)).max() < 1e-3
    assert np.abs(tab.rate(mid) - _fd(tab, mid)).max() < 1e-6
    assert np.allclose(tab.value([20.0]), y[-1]) and np.allclose(tab.rate([20.0]), 0)   # held after the end
    m, law = unicycle
    assert isinstance(make_reference(str(path), m, law, [0, 0, 0], [1.5, 0]), Tabulated)


@pytest.mark.parametrize("text, where, what", [
    ("t,px\n0,1\n1,2\n", "line 1", "missing column 'py'"),
    ("time,px,py\n0,1,2\n1,2,3\n", "line 1", "missing column 't'"),
    ("t,px,py,px\n0,1,2,3\n1,2,3,4\n", "line 1", "column 'px' appears more than once"),
    ("t,px,py\n0,1,2\n1,abc,3\n", "line 3, column 'px'", "'abc' is not a number"),
    ("t,px,py\n0,1,2\n1,,3\n", "line 3, column 'px'", "'' is not a number"),
    ("t,px,py\n0,1,2\n1,2,nan\n", "line 3, column 'py'", "not a finite number"),
    ("t,px,py\n0,1,2\n1,2,inf\n", "line 3, column 'py'", "not a finite number"),
    ("t,px,py\n0,1,2\n1,2,3\n1,3,4\n", "line 4, column 't'", "not greater than the previous"),
    ("t,px,py\n0,1,2\n2,2,3\n1,3,4\n", "line 4, column 't'", "not greater than the previous"),
    ("t,px,py\n0,1,2\n", "line 1", "1 data row; at least 2"),
    ("t,px,py\n", "line 1", "0 data rows; at least 2"),
    ("", "line 1", "empty file"),
    ("t,px,py\n0,1,2\n1,2\n2,3,4\n", "line 3", "2 cells, but the header has 3"),
])
def test_csv_errors_name_file_line_and_column(tmp_path, text, where, what):
    path = _write(tmp_path / "bad.csv", text)
    with pytest.raises(ModelError) as info:
        from_csv(path, TWO)
    message = str(info.value)
    assert isinstance(info.value, FlatnrError)
    assert f"{path}: {where}: " in message and what in message, message


def test_csv_reports_every_problem(tmp_path):
    path = _write(tmp_path / "bad.csv", "t,px,py\n0,x,2\n1,2,y\n")
    with pytest.raises(ModelError) as info:
        from_csv(path, TWO)
    assert len(info.value.problems) == 2


@pytest.mark.parametrize("names", [("a",), ("a", "b"), ("a", "b", "c")])
@pytest.mark.parametrize("kind", ["circle", "lemniscate", "lane_change", "step"])
@pytest.mark.parametrize("moving", [False, True])
def test_as_path_has_the_references_value_and_rate(kind, names, moving):
    """One pattern gives value() and as_path(); the hand-written rate() must equal the path's AD rate."""
    from flatnr.reference.references import BUILDERS
    y0 = np.arange(1.0, len(names) + 1)
    y0dot = np.linspace(0.7, -0.4, len(names)) if moving else np.zeros(len(names))
    ref = BUILDERS[kind](names, y0, y0dot)
    path = ref.as_path()
    assert path is ref.as_path() and tuple(path.names) == tuple(names)
    t = np.concatenate([np.linspace(-1.0, 25.0, 131), [0.0, 1.0, 2.0, 6.0]])
    np.testing.assert_allclose(path.value(t), ref.value(t), rtol=0, atol=1e-12)
    np.testing.assert_allclose(path.rate(t), ref.rate(t), rtol=0, atol=1e-11)


def test_a_table_has_no_path(tmp_path):
    from flatnr.core.errors import FlatnrError
    from flatnr.reference.references import from_csv
    f = tmp_path / "r.csv"
    f.write_text("t,a\n0,0\n1,1\n2,0\n")
    with pytest.raises(FlatnrError, match="analytic reference"):
        from_csv(str(f), ["a"]).as_path()
