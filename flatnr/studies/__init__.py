"""Reproducible scenarios: the applications of NR control in the seed review, measured here.

    list_scenarios() -> names
    run_scenario(name, quick=False) -> ScenarioResult (rows of numeric metrics, notes, plots)

Every scenario simulates the original nonlinear plant with the controller at its
dt (:mod:`flatnr.sim.simulate`, or :mod:`flatnr.sim.closed_loop` for baselines written in
Python); a row is one configuration with at least ``rmse``, ``peak_error`` and
``compute_us_median`` (the controller's update time, measured on the generated
controller module where there is one -- see :func:`flatnr.studies.common.step_time_us`).
``quick`` runs a reduced set (the test suite runs them; 5-35 s each on a 2-core machine).
"""
from __future__ import annotations

from flatnr.studies.common import ScenarioResult, format_markdown, run_scenario, list_scenarios, SCENARIOS  # noqa: F401
from flatnr.studies import vehicles, regulation  # noqa: F401  (register)

for _optional in ("aerial", "learning"):
    try:
        __import__(f"{__name__}.{_optional}")
    except ImportError:         # a scenario module whose dependencies are missing stays unregistered
        pass

from flatnr.studies import newton_family  # noqa: E402,F401  (register: grape-newton, nr-consensus)

__all__ = ["ScenarioResult", "format_markdown", "run_scenario", "list_scenarios", "SCENARIOS"]
