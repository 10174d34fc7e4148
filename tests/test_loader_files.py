"""Tests of flatnr.core.loader on whole files: all problems at once, line numbers, file-level
errors, hostile input, and the Python builder."""
from __future__ import annotations

from conftest import time_limit
import time
from pathlib import Path
import pytest
import sympy
from flatnr.core.errors import ModelError
from flatnr.core.loader import MAX_FILE_BYTES, build_model, key_lines, load_model, model_from_dict

from loader_cases import BASE, bare, line_of, only, problems_of, sub, write

# ------------------------------------------------------------------ all problems at once

def test_five_independent_mistakes_five_problems(tmp_path):
    text = sub('name = "base"', 'name = 7')                       # 1 wrong type
    text = sub("min = -1.0, max = 1.0", "min = 1.0, max = -1.0", text)  # 2 min >= max
    text += "\n[extras]\n"                                          # 3 unknown section
    text = sub('x = "v + b"', 'x = "v + b.real"', text)           # 4 attribute access
    text = sub('law = "dnrc"', 'law = "pid"', text)               # 5 unknown law
    problems = problems_of(tmp_path, text)
    assert sorted(bare(p.key) for p in problems) == sorted(
        ["name", "inputs.a", "extras", "dynamics.x", "controller.law"])


def test_many_problems_in_one_error(tmp_path):
    text = BASE + '\n[assumptions]\nregion = ["x"]\n[extras]\n'
    text = sub("dt = 0.01", "dt = 0.01\npredictor = { method = \"x\", steps = 0 }", text)
    problems = problems_of(tmp_path, text)
    assert {bare(p.key) for p in problems} == {"assumptions.region[0]", "extras", "controller.predictor.method",
                                               "controller.predictor.steps"}
    message = str(ModelError(problems))
    assert message.count("\n") == len(problems) - 1


@pytest.mark.parametrize("old, new, key", [
    ('y2 = "v"', 'y2 = "v + a"', "flat_outputs.y2"),
    ('y2 = "v"', 'y2 = "w"', "flat_outputs.y2"),
    ("value = 0.5", 'value = "one half"', "parameters.k.value"),
    ('v = "velocity [m/s]"', 'for = "velocity [m/s]"', "states.for"),
    ('b = { description', 'b_d1 = { description', "inputs.b_d1"),
], ids=["flat_output_uses_input", "flat_output_undeclared_name", "bad_parameter_value", "bad_state_name",
        "bad_input_name"])
def test_one_mistake_one_problem(tmp_path, old, new, key):
    text = sub(old, new)
    if new.startswith("for "):  # rename the state everywhere it is used
        text = sub('v = "k*a"', 'for = "k*a"', text)
        text = sub('y2 = "v"', 'y2 = "x**2"', sub('x = "v + b"', 'x = "b"', text))
    if new.startswith("b_d1 "):
        text = sub('x = "v + b"', 'x = "v + b_d1"', text)
    problems = problems_of(tmp_path, text)
    assert [bare(p.key) for p in problems] == [key], [str(p) for p in problems]


# ------------------------------------------------------------------ line numbers

def numbered(text: str, needle: str) -> int:
    """1-based line of the first line starting with ``needle``."""
    return next(i for i, line in enumerate(text.splitlines(), 1) if line.startswith(needle))


def test_line_of_dynamics_entry(tmp_path):
    text = sub('v = "k*a"', 'v = "k*a +"')
    problem = only(problems_of(tmp_path, text), "dynamics.v")
    line = numbered(text, 'v = "k*a +"')
    assert line == 17
    assert problem.key == f"dynamics.v (line {line})"


def test_line_of_first_dynamics_entry(tmp_path):
    text = sub('x = "v + b"', 'x = "v + bb"')
    problem = only(problems_of(tmp_path, text), "dynamics.x")
    line = numbered(text, 'x = "v + bb"')
    assert line == 16
    assert problem.key == f"dynamics.x (line {line})"


def test_line_of_input(tmp_path):
    text = sub("min = -2.0, max = 2.0", "min = 2.0, max = -2.0")
    problem = only(problems_of(tmp_path, text), "inputs.b")
    assert problem.key == f"inputs.b (line {numbered(text, 'b = {')})"


def test_line_of_input_bound(tmp_path):
    text = sub("min = -1.0", "min = nan")
    problem = only(problems_of(tmp_path, text), "inputs.a.min")
    assert line_of(problem) == numbered(text, "a = {")  # inline table: the line of the entry


def test_line_of_missing_derivative_is_the_section(tmp_path):
    text = sub('v = "k*a"\n', "")
    problem = only(problems_of(tmp_path, text), "dynamics")
    assert line_of(problem) == numbered(text, "[dynamics]")


def test_line_of_region_entry(tmp_path):
    text = BASE + '\n[assumptions]\nregion = ["x"]\n'
    problem = only(problems_of(tmp_path, text), "assumptions.region[0]")
    assert line_of(problem) in (numbered(text, "[assumptions]"), numbered(text, "region ="))


def test_line_of_controller_key_and_unknown_section(tmp_path):
    text = sub("dt = 0.01", "dt = 0.5") + "\n[controler]\n"
    problems = problems_of(tmp_path, text)
    assert line_of(only(problems, "controller.dt")) == numbered(text, "dt = 0.5")
    assert line_of(only(problems, "controler")) == numbered(text, "[controler]")


def test_no_line_for_missing_key(tmp_path):
    problem = only(problems_of(tmp_path, sub('name = "base"\n', "")), "name")
    assert problem.key == "name"


def test_key_lines_scanner():
    lines = key_lines(BASE)
    assert lines["states"] == numbered(BASE, "[states]")
    assert lines["dynamics.v"] == numbered(BASE, 'v = "k*a"')
    assert lines["inputs.b"] == numbered(BASE, "b = {")
    assert lines["name"] == 1


@pytest.mark.parametrize("case", ["header_in_description", "key_in_state_description"])
def test_line_numbers_ignore_multiline_strings(tmp_path, case):
    if case == "header_in_description":
        text = sub('description = "a valid model the tests break one piece at a time"',
                   'description = """\nFile layout:\n[dynamics]\nlists x\' = f(x, u).\n"""')
        text = sub('v = "k*a"\n', "", text)
        problem = only(problems_of(tmp_path, text), "dynamics")
        # the real header, not the "[dynamics]" line inside the description
        assert line_of(problem) == [i for i, t in enumerate(text.splitlines(), 1) if t == "[dynamics]"][-1]
    else:
        text = sub('x = "position [m]"\nv = "velocity [m/s]"',
                   'x = """position,\nv = x\' at rest"""\nv = { description = "velocity", unit = "m/s" }')
        problem = only(problems_of(tmp_path, text), "states.v.unit")
        assert line_of(problem) == numbered(text, "v = {")


# ------------------------------------------------------------------ file-level errors

def test_missing_path(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ModelError) as info:
        load_model(path)
    (problem,) = info.value.problems
    assert problem.source == str(path) and problem.key == ""
    assert "no such file" in problem.message
    assert str(info.value).startswith(str(path))


def test_directory(tmp_path):
    with pytest.raises(ModelError) as info:
        load_model(tmp_path)
    assert str(info.value).startswith(f"{tmp_path}: ")
    assert "is a directory" in str(info.value)


def test_non_utf8(tmp_path):
    path = tmp_path / "latin1.toml"
    path.write_bytes(BASE.replace("a valid model", "caf\xe9 model").encode("latin-1"))
    with pytest.raises(ModelError) as info:
        load_model(path)
    assert str(info.value).startswith(f"{path}: ")
    assert "not UTF-8 text" in str(info.value) and "save the file as UTF-8" in str(info.value)


def test_a_utf8_bom_is_accepted_and_lines_stay_right(tmp_path):
    """A BOM (Windows editors write one) was "Invalid statement (line 1, column 1)"."""
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + BASE.encode())
    assert load_model(path).name == "base"
    broken = BASE.replace('"v + b"', '"v.real"')
    path.write_bytes(b"\xef\xbb\xbf" + broken.encode())
    plain = write(tmp_path, broken)
    messages = []
    for source in (path, plain):
        with pytest.raises(ModelError) as info:
            load_model(source)
        messages.append(str(info.value).replace(str(source), "F"))
    assert messages[0] == messages[1] and "dynamics.x (line 16)" in messages[0]


def test_file_over_one_megabyte(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(BASE + "# " + "x" * MAX_FILE_BYTES + "\n", encoding="utf-8")
    started = time.perf_counter()
    with pytest.raises(ModelError) as info:
        load_model(path)
    assert time.perf_counter() - started < time_limit(2.0)
    assert str(info.value).startswith(f"{path}: ")
    assert "limited to 1000000 bytes" in str(info.value)


def test_file_of_exactly_the_limit_is_read(tmp_path):
    path = tmp_path / "limit.toml"
    padding = MAX_FILE_BYTES - len(BASE.encode()) - 3
    path.write_text(BASE + "#" + "x" * padding + "\n", encoding="utf-8")
    assert path.stat().st_size <= MAX_FILE_BYTES
    assert load_model(path).name == "base"


@pytest.mark.parametrize("text, fragment", ids=["unterminated_string", "missing_value", "duplicate_key",
                                               "duplicate_table"], argvalues=[
    ('name = "base\n', "Illegal character"),
    ("name = \n", "Invalid value"),
    (BASE.replace('v = "k*a"', 'v = "k*a"\nv = "a"'), "Cannot overwrite a value"),
    (BASE + "[states]\n", "Cannot declare"),
])
def test_toml_syntax_error(tmp_path, text, fragment):
    path = write(tmp_path, text)
    with pytest.raises(ModelError) as info:
        load_model(path)
    (problem,) = info.value.problems
    assert problem.message.startswith("not valid TOML: ")
    assert fragment in problem.message
    assert "(at line" in problem.message
    assert str(problem).startswith(f"{path}: not valid TOML")


def test_every_message_starts_with_the_path(tmp_path):
    text = ('name = "m m"\n[states]\nx = 1\n[inputs]\nu = { min = 2, max = 1 }\n[dynamics]\nx = "u.real"\n'
            'z = "u"\n[controller]\nlaw = "x"\n[bad]\n')
    path = write(tmp_path, text, "several.toml")
    with pytest.raises(ModelError) as info:
        load_model(path)
    assert len(info.value.problems) >= 5
    for line in str(info.value).splitlines():
        assert line.startswith(f"{path}: ")


# ------------------------------------------------------------------ known crashes on hostile input

def _assert_model_error(path: Path, fragment: str):
    escaped = None
    try:
        load_model(path)
    except ModelError as exc:
        assert fragment in str(exc)
        assert str(exc).startswith(f"{path}: ")
        return
    except Exception as exc:  # noqa: BLE001 - the escape is the bug under test
        escaped = f"{type(exc).__name__}: {str(exc)[:200]}"
    # fail outside the except block: pytest formats a RecursionError's traceback very slowly
    pytest.fail(f"load_model raised {escaped} instead of ModelError" if escaped else "model loaded", pytrace=False)


@pytest.mark.parametrize("old", ["value = 0.5", "max = 1.0", "horizon = 0.2"])
def test_huge_integer_is_a_model_error(tmp_path, old):
    key = old.split(" =")[0]
    _assert_model_error(write(tmp_path, sub(old, f"{key} = 1" + "0" * 400)), "too large")


def test_integer_with_too_many_digits_is_a_model_error(tmp_path):
    _assert_model_error(write(tmp_path, sub("value = 0.5", "value = 1" + "0" * 5000)), "")


@pytest.mark.parametrize("nested", ["[" * 1000 + "]" * 1000, "{ a = " * 1000 + "1" + " }" * 1000],
                         ids=["arrays", "inline_tables"])
def test_deeply_nested_toml_is_a_model_error(tmp_path, nested):
    _assert_model_error(write(tmp_path, BASE + f"\nextra = {nested}\n"), "")


def test_many_mistakes_are_reported_quickly(tmp_path):
    n = 800
    text = ('name = "m"\n[states]\n' + "".join(f'x{i} = "s"\n' for i in range(n)) + '[inputs]\nu = "u"\n'
            "[dynamics]\n" + "".join(f'z{i} = "u"\n' for i in range(n)))
    path = write(tmp_path, text)  # about 17 kB
    started = time.perf_counter()
    with pytest.raises(ModelError):
        load_model(path)
    assert time.perf_counter() - started < time_limit(1.0)


def _states_model(n: int) -> str:
    return ('name = "m"\n[states]\n' + "".join(f'x{i} = "s"\n' for i in range(n)) + '[inputs]\nu = "u"\n'
            "[dynamics]\n" + "".join(f'x{i} = "u"\n' for i in range(n)))


def test_largest_valid_model_loads_quickly(tmp_path):
    from flatnr.core.loader import MAX_STATES
    started = time.perf_counter()
    assert load_model(write(tmp_path, _states_model(MAX_STATES))).n == MAX_STATES
    assert time.perf_counter() - started < time_limit(2.0)


def test_the_caps_on_sizes_are_checked_before_parsing(tmp_path):
    """2000 states were parsed one by one (and 65 crashed numpy's 64-operand limit later)."""
    started = time.perf_counter()
    with pytest.raises(ModelError) as info:
        load_model(write(tmp_path, _states_model(2000)))
    assert time.perf_counter() - started < time_limit(1.0)
    assert "states (line 2): 2000 states declared; flatnr handles at most 64" in str(info.value)
    assert "undeclared" not in str(info.value)            # nothing was parsed


def test_only_regular_files_are_read(tmp_path):
    import os
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    started = time.perf_counter()
    with pytest.raises(ModelError, match=r"is a FIFO \(named pipe\), not a regular file"):
        load_model(fifo)
    assert time.perf_counter() - started < time_limit(1.0)
    with pytest.raises(ModelError, match="is a character device, not a regular file"):
        load_model("/dev/null")
    with pytest.raises(ModelError, match="a part of the path is not a folder"):
        load_model(write(tmp_path, BASE) / "x.toml")


# ------------------------------------------------------------------ the Python builder and dictionaries

def test_build_model_reports_python_source():
    with pytest.raises(ModelError) as info:
        build_model(name="m", states={"x": "a"}, inputs={"u": "b"}, dynamics={"x": "u.real"})
    (problem,) = info.value.problems
    assert problem.source == "<python>"
    assert problem.key == "dynamics.x"  # no line numbers without a file
    assert str(problem).startswith("<python>: dynamics.x: ")


def test_build_model_collects_all_problems():
    with pytest.raises(ModelError) as info:
        build_model(name="for", states={"x": "a"}, inputs={"u": {"min": 1.0, "max": 0.0}},
                    dynamics={"x": "u", "y": "u"}, controller={"law": "pid"})
    assert {p.key for p in info.value.problems} == {"name", "inputs.u", "dynamics.y", "controller.law"}


def test_model_from_dict_rejects_non_table():
    with pytest.raises(ModelError) as info:
        model_from_dict(["not", "a", "table"], source="src")
    assert str(info.value) == "src: a model must be a table of sections"


def test_build_model_rejects_numpy_int_with_a_problem():
    np = pytest.importorskip("numpy")
    with pytest.raises(ModelError) as info:
        build_model(name="m", states={"x": "a"}, inputs={"u": "b"}, dynamics={"x": "u"},
                    parameters={"k": np.int64(3)})
    assert "parameters.k" in str(info.value)


def test_build_model_with_numpy_float_parameter():
    np = pytest.importorskip("numpy")
    model = build_model(name="m", states={"x": "a"}, inputs={"u": "b"}, dynamics={"x": "k*u"},
                        parameters={"k": np.float64(0.3)})
    assert model.parameters[0].exact == sympy.Rational(3, 10)


def test_build_model_with_non_string_name():
    with pytest.raises(ModelError):
        build_model(name="m", states={1: "a"}, inputs={"u": "b"}, dynamics={"x": "u"})
