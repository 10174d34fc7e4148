"""Flat outputs of linear systems from the controllability indices."""
from __future__ import annotations

import numpy as np
import pytest
import sympy
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flatnr import build_model
from flatnr.flat.derive import derive_transform
from flatnr.flat.linear_flat import controllability_indices


def test_indices_of_two_chains():
    A = sympy.Matrix([[0, 1, 0], [0, 0, 0], [0, 0, 0]])
    B = sympy.Matrix([[0, 0], [1, 0], [0, 1]])
    assert controllability_indices(A, B) == (2, 1)


def test_uncontrollable_has_no_indices():
    A = sympy.Matrix([[1, 0], [0, 2]])
    B = sympy.Matrix([[1], [0]])
    assert controllability_indices(A, B) is None


def _model(A, B):
    n, m = len(B), len(B[0])
    states = {f"x{i}": "" for i in range(n)}
    inputs = {f"u{j}": "" for j in range(m)}
    dyn = {}
    for i in range(n):
        terms = [f"({A[i][k]})*x{k}" for k in range(n) if A[i][k]] + [f"({B[i][j]})*u{j}" for j in range(m) if B[i][j]]
        dyn[f"x{i}"] = " + ".join(terms) or "0"
    return build_model(name="lin", states=states, inputs=inputs, dynamics=dyn)


@pytest.mark.slow
@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(1, 4), st.integers(1, 2), st.integers(0, 10_000))
def test_random_controllable_systems(n, m, seed):
    m = min(m, n)
    rng = np.random.default_rng(seed)
    A = rng.integers(-3, 4, (n, n)).tolist()
    B = rng.integers(-2, 3, (n, m)).tolist()
    Am, Bm = sympy.Matrix(A), sympy.Matrix(B)
    ctrb = sympy.Matrix.hstack(*[Am ** k * Bm for k in range(n)])
    if ctrb.rank() < n or Bm.rank() < m:
        return  # only controllable systems with independent inputs have m flat outputs
    t = derive_transform(_model(A, B), numeric_points=100)
    assert t.flat and t.derived_outputs
    assert sum(t.orders) == n
    assert t.certificate.ok


@pytest.mark.slow
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(2, 4), st.integers(1, 2), st.integers(0, 10_000))
def test_random_controllable_systems_whole_pipeline(tmp_path_factory, n, m, seed):
    """Flat output derived, certificate holds, and the generated controller agrees with the law."""
    import importlib.util

    from flatnr.artifacts.codegen import generate
    from flatnr.control.laws import flat_law

    m = min(m, n)
    rng = np.random.default_rng(seed)
    A = rng.integers(-3, 4, (n, n)).tolist()
    B = rng.integers(-2, 3, (n, m)).tolist()
    Am, Bm = sympy.Matrix(A), sympy.Matrix(B)
    if sympy.Matrix.hstack(*[Am ** k * Bm for k in range(n)]).rank() < n or Bm.rank() < m:
        return
    model = _model(A, B)
    t = derive_transform(model, numeric_points=100)
    assert t.flat and t.certificate.ok
    law = flat_law(t, "dnrc")
    folder = tmp_path_factory.mktemp("gen")
    generate(model, "python", str(folder), law=law)
    spec = importlib.util.spec_from_file_location("lin_controller", str(folder / "lin_controller.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    ctrl = module.Controller()
    for _ in range(50):
        x, u0 = rng.normal(size=n), rng.normal(size=m)
        ref = rng.normal(size=len(t.channels))
        z = law.initial_state(x, u0)
        ctrl.set_z(z)
        u_gen, st_gen = ctrl.step_status(x, ref)
        _, u_ref, st_ref = law.run_step(z, x, ref)
        assert st_gen == st_ref
        assert np.allclose(u_gen, u_ref, rtol=1e-12, atol=1e-12)
