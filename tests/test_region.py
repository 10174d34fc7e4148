"""Sampling of the operating region."""
from __future__ import annotations

import numpy as np
import pytest

from flatnr import build_model, load_model
from flatnr.core.errors import ModelError
from flatnr.core.region import region_box, sample_region


def test_samples_respect_bounds_and_inequalities():
    m = load_model("models/quadrotor.toml")
    pts = sample_region(m, 500, np.random.default_rng(0))
    T, phi = pts[m.u[0]], pts[m.x[6]]
    assert np.all(T > 2) and np.all(T <= 30) and np.all(np.abs(phi) < 1.0)


def test_box_keeps_a_margin_from_the_boundary():
    box = region_box(load_model("models/unicycle.toml"))
    v = load_model("models/unicycle.toml").u[0]
    assert 0 < box[v].lo < 0.1 and box[v].hi < 3.0


def test_empty_region_is_reported():
    m = build_model(name="empty", states={"a": ""}, inputs={"u": ""}, dynamics={"a": "u"},
                    flat_outputs={"y": "a"}, assumptions={"region": ["a > 1", "a < 0.5"]})
    with pytest.raises(ModelError, match="no values"):
        sample_region(m, 10, np.random.default_rng(0))


def _wide_model(n: int, m: int = 1):
    """A model with n states and m inputs built directly (the loader caps both at 64)."""
    import sympy
    from flatnr.core.model import ControllerConfig, Condition, Input, Model, Output, State
    xs = [sympy.Symbol(f"x{i}", real=True) for i in range(n)]
    us = [sympy.Symbol(f"u{j}", real=True) for j in range(m)]
    dyn = tuple(xs[i + 1] for i in range(n - 1)) + (us[0],)
    return Model(name="wide", description="", states=tuple(State(str(s), s) for s in xs),
                 inputs=tuple(Input(str(u), u, "", -1.0, 1.0) for u in us), parameters=(), dynamics=dyn,
                 flat_outputs=(Output("y", xs[0]),), outputs=(Output("y", xs[0]),),
                 region=(Condition(xs[0] < 1, "x0 < 1"), Condition(xs[-1] > -1, f"x{n - 1} > -1")),
                 controller=ControllerConfig())


@pytest.mark.parametrize("n, m", [(64, 1), (70, 3), (200, 1)])
def test_region_test_takes_any_number_of_variables(n, m):
    """np.broadcast takes at most 64 arrays: 64 states and an input crashed the region test."""
    from flatnr.core.region import region_test
    model = _wide_model(n, m)
    test = region_test(model)
    rng = np.random.default_rng(1)
    values = [rng.uniform(-2, 2, 50) for _ in range(n + m)]
    inside = test(*values)
    assert inside.shape == (50,)
    assert np.array_equal(inside, (values[0] < 1) & (values[n - 1] > -1))
    assert test(*[0.0] * (n + m)).shape == ()
    pts = sample_region(model, 20, rng)
    assert len(pts) == n + m and all(np.all(pts[s] < 1) for s in model.x[:1])


def test_declared_bounds_are_the_region_and_the_inputs_only():
    from flatnr.core.region import declared_bounds
    m = load_model("models/unicycle.toml")
    b = declared_bounds(m)
    x, y, theta = m.x
    v, omega = m.u
    assert b[x] == (None, None) and b[theta] == (None, None)        # no bound: sampled in [-2, 2], not bounded
    assert b[v] == (0.0, 3.0) and b[omega] == (-2.0, 2.0)
