"""Rich display in Jupyter: models, flat transformations, stability reports and verifications.

    import flatnr                    # in a notebook: registers the displays below
    model                            # a table of states, inputs, parameters; the dynamics as math
    flatnr.derive_transform(model)   # the reverse map x = phi(flag), u = psi(flag), singular set, certificate
    report_data(model)               # verdict, channels (exact and sampled limits), Routh tables, plots
    verify(model)                    # metrics and the response plot

The objects live in lower layers that know nothing of HTML; this module (in the artifacts layer)
registers one HTML formatter per type with IPython's display system
(``formatters['text/html'].for_type``), the mechanism IPython provides for displaying classes
from outside them.  ``flatnr/__init__.py`` calls :func:`register` when it is imported inside a
running IPython.  Formulas are MathML (:func:`flatnr.artifacts.render.latex_to_mathml`), plots
PNG ``data:`` URIs, so the output shows in any browser front end without MathJax or a network.
"""
from __future__ import annotations

import base64
import html

import sympy

from flatnr.analysis.report import Report
from flatnr.artifacts import plots as plot_module
from flatnr.artifacts.render import latex_to_mathml
from flatnr.core.model import Model
from flatnr.flat.transform import FlatTransform
from flatnr.sim.verify import Verification

__all__ = ["model_html", "transform_html", "report_html", "verification_html", "register", "TYPES"]

_STYLE = ("<style>.flatnr table{border-collapse:collapse;margin:.4em 0}.flatnr td,.flatnr th{border:1px solid #ccc;"
          "padding:.2em .5em;text-align:left}.flatnr th{background:#eef2f6}.flatnr .ok{color:#2ca02c;font-weight:bold}"
          ".flatnr .bad{color:#d62728;font-weight:bold}</style>")


def _m(latex: str, display: bool = False) -> str:
    return latex_to_mathml(latex, display=display)


def _e(text) -> str:
    return html.escape(str(text))


def _table(header, rows) -> str:
    head = "".join(f"<th>{h}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><tr>{head}</tr>{body}</table>"


def _word(ok) -> str:
    return '<span class="ok">yes</span>' if ok else ('<span class="bad">no</span>' if ok is not None else "-")


def _png(data: bytes, alt: str) -> str:
    return f'<img alt="{_e(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode()}">'


def model_html(model: Model) -> str:
    """States, inputs (with bounds), parameters, the dynamics and the flat outputs of a model."""
    dyn = r" \\ ".join(rf"\dot{{{sympy.latex(s)}}} &= {sympy.latex(f)}" for s, f in zip(model.x, model.dynamics))
    inputs = [(_e(i.name), _e(i.description), "" if i.min is None else f"{i.min:g}", "" if i.max is None else f"{i.max:g}")
              for i in model.inputs]
    parts = [f"<h4>{_e(model.name)}</h4><p>{_e(model.description)}</p>",
             _table(("state", "description"), [(_e(s.name), _e(s.description)) for s in model.states]),
             _table(("input", "description", "min", "max"), inputs)]
    if model.parameters:
        parts.append(_table(("parameter", "value", "description"),
                            [(_e(q.name), f"{q.value:g}", _e(q.description)) for q in model.parameters]))
    parts.append(_m(rf"\begin{{aligned}} {dyn} \end{{aligned}}", display=True))
    if model.flat_outputs:
        outs = ", ".join(_m(rf"{sympy.latex(sympy.Symbol(o.name))} = {sympy.latex(o.expr)}") for o in model.flat_outputs)
        parts.append(f"<p>Flat outputs: {outs}</p>")
    if model.region:
        parts.append("<p>Region: " + ", ".join(_m(sympy.latex(c.expr)) for c in model.region) + "</p>")
    return f'<div class="flatnr">{_STYLE}{"".join(parts)}</div>'


def transform_html(t: FlatTransform) -> str:
    """Flatness verdict, orders, the reverse map, the singular set and the certificate."""
    parts = [f"<h4>{_e(t.model.name)}: flat {_word(t.flat)}</h4>"]
    if not t.flat:
        parts.append(f"<p>{_e(t.reason)}</p>")
        return f'<div class="flatnr">{_STYLE}{"".join(parts)}</div>'
    parts.append("<p>Orders: " + ", ".join(f"{_e(c.name)}: {c.order}" for c in t.channels)
                 + (f"; dynamic extension: {t.extension_dimension} compensator states" if t.compensator else "") + "</p>")
    if t.closed_form:
        rows = [rf"{sympy.latex(s)} &= {sympy.latex(e)}" for s, e in zip(t.model.x, t.state_map)]
        rows += [rf"{sympy.latex(s)} &= {sympy.latex(e)}" for s, e in zip(t.model.u, t.input_map)]
        parts.append(_m(r"\begin{aligned} " + r" \\ ".join(rows) + r" \end{aligned}", display=True))
    else:
        parts.append("<p>Reverse map: numeric (Newton iterations on the flag equations); no closed form.</p>")
    if t.singular:
        parts.append("<p>Singular set: " + ", ".join(_m(sympy.latex(s.flag_expr) + " = 0") for s in t.singular) + "</p>")
    cert = t.certificate
    if cert is not None:
        parts.append(f"<p>Certificate: {_word(cert.ok)} (symbolic {_word(cert.symbolic)}, numeric: {cert.points} "
                     f"points, reverse {cert.reverse_error:.1e}, forward {cert.forward_error:.1e}, dynamics "
                     f"{cert.dynamics_error:.1e})</p>")
    return f'<div class="flatnr">{_STYLE}{"".join(parts)}</div>'


def report_html(report: Report) -> str:
    """The stability report's summary (verdict, channels, Routh tables, plots), as in ``flatnr report``."""
    v = report.verdict
    parts = [f"<h4>{_e(report.model)}: {'STABLE' if v.stable else 'NOT STABLE'} under {_e(report.law_description)}</h4>",
             f"<p>alpha = {_e(v.alpha)}, T = {v.horizon:g} s, dt = {v.dt:g} s. Basis: {_e(v.basis)}</p>"]
    if report.channels:
        rows = []
        for c in report.channels:
            sm = c.sampled
            rng = "none" if sm.alpha_lower is None else f"({sm.alpha_lower:.4g}, {sm.alpha_upper:.4g})"
            thr = "none" if c.dnrc.beta_threshold_latex is None else _m(c.dnrc.beta_threshold_latex)
            rows.append((_e(c.output), c.order, f"{c.beta:g}", _word(c.snrc.hurwitz), thr, rng, _word(c.stable)))
        parts.append(_table(("output", "r", "beta", "SNRC Hurwitz", "beta threshold (continuous)",
                             "alpha range (sampled, at dt)", "stable (sampled)"), rows))
        for c in report.channels:
            parts.append(f"<details><summary>Routh tables of {_e(c.output)}</summary>"
                         f"{_m(c.snrc.routh_latex, True)}{_m(c.dnrc.routh_latex, True)}</details>")
    loc = report.local
    parts.append(f"<p>Sampled nonlinear loop linearised ({_e(loc.kind)}): spectral radius {loc.spectral_radius:.6f}, "
                 f"locally stable {_word(loc.stable)}</p>")
    plots = report.plots or {}
    drawers = {"root_locus": plot_module.root_locus_png, "stability_region": plot_module.stability_region_png,
               "response": plot_module.response_png}
    for key, draw in drawers.items():
        if plots.get(key):
            parts.append(_png(draw(plots[key]), key))
    return f'<div class="flatnr">{_STYLE}{"".join(parts)}</div>'


def verification_html(v: Verification) -> str:
    """Verdict, RMSE per output, settling, saturation and the response plot of a closed-loop verification."""
    rows = [(_e(name), f"{val:.3g}") for name, val in v.rmse.items()]
    stats = [(_e(s.name), f"{s.max_abs:.3g}", f"{s.at_min + s.at_max:.0%}", f"{s.beyond:.0%}") for s in v.inputs]
    parts = [f"<h4>{_e(v.model)}: {_e(v.verdict.upper())} ({_e(v.law_description)})</h4><p>{_e(v.reason)}</p>",
             f"<p>Reference: {_e(v.reference.describe())}; {v.duration:g} s at dt = {v.dt:g} s; RMSE "
             f"{v.rmse_overall:.3g}; settling {'-' if v.settling_time is None else f'{v.settling_time:.3g} s'}</p>",
             _table(("output", "RMSE"), rows), _table(("input", "max |u|", "at a bound", "beyond a bound"), stats),
             _png(plot_module.response_png(v.plot_data()), "response")]
    return f'<div class="flatnr">{_STYLE}{"".join(parts)}</div>'


#: the displayed types and their HTML
TYPES = {Model: model_html, FlatTransform: transform_html, Report: report_html, Verification: verification_html}


def register(ip=None) -> bool:
    """Register the HTML displays with the running IPython (or ``ip``); False when there is none."""
    if ip is None:
        try:
            from IPython import get_ipython
        except ImportError:
            return False
        ip = get_ipython()
    if ip is None:
        return False
    formatter = ip.display_formatter.formatters["text/html"]
    for cls, fn in TYPES.items():
        formatter.for_type(cls, fn)
    return True
