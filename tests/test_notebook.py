"""The example notebook runs (nbclient) and every flatnr object in it displays itself as HTML."""
import pathlib

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")
pytest.importorskip("ipykernel")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "docs" / "notebooks" / "quickstart.ipynb"


def _html(cell) -> str:
    return "".join(o.get("data", {}).get("text/html", "") for o in cell.get("outputs", []))


@pytest.mark.slow
def test_quickstart_notebook_runs_and_displays_html():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(ROOT)}}).execute()
    code = [c for c in nb.cells if c.cell_type == "code"]
    model, transform, report, result = (_html(c) for c in code[:4])
    assert "<math" in model and "unicycle" in model and "omega" in model
    assert "<math" in transform and "Certificate" in transform and "yes" in transform
    assert "STABLE" in report and "alpha range (sampled, at dt)" in report and "data:image/png;base64," in report
    assert "CONVERGED" in result and "data:image/png;base64," in result
    assert "\\(" not in model + transform + report + result


def test_displays_are_registered_for_each_type():
    from IPython.core.interactiveshell import InteractiveShell

    from flatnr.artifacts.notebook import TYPES, register

    shell = InteractiveShell.instance()
    assert register(shell)
    formatter = shell.display_formatter.formatters["text/html"]
    import flatnr
    model = flatnr.load_model(str(ROOT / "models" / "double_integrator.toml"))
    html = formatter(model)
    assert html and "<math" in html and "double_integrator" in html
    assert set(TYPES) <= set(formatter.type_printers)
