"""Shared test settings.

Wall-clock limits in tests only guard against hangs: the machines are shared
and noisy, so speed is measured by the benchmarks in bench/, not asserted
here. ``time_limit(seconds)`` scales a nominal limit by FLATNR_TIME_SCALE
(default 10).
"""
import os

TIME_SCALE = float(os.environ.get("FLATNR_TIME_SCALE", "10"))


def time_limit(seconds: float) -> float:
    return seconds * TIME_SCALE
