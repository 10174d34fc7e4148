"""proofs/: deterministic regeneration, staleness check, no overwriting of foreign files."""
from __future__ import annotations

import json
import shutil

import pytest
import sympy

from flatnr import __version__
from flatnr.cli import main
from flatnr.core.errors import FlatnrError
from flatnr.core.files import is_stamped, ownership
from flatnr.artifacts.proofs import render, stale_proofs, write_proofs

MODELS = ["models/unicycle.toml", "models/cart_pole.toml"]


def test_the_cached_model_files_are_keyed_by_the_file(tmp_path, monkeypatch):
    """A proof page comes from the cache only for the same bytes of the same file name."""
    from flatnr.artifacts import proofs

    monkeypatch.setenv("FLATNR_CACHE_DIR", str(tmp_path / "cache"))
    calls = []
    monkeypatch.setattr(proofs, "_compute_model_files", lambda path: calls.append(path) or ({"x.md": path}, {}))
    model = tmp_path / "m.toml"
    model.write_text("a = 1\n")
    assert proofs.model_files(str(model)) == ({"x.md": str(model)}, {}) and len(calls) == 1
    assert proofs.model_files(str(model)) == ({"x.md": str(model)}, {}) and len(calls) == 1     # a hit
    model.write_text("a = 2\n")
    proofs.model_files(str(model))
    assert len(calls) == 2                                                                     # new bytes: a miss
    other = tmp_path / "n.toml"
    other.write_text("a = 2\n")
    proofs.model_files(str(other))
    assert len(calls) == 3                                                                     # new name: a miss


@pytest.mark.slow
def test_content(tmp_path):
    write_proofs(MODELS, str(tmp_path))
    write_proofs(MODELS, str(tmp_path))  # its own files (JSON included) are recognised and rewritten
    data = json.loads((tmp_path / "unicycle.json").read_text())
    assert data["flat"] and [c["order"] for c in data["channels"]] == [2, 2]
    assert data["channels"][0]["beta_threshold_exact"] == "1" and data["channels"][0]["conditions_sympy"] == ["beta > 1"]
    assert data["symbolic"] is True and data["numeric_ok"] is True
    assert "not a function of the flag" in (tmp_path / "cart_pole.md").read_text()
    orders = (tmp_path / "orders.md").read_text()
    assert "3 + 2 \\sqrt{3}" in orders
    md = (tmp_path / "unicycle.md").read_text()
    assert "## Control laws and the closed loop" in md and "locally stable" in md
    robust = (tmp_path / "robustness.md").read_text()
    assert "## unicycle" in robust and "| sensor noise |" in robust and "## cart_pole" in robust


@pytest.mark.slow
def test_check_detects_edits_and_missing_files(tmp_path, capsys):
    models = tmp_path / "models"
    models.mkdir()
    for m in MODELS:
        shutil.copy(m, models)
    out = tmp_path / "proofs"
    assert main(["proofs", "--models", str(models), "--out", str(out)]) == 0
    assert main(["proofs", "--models", str(models), "--out", str(out), "--check"]) == 0
    path = out / "unicycle.md"
    path.write_text(path.read_text().replace("Hurwitz", "hurwitz", 1))
    (out / "cart_pole.json").unlink()
    assert main(["proofs", "--models", str(models), "--out", str(out), "--check"]) == 1
    stale = capsys.readouterr().out
    assert "unicycle.md" in stale and "cart_pole.json" in stale


@pytest.mark.slow
def test_foreign_files_are_not_overwritten(tmp_path):
    (tmp_path / "unicycle.md").write_text("my own notes\n")
    with pytest.raises(FlatnrError, match="refusing to overwrite"):
        write_proofs(MODELS, str(tmp_path))
    assert (tmp_path / "unicycle.md").read_text() == "my own notes\n"
    write_proofs(MODELS, str(tmp_path), force=True)
    assert stale_proofs(MODELS, str(tmp_path)) == []


def test_model_proof_has_both_routh_tables():
    md = render(["models/unicycle.toml"])["unicycle.md"]
    assert "### Order $r = 2$ (outputs $px$, $py$)" in md
    assert md.count(r"\begin{array}") == 2
    assert r"\sigma^{3} & 1 & 2 \beta \\" in md and r"\sigma^{1} & 2 \beta - 2 &  \\" in md  # DNRC, entries in beta
    assert r"\sigma^{2} & 1 & 2 \\" in md                                                     # SNRC
    assert r"Q(s) &= s^{2} + \frac{2 s}{T} + \frac{2}{T^{2}}" in md
    assert "## Linear plant" not in md


def test_model_json_has_routh_rows_and_polynomials():
    data = json.loads(render(["models/unicycle.toml"])["unicycle.json"])
    assert data["linear"] is None
    (o,) = data["order_analysis"]
    assert o["r"] == 2 and o["outputs"] == ["px", "py"] and o["threshold"] == "1"
    assert o["dnrc_routh"][0] == ["sigma^3", "1", "2*beta"] and o["snrc_routh"][-1] == ["sigma^0", "2"]
    s, a, t = sympy.symbols("s alpha T")
    ns = {"s": s, "alpha": a, "T": t}
    assert sympy.expand(a * sympy.sympify(o["Q"], locals=ns) + sympy.sympify(o["P0"], locals=ns)
                        - sympy.sympify(o["dnrc_poly"], locals=ns)) == 0


def test_linear_plant_section():
    out = render(["models/double_integrator.toml"])
    md, data = out["double_integrator.md"], json.loads(out["double_integrator.json"])
    assert "## Linear plant" in md and r"\Phi_\alpha" in md and r"\alpha\, Q(s) + P_0(s)" in md
    lin = data["linear"]
    assert lin["analysed"] and lin["symbolic_T"] and lin["affine"] and lin["flat_match"] is True
    s, a, t = sympy.symbols("s alpha T")
    ns = {"s": s, "alpha": a, "T": t}
    phi = sympy.Matrix(sympy.sympify(lin["Phi"], locals=ns))
    char = sympy.sympify(lin["char_poly"], locals=ns)
    assert phi.shape == (3, 3) and sympy.expand((s * sympy.eye(3) - phi).det() - char) == 0
    q, p0 = (sympy.sympify(lin[k], locals=ns) for k in ("Q", "P0"))
    assert sympy.expand(a * q + p0 - char) == 0 and sympy.degree(p0, s) == 3
    assert lin["alpha_stable"] is True and lin["alpha_stable_conditions"] == []
    # default horizon T = 0.2 exactly: alpha > beta*/T = 1/(1/5) = 5, and the default alpha = 20 is stable
    assert lin["horizon"] == "1/5" and lin["alpha_threshold"] == "5" and lin["alpha_threshold_float"] == 5.0
    assert lin["alpha_conditions"] == ["alpha > 5"] and lin["alpha"] == "20" and lin["stable_at_alpha"] is True
    assert sympy.expand(char.subs(t, sympy.Rational(1, 5)) - sympy.sympify(lin["char_poly_at_horizon"], locals=ns)) == 0
    assert [r[0] for r in lin["routh_at_horizon"]] == ["s^3", "s^2", "s^1", "s^0"]
    assert "Default $\\alpha = 20$: **Hurwitz (stable)**" in md


def test_orders_json():
    out = render([])
    assert set(out) == {"orders.md", "orders.json", "robustness.md"}
    data = json.loads(out["orders.json"])
    assert data["generated_by"].startswith(f"flatnr {__version__} sha256=") and is_stamped(out["orders.json"])
    orders = {o["r"]: o for o in data["orders"]}
    assert sorted(orders) == list(range(1, 9))
    assert orders[2]["threshold"] == "1" and orders[2]["threshold_float"] == 1.0
    assert orders[2]["conditions"] == ["beta > 1"]
    assert orders[5]["threshold"] is None and orders[5]["threshold_float"] is None
    assert sympy.sympify(orders[4]["threshold"]) == 3 + 2 * sympy.sqrt(3)
    assert abs(orders[4]["threshold_float"] - 6.4641016) < 1e-6
    for r, o in orders.items():
        assert len(o["dnrc_routh"]) == r + 2 and len(o["snrc_routh"]) == r + 1
        assert o["dnrc_routh"][0][0] == f"sigma^{r + 1}"
    md = out["orders.md"]
    assert all(f"## $r = {r}$" in md for r in range(1, 9))
    assert md.count(r"\begin{array}") == 16


@pytest.mark.slow
def test_regeneration_with_linear_model_is_identical(tmp_path):
    models = MODELS + ["models/double_integrator.toml"]
    first = render(models)
    assert first == render(models)
    write_proofs(models, str(tmp_path))
    assert stale_proofs(models, str(tmp_path)) == []
    assert (tmp_path / "orders.json").exists()


def _tiny_render(models, workers=None, progress=None):
    from flatnr.core.files import stamp
    return {"orders.md": stamp("# orders\n", "html"), "orders.json": stamp('{\n  "orders": []\n}\n', "json"),
            "robustness.md": stamp("# robustness\n", "html")}


def test_write_proofs_is_one_transaction_that_keeps_other_files(tmp_path, monkeypatch):
    import flatnr.artifacts.proofs as proofs

    monkeypatch.setattr(proofs, "render", _tiny_render)
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "plot.png").write_bytes(b"\x89PNG not a proof")
    (tmp_path / "scenarios.md").write_text("# Scenarios\n")
    write_proofs([], str(tmp_path))
    assert {p.name for p in tmp_path.iterdir()} == {"orders.md", "orders.json", "robustness.md", "scenarios",
                                                    "scenarios.md"}
    assert all(ownership(str(tmp_path / n)) == "ours" for n in ("orders.md", "orders.json", "robustness.md"))
    assert (tmp_path / "scenarios" / "plot.png").read_bytes() == b"\x89PNG not a proof"
    with open(tmp_path / "orders.md", "a") as handle:
        handle.write("my note\n")                                   # an edited proof is not replaced
    with pytest.raises(FlatnrError, match="edited since.*--force"):
        write_proofs([], str(tmp_path))
    write_proofs([], str(tmp_path), force=True)
    assert ownership(str(tmp_path / "orders.md")) == "ours"


def test_the_model_text_cannot_inject_markdown(tmp_path):
    text = open("models/double_integrator.toml").read().replace(
        "Units: SI.", "Units: SI. <script>alert(1)</script> [x](javascript:alert(1)) -->\n[r]: javascript:y $x$")
    model = tmp_path / "di`<img src=x onerror=alert(1)>\n.toml"
    model.write_text(text)
    out = render([str(model)])
    md = out["double_integrator.md"]
    assert is_stamped(md) and md.count("-->") == 1
    for bad in ("<script", "<img", "](javascript", "[r]:", "\n.toml"):
        assert bad not in md.replace("`di'<img", "`di'"), bad
    assert json.loads(out["double_integrator.json"])["description"].endswith("$x$")    # the data keeps the text


@pytest.mark.slow  # `flatnr proofs --check` in .ci/run checks every model the same way
def test_regeneration_is_byte_identical(monkeypatch):
    """A derivation from scratch (the cache off) equals the cached pages, which the tests above (or an
    earlier run, in another process with another hash seed) derived: one derivation, not two."""
    cached = render(MODELS)
    monkeypatch.setenv("FLATNR_NO_CACHE", "1")
    assert render(MODELS) == cached
