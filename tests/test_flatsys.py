"""Export of flat models as python-control FlatSystems (flatnr.interop.flatsys)."""
from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path

import control as ct
import control.flatsys as fs
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from flatnr.core.errors import FlatnrError
from flatnr.flat.derive import derive_transform
from flatnr.interop.flatsys import to_flatsys
from flatnr.core.loader import load_model
from flatnr.flat.numeric_reverse import NumericReverse

MODELS = Path(__file__).resolve().parents[1] / "models"


@pytest.fixture(scope="module")
def derived():
    """name -> (model, transform), each derived once for the module."""
    out = {}
    for name in ("kinematic_bicycle", "unicycle", "double_integrator"):
        model = load_model(MODELS / f"{name}.toml")
        out[name] = (model, derive_transform(model, certify=False))
    return out


def export(derived, name, **kwargs):
    model, transform = derived[name]
    return model, to_flatsys(model, transform=transform, **kwargs)


# --- kinematic bicycle, maps written by hand ---------------------------------------------------
def bicycle_forward(x, u, L):
    """Flag of the rear-axle position with v' = 0."""
    _, _, th = x
    v, d = u
    w = v * np.tan(d) / L  # heading rate
    return [np.array([x[0], v * np.cos(th), -v * np.sin(th) * w]),
            np.array([x[1], v * np.sin(th), v * np.cos(th) * w])]


def bicycle_reverse(zflag, L):
    (px, dx, ddx), (py, dy, ddy) = zflag
    v = np.hypot(dx, dy)
    return np.array([px, py, np.arctan2(dy, dx)]), np.array([v, np.arctan(L * (dx * ddy - dy * ddx) / v**3)])


def bicycle_rhs(x, u, L):
    v, d = u
    return np.array([v * np.cos(x[2]), v * np.sin(x[2]), v * np.tan(d) / L])


def random_bicycle_point(rng):
    return (rng.uniform(-50, 50, 2).tolist() + [rng.uniform(-np.pi, np.pi)],
            [rng.uniform(0.5, 15.0), rng.uniform(-0.6, 0.6)])


def test_bicycle_exports_names_and_params(derived):
    _, sys = export(derived, "kinematic_bicycle")
    assert isinstance(sys, fs.FlatSystem)
    assert sys.name == "kinematic_bicycle"
    assert sys.state_labels == ["x", "y", "theta"] and sys.input_labels == ["v", "delta"]
    assert sys.output_labels == ["px", "py"]
    assert sys.params == {"L": 2.7}


def test_bicycle_forward_and_reverse_match_hand_maps(derived):
    _, sys = export(derived, "kinematic_bicycle")
    rng = np.random.default_rng(0)
    for _ in range(50):
        x, u = random_bicycle_point(rng)
        zflag = sys.forward(x, u)
        assert [len(z) for z in zflag] == [3, 3]
        np.testing.assert_allclose(np.concatenate(zflag), np.concatenate(bicycle_forward(x, u, 2.7)),
                                   rtol=1e-12, atol=1e-10)
        flag = [rng.uniform(-10, 10, 3) for _ in range(2)]
        for got, want in zip(sys.reverse(flag), bicycle_reverse(flag, 2.7)):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def test_bicycle_dynamics_and_outputs(derived):
    _, sys = export(derived, "kinematic_bicycle")
    x, u = [1.0, -2.0, 0.4], [8.0, 0.2]
    np.testing.assert_allclose(sys.dynamics(0.0, x, u), bicycle_rhs(x, u, 2.7), rtol=1e-14)
    np.testing.assert_allclose(sys.dynamics(0.0, x, u, params={"L": 4.0}), bicycle_rhs(x, u, 4.0), rtol=1e-14)
    np.testing.assert_allclose(sys.output(0.0, x, u), x[:2])
    # python-control merges the params of all subsystems of an interconnection: others are ignored
    np.testing.assert_allclose(sys.dynamics(0.0, x, u, params={"k_other": 1.0}), bicycle_rhs(x, u, 2.7))


def test_works_inside_an_interconnection(derived):
    _, sys = export(derived, "kinematic_bicycle")
    # python-control hands each subsystem the params of all of them (here vref as well)
    drive = ct.nlsys(None, lambda t, x, u, params: np.array([params["vref"], 0.0]), inputs=["e"],
                     outputs=["v", "delta"], params={"vref": 5.0}, name="drive")
    loop = ct.interconnect([sys, drive], inplist=["drive.e"], outlist=["kinematic_bicycle.px", "kinematic_bicycle.py"])
    response = ct.input_output_response(loop, np.linspace(0.0, 1.0, 11), 0.0, [0.0, 0.0, 0.0])
    np.testing.assert_allclose(response.outputs[:, -1], [5.0, 0.0], rtol=1e-6, atol=1e-9)


def test_bicycle_lane_change_point_to_point(derived):
    model, sys = export(derived, "kinematic_bicycle")
    x0, u0, xf, uf = [0.0, 0.0, 0.0], [10.0, 0.0], [40.0, 3.0, 0.0], [10.0, 0.0]
    timepts = np.linspace(0.0, 4.0, 201)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # e.g. "basis too small"
        traj = fs.point_to_point(sys, timepts, x0, u0, xf, uf, basis=fs.PolyFamily(8))
    x, u = traj.eval(timepts)
    np.testing.assert_allclose(x[:, 0], x0, atol=1e-6)
    np.testing.assert_allclose(x[:, -1], xf, atol=1e-6)
    np.testing.assert_allclose(u[:, 0], u0, atol=1e-6)
    np.testing.assert_allclose(u[:, -1], uf, atol=1e-6)
    L = model.parameters[0].value
    sim = solve_ivp(lambda t, z: bicycle_rhs(z, traj.eval([t])[1][:, 0], L), (0.0, 4.0), x0,
                    t_eval=timepts, rtol=1e-10, atol=1e-12)
    assert sim.success
    assert np.max(np.abs(sim.y - x)) < 1e-3
    for row, spec in zip(u, model.inputs):
        assert spec.min <= row.min() and row.max() <= spec.max


# --- round trips -------------------------------------------------------------------------------
@pytest.mark.parametrize("name, x, u", [
    ("kinematic_bicycle", [3.0, -1.0, 2.5], [6.0, -0.3]),
    ("unicycle", [0.5, 2.0, -1.2], [1.5, 0.7]),
    ("unicycle", [0.0, 0.0, 3.0], [-2.0, -1.0]),   # reversing: theta comes back modulo pi
    ("double_integrator", [1.5, -0.5], [2.0]),
])
def test_round_trip(derived, name, x, u):
    model, sys = export(derived, name)
    zflag = sys.forward(x, u)
    assert [len(z) for z in zflag] == [c.order + 1 for c in derived[name][1].channels]
    xr, ur = sys.reverse(zflag)
    if u[0] < 0:  # v = |flat velocity| > 0: the reverse map picks the forward-driving branch
        x, u = [x[0], x[1], x[2] - np.pi], [-u[0], u[1]]
    np.testing.assert_allclose(xr, x, atol=1e-12)
    np.testing.assert_allclose(ur, u, atol=1e-12)


def test_double_integrator_flag_is_position_velocity_acceleration(derived):
    _, sys = export(derived, "double_integrator")
    np.testing.assert_allclose(sys.forward([1.0, 2.0], [3.0])[0], [1.0, 2.0, 3.0])


def test_numeric_reverse_map(derived):
    model, transform = derived["unicycle"]
    numeric = NumericReverse.build(model, transform.channels, transform.input_jets)
    transform = replace(transform, closed_form=False, state_map=None, input_map=None, numeric=numeric)
    sys = to_flatsys(model, transform=transform)
    x, u = [1.0, 2.0, 0.3], [1.5, 0.2]
    xr, ur = sys.reverse(sys.forward(x, u))
    np.testing.assert_allclose(xr, x, atol=1e-9)
    np.testing.assert_allclose(ur, u, atol=1e-9)


# --- parameters and errors ---------------------------------------------------------------------
def test_params_override_changes_delta_as_hand_formula(derived):
    _, nominal = export(derived, "kinematic_bicycle")
    _, longer = export(derived, "kinematic_bicycle", params={"L": 4.0})
    assert longer.params == {"L": 4.0}
    flag = [np.array([0.0, 8.0, -1.0]), np.array([0.0, 3.0, 2.5])]
    for sys, call, L in ((nominal, None, 2.7), (longer, None, 4.0), (nominal, {"L": 4.0}, 4.0),
                         (longer, {"L": 1.5}, 1.5)):
        _, u = sys.reverse(flag, call)
        np.testing.assert_allclose(u, bicycle_reverse(flag, L)[1], rtol=1e-13)
        np.testing.assert_allclose(np.concatenate(sys.forward([0, 0, 0.3], [8.0, 0.2], call)),
                                   np.concatenate(bicycle_forward([0, 0, 0.3], [8.0, 0.2], L)), rtol=1e-13)


def test_unknown_parameter_raises(derived):
    model, transform = derived["kinematic_bicycle"]
    with pytest.raises(ValueError, match="wheelbase_typo"):
        to_flatsys(model, params={"wheelbase_typo": 3.0}, transform=transform)
    sys = to_flatsys(model, transform=transform)
    with pytest.raises(ValueError, match="Lr"):
        sys.reverse([np.ones(3), np.ones(3)], {"Lr": 1.0})
    with pytest.raises(ValueError, match="Lr"):
        sys.forward([0, 0, 0], [1, 0], {"L": 2.0, "Lr": 1.0})


def test_bad_shapes_raise(derived):
    _, sys = export(derived, "kinematic_bicycle")
    with pytest.raises(ValueError, match="3 entries"):
        sys.reverse([np.ones(2), np.ones(3)])
    with pytest.raises(ValueError, match="x must have 3"):
        sys.forward([0, 0], [1, 0])


def test_model_method_and_mismatched_transform(derived):
    model = load_model(MODELS / "double_integrator.toml")
    sys = to_flatsys(model)
    np.testing.assert_allclose(sys.dynamics(0.0, [1.0, 2.0], [3.0]), [2.0, 3.0])
    with pytest.raises(ValueError, match="derived for model 'unicycle'"):
        to_flatsys(model, transform=derived["unicycle"][1])


def test_non_flat_model_raises():
    model = load_model(MODELS / "cart_pole.toml")
    with pytest.raises(FlatnrError, match="cart_pole.*not flat") as info:
        to_flatsys(model)
    assert "rank" in str(info.value)  # the reason from the flatness analysis is passed on
