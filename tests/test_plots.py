"""Tests for flatnr.artifacts.plots: deterministic PNG figures from plain lists."""
import ast
import base64
import inspect
import io

import matplotlib.image
import numpy as np
import pytest

from flatnr.artifacts import plots

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
T = 0.2


def _root_locus() -> dict:
    alphas = [float(a) for a in np.logspace(-1, 2, 15)]
    roots = [[[float(r.real), float(r.imag)] for r in np.roots([1, a, 2 * a / T, 2 * a / T**2])] for a in alphas]
    chosen = [[float(r.real), float(r.imag)] for r in np.roots([1, 20.0, 200.0, 1000.0])]
    return {"horizon": T, "alphas": alphas, "roots": roots, "chosen": chosen}


def _region() -> dict:
    alpha = [float(a) for a in np.logspace(-1, 2, 12)]
    horizon = [float(t) for t in np.logspace(-2, 0, 9)]
    return {"alpha": alpha, "horizon": horizon, "stable": [[a * t > 1 for a in alpha] for t in horizon],
            "boundaries": [{"label": "px: alpha T = 1", "alpha": alpha, "horizon": [1 / a for a in alpha]}],
            "chosen": [20.0, T]}


def _response() -> dict:
    t = np.linspace(0.0, 2.0, 41)
    return {"t": t.tolist(),
            "outputs": [{"label": "px", "reference": np.cos(t).tolist(), "values": np.cos(t - 0.1).tolist()}],
            "inputs": [{"label": "v", "values": np.sin(t).tolist(), "min": -3.0, "max": 3.0},
                       {"label": "omega", "values": np.cos(t).tolist(), "min": None, "max": None}]}


def _curves() -> dict:
    t = np.linspace(0.0, 5.0, 51)
    return {"title": "tracking error", "xlabel": "t [s]", "ylabel": "|e| [m]", "log": True,
            "series": [{"label": "nr", "x": t.tolist(), "y": (1e-6 * np.exp(-t)).tolist()},
                       {"label": "nmpc", "x": t.tolist(), "y": (1e-4 * (1 + np.sin(t))).tolist(), "dashed": True}]}


def _size(figsize) -> tuple[int, int]:
    return round(figsize[1] * plots.DPI), round(figsize[0] * plots.DPI)


def _decode(png: bytes) -> np.ndarray:
    assert png.startswith(PNG_SIGNATURE)
    return matplotlib.image.imread(io.BytesIO(png), format="png")


CASES = [(plots.root_locus_png, _root_locus, plots.FIGSIZE),
         (plots.stability_region_png, _region, plots.FIGSIZE),
         (plots.response_png, _response, plots.RESPONSE_FIGSIZE),
         (plots.curves_png, _curves, plots.FIGSIZE)]
IDS = ["root_locus", "stability_region", "response", "curves"]


@pytest.fixture(scope="module")
def full() -> dict:
    """Each figure drawn once from the sample data, keyed by function name."""
    return {function.__name__: function(make()) for function, make, _ in CASES}


@pytest.mark.parametrize("function, make, figsize", CASES, ids=IDS)
def test_png_decodes_to_expected_size(full, function, make, figsize):
    image = _decode(full[function.__name__])
    assert image.shape[:2] == _size(figsize)
    assert image.std() > 0.05  # something was drawn


@pytest.mark.parametrize("function, make, figsize", CASES, ids=IDS)
def test_png_bytes_are_deterministic(full, function, make, figsize):
    assert function(make()) == full[function.__name__]


@pytest.mark.parametrize("function, make, figsize", CASES, ids=IDS)
def test_empty_data_gives_a_no_data_figure(full, function, make, figsize):
    nothing = function(None)
    assert _decode(nothing).shape[:2] == _size(figsize)
    assert nothing != full[function.__name__]
    assert function({}) == nothing
    assert function({key: [] for key in make()}) == nothing


def test_no_data_figure_is_the_no_data_helper():
    expected = plots._no_data("Closed-loop response", plots.RESPONSE_FIGSIZE)
    assert plots.response_png({"t": [], "outputs": [], "inputs": []}) == expected
    assert plots.response_png({"t": [0.0, 1.0], "outputs": [], "inputs": []}) == expected
    assert plots.stability_region_png({"alpha": [], "horizon": [], "stable": [], "boundaries": [],
                                       "chosen": None}) == plots._no_data("Stability region in the (alpha, T) plane")


def test_root_locus_missing_pieces(full):
    data = _root_locus()
    only_chosen = plots.root_locus_png({"horizon": T, "alphas": [], "roots": [], "chosen": data["chosen"]})
    # no chosen roots, no horizon; alphas <= 0 or missing and non-finite roots are dropped
    bad = {"alphas": [0.0, -1.0, None, 2.0], "roots": [[[1, 1]], [[1, 1]], [[1, 1]], [[None, 1], [-1, 0]]]}
    only_bad = plots.root_locus_png(bad)
    for png in (only_chosen, only_bad):
        assert _decode(png).shape[:2] == _size(plots.FIGSIZE)
    assert len({full["root_locus_png"], only_chosen, only_bad}) == 3


def test_stability_region_missing_pieces():
    data = _region()
    variants = [{**data, "boundaries": [], "chosen": None},  # grid only
                {**data, "stable": [[True]], "alpha": [0.0] + data["alpha"][1:]},  # unusable grid: curve and point
                {"alpha": [20.0], "horizon": [T], "stable": [[None]], "chosen": [20.0, T]}]  # one blank cell
    pngs = [plots.stability_region_png(v) for v in variants]
    for png in pngs:
        assert _decode(png).shape[:2] == _size(plots.FIGSIZE)
    assert len(set(pngs)) == len(pngs)


def test_response_missing_pieces(full):
    data = _response()
    no_outputs = plots.response_png({**data, "outputs": []})
    # no reference, a short series with a gap, a label that is broken mathtext, an input without bounds
    ragged = plots.response_png({"t": data["t"], "outputs": [{"label": "$\\foo{$", "values": data["t"][:5] + [None]}],
                                 "inputs": [{"label": "v", "values": data["t"], "min": None}]})
    for png in (no_outputs, ragged):
        assert _decode(png).shape[:2] == _size(plots.RESPONSE_FIGSIZE)
    assert len({no_outputs, ragged, full["response_png"]}) == 3


def test_png_data_uri_round_trips(full):
    png = full["root_locus_png"]
    uri = plots.png_data_uri(png)
    assert uri.startswith("data:image/png;base64,")
    assert base64.b64decode(uri.split(",", 1)[1]) == png


def test_plots_never_import_pyplot_or_touch_rcparams():
    imported = set()
    for node in ast.walk(ast.parse(inspect.getsource(plots))):
        if isinstance(node, ast.Import):
            imported.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            imported.add(node.module)
    assert not any("pyplot" in name for name in imported)
    raw = lambda: sorted(dict.items(matplotlib.rcParams))  # not get_backend(): that imports pyplot
    before = raw()
    plots.root_locus_png({"alphas": [1.0], "roots": [[[-1.0, 0.0]]]})
    assert raw() == before


def test_curves_log_scale_skips_non_positive_points():
    data = _curves()
    data["series"][0]["y"][3] = 0.0            # a zero and a NaN on a log axis: gaps, not an error
    data["series"][0]["y"][4] = float("nan")
    assert plots.curves_png(data).startswith(PNG_SIGNATURE)
    only_zeros = {"log": True, "series": [{"label": "e", "x": [0.0, 1.0], "y": [0.0, 0.0]}]}
    assert plots.curves_png(only_zeros) == plots._no_data("Curves")
    linear = {"series": [{"label": "e", "x": [0.0, 1.0], "y": [0.0, -1.0]}]}
    assert plots.curves_png(linear) != plots._no_data("Curves")


def test_every_png_carries_flatnr_header_with_its_hash(tmp_path):
    """The PNG marker: a ``flatnr`` tEXt chunk right after IHDR with the sha256 of the rest of the file."""
    from flatnr.core.files import ownership

    png = plots.root_locus_png(None)
    assert png[12:16] == b"IHDR" and png[37:41] == b"tEXt" and png[41:68] == b"flatnr\0generated by flatnr "
    path = tmp_path / "p.png"
    path.write_bytes(png)
    assert ownership(str(path)) == "ours"
    path.write_bytes(png[:-20] + bytes([png[-20] ^ 1]) + png[-19:])       # one bit of the image changed
    assert ownership(str(path)) == "edited"
