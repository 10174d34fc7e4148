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


# ----------------------------------------------------------------------------
# hostile tables (tests/bad_csv, written by tests/make_bad_models.py) and the caps
# ----------------------------------------------------------------------------
from pathlib import Path  # noqa: E402
import tomllib  # noqa: E402

BAD_CSV = Path(__file__).resolve().parent / "bad_csv"
CSV_EXPECTED = tomllib.loads((BAD_CSV / "EXPECTED.toml").read_text(encoding="utf-8"))


def test_bad_csv_lists_exactly_its_files():
    assert sorted(CSV_EXPECTED) == sorted(p.name for p in BAD_CSV.iterdir() if p.suffix == ".csv")
    assert len(CSV_EXPECTED) >= 25


@pytest.mark.parametrize("name", sorted(CSV_EXPECTED))
def test_every_hostile_table_is_a_message(name):
    import time
    path = BAD_CSV / name
    started = time.perf_counter()
    with pytest.raises(FlatnrError) as info:
        from_csv(path, TWO)
    assert time.perf_counter() - started < 5.0
    message = str(info.value)
    assert message.startswith(f"{path}: ") and CSV_EXPECTED[name] in message, message
    assert len(message) < 4000                                  # long cells are shortened, problems capped


@pytest.mark.parametrize("name", ["too_many_columns.csv", "huge_time.csv", "field_over_limit.csv", "utf16.csv",
                                  "every_cell_wrong.csv"])
def test_hostile_tables_through_the_cli(capsys, name):
    from flatnr.cli import main
    code = main(["verify", "models/unicycle.toml", "--reference", str(BAD_CSV / name)])
    err = capsys.readouterr().err
    assert code == 2 and CSV_EXPECTED[name] in err and "Traceback" not in err


def test_a_hundred_thousand_columns_are_refused_fast(tmp_path):
    """The duplicate check counted every column against every other (quadratic): minutes for 100k columns."""
    import time
    header = ",".join(["t", "px", "py"] + [f"c{i % 50000}" for i in range(100_000)])
    path = tmp_path / "wide.csv"
    path.write_text(header + "\n" + ",".join(["0"] * 100_003) + "\n")
    started = time.perf_counter()
    with pytest.raises(ModelError, match="100003 columns; a reference table has at most 1024"):
        from_csv(path, TWO)
    assert time.perf_counter() - started < 2.0
    from flatnr.reference import table
    header = ",".join(["t", "px", "py"] + [f"c{i % 500}" for i in range(1000)])   # within the cap, duplicated
    path.write_text(header + "\n" + ",".join(["0"] * 1003) + "\n" + ",".join(["1"] * 1003) + "\n")
    with pytest.raises(ModelError) as info:
        from_csv(path, TWO)
    assert len(info.value.problems) == 500 and table.MAX_CSV_COLUMNS == 1024


def test_row_and_size_caps(tmp_path, monkeypatch):
    from flatnr.reference import table
    path = tmp_path / "long.csv"
    path.write_text("t,px,py\n" + "".join(f"{i},0,0\n" for i in range(30)))
    monkeypatch.setattr(table, "MAX_CSV_ROWS", 20)
    with pytest.raises(ModelError, match="more than 20 data rows"):
        from_csv(path, TWO)
    monkeypatch.setattr(table, "MAX_CSV_BYTES", 100)
    with pytest.raises(ModelError, match="reference tables are limited to 100 bytes"):
        from_csv(path, TWO)


def test_only_regular_files_are_read_as_tables(tmp_path):
    import os
    import time
    fifo = tmp_path / "ref.csv"
    os.mkfifo(fifo)
    started = time.perf_counter()
    with pytest.raises(ModelError, match=r"is a FIFO \(named pipe\), not a regular file"):
        from_csv(fifo, TWO)
    assert time.perf_counter() - started < 2.0
    with pytest.raises(ModelError, match="is a directory, not a reference table"):
        from_csv(tmp_path, TWO)
    with pytest.raises(FlatnrError, match="reference file not found"):
        from_csv(tmp_path / "none.csv", TWO)


def test_a_byte_order_mark_and_crlf_are_fine(tmp_path):
    path = tmp_path / "bom.csv"
    path.write_bytes(b"\xef\xbb\xbf" + b"t,px,py\r\n0,0,0\r\n1,1,2\r\n2,2,4\r\n")
    tab = from_csv(path, TWO)
    assert tab.times == (0.0, 1.0, 2.0) and tab.values[-1] == (2.0, 4.0)


# ----------------------------------------------------------------------------
# a reference sized from the operating region
# ----------------------------------------------------------------------------
def test_references_are_sized_to_stay_inside_declared_bounds():
    """The spacecraft's roll/pitch circle had radius 3.18 rad (1 rad/s from rest) with |pitch| < 1.2."""
    from flatnr.reference.references import KINDS, REGION_FILL, fitted_reference, output_bounds
    from flatnr.sim.verify import _start
    m = flatnr.build_model(
        name="attitude", states={"phi": "", "theta": "", "p": "", "q": ""},
        inputs={"u1": {"min": -1.0, "max": 1.0}, "u2": {"min": -1.0, "max": 1.0}},
        dynamics={"phi": "p", "theta": "q", "p": "u1", "q": "u2"}, flat_outputs={"roll": "phi", "pitch": "theta"},
        assumptions={"region": ["abs(theta) < 1.2", "abs(phi) < 0.8"]})
    law = law_from_model(m, "predictor")
    x0, u0 = _start(m)
    assert output_bounds(m, ("roll", "pitch")) == [(-0.8, 0.8), (-1.2, 1.2)]
    t = np.linspace(0.0, 20.2, 2001)
    for kind in KINDS:
        plain = make_reference(kind, m, law, x0, u0)
        ref, scale = fitted_reference(kind, m, law, x0, u0, 20.0, 0.2)
        v = ref.value(t)
        assert scale < 1.0, kind
        assert np.all(np.abs(v[:, 0]) <= REGION_FILL * 0.8 + 1e-9) and np.all(np.abs(v[:, 1]) <= REGION_FILL * 1.2 + 1e-9)
        assert np.max(np.abs(plain.value(t))) > 1.2 or kind == "step"   # the unsized one leaves the region
        assert np.isclose(np.max(np.abs(v - x0[:2])), scale * np.max(np.abs(plain.value(t) - x0[:2])), rtol=1e-6)


def test_references_of_unbounded_outputs_are_not_sized(unicycle):
    from flatnr.reference.references import KINDS, fitted_reference
    m, law = unicycle
    for kind in KINDS:
        ref, scale = fitted_reference(kind, m, law, [0, 0, 0], [1.5, 0], 20.0, 0.2)
        assert scale == 1.0
        t = np.linspace(0, 20, 101)
        np.testing.assert_array_equal(ref.value(t), make_reference(kind, m, law, [0, 0, 0], [1.5, 0]).value(t))
