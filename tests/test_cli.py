"""`flatnr check`: exit codes and the JSON view."""
from __future__ import annotations

import json

from flatnr.cli import main


def test_flat_model_exits_0_with_json(capsys):
    assert main(["check", "models/unicycle.toml", "--format", "json", "--points", "200"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["flat"] is True and data["model"] == "unicycle"
    assert [c["order"] for c in data["flat_outputs"]] == [2, 2]
    assert data["reverse_map"]["states"]["theta"] == "atan2(py_d1, px_d1)"
    assert data["dynamic_extension"] == {"dimension": 1, "compensator": ["v"]}
    assert data["certificate"]["ok"] is True and data["certificate"]["points"] == 200
    assert any(s["original"] == "v" for s in data["singular_set"])


def test_text_and_json_say_the_same(capsys):
    main(["check", "models/double_integrator.toml", "--points", "50"])
    text = capsys.readouterr().out
    main(["check", "models/double_integrator.toml", "--points", "50", "--format", "json"])
    data = json.loads(capsys.readouterr().out)
    for name, expr in data["reverse_map"]["inputs"].items():
        shown = expr.replace("y_d2", "y''")
        assert f"{name} = {shown}" in text


def test_not_flat_exits_1_with_reason(capsys):
    assert main(["check", "models/cart_pole.toml"]) == 1
    out = capsys.readouterr().out
    assert "flat: no" in out and "not a function of the flag" in out


def test_timeout_exits_1_with_message(capsys):
    assert main(["check", "models/quadrotor.toml", "--timeout", "0.3"]) == 1
    err = capsys.readouterr().err
    assert "within 0.3 s (raise --timeout to allow more time)" in err and "Traceback" not in err
