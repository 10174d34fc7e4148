"""The public model library: every model from the literature goes through every command.

Per flat model: `flatnr check` finds a closed form and certifies it (symbolically and
numerically), the reverse map stays within its measured size in operations, the singular
set lists only what can occur, `report` (its own law and the predictor law) gives a verdict,
`codegen --target c` builds with -Werror and `verify` stays inside the operating region
(exit 0). The linear models without [flat_outputs] (hill_rendezvous, three_cart_chain) carry
their derived outputs into every command, and their NR loop is numeric with an error bound
(A has no rational eigenvalues). The ball and beam is the non-flat example: a clean exit-1
check naming the failing rank condition and clean exit-2 refusals of its DNRC law everywhere
else (codegen included).

The 60 s of the issue are measured (the figures are in the report of issue 13); the limits here
only guard against hangs (``time_limit``).
"""
from __future__ import annotations

import json
import pathlib
import shutil
import subprocess
import sys
from types import SimpleNamespace

import pytest
import sympy

from conftest import time_limit
from flatnr import load_model
from flatnr.flat.derive import derive_transform, serving_model

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
GCC = shutil.which("gcc")
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]

#: model -> the reverse map's size in operations (states and inputs; sympy.count_ops) it may not exceed
#: (the measured size plus a margin of about 10 %: a regression to the adjugate form or to an
#: unsimplified map fails here)
LIBRARY = {
    "car_trailer": 480,
    "two_link_arm": 100,
    "spacecraft": 140,
    "flexible_joint": 50,
    "pvtol_rotors": 210,
    "drag_point_mass": 20,
    "five_tank_manifold": 105,
    "hill_rendezvous": 35,
    "three_cart_chain": 35,
    "two_tank_cascade": 60,
}
NOT_FLAT = ("ball_beam",)
#: linear models that declare no [flat_outputs]: the derived ones become the model's outputs
DERIVED = ("hill_rendezvous", "three_cart_chain")
#: the models whose check or pipeline takes longer than a few seconds run in the slow tier
SLOW = {"car_trailer", "spacecraft", "pvtol_rotors", "two_link_arm", "three_cart_chain"}


def _marks(name):
    return [pytest.mark.slow] if name in SLOW else []


def _cli(*args, timeout=600):
    """``python -m flatnr.cli *args`` in a separate process (what a user runs)."""
    return subprocess.run([sys.executable, "-m", "flatnr.cli", *map(str, args)], cwd=ROOT, capture_output=True,
                          text=True, timeout=time_limit(timeout))


def _main(capsys, monkeypatch, *args):
    """``flatnr.cli.main(args)`` in this process: (exit code, stdout, stderr). An exception escaping main is
    what a user would see as a traceback, so it fails the test."""
    from flatnr.cli import main

    monkeypatch.chdir(ROOT)
    capsys.readouterr()
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return SimpleNamespace(returncode=code, stdout=out, stderr=err)


def _ops(t) -> int:
    return sum(sympy.count_ops(e) for e in tuple(t.state_map) + tuple(t.input_map))


def test_every_library_model_is_listed():
    new = set(LIBRARY) | set(NOT_FLAT)
    on_disk = {p.stem for p in MODELS.glob("*.toml")}
    assert new <= on_disk


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in sorted(LIBRARY)])
def test_model_file_cites_its_source_and_units(name):
    model = load_model(MODELS / f"{name}.toml")
    assert "Source:" in model.description and "Units:" in model.description
    assert all("[" in s.description for s in model.states)


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in sorted(LIBRARY)])
def test_closed_form_certified_within_60_s(name):
    model = load_model(MODELS / f"{name}.toml")
    t = derive_transform(model, timeout=60.0)      # cached: the CLI check below answers from the same entry
    assert t.flat, t.reason
    assert t.closed_form, t.numeric_reason
    assert t.certificate.ok and t.certificate.symbolic, [r for r in t.certificate.residuals if not r.proven]
    assert _ops(t) <= LIBRARY[name]
    assert t.elapsed < time_limit(60.0)


@pytest.mark.slow
def test_two_link_arm_is_in_mass_matrix_form():
    t = derive_transform(load_model(MODELS / "two_link_arm.toml"))
    tau1, tau2 = t.input_map
    y1dd, y2dd = sympy.Symbol("y1_d2", real=True), sympy.Symbol("y2_d2", real=True)
    m2, l1, lc2, I2 = (t.model.symbols[n] for n in ("m2", "l1", "lc2", "I2"))
    q2 = sympy.Symbol("y2", real=True)
    # d12 = m2 (lc2**2 + l1 lc2 cos q2) + I2 is the coefficient of q1'' in tau2 and of q2'' in tau1
    d12 = m2 * (lc2 ** 2 + l1 * lc2 * sympy.cos(q2)) + I2
    assert sympy.expand(tau2.coeff(y1dd) - d12) == 0
    assert sympy.expand(tau1.coeff(y2dd) - d12) == 0
    assert sympy.expand(tau2.coeff(y2dd) - (m2 * lc2 ** 2 + I2)) == 0
    # det M(q) > 0 for positive parameters: no singularity is reported
    assert t.singular == ()


def test_five_inputs_statically_coupled_solve_in_closed_form():
    t = derive_transform(load_model(MODELS / "five_tank_manifold.toml"))
    assert t.closed_form and ("linear", ("q1", "q2", "q3", "q4", "q5")) in [(s.move, s.solved) for s in t.steps]


def _without_tracked_outputs(tmp_path):
    """hill_rendezvous.toml without its [outputs]: nothing but the dynamics declares what to track."""
    text = (MODELS / "hill_rendezvous.toml").read_text()
    start = text.index("[outputs]")
    path = tmp_path / "hill_rendezvous_bare.toml"
    path.write_text(text[:start] + text[text.index("[controller]"):])
    return path


def test_derived_flat_outputs_become_the_models_outputs(tmp_path):
    model = load_model(MODELS / "hill_rendezvous.toml")
    assert model.flat_outputs == ()
    t = derive_transform(model)
    assert t.derived_outputs and len(t.model.flat_outputs) == 3
    assert [o.name for o in t.model.outputs] == ["px", "py", "pz"]   # declared tracked outputs stay
    bare = load_model(_without_tracked_outputs(tmp_path))
    tb = derive_transform(bare)
    assert tb.derived_outputs and tb.model.outputs == tb.model.flat_outputs and len(tb.model.outputs) == 3
    # scaled to the units of a state: the region's bounds on x, y, z size the default references
    assert [str(o.expr) for o in tb.model.flat_outputs] == ["x", "y", "z"]
    assert serving_model(bare) == tb.model and serving_model(bare, tb) == tb.model
    assert serving_model(model) is model                     # declared tracked outputs: nothing to add


@pytest.mark.slow
def test_pvtol_rotor_thrust_singularity_is_outside_the_region():
    t = derive_transform(load_model(MODELS / "pvtol_rotors.toml"))
    assert t.singular and not any(s.in_region for s in t.singular)


def test_drag_point_mass_has_an_equilibrium():
    from flatnr.core.plant import find_equilibrium

    found = find_equilibrium(load_model(MODELS / "drag_point_mass.toml"))
    assert found is not None


@pytest.mark.parametrize("name", NOT_FLAT)
def test_not_flat_model_is_a_clean_exit_1(name):
    proc = _cli("check", MODELS / f"{name}.toml", timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "flat: no" in proc.stdout and "not a function of the flag" in proc.stdout
    assert "Traceback" not in proc.stderr


@pytest.mark.slow
@pytest.mark.parametrize("command", [("report",), ("report", "--format", "json"), ("verify", "--duration", "2"),
                                     ("codegen", "--target", "c", "--out", "{tmp}"),
                                     ("sweep", "--alpha", "1:10:2", "--horizon", "0.1:1:2", "--duration", "1"),
                                     ("robustness", "--duration", "2")])
@pytest.mark.parametrize("name", NOT_FLAT)
def test_not_flat_model_refuses_its_flat_law_with_exit_2(name, command, tmp_path, capsys, monkeypatch):
    args = [str(tmp_path / "out") if a == "{tmp}" else a for a in command]
    proc = _main(capsys, monkeypatch, args[0], MODELS / f"{name}.toml", *args[1:])
    assert proc.returncode == 2, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert f"{name}.toml: controller.law / --law" in proc.stderr and "not flat" in proc.stderr
    assert not (tmp_path / "out").exists()                   # nothing written for a refused law


#: the model whose `check` runs in a separate process (what a user runs: the exit code and stdout of a real
#: process); the others call flatnr.cli.main in this process (1-2 s of interpreter start and imports each)
CHECKED_IN_A_PROCESS = "two_tank_cascade"


@pytest.mark.parametrize("name", [pytest.param(n, marks=_marks(n)) for n in sorted(LIBRARY)])
def test_check_cli_exits_0(name, capsys, monkeypatch):
    args = ("check", "--format", "json", MODELS / f"{name}.toml")
    proc = _cli(*args) if name == CHECKED_IN_A_PROCESS else _main(capsys, monkeypatch, *args)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    data = json.loads(proc.stdout)
    assert data["closed_form"] and data["certificate"]["ok"]


def _report_cases():
    """Every model under its own law; the predictor law where the outputs are derived (the '0 outputs' case)."""
    return [(n, ()) for n in sorted(LIBRARY)] + [(n, ("--law", "predictor")) for n in DERIVED]


@pytest.mark.slow
@pytest.mark.parametrize("name, law", _report_cases())
def test_report_gives_a_verdict(name, law, capsys, monkeypatch):
    proc = _main(capsys, monkeypatch, "report", MODELS / f"{name}.toml", "--format", "json", *law)
    assert proc.returncode in (0, 1), proc.stderr              # 1: NOT STABLE at the chosen point
    assert "Traceback" not in proc.stderr
    data = json.loads(proc.stdout)
    model = load_model(MODELS / f"{name}.toml")
    assert data["verdict"]["stable"] is (proc.returncode == 0)
    assert len(data["verdict"]["alphas"]) == model.m           # every input has its tracked output
    loop = data["linear_loop"]
    if name in DERIVED and law:
        # A has no rational eigenvalues: the loop is numeric, says so, and carries its error bound
        assert loop["numeric"] and loop["note"].startswith("NUMERIC: A has eigenvalues that are not rational")
        assert loop["error_bound"] < 1e-6 and loop["stable"] is True


def _without_any_outputs(tmp_path):
    """hill_rendezvous.toml without its [outputs] (and without [flat_outputs], as it is)."""
    return _without_tracked_outputs(tmp_path)


@pytest.mark.slow
@pytest.mark.parametrize("model, command", [
    ("hill_bare", ("report", "--law", "predictor")),
    ("hill_bare", ("verify", "--duration", "5", "--law", "dnrc")),
    ("hill_bare", ("verify", "--duration", "5", "--law", "predictor")),
    ("three_cart_chain", ("report", "--law", "predictor")),
    ("three_cart_chain", ("verify", "--duration", "5", "--law", "predictor")),
    ("three_cart_chain", ("sweep", "--law", "predictor", "--alpha", "5:10:2", "--horizon", "0.2:0.4:2",
                          "--duration", "2")),
    ("three_cart_chain", ("robustness", "--law", "predictor", "--duration", "3")),
    ("three_cart_chain", ("codegen", "--target", "c", "--out", "{tmp}")),
])
def test_derived_outputs_reach_every_command(model, command, tmp_path, capsys, monkeypatch):
    path = _without_any_outputs(tmp_path) if model == "hill_bare" else MODELS / f"{model}.toml"
    args = [str(tmp_path / "out") if a == "{tmp}" else a for a in command]
    proc = _main(capsys, monkeypatch, args[0], path, *args[1:])
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "0 outputs" not in proc.stdout + proc.stderr
    if args[0] in ("report", "verify", "codegen"):              # they name the tracked outputs
        text = proc.stdout + "".join(p.read_text() for p in (tmp_path / "out").glob("controller.json"))
        assert "y1" in text and "y3" in text                   # the derived outputs are the tracked ones


@pytest.mark.slow
def test_codegen_of_the_predictor_law_serves_the_derived_outputs(tmp_path, capsys, monkeypatch):
    proc = _main(capsys, monkeypatch, "codegen", MODELS / "three_cart_chain.toml", "--target", "c",
                 "--law", "predictor", "--out", tmp_path / "out")
    assert proc.returncode == 0, proc.stderr


@pytest.mark.slow
def test_proofs_serve_the_derived_outputs():
    from flatnr.artifacts.proofs import model_data

    data = model_data(str(MODELS / "three_cart_chain.toml"))
    lin = data["linear"]
    assert lin["outputs"] == ["y1", "y2", "y3"]
    assert lin["numeric"] is not None and lin["numeric"]["stable"] is True
    assert lin["reason"].startswith("A has eigenvalues that are not rational")
    assert lin["numeric"]["verdict"] == "Hurwitz (stable)" and data["closed_loop"].get("error") is None
    assert float(lin["numeric"]["spectral_abscissa"]) < 0


@pytest.mark.slow
def test_the_proof_page_prints_the_numeric_loop():
    """The numeric NR loop of a linear plant is its own section, not a sentence saying it is not analysed."""
    from flatnr.artifacts.proofs import model_files

    files, _ = model_files(str(MODELS / "hill_rendezvous.toml"))
    page = files["hill_rendezvous.md"]
    assert "It is evaluated NUMERICALLY instead" in page and "verdict at this $T$, $\\alpha$ | Hurwitz (stable)" in page
    assert "J(T) = \\begin{bmatrix}" in page and "DESIGN" not in page


@pytest.mark.slow
@pytest.mark.skipif(GCC is None, reason="gcc is not installed")
@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_codegen_builds_with_werror(name, tmp_path, capsys, monkeypatch):
    proc = _main(capsys, monkeypatch, "codegen", MODELS / f"{name}.toml", "--target", "c", "--out", tmp_path)
    assert proc.returncode == 0, proc.stderr
    sources = sorted(p.name for p in tmp_path.glob("*.c"))
    assert sources
    for src in sources:
        out = subprocess.run([GCC, *STRICT, "-c", "-o", str(tmp_path / (src[:-2] + ".o")), src], cwd=tmp_path,
                             capture_output=True, text=True)
        assert out.returncode == 0 and out.stderr == "", out.stderr
    link = subprocess.run([GCC, *STRICT, "-o", "example", *sorted(p.name for p in tmp_path.glob("*.o")), "-lm"],
                          cwd=tmp_path, capture_output=True, text=True)
    assert link.returncode == 0, link.stderr


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(LIBRARY))
def test_verify_tracks_inside_the_region(name, capsys, monkeypatch):
    proc = _main(capsys, monkeypatch, "verify", MODELS / f"{name}.toml", "--duration", "10", "--format", "json")
    assert "Traceback" not in proc.stderr
    data = json.loads(proc.stdout)
    assert proc.returncode == 0, (data["verdict"], data["reason"])
    assert data["verdict"] in ("converged", "bounded") and data["metrics"]["outside_region"] == 0.0


@pytest.mark.slow
def test_named_subexpressions_are_the_same_map(capsys, monkeypatch):
    """`check --format json` prints the long car-trailer map with its common subexpressions named once; substituted
    back (in reverse order of naming) they give the full map exactly."""
    proc = _main(capsys, monkeypatch, "check", MODELS / "car_trailer.toml", "--format", "json")
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    named = data["reverse_map_named"]
    assert named and len(named["subexpressions"]) >= 2
    names = {n: sympy.Symbol(n, real=True) for n in ("xt", "yt", "d", "L", *(f"{b}_d{k}" for b in ("xt", "yt")
                                                                              for k in range(1, 5)))}
    parse = lambda text: sympy.sympify(text, locals=names)          # noqa: E731
    subs = [(sympy.Symbol(k), parse(v)) for k, v in named["subexpressions"].items()]
    full = {**data["reverse_map"]["states"], **data["reverse_map"]["inputs"]}
    assert set(named["maps"]) == set(full)
    rng = __import__("random").Random(3)
    point = {s: rng.uniform(0.5, 1.5) for s in names.values()}
    for name, text in full.items():
        short = parse(named["maps"][name])
        for sym, value in reversed(subs):
            short = short.subs(sym, value)
        a, b = complex(short.evalf(subs=point)), complex(parse(text).evalf(subs=point))
        assert abs(a - b) <= 1e-9 * max(1.0, abs(b)), (name, a, b)
