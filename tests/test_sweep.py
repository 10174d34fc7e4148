"""Stability maps: numeric verdicts against the symbolic ones, executors, files."""
import numpy as np
import pytest

import flatnr
from flatnr.cli import main
from flatnr.core.errors import FlatnrError
from flatnr.analysis.sweep import parse_range, plot_data, run_sweep
from flatnr.artifacts.plots import stability_region_png


@pytest.fixture(scope="module")
def unicycle():
    return flatnr.load_model("models/unicycle.toml")


def test_parse_range():
    assert np.allclose(parse_range("1:100:3", "alpha"), [1, 10, 100])
    for bad in ("1:100", "0:1:3", "5:1:3", "a:b:c", "1:2:0"):
        with pytest.raises(FlatnrError, match="alpha"):
            parse_range(bad, "alpha")


@pytest.mark.parametrize("name, law", [("unicycle", "dnrc"), ("double_integrator", "predictor"),
                                       ("kinematic_bicycle", "snrc")])
def test_numeric_map_agrees_with_the_symbolic_verdict(name, law):
    r = run_sweep(flatnr.load_model(f"models/{name}.toml"), np.geomspace(1, 100, 16),
                  np.geomspace(0.05, 1, 16), law=law, duration=10.0)
    assert r.compared.sum() > 60
    assert r.agreement >= 0.99
    if law == "dnrc":                       # both sides of the exact boundary alpha T = 1 are present
        assert r.numeric.any() and not r.numeric.all()


def test_initial_conditions_and_files(unicycle, tmp_path):
    r = run_sweep(unicycle, [5.0, 20.0], [0.2], ic_samples=4, duration=5.0)
    assert r.late.shape == (1, 2, 4) and r.initial_states.shape == (4, 3)
    assert r.numeric.tolist() == [[False, True]]        # alpha T = 1 and 4
    assert 0 <= r.attraction.min() and r.attraction.max() <= 1
    r.save(str(tmp_path / "s.npz"))
    data = np.load(tmp_path / "s.npz")
    assert np.array_equal(data["late"], r.late)
    r.save(str(tmp_path / "s.csv"))
    rows = np.genfromtxt(tmp_path / "s.csv", delimiter=",", names=True, comments="#", dtype=None, encoding="utf-8")
    assert len(rows) == 8
    assert stability_region_png(plot_data(r, chosen=(20.0, 0.2))).startswith(b"\x89PNG")


@pytest.mark.slow
def test_dask_executor_matches_local(unicycle):
    distributed = pytest.importorskip("dask.distributed")
    text = open("models/unicycle.toml").read()
    alphas, horizons = [3.0, 10.0, 30.0], [0.1, 0.3]
    local = run_sweep(unicycle, alphas, horizons, duration=3.0)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None, processes=True) as cluster:
        address = cluster.scheduler_address.replace("tcp://", "dask://")
        remote = run_sweep(unicycle, alphas, horizons, duration=3.0, executor=address, model_text=text)
    assert np.array_equal(local.late, remote.late) and np.array_equal(local.rmse, remote.rmse)


@pytest.mark.slow
def test_cli(tmp_path, capsys):
    out, plot = tmp_path / "r.csv", tmp_path / "r.png"
    assert main(["sweep", "models/unicycle.toml", "--alpha", "2:50:6", "--horizon", "0.1:0.5:4",
                 "--duration", "4", "--out", str(out), "--plot", str(plot), "--format", "json"]) == 0
    import json
    summary = json.loads(capsys.readouterr().out)
    assert summary["cells"] == 24 and summary["agreement"] is None or summary["agreement"] >= 0.9
    assert out.read_text().startswith("horizon,alpha") and plot.read_bytes().startswith(b"\x89PNG")
    mine = tmp_path / "mine.csv"
    mine.write_text("precious\n")
    assert main(["sweep", "models/unicycle.toml", "--alpha", "2:50:2", "--horizon", "0.1:0.5:2",
                 "--out", str(mine)]) == 2
    assert mine.read_text() == "precious\n"
    assert main(["sweep", "models/unicycle.toml", "--alpha", "2:50:2", "--horizon", "0.1:0.5:2",
                 "--executor", "dask://127.0.0.1:1"]) == 2
    assert "Dask scheduler" in capsys.readouterr().err


def test_plot_is_replaced_but_a_foreign_png_is_not(tmp_path, capsys):
    plot = tmp_path / "map.png"
    args = ["sweep", "models/unicycle.toml", "--alpha", "2:50:2", "--horizon", "0.1:0.5:2", "--duration", "2",
            "--plot", str(plot)]
    assert main(args) == 0 and main(args) == 0          # ours: regenerated
    plot.write_bytes(b"\x89PNG not ours")
    assert main(args) == 2 and plot.read_bytes() == b"\x89PNG not ours"
