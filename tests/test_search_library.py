"""Finding flat outputs on the literature library (models/ beyond the first eleven, see
tests/test_model_library.py), each searched with its [flat_outputs] section removed.

A search takes 3-60 s per model here (about four minutes for the library), beyond the full suite's
budget of eight minutes: these cases run only with FLATNR_SEARCH_LIBRARY=1, which .ci/run sets in a
step of its own after the suite. The bundled models' searches are in tests/test_search.py.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

import pytest
import sympy

from flatnr import load_model
from flatnr.flat.search import find_flat_outputs

from conftest import time_limit
from test_search import without_flat_outputs

MODELS = Path(__file__).resolve().parent.parent / "models"

needs_opt_in = pytest.mark.skipif(
    os.environ.get("FLATNR_SEARCH_LIBRARY") != "1",
    reason="the library's searches take minutes: .ci/run runs them (FLATNR_SEARCH_LIBRARY=1)")

# the literature's flat outputs (None: not flat, proved; ANY: a linear plant, where every certified output
# with the controllability indices as orders serves and the search may rank a combination first)
ANY = "any certified"
EXPECTED = {
    "ball_beam": None,
    "car_trailer": {"x - d*cos(theta1)", "y - d*sin(theta1)"},     # the trailer's axle
    "drag_point_mass": {"px", "py"},
    "five_tank_manifold": ANY,
    "flexible_joint": {"q1"},
    "hill_rendezvous": {"x", "y", "z"},
    "pvtol_rotors": {"x - eps*sin(theta)", "z + eps*cos(theta)"},   # the Huygens centre
    "spacecraft": {"phi", "theta", "psi"},
    "three_cart_chain": {"p1", "p2", "p3"},
    "two_link_arm": {"q1", "q2"},
    "two_tank_cascade": {"h2"},
}


def test_the_library_is_covered():
    bundled_in_test_search = {"blimp", "cart_pole", "differential_drive", "double_integrator", "dynamic_bicycle",
                              "kinematic_bicycle", "overhead_crane", "pvtol", "quadrotor", "unicycle", "van_der_pol"}
    assert set(EXPECTED) | bundled_in_test_search == {p.stem for p in MODELS.glob("*.toml")}


@pytest.mark.slow
@needs_opt_in
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_library_model_without_flat_outputs(name, tmp_path):
    model = load_model(without_flat_outputs(MODELS / f"{name}.toml", tmp_path))
    assert model.flat_outputs == ()
    start = time.perf_counter()
    # the limits only guard against hangs (scaled for a loaded machine: the car-trailer's axle point takes 35 s
    # to certify idle, over the default 60 s per candidate at load 6)
    result = find_flat_outputs(model, timeout=time_limit(20), per_candidate=time_limit(12), explore=5.0)
    print(f"{name}: {result.status} in {time.perf_counter() - start:.1f} s "
          f"(first certified at {result.first_found}) -- {result.verdict}")
    expected = EXPECTED[name]
    if expected is None:
        assert result.status == "not flat" and result.proof and not result.certified
        return
    assert result.status == "found", result.verdict
    t = result.best.transform
    assert t.flat and t.closed_form and t.certificate is not None and t.certificate.ok
    assert tuple(o.expr for o in t.outputs) == tuple(o.expr for o in result.best.outputs)
    if expected is not ANY:
        found = {sympy.expand(o.expr) for o in result.best.outputs}
        assert found == {sympy.expand(sympy.sympify(e, locals=model.symbols)) for e in expected}
