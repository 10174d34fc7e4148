"""Every scenario in --quick mode: under a minute, numeric rows, and its qualitative claims hold."""
import time

import pytest

from flatnr.cli import main
from flatnr.studies import format_markdown, list_scenarios, run_scenario

REQUIRED = {"rmse", "peak_error", "compute_us_median"}


@pytest.mark.slow
@pytest.mark.parametrize("name", list_scenarios())
def test_quick_scenario(name):
    t0 = time.perf_counter()
    res = run_scenario(name, quick=True)
    assert time.perf_counter() - t0 < 60
    assert res.rows and all(REQUIRED <= set(r) for r in res.rows)
    assert res.claims, "every scenario states at least one claim"
    failed = [c for c, holds in res.claims if not holds]
    assert not failed, failed
    assert f"## {name}" in format_markdown(res)
    assert res.plots, "every scenario draws at least one figure"
    assert all(png.startswith(b"\x89PNG\r\n\x1a\n") and len(png) > 5000 for png in res.plots.values())


def test_list_and_errors(capsys):
    assert main(["scenario", "list"]) == 0
    names = capsys.readouterr().out.split()
    assert names == list_scenarios() and {"platoon", "memoryless", "flat-unicycle"} <= set(names)
    assert main(["scenario", "run", "no-such-scenario"]) == 2
