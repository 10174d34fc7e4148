"""flatnr report: the data, the verdict at the chosen point, the CLI contract."""
import json
import os

import pytest

import flatnr
from flatnr.cli import main
from flatnr.analysis.report import ReportError, report_data


@pytest.fixture(scope="module")
def unicycle():
    return flatnr.load_model("models/unicycle.toml")


def test_json_schema_and_exact_facts(unicycle, capsys):
    assert main(["report", "models/unicycle.toml", "--format", "json"]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["model"] == "unicycle" and data["flat"] is True
    ch = data["channels"][0]
    assert ch["output"] == "px" and ch["order"] == 2
    assert ch["snrc"]["char_poly"] == "T**2*s**2/2 + T*s + 1" and ch["snrc"]["hurwitz"] is True
    d = ch["dnrc"]
    assert "alpha" in d["char_poly"] and d["conditions"] == ["beta > 1"]
    assert d["beta_threshold"] == 1.0 and d["beta_threshold_exact"] == "1" and d["alpha_stable"] is True
    assert data["verdict"] == {**data["verdict"], "law": "dnrc", "alpha": 20.0, "horizon": 0.2, "stable": True}
    assert "plots" not in data


@pytest.mark.parametrize("alpha, stable", [(0.9 * 1 / 0.2, False), (1.1 * 1 / 0.2, True)])
def test_verdict_flips_at_the_exact_threshold(unicycle, alpha, stable):
    # r = 2: DNRC is Hurwitz iff alpha T > 1
    d = report_data(unicycle, law="dnrc", alpha=alpha, horizon=0.2, dt=0.001, plots=False)
    assert d["verdict"]["stable"] is stable
    assert d["local"]["stable"] is stable          # the nonlinear loop agrees


def test_order_four_channels_report_the_radical_threshold():
    d = report_data(flatnr.load_model("models/pvtol.toml"), plots=False)
    assert d["channels"][0]["dnrc"]["beta_threshold_exact"] == "3 + 2*sqrt(3)"
    assert d["verdict"]["stable"] is True


def test_linear_plant_section():
    d = report_data(flatnr.load_model("models/double_integrator.toml"), law="predictor", plots=False)
    assert d["linear"] is True and d["linear_loop"]["stable"] is True
    assert d["lyapunov"]["proved"] is True


def test_exit_codes(capsys, tmp_path):
    assert main(["report", "models/unicycle.toml", "--alpha", "2", "--format", "json"]) == 1
    capsys.readouterr()
    assert main(["report", "models/cart_pole.toml", "--law", "snrc"]) == 2
    err = capsys.readouterr().err
    assert "models/cart_pole.toml" in err and "not flat" in err and "Traceback" not in err
    assert main(["report", "models/unicycle.toml", "--alpha", "1,2,3"]) == 2
    assert "3 alpha values" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "missing.toml")]) == 2


def test_html_is_self_contained_and_output_is_protected(tmp_path, capsys):
    out = tmp_path / "r.html"
    assert main(["report", "models/unicycle.toml", "--format", "html", "--out", str(out)]) == 0
    html = out.read_text()
    assert html.count("data:image/png;base64,") == 3 and "http" not in html.split("-->", 1)[1]
    assert oct(os.stat(out).st_mode & 0o777) != oct(0o600)
    mine = tmp_path / "notes.md"
    mine.write_text("my notes\n")
    assert main(["report", "models/unicycle.toml", "--out", str(mine)]) == 2
    assert mine.read_text() == "my notes\n"
    assert "refusing to overwrite" in capsys.readouterr().err
    assert main(["report", "models/unicycle.toml", "--out", str(out)]) == 0     # ours: replaced


def test_report_error_is_a_model_error(unicycle):
    with pytest.raises(ReportError, match="covers the laws"):
        report_data(unicycle, law="koopman")
