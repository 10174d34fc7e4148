"""The stability report of one model under one NR law: a typed record.

    report_data(model, law=..., alpha=..., horizon=..., dt=...) -> Report
    report.to_dict()                                             -> dict

:class:`Report` and its parts (:class:`ChannelReport`, :class:`LinearLoopReport`,
:class:`LocalReport`, :class:`LyapunovReport`, :class:`Verdict`) are frozen;
``to_dict()`` is the plain, JSON-serialisable dict (records as dicts, tuples as
lists): ``to_dict(plots=False)`` is the ``--format json`` output, and the dict is
what the jinja2 templates render (:mod:`flatnr.artifacts.render`).  What the
verdict rests on:

* ``dnrc`` / ``snrc`` on a flat model: the exact per-channel conditions
  (:mod:`flatnr.stability.nrpoly`, ``beta_i = alpha_i T`` tested against the exact stable
  set by :func:`flatnr.stability.nrpoly.dnrc_stable`, the rule of the proofs too), and the
  sampled nonlinear loop linearised at an equilibrium or along a reference
  (:mod:`flatnr.analysis.local`), which also catches a too large ``dt``;
* ``predictor`` / ``predictor_ff``: for a linear plant the exact
  ``Phi_alpha`` of :func:`flatnr.stability.nrpoly.linear_nr_loop` (Routh-Hurwitz at the
  chosen ``alpha``, ``T``) and the sampled loop; for a nonlinear plant the
  sampled loop linearised (:mod:`flatnr.analysis.local`).
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields

import numpy as np
import sympy

from flatnr.core.version import __version__
from flatnr.core.errors import ModelError, Problem
from flatnr.flat.derive import FlatTransform, derive_transform
from flatnr.control.registry import build_law
from flatnr.core.lawnames import command_problem
from flatnr.core.plant import linearisation, output_function, parameter_vector, plant_step
from flatnr.analysis.local import (flat_prediction, local_stability, phi_eigenvalues, predictor_gains,
                    predictor_prediction)
from flatnr.core.loader import exact_number
from flatnr.analysis.lyapunov import ErrorBound, LyapunovCertificate, lyapunov_certificate, tracking_bound
from flatnr.core.model import Model
from flatnr.stability.nrpoly import (ChannelStability, alpha as ALPHA, analyse_channel, dnrc_stable, linear_nr_loop,
                                    set_intervals)
from flatnr.stability.routh import is_hurwitz
from flatnr.stability.sampled import ASSUMPTIONS as SAMPLED_ASSUMPTIONS, analyse_sampled, snrc_delta_set
from flatnr.stability.routh_format import routh_latex
from flatnr.sim.simulate import simulate
from flatnr.core.timeout import attempt

__all__ = ["report_data", "ReportError", "Report", "ChannelReport", "SnrcFacts", "DnrcFacts", "LinearLoopReport",
           "LocalReport", "LyapunovReport", "Verdict", "SampledFacts", "channel_report", "sampled_facts"]

LYAPUNOV_LATEX = (r"V = \tfrac12 |r(t+T) - g|^2,\quad \dot V = -e^\top \mathrm{diag}(\alpha)\, e "
                  r"\le -2 \min_i \alpha_i\, V")
#: time allowed for the exact Phi_alpha of a linearisation (a non-nilpotent A can make it slow)
LINEARISED_SECONDS = 10.0
#: caps, checked before the work they bound: states of a reported model (before the derivation), the order
#: of a flat channel under the exact DNRC/SNRC analysis (proofs/orders.md covers r = 1..8; its cost grows
#: steeply with r), and the controller steps of the response run ((duration + 2 T) / dt)
MAX_REPORT_STATES, MAX_REPORT_ORDER, MAX_REPORT_STEPS = 16, 8, 100_000


class ReportError(ModelError):
    """A request the model cannot serve (e.g. a flat law on a non-flat model)."""


def _plain(value):
    """The JSON shape of a record's field: records as dicts, tuples as lists (recursively)."""
    if hasattr(value, "to_dict"):
        return value.to_dict()
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


class _Record:
    """``to_dict()`` of a frozen dataclass: its fields in order, :func:`_plain`."""

    def to_dict(self) -> dict:
        return {f.name: _plain(getattr(self, f.name)) for f in fields(self)}


@dataclass(frozen=True)
class SnrcFacts(_Record):
    """The SNRC polynomial of one channel and its Routh-Hurwitz verdict."""

    char_poly: str
    char_poly_latex: str
    hurwitz: bool
    routh_latex: str


@dataclass(frozen=True)
class DnrcFacts(_Record):
    """The DNRC polynomial of one channel, its conditions in ``beta`` and its stable set.

    ``beta_threshold*`` are None when no alpha works (no unbounded stable interval).
    """

    char_poly: str
    char_poly_latex: str
    conditions: tuple[str, ...]
    conditions_latex: tuple[str, ...]
    beta_threshold: float | None
    beta_threshold_exact: str | None
    beta_threshold_latex: str | None
    stable_set_latex: str
    alpha_stable: bool
    Q_latex: str
    P0_latex: str
    routh_latex: str


@dataclass(frozen=True)
class SampledFacts(_Record):
    """The channel under the controller as implemented: Euler update every ``dt``, input held in between.

    ``beta_*``/``alpha_*`` are the ends of the hull of the exact sampled DNRC stable set (None when it is
    empty); ``snrc_stable`` is the sampled SNRC verdict at this ``delta`` (SNRC's own limit on
    ``dt/T`` is ``snrc_delta_max``, None when no ``dt`` works).
    """

    delta: float
    delta_exact: str
    stable_set_latex: str
    beta_lower: float | None
    beta_upper: float | None
    alpha_lower: float | None
    alpha_upper: float | None
    dnrc_stable: bool
    snrc_stable: bool
    snrc_delta_max: float | None
    snrc_delta_max_latex: str | None
    assumptions: str


@dataclass(frozen=True)
class ChannelReport(_Record):
    """One flat channel: ``beta = alpha T`` and its verdict under the law (None: not a flat law).

    ``stable`` is the sampled-data verdict (the controller as implemented, :class:`SampledFacts`);
    ``stable_continuous`` the continuous-time one.
    """

    output: str
    order: int
    definition_latex: str
    alpha: float
    beta: float
    stable: bool | None
    stable_continuous: bool | None
    snrc: SnrcFacts
    dnrc: DnrcFacts
    sampled: SampledFacts


@dataclass(frozen=True)
class LinearLoopReport(_Record):
    """Exact ``Phi_alpha`` of a linear(ised) plant; only ``source``, ``stable`` and ``error`` when it failed."""

    source: str
    phi_latex: str = ""
    char_poly_latex: str = ""
    Q_latex: str | None = None
    P0_latex: str = ""
    alpha_stable: bool | None = None
    alpha_threshold: float | None = None
    alpha_threshold_latex: str | None = None
    conditions_latex: tuple[str, ...] = ()
    stable: bool = False
    error: str | None = None
    numeric: bool = False                  # the exact analysis did not finish: eigenvalues of the numeric Phi_alpha
    note: str = ""
    spectral_abscissa: float | None = None

    def to_dict(self) -> dict:
        if self.error is not None:
            return {"error": self.error, "stable": self.stable, "source": self.source}
        if self.numeric:
            return {"source": self.source, "numeric": True, "note": self.note, "stable": self.stable,
                    "spectral_abscissa": self.spectral_abscissa}
        return {k: v for k, v in super().to_dict().items()
                if k not in ("error", "numeric", "note", "spectral_abscissa")}


@dataclass(frozen=True)
class LocalReport(_Record):
    """The sampled nonlinear loop linearised (:func:`flatnr.analysis.local.local_stability`).

    ``point`` holds ``(name, value)`` pairs, ``eigenvalues`` and ``predicted`` ``(re, im)`` pairs.
    """

    kind: str
    description: str
    point: tuple[tuple[str, float], ...]
    eigenvalues: tuple[tuple[float, float], ...]
    predicted: tuple[tuple[float, float], ...] | None
    predicted_label: str
    max_mismatch: float | None
    spectral_radius: float
    dead_modes: int
    stable: bool


@dataclass(frozen=True)
class LyapunovReport(_Record):
    """The Lyapunov statement of the predictor laws and the tracking bound along the report's response run.

    ``nu1``/``nu2``/``bound`` are None when the bound cannot be computed honestly (``bound_note`` says why);
    ``euler_ok``: the Euler-stepped law's first-order decrease condition ``0 < alpha_i dt < 2``.
    """

    statement_latex: str
    proved: bool
    note: str
    assumptions: str
    numeric_residual: float
    euler_ok: bool
    nu1: float | None
    nu2: float | None
    bound: float | None
    measured: float | None
    alpha: float
    samples: int
    excluded: int
    bound_note: str


@dataclass(frozen=True)
class Verdict(_Record):
    """The verdict at the chosen point; ``alpha`` is one value when all outputs share it, else ``alphas``."""

    law: str
    alpha: float | tuple[float, ...]
    alphas: tuple[float, ...]
    horizon: float
    dt: float
    stable: bool
    basis: str


@dataclass(frozen=True)
class Report(_Record):
    """Everything ``flatnr report`` prints (see the module doc).

    ``plots`` is None or the plot data of :mod:`flatnr.artifacts.plots`
    (``root_locus``, ``stability_region``, ``response``; each may be None).
    """

    generated_by: str
    version: str
    model: str
    source: str
    description: str
    flat: bool
    reason: str
    linear: bool
    channels: tuple[ChannelReport, ...]
    linear_loop: LinearLoopReport | None
    local: LocalReport
    lyapunov: LyapunovReport | None
    law_description: str
    verdict: Verdict
    plots: Mapping | None = None

    def to_dict(self, plots: bool = True) -> dict:
        """The report dict (the ``--format json`` output is this without ``plots``)."""
        out = super().to_dict()
        if not plots:
            del out["plots"]
        return out


def sampled_facts(r: int, alpha: float, horizon: float, dt: float) -> SampledFacts:
    """The exact sampled-data facts of an order-``r`` channel at ``delta = dt / T`` (decimal texts made exact)."""
    delta = exact_number(dt) / exact_number(horizon)
    chan = analyse_sampled(r, delta)
    lim = chan.limits
    top = set_intervals(snrc_delta_set(r))
    dmax = top[-1].sup if top else None
    beta = exact_number(alpha) * exact_number(horizon)
    return SampledFacts(float(delta), str(delta), sympy.latex(chan.stable_set), None if lim is None else lim[0],
                        None if lim is None else lim[1], None if lim is None else lim[0] / horizon,
                        None if lim is None else lim[1] / horizon, chan.contains(beta), chan.snrc_stable,
                        None if dmax is None else float(sympy.N(dmax, 20)),
                        None if dmax is None else sympy.latex(dmax), SAMPLED_ASSUMPTIONS)


def channel_report(c, ch: ChannelStability, alpha: float, horizon: float, law: str, dt: float) -> ChannelReport:
    """One flat channel ``c`` (order ``ch.r``) at ``beta = alpha horizon`` under ``law``, sampled at ``dt``.

    ``stable``: the sampled-data verdict (:mod:`flatnr.stability.sampled`) for ``dnrc`` and ``snrc``;
    ``stable_continuous``: :func:`flatnr.stability.nrpoly.dnrc_stable` for ``dnrc``, SNRC Hurwitz for
    ``snrc``; both None for the other laws.
    """
    beta = alpha * horizon
    cont = dnrc_stable(ch, beta) if law == "dnrc" else (ch.snrc_hurwitz if law == "snrc" else None)
    sampled = sampled_facts(ch.r, alpha, horizon, dt)
    stable = sampled.dnrc_stable if law == "dnrc" else (sampled.snrc_stable if law == "snrc" else None)
    thr = ch.beta_threshold_exact
    snrc = SnrcFacts(str(ch.snrc_poly), sympy.latex(ch.snrc_poly), ch.snrc_hurwitz, routh_latex(ch.snrc_routh, "sigma"))
    dnrc = DnrcFacts(str(ch.dnrc_poly), sympy.latex(ch.dnrc_poly), tuple(str(x) for x in ch.conditions),
                     tuple(sympy.latex(x) for x in ch.conditions), ch.beta_threshold,
                     None if thr is None else str(thr), None if thr is None else sympy.latex(thr),
                     sympy.latex(ch.stable_set), ch.alpha_stable, sympy.latex(ch.Q), sympy.latex(ch.P0),
                     routh_latex(ch.routh, "sigma"))
    return ChannelReport(c.name, c.order, sympy.latex(c.output.expr), alpha, beta, stable, cont, snrc, dnrc, sampled)


def _exact_matrix(M) -> sympy.Matrix:
    """Floats made exact (9.81 -> 981/100); round-off below 1e-12 becomes 0."""
    return sympy.Matrix(np.where(np.abs(np.asarray(M, float)) < 1e-12, 0.0, np.asarray(M, float))).applyfunc(
        lambda v: sympy.nsimplify(v, rational=True))


def _linear_loop_data(model: Model, alphas, horizon: float, point=None) -> LinearLoopReport | None:
    """Exact ``Phi_alpha`` of a linear plant, or of a nonlinear one linearised at ``point``.

    The linearisation's matrices are made exact; a plant whose ``A`` is not
    nilpotent may make the exact exponential slow, so that case is tried
    under :data:`LINEARISED_SECONDS` and skipped (with a note) when it
    does not finish.
    """
    if model.is_linear():
        A, B = model.linear_matrices()
        vals = model.parameter_values
        C = sympy.Matrix([[sympy.diff(o.expr, x) for x in model.x] for o in model.outputs])
        A, B, C = (M.subs(vals) for M in (A, B, C))
        source = "The plant is linear: exact matrices."
    elif point is not None:
        A, B, C = (_exact_matrix(M) for M in linearisation(model, point[0], point[1]))
        if not (A ** A.shape[0]).is_zero_matrix:
            return None          # e^{AT} of a non-nilpotent A: transcendental and slow; the local analysis covers it
        where = ", ".join(f"{n} = {v:g}" for n, v in zip(model.state_names + model.input_names,
                                                          np.concatenate(point)))
        source = f"The plant linearised at {where} (matrices made exact from their floating-point values)."
    else:
        return None
    try:
        loop = attempt(LINEARISED_SECONDS, linear_nr_loop, A, B, C, exact_number(horizon))
    except ValueError as exc:
        return LinearLoopReport(source, stable=False, error=str(exc))
    except (NotImplementedError, ZeroDivisionError, TypeError, AttributeError) as exc:
        # sympy's exact e^{AT} raises for some A (an irreducible characteristic polynomial)
        return _numeric_loop(source, A, B, C, alphas, horizon, f"the exact analysis failed ({type(exc).__name__})")
    if loop is None:
        return _numeric_loop(source, A, B, C, alphas, horizon,
                             f"the exact analysis did not finish in {LINEARISED_SECONDS:g} s")
    if len(set(alphas)) == 1:
        p = sympy.Poly(loop.char_poly.subs(ALPHA, exact_number(alphas[0])), loop.s)
        stable = bool(is_hurwitz(p))
    else:
        eig = predictor_prediction(np.array(A, float), np.array(B, float), np.array(C, float),
                                   np.array(alphas), horizon, False)
        stable = bool(np.max(eig.real) < 0)
    thr = loop.alpha_threshold_exact
    return LinearLoopReport(source, sympy.latex(loop.Phi), sympy.latex(loop.char_poly),
                            None if loop.Q is None else sympy.latex(loop.Q), sympy.latex(loop.P0),
                            loop.alpha_stable, loop.alpha_threshold, None if thr is None else sympy.latex(thr),
                            tuple(sympy.latex(c) for c in (loop.alpha_conditions or ())), stable)


def _numeric_loop(source: str, A, B, C, alphas, horizon: float, why: str) -> LinearLoopReport:
    """The labelled numeric fallback: eigenvalues of ``Phi_alpha`` from scipy's ``expm`` (error ~1e-13 relative)."""
    try:
        eig = predictor_prediction(np.array(A, float), np.array(B, float), np.array(C, float), np.array(alphas, float),
                                   horizon, False)
    except (np.linalg.LinAlgError, ValueError) as exc:
        return LinearLoopReport(source, stable=False, error=f"{why}; numeric Phi_alpha failed too ({exc})")
    abscissa = float(np.max(eig.real))
    return LinearLoopReport(source, stable=bool(abscissa < 0), numeric=True, spectral_abscissa=abscissa,
                            note=f"NUMERIC: {why}; Phi_alpha from e^(AT) and J(T) by scipy's expm (Van Loan), "
                                 f"its eigenvalues at the chosen alpha: largest real part {abscissa:.6g}")


def _local_data(ls) -> LocalReport:
    pair = lambda z: (float(np.real(z)), float(np.imag(z)))   # noqa: E731
    order = lambda arr: sorted(arr, key=lambda z: (round(float(np.real(z)), 9), float(np.imag(z))))  # noqa: E731
    return LocalReport(ls.kind, ls.description, tuple((n, v) for n, v in ls.point),
                       tuple(pair(z) for z in order(ls.eigenvalues)),
                       None if ls.predicted is None else tuple(pair(z) for z in order(ls.predicted)),
                       ls.predicted_label, ls.max_mismatch, ls.spectral_radius, ls.dead_modes, ls.stable)


def _root_locus(law: str, t: FlatTransform | None, model, alphas, horizon, point) -> dict | None:
    grid = np.logspace(-1, 3, 80) * (alphas[0] / 20.0)
    roots, chosen = [], None
    if law == "dnrc":
        orders = t.orders
        scale = [a / alphas[0] for a in alphas]
        roots = [flat_prediction(orders, [g * s for s in scale], horizon, "dnrc") for g in grid]
        chosen = flat_prediction(orders, alphas, horizon, "dnrc")
    elif law in ("predictor", "predictor_ff") and point is not None:
        A, B, C = linearisation(model, point[0], point[1])
        scale = [a / alphas[0] for a in alphas]
        K, J = predictor_gains(A, B, C, horizon)
        try:
            roots = [phi_eigenvalues(A, B, K, J, np.array([g * s for s in scale]), law == "predictor_ff")
                     for g in grid]
            chosen = predictor_prediction(A, B, C, np.array(alphas), horizon, law == "predictor_ff")
        except np.linalg.LinAlgError:
            return None
    else:
        return None
    pair = lambda arr: [[float(z.real), float(z.imag)] for z in np.asarray(arr, complex)]  # noqa: E731
    return {"horizon": horizon, "alphas": [float(g) for g in grid], "roots": [pair(r) for r in roots],
            "chosen": pair(chosen)}


def _region(law: str, t, model, alphas, horizon, point) -> dict | None:
    a_grid = np.logspace(np.log10(alphas[0]) - 1.5, np.log10(alphas[0]) + 1.5, 41)
    t_grid = np.logspace(np.log10(horizon) - 1.5, np.log10(horizon) + 1.5, 41)
    scale = [a / alphas[0] for a in alphas]
    boundaries = []
    if law in ("dnrc", "snrc"):
        chans = [analyse_channel(c.order) for c in t.channels]
        stable = []
        for T in t_grid:
            row = []
            for a in a_grid:
                if law == "snrc":
                    row.append(all(ch.snrc_hurwitz for ch in chans))
                else:
                    row.append(all(_in_float_set(ch.stable_set, a * s * T) for ch, s in zip(chans, scale)))
            stable.append(row)
        if law == "dnrc":
            for c, ch, s in zip(t.channels, chans, scale):
                if ch.beta_threshold and ch.beta_threshold > 0:
                    boundaries.append({"label": f"{c.name}: alpha T = {ch.beta_threshold:.6g}",
                                       "alpha": [float(ch.beta_threshold / (s * T)) for T in t_grid],
                                       "horizon": [float(T) for T in t_grid]})
    elif point is not None:
        A, B, C = linearisation(model, point[0], point[1])
        stable = []
        for T in t_grid:
            K, J = predictor_gains(A, B, C, T)
            row = []
            for a in a_grid:
                try:
                    eig = phi_eigenvalues(A, B, K, J, np.array([a * s for s in scale]), law == "predictor_ff")
                    row.append(bool(np.max(eig.real) < 0))
                except np.linalg.LinAlgError:
                    row.append(False)
            stable.append(row)
    else:
        return None
    # keep only unique boundary labels (equal orders give the same curve)
    seen, uniq = set(), []
    for b in boundaries:
        if b["label"].split(":")[1] not in seen:
            seen.add(b["label"].split(":")[1])
            uniq.append(b)
    return {"alpha": [float(a) for a in a_grid], "horizon": [float(T) for T in t_grid], "stable": stable,
            "boundaries": uniq, "chosen": [float(alphas[0]), float(horizon)]}


def _in_float_set(st: sympy.Set, value: float) -> bool:
    for iv in set_intervals(st):
        lo, hi = float(iv.inf), float(iv.sup)
        if lo < value < hi:
            return True
    return False


def _response_run(lw, model, point, alphas, horizon, dt):
    """``(sim, ref_rate)`` of the step response of the nonlinear loop (None when it fails):
    reference = nominal trajectory + 10 % of its scale (or 0.1)."""
    x0, u0 = point
    p = parameter_vector(model)
    duration = float(min(10.0, max(3.0, 20 * horizon)))
    h = output_function(model, lw.output_names)
    steps = int(round((duration + 2 * horizon) / dt)) + 2
    plant = plant_step(model, dt)
    xs = [np.asarray(x0, float)]
    for _ in range(steps):
        xs.append(np.array(plant(xs[-1], u0, p)).ravel())
    ys = np.array(h.map(len(xs))(np.array(xs).T, p)).T
    offset = np.maximum(0.1, 0.1 * np.abs(ys[0]))
    times = np.arange(len(xs)) * dt

    def ref(t):
        return np.array([np.interp(t, times, ys[:, i]) for i in range(ys.shape[1])]).T + offset

    def ref_rate(t):
        return np.array([np.interp(t, times, np.gradient(ys[:, i], dt)) for i in range(ys.shape[1])]).T

    try:
        sim = simulate(lw, x0, u0, ref, duration, ref_rate, alpha=alphas, horizon=horizon, dt=dt)
    except Exception:               # noqa: BLE001 - a failed simulation only drops the plot and the bound
        return None
    return sim, ref_rate


def _response(lw, run) -> dict | None:
    """The plot data of the response run."""
    if run is None:
        return None
    sim = run[0]
    stride = max(1, len(sim.t) // 400)
    rows = slice(None, None, stride)
    outs = [{"label": n, "reference": [float(v) for v in sim.ref[rows, i]], "values": [float(v) for v in sim.y[rows, i]]}
            for i, n in enumerate(lw.output_names)]
    ins = [{"label": n, "values": [float(v) for v in sim.u[rows, i]],
            "min": None if not np.isfinite(lw.umin[i]) else float(lw.umin[i]),
            "max": None if not np.isfinite(lw.umax[i]) else float(lw.umax[i])} for i, n in enumerate(lw.input_names)]
    return {"t": [float(v) for v in sim.t[rows]], "outputs": outs, "inputs": ins}


def report_data(model: Model, law: str | None = None, alpha=None, horizon: float | None = None,
                dt: float | None = None, plots: bool = True, timeout: float = 60.0,
                transform: FlatTransform | None = None, exact_linearisation: bool = True) -> Report:
    """Everything ``flatnr report`` prints (see module doc).

    Parameters
    ----------
    model : Model
    law : str, optional
        A law ``flatnr report`` supports (:func:`flatnr.core.lawnames.law_names`);
        default the model's.
    alpha, horizon, dt : optional
        The point (default the model's ``[controller]``); ``alpha`` one value or one per output.
    plots : bool
        Compute the plot data (root locus, stability region, response).
    timeout : float
        Time limit of the flatness derivation [s].
    transform : FlatTransform, optional
        Reuse a derived flat transformation (else it is derived here).
    exact_linearisation : bool
        False skips the exact ``Phi_alpha`` of a nonlinear plant's linearisation
        (seconds for a quadrotor).

    Returns
    -------
    Report

    Raises
    ------
    ReportError
        A law the report does not cover or the model cannot serve, or a wrong number of alphas.
    """
    cfg = model.controller
    law = law or cfg.law
    problem = command_problem(law, "report")
    if problem:
        raise ReportError([Problem(model.source, "controller.law / --law", problem)])
    horizon = float(cfg.horizon if horizon is None else horizon)
    dt = float(cfg.dt if dt is None else dt)
    _check_caps(model, law, horizon, dt)
    if transform is not None:
        t = transform
    else:
        t = derive_transform(model, timeout=timeout) if model.flat_outputs or model.is_linear() else None
    flat = bool(t is not None and t.flat)
    n_out = len(t.channels) if flat and law in ("dnrc", "snrc") else len(model.outputs)
    alphas = _alphas(model, alpha, n_out)
    _check_law(model, law, t, flat)
    if flat and law in ("dnrc", "snrc") and max(c.order for c in t.channels) > MAX_REPORT_ORDER:
        high = max(t.channels, key=lambda c: c.order)
        raise ReportError([Problem(model.source, "controller.law / --law",
                                   f"the flat output {high.name} has order {high.order}; the exact {law} analysis "
                                   f"covers orders up to {MAX_REPORT_ORDER} (the cap on channel orders): use "
                                   "--law predictor")])
    if flat:
        chan_alphas = alphas if law in ("dnrc", "snrc") else list(cfg.alpha_per_output(len(t.channels)))
        channels = tuple(channel_report(c, analyse_channel(c.order), a, horizon, law, dt)
                         for c, a in zip(t.channels, chan_alphas))
    else:
        channels = ()
    lw = build_law(model, law, transform=t if flat else None, icbf=False, command="report")
    ls = local_stability(lw, alpha=alphas, horizon=horizon, dt=dt)
    point = _point(ls, model)
    linear = model.is_linear()
    loop = None
    if law.startswith("predictor") and (linear or exact_linearisation):
        loop = _linear_loop_data(model, alphas, horizon, point)
    stable, basis = _verdict(law, channels, loop, linear, ls, dt)
    run = _response_run(lw, model, point, alphas, horizon, dt) if plots or law.startswith("predictor") else None
    lyap = _lyapunov(model, lw, alphas, horizon, dt, run) if law.startswith("predictor") else None
    plot_data = None
    if plots:
        plot_data = {"root_locus": _root_locus(law, t, model, alphas, horizon, point),
                     "stability_region": _region(law, t, model, alphas, horizon, point),
                     "response": _response(lw, run)}
    verdict = Verdict(law, alphas[0] if len(set(alphas)) == 1 else tuple(alphas), tuple(alphas), horizon, dt,
                      bool(stable), basis)
    return Report("flatnr", __version__, model.name, model.source.rsplit("/", 1)[-1], model.description.strip(),
                  flat, "" if flat else (t.reason if t is not None else "no flat outputs declared"), linear,
                  channels, loop, _local_data(ls), lyap, lw.description, verdict, plot_data)


def _check_caps(model: Model, law: str, horizon: float, dt: float) -> None:
    """The report's caps (:data:`MAX_REPORT_STATES`, :data:`MAX_REPORT_STEPS`, the predictor cap), before any work."""
    from flatnr.core.loader import predictor_problem

    if not (np.isfinite(horizon) and horizon > 0 and np.isfinite(dt) and dt > 0):
        raise ReportError([Problem(model.source, "controller.horizon / controller.dt",
                                   f"the horizon and dt must be positive and finite, not {horizon!r} and {dt!r}")])
    if model.n > MAX_REPORT_STATES:
        raise ReportError([Problem(model.source, "states",
                                   f"{model.n} states; flatnr report analyses models of at most {MAX_REPORT_STATES} "
                                   "states (the cap on states per report: the exact analysis grows steeply with the "
                                   "order); flatnr verify and flatnr sweep take larger models")])
    problem = predictor_problem(model, law)
    if problem is not None:
        raise ReportError(problem.problems)
    duration = float(min(10.0, max(3.0, 20 * horizon)))
    steps = (duration + 2 * horizon) / dt
    if not steps <= MAX_REPORT_STEPS:
        raise ReportError([Problem(model.source, "controller.dt / --dt",
                                   f"the report's response run of {duration:g} s plus twice the horizon "
                                   f"({2 * horizon:g} s) at dt = {dt:g} s is {steps:.4g} controller steps; at most "
                                   f"{MAX_REPORT_STEPS} (the cap on the response run): raise --dt or shorten --horizon")])


def _alphas(model: Model, alpha, n_out: int) -> list[float]:
    """One alpha per output: ``alpha`` (one value, repeated, or one per output) or the model's."""
    if alpha is None:
        alphas = list(model.controller.alpha_per_output(n_out))
    else:
        alphas = [float(a) for a in (alpha if isinstance(alpha, (list, tuple)) else [alpha])]
        alphas = alphas * n_out if len(alphas) == 1 else alphas
    if len(alphas) != n_out:
        raise ReportError([Problem(model.source, "controller.alpha / --alpha",
                                   f"{len(alphas)} alpha values given for {n_out} outputs; give one or {n_out}")])
    return alphas


def _check_law(model: Model, law: str, t, flat: bool) -> None:
    """ReportError when the model cannot serve ``law`` (not flat, no closed form, not square)."""
    if law in ("dnrc", "snrc") and not flat:
        why = t.reason if t is not None else "it declares no flat outputs"
        raise ReportError([Problem(model.source, "controller.law / --law",
                                   f"the {law} law works in flat coordinates, but the model is not flat ({why}); "
                                   "use --law predictor")])
    if law in ("dnrc", "snrc") and not t.closed_form:
        raise ReportError([Problem(model.source, "controller.law / --law",
                                   f"the {law} law needs a closed-form reverse map; use --law predictor")])
    if law.startswith("predictor") and len(model.outputs) != model.m:
        raise ReportError([Problem(model.source, "outputs",
                                   f"predictor NR needs as many tracked outputs as inputs "
                                   f"({len(model.outputs)} outputs, {model.m} inputs)")])


def _verdict(law: str, channels, loop, linear: bool, ls, dt: float) -> tuple[bool, str]:
    """(stable, basis): the exact conditions where they apply, and the sampled loop always."""
    basis = []
    if law in ("dnrc", "snrc"):
        exact_ok = all(c.stable for c in channels)
        basis.append(("every channel's sampled loop (Euler update at dt, input held) is Schur stable: "
                      + ("SNRC at dt/T" if law == "snrc" else "beta = alpha T in the exact sampled stable set")
                      + (" (continuous-time condition: " + ("holds" if all(c.stable_continuous for c in channels)
                                                            else "fails") + ")"))
                     if exact_ok else "some channel fails its exact sampled-data condition"
                     + (" (the continuous-time one holds)" if all(c.stable_continuous for c in channels) else ""))
        stable = exact_ok and ls.stable
    elif loop is not None and linear:
        stable = bool(loop.stable) and ls.stable
        basis.append("Phi_alpha of the linear plant is " + ("Hurwitz (exact Routh-Hurwitz)" if loop.stable
                                                            else "not Hurwitz (exact Routh-Hurwitz)"))
    else:
        stable = ls.stable
    basis.append(f"sampled nonlinear loop (dt = {dt:g} s) linearised at {'an equilibrium' if ls.kind == 'equilibrium' else 'a reference'}: "
                 + (f"spectral radius {ls.spectral_radius:.6f}" if ls.constant else f"growth rate {ls.growth_rate:.4g} 1/s")
                 + (" (stable)" if ls.stable else " (NOT stable)"))
    return bool(stable), "; ".join(basis)


def _lyapunov(model: Model, lw, alphas, horizon: float, dt: float, run) -> LyapunovReport:
    """The Lyapunov certificate of the model and the tracking bound along the response run."""
    cert = lyapunov_certificate(model, points=100)
    if run is None:
        bound = ErrorBound(None, None, float(min(alphas)), 0, note="not computed: the response run failed")
    elif lw.kind != "predictor":
        bound = ErrorBound(None, None, float(min(alphas)), 0,
                           note="not computed: the bound is stated for the plain predictor law; with the "
                                "feedforward term e' = -diag(alpha) e and the error is the prediction error alone")
    else:
        bound = tracking_bound(lw, run[0], run[1], alpha=alphas, horizon=horizon)
    return LyapunovReport(LYAPUNOV_LATEX, cert.proved, cert.symbolic_note, cert.assumptions,
                          cert.numeric_max_residual, LyapunovCertificate.euler_condition(alphas, dt),
                          bound.nu1, bound.nu2, bound.bound, bound.measured, bound.alpha, bound.points,
                          bound.excluded, bound.note)


def _point(ls, model: Model):
    vals = dict(ls.point)
    return (np.array([vals[n] for n in model.state_names]), np.array([vals[n] for n in model.input_names]))

