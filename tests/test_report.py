"""flatnr report: the data, the verdict at the chosen point, the CLI contract."""
import json
import math
import os
from dataclasses import fields, replace
from types import SimpleNamespace

import pytest
import sympy

import flatnr
from flatnr.cli import _json_safe, main
from flatnr.analysis.report import (ChannelReport, LocalReport, Report, ReportError, Verdict, channel_report,
                                    report_data)
from flatnr.artifacts.proofs import channel_entry
from flatnr.artifacts.render import render_report
from flatnr.stability.sampled import analyse_sampled
from flatnr.stability.nrpoly import analyse_channel, dnrc_stable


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
    assert d.verdict.stable is stable
    assert d.local.stable is stable          # the nonlinear loop agrees


def test_order_four_channels_report_the_radical_threshold():
    d = report_data(flatnr.load_model("models/pvtol.toml"), plots=False)
    assert d.channels[0].dnrc.beta_threshold_exact == "3 + 2*sqrt(3)"
    assert d.verdict.stable is True


def test_linear_plant_section():
    d = report_data(flatnr.load_model("models/double_integrator.toml"), law="predictor", plots=False)
    assert d.linear is True and d.linear_loop.stable is True
    assert d.lyapunov.proved is True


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


@pytest.mark.parametrize("law", ["koopman", "linearised", "pid"])
def test_report_error_is_a_model_error(unicycle, law):
    with pytest.raises(ReportError, match="choose one of dnrc, snrc, predictor, predictor_ff$") as info:
        report_data(unicycle, law=law)
    assert info.value.problems[0].key == "controller.law / --law"
    if law != "pid":
        assert f"`flatnr report` does not support the {law} law" in str(info.value)


# ------------------------------------------------------------------ the typed report and its dict

#: the keys of every section of the dict (the --format json schema)
SCHEMA = {
    None: {"generated_by", "version", "model", "source", "description", "flat", "reason", "linear", "channels",
           "linear_loop", "local", "lyapunov", "law_description", "verdict"},
    "verdict": {"law", "alpha", "alphas", "horizon", "dt", "stable", "basis"},
    "local": {"kind", "description", "point", "eigenvalues", "predicted", "predicted_label", "max_mismatch",
              "spectral_radius", "dead_modes", "stable"},
    "lyapunov": {"statement_latex", "proved", "note", "assumptions", "numeric_residual", "euler_ok", "nu1", "nu2",
                 "bound", "measured", "alpha", "samples", "excluded", "bound_note"},
    "linear_loop": {"source", "phi_latex", "char_poly_latex", "Q_latex", "P0_latex", "alpha_stable",
                    "alpha_threshold", "alpha_threshold_latex", "conditions_latex", "stable"},
    "channel": {"output", "order", "definition_latex", "alpha", "beta", "stable", "stable_continuous", "snrc", "dnrc",
                "sampled"},
    "sampled": {"delta", "delta_exact", "stable_set_latex", "beta_lower", "beta_upper", "alpha_lower", "alpha_upper",
                "dnrc_stable", "snrc_stable", "snrc_delta_max", "snrc_delta_max_latex", "assumptions"},
    "snrc": {"char_poly", "char_poly_latex", "hurwitz", "routh_latex"},
    "dnrc": {"char_poly", "char_poly_latex", "conditions", "conditions_latex", "beta_threshold",
             "beta_threshold_exact", "beta_threshold_latex", "stable_set_latex", "alpha_stable", "Q_latex",
             "P0_latex", "routh_latex"},
}


@pytest.fixture(scope="module")
def di_predictor():
    return report_data(flatnr.load_model("models/double_integrator.toml"), law="predictor", plots=False)


def test_the_report_is_typed_and_frozen(di_predictor):
    r = di_predictor
    assert isinstance(r, Report) and isinstance(r.verdict, Verdict) and isinstance(r.local, LocalReport)
    assert all(isinstance(c, ChannelReport) for c in r.channels) and r.channels[0].order == 2
    assert r.verdict.alphas == (20.0,) and r.verdict.alpha == 20.0 and r.plots is None
    with pytest.raises(AttributeError):
        r.verdict.stable = False


def test_to_dict_is_plain_json_with_the_documented_keys(di_predictor):
    d = di_predictor.to_dict(plots=False)
    assert json.loads(json.dumps(d)) == d                  # lists and dicts only: no tuples, no records
    assert set(d) == SCHEMA[None] and "plots" in di_predictor.to_dict()
    for key in ("verdict", "local", "lyapunov", "linear_loop"):
        assert set(d[key]) == SCHEMA[key], key
    ch = d["channels"][0]
    assert set(ch) == SCHEMA["channel"] and set(ch["snrc"]) == SCHEMA["snrc"] and set(ch["dnrc"]) == SCHEMA["dnrc"]
    assert set(ch["sampled"]) == SCHEMA["sampled"]
    assert d["local"]["point"] == [["p", 0.0], ["w", 0.0], ["a", 0.0]]
    assert all(len(pair) == 2 and isinstance(pair, list) for pair in d["local"]["eigenvalues"])
    for record in (di_predictor, di_predictor.verdict, di_predictor.local, di_predictor.lyapunov):
        assert [f.name for f in fields(record)] == [k for k in record.to_dict()], type(record).__name__


def test_the_cli_json_is_to_dict(capsys, di_predictor):
    assert main(["report", "models/double_integrator.toml", "--law", "predictor", "--format", "json"]) == 0
    expected = json.dumps(_json_safe(di_predictor.to_dict(plots=False)), indent=2, sort_keys=True) + "\n"
    assert capsys.readouterr().out == expected


def test_render_takes_the_report_or_its_dict(di_predictor):
    assert render_report(di_predictor, "md") == render_report(di_predictor.to_dict(), "md")


def test_a_failed_linear_loop_keeps_its_short_form():
    from flatnr.analysis.report import LinearLoopReport
    assert LinearLoopReport("exact matrices", stable=False, error="singular").to_dict() == {
        "error": "singular", "stable": False, "source": "exact matrices"}


# ------------------------------------------------------------------ one stability rule (report and proofs)

def _boundary_cases():
    """(channel analysis, beta) at and next to every DNRC threshold, and inside a bounded stable interval."""
    cases = []
    for r in (1, 2, 3, 4, 5):
        ch = analyse_channel(r)
        thr = ch.beta_threshold
        for b in ([1.0] if thr is None else [thr, math.nextafter(thr, 0), math.nextafter(thr, math.inf), 2 * thr]):
            if b > 0:
                cases.append((ch, b))
    # a stable set bounded above (not a threshold): a float rule `beta > threshold` disagrees inside (1, 2)
    bounded = sympy.Union(sympy.Interval.open(1, 2), sympy.Interval.open(3, sympy.oo))
    two = replace(analyse_channel(2), stable_set=bounded,
                  beta_threshold_exact=sympy.Integer(3), beta_threshold=3.0)
    cases += [(two, b) for b in (1.0, 1.5, 2.0, 2.5, 3.0, 3.5)]
    return cases


@pytest.mark.parametrize("ch, beta", _boundary_cases())
def test_report_and_proofs_judge_dnrc_by_the_same_rule(ch, beta):
    c = SimpleNamespace(name="y", order=ch.r, output=SimpleNamespace(expr=sympy.Symbol("p")))
    expected = dnrc_stable(ch, beta)
    rep = channel_report(c, ch, beta, 1.0, "dnrc", 0.01)
    assert rep.stable_continuous is expected
    assert channel_entry(c, ch, beta, 1.0, "dnrc")["stable"] is expected
    assert channel_entry(c, ch, beta, 1.0, "predictor")["stable"] is expected     # proofs judge DNRC then too
    snrc = channel_report(c, ch, beta, 1.0, "snrc", 0.01)
    assert snrc.stable_continuous is channel_entry(c, ch, beta, 1.0, "snrc")["stable"]
    # the verdict itself is the sampled one (dt/T = 1/100): the same exact set as analyse_sampled's
    assert rep.stable is analyse_sampled(ch.r, sympy.Rational(1, 100)).contains(beta) is rep.sampled.dnrc_stable


def test_verdict_uses_the_sampled_limit_not_the_continuous_threshold():
    # the double integrator at dt = 0.01 s, T = 0.2 s: continuous DNRC is stable for every alpha T > 1, the
    # Euler-stepped controller only below alpha of about 190 (alpha dt < 2)
    m = flatnr.load_model("models/double_integrator.toml")
    fast = report_data(m, law="dnrc", alpha=250.0, plots=False)
    ok = report_data(m, law="dnrc", alpha=150.0, plots=False)
    assert fast.channels[0].stable_continuous and not fast.channels[0].stable and not fast.verdict.stable
    assert ok.channels[0].stable and 150.0 < ok.channels[0].sampled.alpha_upper < 250.0


def test_dnrc_stable_is_the_exact_set_rule():
    four = analyse_channel(4)                      # (3 + 2 sqrt(3), oo)
    thr = four.beta_threshold                      # 6.464101615137754 < 3 + 2 sqrt(3)
    assert dnrc_stable(four, thr) is False and dnrc_stable(four, math.nextafter(thr, math.inf)) is True
    assert dnrc_stable(four, 3 + 2 * sympy.sqrt(3)) is False and dnrc_stable(four, sympy.Integer(7)) is True
    assert dnrc_stable(analyse_channel(2), 1.0) is False and dnrc_stable(analyse_channel(5), 100.0) is False
