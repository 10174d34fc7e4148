"""Finding flat outputs (flatnr.flat.search): the bundled models without [flat_outputs], the exact
single-input test and its proofs, the candidate generators, the time limit and the formats.

Every bundled model is searched with its [flat_outputs] section removed from the file (written to
tmp_path): what is found, how long it took, and that the engine certified it. The expected answers
are the literature's flat outputs; a model without one (the dynamic bicycle with the centre of
gravity declared) must come back "none found", never "not flat".
"""
from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest
import sympy

from flatnr import build_model, load_model
from flatnr.flat.candidates import propose
from flatnr.flat.points import body_points
from flatnr.flat.recognise import parameter_sets, recognise
from flatnr.flat.search import autonomous_states, find_flat_outputs, format_search
from flatnr.flat.single_input import decide_single_input

from conftest import time_limit

REPO = Path(__file__).resolve().parent.parent
MODELS = REPO / "models"
BAD = REPO / "tests" / "bad_models"


def without_flat_outputs(source: Path, folder: Path) -> Path:
    """A copy of the model file without its [flat_outputs] section."""
    kept, skipping = [], False
    for line in source.read_text().splitlines():
        if re.match(r"^\s*\[", line):
            skipping = line.strip().startswith("[flat_outputs]")
        if not skipping:
            kept.append(line)
    target = folder / source.name
    target.write_text("\n".join(kept) + "\n")
    return target


def _exprs(model, texts):
    return {sympy.expand(sympy.sympify(t, locals=model.symbols)) for t in texts}


# expected flat outputs (as a set of expressions; None: not flat, proved; "none": none found)
EXPECTED = {
    "blimp": {"x", "y", "z", "psi"},
    "cart_pole": None,
    "differential_drive": {"x", "y"},
    "double_integrator": {"p"},
    "dynamic_bicycle": "none",
    "kinematic_bicycle": {"x", "y"},
    "overhead_crane": {"xc + l*sin(theta)", "-l*cos(theta)"},
    "pvtol": {"x - eps*sin(theta)", "z + eps*cos(theta)"},
    "quadrotor": {"x", "y", "z", "psi"},
    "unicycle": {"x", "y"},
    "van_der_pol": {"x1"},
}


def test_every_bundled_model_has_an_expectation():
    # the first eleven bundled models; the literature library (tests/test_model_library.py) is searched
    # by hand (docs/find-flat-outputs.md): up to a minute a model is beyond the full suite's budget
    assert set(EXPECTED) <= {p.stem for p in MODELS.glob("*.toml")}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(EXPECTED))
def test_bundled_model_without_flat_outputs(name, tmp_path, monkeypatch):
    # the copy is read as models/NAME.toml from tmp_path: the path (part of the derivation cache's key) that
    # docs/find-flat-outputs.md and `flatnr find-flat-outputs models/NAME.toml` use, so a certification one of
    # them made answers here (the same model: the search drops declared flat outputs before it starts)
    (tmp_path / "models").mkdir()
    monkeypatch.chdir(tmp_path)
    model = load_model(Path("models") / without_flat_outputs(MODELS / f"{name}.toml", tmp_path / "models").name)
    assert model.flat_outputs == () and model.source == f"models/{name}.toml"
    start = time.perf_counter()
    # a short exploration after the first certified output keeps the suite's time down
    # "none found" searches every candidate: 12 s (not scaled) bound it; the verdict is the same with the
    # time limit reached (multi-input: never "not flat" without a proof; a proof can only come from the
    # steps before the candidates, autonomous states and the linear case, which run first). The dynamic
    # bicycle's fourth candidate (X, vx) has an ill-conditioned flag whose high-precision rank test gives up
    # after its 20 s safety limit (flatnr.flat.structure), so a 30 s bound only added that wait
    result = find_flat_outputs(model, timeout=12.0 if EXPECTED[name] == "none" else time_limit(60), explore=5.0)
    elapsed = time.perf_counter() - start
    print(f"{name}: {result.status} in {elapsed:.1f} s (first certified at {result.first_found}) -- {result.verdict}")
    expected = EXPECTED[name]
    if expected is None:
        assert result.status == "not flat" and result.proof
        assert not result.certified
        return
    if expected == "none":
        assert result.status == "none found" and not result.proof     # multi-input: never "not flat" unproved
        assert result.verdict.startswith(f"none found among {len(result.tried)} candidates in ")
        return
    assert result.status == "found", result.verdict
    best = result.best
    t = best.transform
    # certified by the engine: flat, closed-form reverse map, certificate proved
    assert t.flat and t.closed_form and t.certificate is not None and t.certificate.ok
    assert tuple(o.expr for o in t.outputs) == tuple(o.expr for o in best.outputs)
    assert best.orders == t.orders and best.derivatives == sum(t.orders)
    assert {sympy.expand(o.expr) for o in best.outputs} == _exprs(model, expected)
    # the ranking: certified candidates simplest first
    keys = [(not c.closed_form, c.derivatives, len(c.compensator), len(c.singular_inside)) for c in result.certified]
    assert keys == sorted(keys)
    # the snippet to paste is valid model-file text for this model
    text = format_search(result, "text")
    snippet = text.split("[flat_outputs]\n", 1)[1]
    for line, out in zip(snippet.splitlines(), best.outputs):
        assert line.strip() == f'{out.name} = "{out.text}"'
    declared = model.with_flat_outputs(best.outputs)
    assert declared.flat_outputs == best.outputs


@pytest.mark.slow
def test_ball_and_beam_is_not_found_and_proved_not_flat(tmp_path):
    model = load_model(without_flat_outputs(BAD / "ball_beam_flat_law.toml", tmp_path))
    result = find_flat_outputs(model, timeout=time_limit(60))
    assert result.status == "not flat" and not result.found and not result.certified
    assert "not involutive" in result.proof and "interval arithmetic" in result.proof
    assert result.exact is not None and result.exact.flat is False
    assert [c.holds for c in result.exact.conditions] == [True, True, False]


# --- the exact single-input test ---------------------------------------------------------------

WARPED = dict(name="warped", states={"x1": "", "x2": "", "x3": ""}, inputs={"u": ""}, parameters={"k": 0.7},
              # the chain z1' = z2, z2' = z3, z3' = u in the coordinates x1 = z1 - k*(z3 - z2**2), x2 = z2,
              # x3 = z3 - z2**2: flat with the output x1 + k*x3, which no single state is
              dynamics={"x1": "x2 - k*u + 2*k*x2*(x3 + x2**2)", "x2": "x3 + x2**2",
                        "x3": "u - 2*x2*(x3 + x2**2)"})


@pytest.mark.slow
def test_exact_test_finds_a_linearising_output_with_a_parameter():
    model = build_model(**WARPED)
    d = decide_single_input(model)
    assert d.flat is True and not d.extended
    (h, how), = d.outputs
    k, x1, x3 = model.symbols["k"], model.symbols["x1"], model.symbols["x3"]
    assert sympy.expand(h - (x1 + k * x3)) == 0 and how == "exact"
    result = find_flat_outputs(model, timeout=time_limit(30))
    assert result.found and result.best.orders == (3,) and result.best.transform.certificate.ok


def test_exact_test_integrates_the_annihilator_when_the_ansatz_fails():
    # the chain z1' = z2, z2' = z3, z3' = u with x1 = z1 - exp(z3): the output x1 + exp(x3) is outside
    # the ansatz (states, products, sin/cos), so it comes from integrating the annihilator of D
    model = build_model(name="expo", states={"x1": "", "x2": "", "x3": ""}, inputs={"u": ""},
                        dynamics={"x1": "x2 - exp(x3)*u", "x2": "x3", "x3": "u"})
    d = decide_single_input(model)
    (h, how), = d.outputs
    x1, x3 = model.symbols["x1"], model.symbols["x3"]
    assert sympy.simplify(h - (x1 + sympy.exp(x3))) == 0 and how == "exact"


@pytest.mark.slow
def test_exact_test_proves_the_cart_pole_not_flat():
    d = decide_single_input(load_model(MODELS / "cart_pole.toml"))
    assert d.flat is False
    invol = d.conditions[-1]
    assert invol.name == "involutivity" and invol.holds is False
    # the proof quotes an enclosure of a determinant that excludes 0
    lo, hi = map(float, re.search(r"lies in \[([-0-9.e+]+), ([-0-9.e+]+)\]", d.proof).groups())
    assert lo * hi > 0


def test_exact_test_proves_a_controllability_failure():
    # x2 - x1**2/2 is constant along every trajectory: g and ad_f g are dependent everywhere
    model = build_model(name="dependent", states={"x1": "", "x2": ""}, inputs={"u": ""},
                        dynamics={"x1": "u", "x2": "x1*u"})
    result = find_flat_outputs(model)
    assert result.status == "not flat" and "controllability condition fails" in result.proof
    assert result.exact.conditions[1].holds is False


def test_exact_test_extends_a_non_affine_input():
    model = build_model(name="nonaffine", states={"x1": "", "x2": ""}, inputs={"u": ""},
                        dynamics={"x1": "x2", "x2": "u**3 + u + x1**2"})
    d = decide_single_input(model)
    assert d.extended and d.dimension == 3 and d.flat is True
    assert [str(h) for h, _ in d.outputs] == ["x1"]


def test_non_smooth_dynamics_are_never_proved_not_flat():
    # |omega| makes the theorem inapplicable: the test says so and the verdict stays open
    model = build_model(name="rough_pole", states={"p": "", "v": "", "theta": "", "omega": ""}, inputs={"F": ""},
                        dynamics={"p": "v", "v": "F + sin(theta)*abs(omega)", "theta": "omega",
                                  "omega": "sin(theta) - cos(theta)*F"})
    d = decide_single_input(model)
    assert d.flat is None and not d.proof
    assert any("not smooth" in c.detail for c in d.conditions)


def test_autonomous_states_prove_a_multi_input_model_not_flat():
    model = build_model(name="drifting", states={"x1": "", "x2": "", "x3": ""}, inputs={"u": "", "w": ""},
                        dynamics={"x1": "u", "x2": "w*x1", "x3": "-x3**3"})
    assert [str(s) for s in autonomous_states(model)] == ["x3"]
    result = find_flat_outputs(model)
    assert result.status == "not flat" and "autonomous subsystem" in result.proof


# --- candidates ---------------------------------------------------------------------------------

def test_recognise_parameter_monomials():
    a, b, c = sympy.symbols("a b c", positive=True)
    sets = np.array([[0.1, 2.0, 3.0], [0.13, 2.5, 2.1], [0.07, 1.9, 3.3]])
    assert recognise([-1.5 * s[1] / (s[0] * s[2] ** 2) for s in sets], sets, [a, b, c]) == -3 * b / (2 * a * c ** 2)
    assert recognise([s[0] for s in sets], sets, [a, b, c]) == a        # 0.1 at the nominal values: a, not 1/10
    assert recognise([0.1] * 3, sets, [a, b, c]) == sympy.Rational(1, 10)
    assert recognise([np.pi] * 3, sets, [a, b, c]) is None
    assert recognise([0.0] * 3, sets, [a, b, c]) == 0


def test_parameter_sets_start_at_the_nominal_values():
    model = load_model(MODELS / "pvtol.toml")
    sets = parameter_sets(model, 3)
    assert sets.shape == (3, 2) and list(sets[0]) == [9.81, 0.1]
    assert np.all(sets[1:] != sets[0])


@pytest.mark.slow
def test_body_points_find_the_huygens_centre_and_the_crane_load():
    pvtol = load_model(MODELS / "pvtol.toml")
    found = [tuple(sympy.expand(c) for c in p.components) for p in body_points(pvtol)]
    x, z, eps, th = (pvtol.symbols[n] for n in ("x", "z", "eps", "theta"))
    assert (x - eps * sympy.sin(th), z + eps * sympy.cos(th)) in found
    crane = load_model(MODELS / "overhead_crane.toml")
    xc, l, th = (crane.symbols[n] for n in ("xc", "l", "theta"))
    found = {frozenset(sympy.expand(c) for c in p.components) for p in body_points(crane)}
    assert frozenset({xc + l * sympy.sin(th), -l * sympy.cos(th)}) in found


@pytest.mark.slow
def test_proposals_are_independent_and_start_with_structure():
    model = load_model(MODELS / "quadrotor.toml").with_flat_outputs(())
    props = propose(model)
    assert props and all(len(p.outputs) == model.m for p in props)
    assert len({frozenset(p.outputs) for p in props}) == len(props)
    assert props[0].source == "linearisation"
    assert {str(e) for e in props[0].outputs} == {"x", "y", "z", "psi"}


# --- time limit, formats --------------------------------------------------------------------------

@pytest.mark.slow
def test_time_limit_is_respected(tmp_path):
    model = load_model(without_flat_outputs(MODELS / "pvtol.toml", tmp_path))
    start = time.perf_counter()
    result = find_flat_outputs(model, timeout=1.5, cache=False)
    assert time.perf_counter() - start < 1.5 + time_limit(1)
    assert result.timed_out and result.status == "none found"
    assert result.verdict.endswith("(time limit of 1.5 s reached)")


def test_formats(tmp_path):
    model = load_model(without_flat_outputs(MODELS / "double_integrator.toml", tmp_path))
    result = find_flat_outputs(model, timeout=time_limit(30))
    data = json.loads(format_search(result, "json"))
    assert data["status"] == "found" and data["candidates_tried"] == len(result.tried)
    assert data["certified"][0]["outputs"] == {"y1": "p"} and data["certified"][0]["certified"] is True
    text = format_search(result, "text")
    assert text.startswith("model double_integrator: 2 states, 1 input\nfound: y1 = p")
    assert '[flat_outputs]\n  y1 = "p"' in text
    with pytest.raises(ValueError, match="unknown format 'yaml'"):
        format_search(result, "yaml")


def test_not_flat_text_shows_the_proof():
    model = build_model(name="dependent", states={"x1": "", "x2": ""}, inputs={"u": ""},
                        dynamics={"x1": "u", "x2": "x1*u"})
    text = format_search(find_flat_outputs(model), "text")
    assert text.splitlines()[1] == "not flat"
    assert text.splitlines()[2].startswith("proof: the controllability condition fails")
    data = json.loads(format_search(find_flat_outputs(model), "json"))
    assert data["status"] == "not flat" and data["exact_single_input_test"]["flat"] is False
