"""PNG figures for the stability report, drawn from plain lists.

Every function takes the JSON-serialisable plot data that ``flatnr report``
assembles (see :func:`flatnr.artifacts.render.render_report`) and returns PNG
bytes. The figures are drawn on a :class:`matplotlib.figure.Figure` with an
Agg canvas attached directly: pyplot is never imported, no backend is
switched and no global state is touched. Figure size and dpi are fixed and
the PNG ``Software`` metadata is dropped, so the same data gives the same
bytes on every run.

Missing or empty data never raises: a figure that says "no data" is drawn
instead, and missing pieces (no boundaries, no chosen point, no input
bounds) are simply left out.
"""
from __future__ import annotations

import base64
import io
import math

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.patches import Patch
from matplotlib.ticker import FuncFormatter, NullFormatter

from flatnr.core.files import stamp

DPI = 100
"""Resolution of every figure (dots per inch)."""
FIGSIZE = (6.4, 4.8)
"""Size in inches of the root locus and stability region figures (640 x 480 px)."""
RESPONSE_FIGSIZE = (6.4, 6.4)
"""Size in inches of the two-axes response figure (640 x 640 px)."""

_STABLE_COLOURS = ListedColormap(["#d62728", "#2ca02c"])  # 0 unstable (red), 1 stable (green)


def _figure(figsize: tuple[float, float] = FIGSIZE) -> Figure:
    """Return a new figure with its own Agg canvas and fixed margins.

    Fixed margins instead of a layout engine: constrained layout measures
    every tick label and would double the drawing time.
    """
    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    fig.subplots_adjust(left=0.11, right=0.97, bottom=0.10, top=0.93, hspace=0.12)
    return fig


def _png(fig: Figure) -> bytes:
    """Render ``fig`` to PNG bytes without the (version-dependent) Software tag; a ``flatnr`` text
    chunk right after IHDR carries the header with the sha256 of the rest, by which flatnr
    recognises its own files (:func:`flatnr.core.files.stamp`)."""
    buffer = io.BytesIO()
    fig.canvas.print_png(buffer, metadata={"Software": None})
    return stamp(buffer.getvalue(), "png", "flatnr plot")


def _no_data(title: str, figsize: tuple[float, float] = FIGSIZE) -> bytes:
    """Return a figure with ``title`` and the words "no data" in the middle."""
    fig = _figure(figsize)
    ax = fig.add_subplot()
    ax.set_title(title)
    ax.text(0.5, 0.5, "no data", ha="center", va="center", fontsize=16, color="0.4", transform=ax.transAxes)
    ax.set_xticks([])
    ax.set_yticks([])
    return _png(fig)


def _float(value) -> float:
    """Convert a JSON number (or ``None``) to a float; ``None`` and junk become NaN."""
    if value is None or isinstance(value, bool):
        return math.nan
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _floats(values) -> np.ndarray:
    """Convert a list of JSON numbers to a float array (``None`` becomes NaN)."""
    return np.array([_float(v) for v in (values or [])], dtype=float)


def _points(pairs) -> np.ndarray:
    """Convert ``[[re, im], ...]`` to an ``(n, 2)`` array of finite points."""
    rows = []
    for pair in pairs or []:
        if isinstance(pair, (list, tuple)) and len(pair) == 2:
            re, im = _float(pair[0]), _float(pair[1])
            if math.isfinite(re) and math.isfinite(im):
                rows.append((re, im))
    return np.array(rows, dtype=float).reshape(-1, 2)


def _fmt(value) -> str:
    """Short text for a number in a title or label (``?`` when missing)."""
    number = _float(value)
    return "?" if math.isnan(number) else f"{number:g}"


def _label(text) -> str:
    """A user-supplied legend label as literal text (a ``$`` never starts mathtext)."""
    return str(text).replace("$", r"\$")


def root_locus_png(plot: dict | None) -> bytes:
    """Draw the closed-loop roots in the complex plane as alpha varies.

    Parameters
    ----------
    plot : dict or None
        ``{"horizon": T, "alphas": [a_0, ...], "roots": [[[re, im], ...], ...],
        "chosen": [[re, im], ...]}`` where ``roots[i]`` are the roots for
        ``alphas[i]`` and ``chosen`` the roots at the chosen alpha (may be
        missing or empty).

    Returns
    -------
    bytes
        A 640 x 480 PNG: roots coloured by log10 alpha (with a colorbar), the
        chosen roots as black crosses and the imaginary axis. A "no data"
        figure when there are no finite roots.
    """
    plot = plot or {}
    title = f"Root locus over alpha (T = {_fmt(plot.get('horizon'))})"
    alphas = _floats(plot.get("alphas"))
    xs, ys, cs = [], [], []
    for alpha, roots in zip(alphas, plot.get("roots") or []):
        if not (math.isfinite(alpha) and alpha > 0):
            continue
        points = _points(roots)
        xs.extend(points[:, 0])
        ys.extend(points[:, 1])
        cs.extend([math.log10(alpha)] * len(points))
    chosen = _points(plot.get("chosen"))
    if not xs and not len(chosen):
        return _no_data(title)
    fig = _figure()
    ax = fig.add_subplot()
    ax.axvline(0.0, color="0.3", linewidth=0.8, zorder=1)
    ax.axhline(0.0, color="0.8", linewidth=0.6, zorder=0)
    if xs:
        fig.subplots_adjust(right=0.9)  # room for the colorbar's labels
        scatter = ax.scatter(xs, ys, c=cs, cmap="viridis", s=9, zorder=2)
        fig.colorbar(scatter, ax=ax, label="log10 alpha", fraction=0.05, pad=0.02)
    if len(chosen):
        ax.scatter(chosen[:, 0], chosen[:, 1], marker="x", color="black", s=60, linewidths=1.5, zorder=3,
                   label="chosen alpha")
        ax.legend(loc="best")
    ax.set_xlabel("Re s")
    ax.set_ylabel("Im s")
    ax.set_title(title)
    ax.grid(True, alpha=0.3)
    return _png(fig)


def _edges(centres: np.ndarray) -> np.ndarray:
    """Cell edges (geometric midpoints) around positive, increasing ``centres``."""
    if len(centres) == 1:
        return np.array([centres[0] / 1.5, centres[0] * 1.5])
    logs = np.log(centres)
    mids = (logs[1:] + logs[:-1]) / 2
    first = logs[0] - (mids[0] - logs[0])
    last = logs[-1] + (logs[-1] - mids[-1])
    return np.exp(np.concatenate([[first], mids, [last]]))


def _grid(plot: dict):
    """Return ``(alpha_edges, horizon_edges, values)`` for the stable grid, or None when unusable."""
    alpha = _floats(plot.get("alpha"))
    horizon = _floats(plot.get("horizon"))
    stable = plot.get("stable") or []
    if not len(alpha) or not len(horizon) or len(stable) != len(horizon):
        return None
    if any(not isinstance(row, (list, tuple)) or len(row) != len(alpha) for row in stable):
        return None
    if not (np.all(np.isfinite(alpha)) and np.all(alpha > 0) and np.all(np.isfinite(horizon))
            and np.all(horizon > 0)):
        return None
    if np.any(np.diff(alpha) <= 0) or np.any(np.diff(horizon) <= 0):
        return None
    values = np.array([[math.nan if v is None else float(bool(v)) for v in row] for row in stable], dtype=float)
    return _edges(alpha), _edges(horizon), np.ma.masked_invalid(values)


def stability_region_png(plot: dict | None) -> bytes:
    """Draw the stable and unstable cells of the (alpha, T) plane on log-log axes.

    Parameters
    ----------
    plot : dict or None
        ``{"alpha": [N floats], "horizon": [M floats], "stable": [[bool] * N] * M,
        "boundaries": [{"label": str, "alpha": [...], "horizon": [...]}, ...],
        "chosen": [alpha, T]}``; ``stable[j][i]`` is the verdict at
        ``(alpha[i], horizon[j])`` (``None`` leaves the cell blank). The grid
        axes must be positive and increasing, otherwise the grid is left out.

    Returns
    -------
    bytes
        A 640 x 480 PNG: cells filled green (stable) or red (unstable), the
        boundary curves with their labels and the chosen point as a labelled
        star. A "no data" figure when nothing can be drawn.
    """
    plot = plot or {}
    title = "Stability region in the (alpha, T) plane"
    grid = _grid(plot)
    curves = []
    for boundary in plot.get("boundaries") or []:
        if not isinstance(boundary, dict):
            continue
        a, t = _floats(boundary.get("alpha")), _floats(boundary.get("horizon"))
        n = min(len(a), len(t))
        a, t = a[:n], t[:n]
        keep = np.isfinite(a) & np.isfinite(t) & (a > 0) & (t > 0)
        if keep.any():
            curves.append((_label(boundary.get("label") or "boundary"), a[keep], t[keep]))
    chosen = _floats(plot.get("chosen"))
    has_chosen = len(chosen) == 2 and np.all(np.isfinite(chosen)) and np.all(chosen > 0)
    if grid is None and not curves and not has_chosen:
        return _no_data(title)
    fig = _figure()
    ax = fig.add_subplot()
    ax.set_xscale("log")
    ax.set_yscale("log")
    for axis in (ax.xaxis, ax.yaxis):  # plain "0.1 1 10" labels: no mathtext, faster and easier to read
        axis.set_major_formatter(FuncFormatter(lambda value, _: f"{value:g}"))
        axis.set_minor_formatter(NullFormatter())
    handles = []
    if grid is not None:
        alpha_edges, horizon_edges, values = grid
        ax.pcolormesh(alpha_edges, horizon_edges, values, cmap=_STABLE_COLOURS, vmin=0.0, vmax=1.0, alpha=0.3,
                      shading="flat", edgecolors="none")
        handles += [Patch(facecolor="#2ca02c", alpha=0.3, label="stable"),
                    Patch(facecolor="#d62728", alpha=0.3, label="unstable")]
    for k, (label, a, t) in enumerate(curves):
        (line,) = ax.plot(a, t, color=f"C{k % 10}", linewidth=1.8, label=label)
        handles.append(line)
    if has_chosen:
        a, t = float(chosen[0]), float(chosen[1])
        (star,) = ax.plot([a], [t], marker="*", markersize=16, color="gold", markeredgecolor="black",
                          linestyle="none", label="chosen point")
        ax.annotate(f"alpha = {a:g}, T = {t:g}", (a, t), xytext=(8, 8), textcoords="offset points",
                    fontsize=9, bbox={"boxstyle": "round", "facecolor": "white", "alpha": 0.8})
        handles.append(star)
    if grid is not None:
        lo_a, hi_a, lo_t, hi_t = grid[0][0], grid[0][-1], grid[1][0], grid[1][-1]
        if has_chosen:
            lo_a, hi_a = min(lo_a, chosen[0] / 1.5), max(hi_a, chosen[0] * 1.5)
            lo_t, hi_t = min(lo_t, chosen[1] / 1.5), max(hi_t, chosen[1] * 1.5)
        ax.set_xlim(lo_a, hi_a)
        ax.set_ylim(lo_t, hi_t)
    ax.legend(handles=handles, loc="best", fontsize=8)
    ax.set_xlabel("alpha [1/s]")
    ax.set_ylabel("T [s]")
    ax.set_title(title)
    return _png(fig)


def _series(t: np.ndarray, values) -> tuple[np.ndarray, np.ndarray]:
    """Pair ``t`` with ``values``, truncating both to the shorter length."""
    y = _floats(values)
    n = min(len(t), len(y))
    return t[:n], y[:n]


def response_png(plot: dict | None) -> bytes:
    """Draw the closed-loop time response: outputs on top, inputs below.

    Parameters
    ----------
    plot : dict or None
        ``{"t": [...], "outputs": [{"label", "reference", "values"}, ...],
        "inputs": [{"label", "values", "min", "max"}, ...]}``; ``min`` and
        ``max`` may be ``None`` (no bound) and ``reference`` may be missing.

    Returns
    -------
    bytes
        A 640 x 640 PNG with two stacked axes sharing the time axis: each
        output solid with its reference dashed in the same colour, each input
        solid with its bounds as dotted lines in the same colour. A "no data"
        figure when there is no time vector or no series at all.
    """
    plot = plot or {}
    title = "Closed-loop response"
    t = _floats(plot.get("t"))
    outputs = [o for o in plot.get("outputs") or [] if isinstance(o, dict)]
    inputs = [u for u in plot.get("inputs") or [] if isinstance(u, dict)]
    if not len(t) or not (outputs or inputs):
        return _no_data(title, RESPONSE_FIGSIZE)
    fig = _figure(RESPONSE_FIGSIZE)
    ax_out, ax_in = fig.subplots(2, 1, sharex=True)
    for k, out in enumerate(outputs):
        colour, label = f"C{k % 10}", _label(out.get("label", f"y{k}"))
        if out.get("reference") is not None:
            ax_out.plot(*_series(t, out.get("reference")), linestyle="--", color=colour, linewidth=1.2,
                        label=f"{label} reference")
        ax_out.plot(*_series(t, out.get("values")), linestyle="-", color=colour, linewidth=1.5, label=label)
    for k, inp in enumerate(inputs):
        colour, label = f"C{k % 10}", _label(inp.get("label", f"u{k}"))
        ax_in.plot(*_series(t, inp.get("values")), color=colour, linewidth=1.5, label=label)
        bounds = [b for b in (_float(inp.get("min")), _float(inp.get("max"))) if math.isfinite(b)]
        for j, bound in enumerate(bounds):
            ax_in.axhline(bound, color=colour, linestyle=":", linewidth=1.2,
                          label=f"{label} bounds" if j == 0 else None)
    for ax, name, series in ((ax_out, "outputs", outputs), (ax_in, "inputs", inputs)):
        ax.set_ylabel(name)
        ax.grid(True, alpha=0.3)
        if series:
            ax.legend(loc="best", fontsize=8)
        else:
            ax.text(0.5, 0.5, f"no {name}", ha="center", va="center", color="0.4", transform=ax.transAxes)
    ax_out.set_title(title)
    ax_in.set_xlabel("t [s]")
    return _png(fig)


def curves_png(plot: dict | None) -> bytes:
    """Draw labelled curves on one axis, e.g. the tracking error of several controllers over time.

    Parameters
    ----------
    plot : dict or None
        ``{"title", "xlabel", "ylabel", "log": bool, "series": [{"label", "x", "y", "dashed", "colour"}, ...]}``
        (``colour``: an index into the colour cycle, default the series' position);
        with ``log`` the y axis is logarithmic and non-positive or non-finite
        points are left out (a gap in the curve).

    Returns
    -------
    bytes
        A 640 x 480 PNG (a solid series of at most 30 points gets markers);
        a "no data" figure when no series has a point.
    """
    plot = plot or {}
    title = _label(plot.get("title") or "Curves")
    log = bool(plot.get("log"))
    curves = []
    for k, series in enumerate(s for s in plot.get("series") or [] if isinstance(s, dict)):
        x, y = _series(_floats(series.get("x")), series.get("y"))
        keep = np.isfinite(x) & np.isfinite(y) & ((y > 0) if log else True)
        if keep.any():
            curves.append((np.where(keep, x, np.nan), np.where(keep, y, np.nan), k, series))
    if not curves:
        return _no_data(title)
    fig = _figure()
    fig.subplots_adjust(left=0.14)           # room for long tick labels (-0.100, 10^-10) and the y label
    ax = fig.subplots()
    for x, y, k, series in curves:
        colour = series.get("colour", k)
        colour = int(colour) if isinstance(colour, (int, float)) and math.isfinite(colour) else k
        ax.plot(x, y, color=f"C{colour % 10}", linestyle="--" if series.get("dashed") else "-", linewidth=1.4,
                marker="o" if len(x) <= 30 and not series.get("dashed") else None, markersize=4,
                label=_label(series.get("label", f"series {k}")))
    if log:
        ax.set_yscale("log")
    ax.set_xlabel(_label(plot.get("xlabel") or "t [s]"))
    ax.set_ylabel(_label(plot.get("ylabel") or ""))
    ax.grid(True, alpha=0.3, which="both" if log else "major")
    ax.legend(loc="best", fontsize=8)
    ax.set_title(title)
    return _png(fig)


def png_data_uri(png: bytes) -> str:
    """Return ``png`` as a ``data:image/png;base64,...`` URI for embedding in HTML.

    Parameters
    ----------
    png : bytes
        PNG file contents.

    Returns
    -------
    str
        The data URI (ASCII).
    """
    return "data:image/png;base64," + base64.b64encode(png).decode("ascii")
