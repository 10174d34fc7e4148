"""Tests of flatnr.core.model: the immutable Model and its derived views.

Models come from the bundled files in ``models/`` and from the Python builder
:func:`flatnr.core.loader.build_model`; no flatness derivation is run here.
"""
from __future__ import annotations

import dataclasses
import tomllib
from functools import lru_cache
from pathlib import Path

import pytest
import sympy

from flatnr.core.loader import build_model, load_model
from flatnr.core.model import ControllerConfig, Model, Output, PredictorConfig

MODELS = Path(__file__).resolve().parent.parent / "models"
BUNDLED = sorted(p.stem for p in MODELS.glob("*.toml"))
R = sympy.Rational


@lru_cache(maxsize=None)
def bundled(name: str) -> Model:
    return load_model(MODELS / f"{name}.toml")


def content(model: Model) -> Model:
    """The model without the file it came from."""
    return dataclasses.replace(model, source="<any>")


def test_bundled_models_present():
    assert {"double_integrator", "unicycle"} <= set(BUNDLED)
    assert len(BUNDLED) >= 9


@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_model_loads(name):
    model = bundled(name)
    assert isinstance(model, Model)
    assert model.name == name
    assert model.source == str(MODELS / f"{name}.toml")
    assert model.n == len(model.states) == len(model.dynamics) >= 1
    assert model.m == len(model.inputs) >= 1
    assert model.f.shape == (model.n, 1)
    assert model.description
    # every expression uses declared symbols only, and never floats
    declared = set(model.x) | set(model.u) | set(model.p)
    for expr in (*model.dynamics, *(o.expr for o in model.flat_outputs + model.outputs)):
        assert expr.free_symbols <= declared
        assert not expr.atoms(sympy.Float)
    for output in model.flat_outputs + model.outputs:
        assert not output.expr.free_symbols & set(model.u)
    assert len(model.flat_outputs) in (0, model.m)


@pytest.mark.parametrize("name", BUNDLED)
def test_bundled_model_parameter_values_are_exact(name):
    model = bundled(name)
    for param in model.parameters:
        assert isinstance(param.exact, sympy.Rational)
        assert float(param.exact) == param.value


@pytest.mark.parametrize("name", BUNDLED)
def test_builder_matches_toml(name):
    """build_model(**data) of a file's parsed data gives the same model as the file."""
    data = tomllib.loads((MODELS / f"{name}.toml").read_text(encoding="utf-8"))
    built = build_model(**data)
    assert built.source == "<python>"
    assert content(built) == content(bundled(name))


# ------------------------------------------------------------------ frozen

@pytest.mark.parametrize("attribute, value", [("name", "other"), ("states", ()), ("dynamics", ()),
                                              ("controller", ControllerConfig())])
def test_model_is_frozen(attribute, value):
    model = bundled("unicycle")
    with pytest.raises(dataclasses.FrozenInstanceError):
        setattr(model, attribute, value)
    assert model.name == "unicycle"


def test_parts_are_frozen():
    model = bundled("unicycle")
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.states[0].name = "q"
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.inputs[0].min = -100.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.controller.law = "snrc"
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.controller.predictor.steps = 1
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.flat_outputs[0].expr = sympy.Integer(0)
    assert isinstance(model.states, tuple) and isinstance(model.dynamics, tuple)


def test_model_checks_its_own_consistency():
    model = bundled("unicycle")
    with pytest.raises(ValueError, match="one dynamics expression per state"):
        dataclasses.replace(model, dynamics=model.dynamics[:2])


# ------------------------------------------------------------------ vectors and symbols

def test_unicycle_vectors():
    model = bundled("unicycle")
    x, y, theta, v, omega = (model.symbols[n] for n in ("x", "y", "theta", "v", "omega"))
    assert model.x == (x, y, theta)
    assert model.u == (v, omega)
    assert model.p == ()
    assert (model.n, model.m) == (3, 2)
    assert model.f == sympy.Matrix([v * sympy.cos(theta), v * sympy.sin(theta), omega])
    assert model.state_names == ("x", "y", "theta")
    assert model.input_names == ("v", "omega")
    assert [o.name for o in model.flat_outputs] == ["px", "py"]
    assert [o.expr for o in model.flat_outputs] == [x, y]
    assert [c.text for c in model.region] == ["v > 0"]
    assert model.region[0].expr == (v > 0)


def test_symbols_map_every_declared_name():
    model = bundled("cart_pole")
    assert list(model.symbols) == ["p", "v", "theta", "omega", "F", "M", "m", "l", "g"]
    assert all(model.symbols[name].name == name for name in model.symbols)
    assert model.symbols["theta"].is_real
    assert model.symbols["g"].is_positive  # a parameter with a positive value


def test_input_bounds():
    model = bundled("unicycle")
    assert [(i.min, i.max) for i in model.inputs] == [(-3.0, 3.0), (-2.0, 2.0)]
    assert model.inputs[0].description == "speed [m/s]"


@pytest.mark.parametrize("name, expected", [
    ("differential_drive", {"rw": R(1, 20), "b": R(3, 10)}),
    ("cart_pole", {"M": sympy.Integer(1), "m": R(1, 10), "l": R(1, 2), "g": R(981, 100)}),
    ("kinematic_bicycle", {"L": R(27, 10)}),
    ("unicycle", {}),
])
def test_parameter_values_exact(name, expected):
    model = bundled(name)
    values = model.parameter_values
    assert values == {model.symbols[k]: v for k, v in expected.items()}
    assert all(isinstance(v, sympy.Rational) for v in values.values())


def test_parameter_value_point_three_is_three_tenths():
    model = build_model(name="m", states={"x": "a"}, inputs={"u": "b"}, dynamics={"x": "L*u"},
                        parameters={"L": {"value": 0.3, "description": "axle length [m]"}})
    (L,) = model.p
    assert model.parameter_values == {L: R(3, 10)}
    assert model.parameter_values[L] != sympy.Float(0.3)
    assert model.parameters[0].value == 0.3
    assert model.parameters[0].description == "axle length [m]"


# ------------------------------------------------------------------ linearity

def test_double_integrator_is_linear():
    model = bundled("double_integrator")
    assert model.is_linear()
    A, B = model.linear_matrices()
    assert A == sympy.Matrix([[0, 1], [0, 0]])
    assert B == sympy.Matrix([[0], [1]])


def test_unicycle_is_not_linear():
    model = bundled("unicycle")
    assert not model.is_linear()
    with pytest.raises(ValueError, match="not linear"):
        model.linear_matrices()


@pytest.mark.parametrize("dynamics, linear", [
    ({"p": "w", "w": "-k*p + a"}, True),          # parameter coefficients are constant
    # a constant offset is not x' = A x + B u (linear_matrices has no place for it), although
    # the docstring of is_linear says "affine"
    ({"p": "w + 1", "w": "a"}, False),
    ({"p": "w + k - k", "w": "a"}, True),
    ({"p": "w", "w": "a*p"}, False),              # bilinear
    ({"p": "w", "w": "sin(p) + a"}, False),
    ({"p": "w", "w": "k**2*a + 0*p"}, True),
])
def test_is_linear_cases(dynamics, linear):
    model = build_model(name="m", states={"p": "", "w": ""}, inputs={"a": ""}, parameters={"k": 2.0},
                        dynamics=dynamics)
    assert model.is_linear() is linear


def test_linear_matrices_keep_parameters_symbolic():
    model = build_model(name="m", states={"p": "", "w": ""}, inputs={"a": ""}, parameters={"k": 2.0},
                        dynamics={"p": "w", "w": "-k*p + a"})
    k = model.symbols["k"]
    A, B = model.linear_matrices()
    assert A == sympy.Matrix([[0, 1], [-k, 0]])
    assert B == sympy.Matrix([[0], [1]])


# ------------------------------------------------------------------ controller configuration

def test_controller_defaults():
    config = ControllerConfig()
    assert (config.law, config.horizon, config.alpha, config.dt) == ("dnrc", 0.2, (20.0,), 0.01)
    assert config.predictor == PredictorConfig("rk4", 8)
    assert config.icbf_gamma is None


def test_alpha_per_output():
    assert ControllerConfig(alpha=(20.0,)).alpha_per_output(3) == (20.0, 20.0, 20.0)
    assert ControllerConfig(alpha=(1.0, 2.0)).alpha_per_output(2) == (1.0, 2.0)
    assert ControllerConfig().alpha_per_output(1) == (20.0,)


def test_alpha_per_output_from_a_file():
    model = build_model(name="m", states={"x": "", "y": ""}, inputs={"u": "", "w": ""},
                        dynamics={"x": "u", "y": "w"}, flat_outputs={"a": "x", "b": "y"},
                        controller={"alpha": [5.0, 7.0]})
    assert model.controller.alpha_per_output(len(model.outputs)) == (5.0, 7.0)
    assert bundled("unicycle").controller.alpha_per_output(2) == (20.0, 20.0)


def test_bundled_controller_settings():
    quad = bundled("quadrotor")
    assert quad.controller.law == "predictor"
    assert quad.controller.predictor == PredictorConfig("rk4", 8)
    assert quad.controller.icbf_gamma == 1.0
    assert (quad.controller.horizon, quad.controller.alpha, quad.controller.dt) == (0.8, (4.0,), 0.01)
    assert bundled("kinematic_bicycle").controller.law == "snrc"


# ------------------------------------------------------------------ with_flat_outputs

def test_with_flat_outputs_returns_a_new_model():
    model = bundled("pvtol")
    x, z = model.symbols["x"], model.symbols["z"]
    other = (Output("qx", x, "x"), Output("qz", z, "z"))
    changed = model.with_flat_outputs(other)
    assert changed is not model
    assert changed.flat_outputs == other
    assert changed.outputs == other  # tracked outputs were the flat ones, so they follow
    assert model.flat_outputs[0].name == "hx"  # the original is untouched
    assert (changed.states, changed.dynamics, changed.name) == (model.states, model.dynamics, model.name)


def test_with_flat_outputs_keeps_distinct_tracked_outputs():
    model = build_model(name="m", states={"x": "", "y": ""}, inputs={"u": "", "w": ""},
                        dynamics={"x": "u", "y": "w"}, flat_outputs={"a": "x", "b": "y"},
                        outputs={"d": "x - y"})
    x, y = model.symbols["x"], model.symbols["y"]
    changed = model.with_flat_outputs((Output("c", x + y, "x + y"), Output("b", y, "y")))
    assert [o.name for o in changed.outputs] == ["d"]
    assert [o.name for o in changed.flat_outputs] == ["c", "b"]


# ------------------------------------------------------------------ builder equals file

UNICYCLE = dict(
    name="unicycle",
    description="a unicycle built from Python",
    states={"x": "east [m]", "y": "north [m]", "theta": "heading [rad]"},
    inputs={"v": {"description": "speed [m/s]", "min": -3.0, "max": 3.0},
            "omega": {"description": "turn rate [rad/s]", "min": -2.0, "max": 2.0}},
    parameters={"L": {"value": 0.3, "description": "axle length [m]"}},
    dynamics={"x": "v*cos(theta)", "y": "v*sin(theta)", "theta": "omega/L*L"},
    flat_outputs={"px": "x", "py": "y"},
    assumptions={"region": ["v > 0", "abs(theta) < 3"]},
    controller={"law": "snrc", "horizon": 0.3, "alpha": [10.0, 12.0], "dt": 0.02,
                "predictor": {"method": "euler", "steps": 4}, "icbf": {"gamma": 2.0}},
)
UNICYCLE_TOML = '''
name = "unicycle"
description = "a unicycle built from Python"

[states]
x = "east [m]"
y = "north [m]"
theta = "heading [rad]"

[inputs]
v = { description = "speed [m/s]", min = -3.0, max = 3.0 }
omega = { description = "turn rate [rad/s]", min = -2.0, max = 2.0 }

[parameters]
L = { value = 0.3, description = "axle length [m]" }

[dynamics]
x = "v*cos(theta)"
y = "v*sin(theta)"
theta = "omega/L*L"

[flat_outputs]
px = "x"
py = "y"

[assumptions]
region = ["v > 0", "abs(theta) < 3"]

[controller]
law = "snrc"
horizon = 0.3
alpha = [10.0, 12.0]
dt = 0.02
predictor = { method = "euler", steps = 4 }
icbf = { gamma = 2.0 }
'''


def test_builder_equals_toml_of_the_same_data(tmp_path):
    path = tmp_path / "unicycle.toml"
    path.write_text(UNICYCLE_TOML, encoding="utf-8")
    from_file = load_model(path)
    built = build_model(**UNICYCLE)

    assert built.name == from_file.name and built.description == from_file.description
    assert built.state_names == from_file.state_names == ("x", "y", "theta")
    assert built.input_names == from_file.input_names == ("v", "omega")
    assert [p.name for p in built.parameters] == [p.name for p in from_file.parameters] == ["L"]
    assert built.dynamics == from_file.dynamics
    assert built.f == from_file.f
    assert built.parameter_values == from_file.parameter_values == {built.symbols["L"]: R(3, 10)}
    assert [(o.name, o.expr, o.text) for o in built.flat_outputs] == \
        [(o.name, o.expr, o.text) for o in from_file.flat_outputs]
    assert built.outputs == from_file.outputs
    assert [c.text for c in built.region] == [c.text for c in from_file.region]
    assert [c.expr for c in built.region] == [c.expr for c in from_file.region]
    assert built.controller == from_file.controller == ControllerConfig(
        law="snrc", horizon=0.3, alpha=(10.0, 12.0), dt=0.02, predictor=PredictorConfig("euler", 4),
        icbf_gamma=2.0)
    assert [(i.min, i.max, i.description) for i in built.inputs] == \
        [(i.min, i.max, i.description) for i in from_file.inputs]
    assert (built.source, from_file.source) == ("<python>", str(path))
    assert content(built) == content(from_file)


def test_builder_does_not_share_state_with_its_arguments():
    sections = {k: (dict(v) if isinstance(v, dict) else v) for k, v in UNICYCLE.items()}
    model = build_model(**sections)
    sections["states"]["z"] = "up [m]"
    sections["dynamics"]["x"] = "0"
    assert model.state_names == ("x", "y", "theta")
    assert model.dynamics[0] == model.symbols["v"] * sympy.cos(model.symbols["theta"])
