"""proofs/: deterministic regeneration, staleness check, no overwriting of foreign files."""
from __future__ import annotations

import json
import shutil

import pytest

from flatnr.cli import main
from flatnr.errors import FlatnrError
from flatnr.proofs import render, stale_proofs, write_proofs

MODELS = ["models/unicycle.toml", "models/cart_pole.toml"]


def test_regeneration_is_byte_identical():
    assert render(MODELS) == render(MODELS)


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


def test_foreign_files_are_not_overwritten(tmp_path):
    (tmp_path / "unicycle.md").write_text("my own notes\n")
    with pytest.raises(FlatnrError, match="refusing to overwrite"):
        write_proofs(MODELS, str(tmp_path))
    assert (tmp_path / "unicycle.md").read_text() == "my own notes\n"
    write_proofs(MODELS, str(tmp_path), force=True)
    assert stale_proofs(MODELS, str(tmp_path)) == []
