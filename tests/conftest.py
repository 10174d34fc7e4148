"""Shared test settings.

Tiers: ``pytest -m 'not slow'`` is the quick loop; ``pytest`` (README, CI) runs everything.

Wall-clock limits in tests only guard against hangs: the machines are shared
and noisy, so speed is measured by the benchmarks in bench/, not asserted
here. ``time_limit(seconds)`` scales a nominal limit by FLATNR_TIME_SCALE
(default 10).
"""
import os
import pathlib

# Derivations are shared across test modules (and across runs) through flatnr's persistent
# derivation cache (flatnr.core.cache); tests keep it beside pytest's own cache, not in the
# user's, and tests of the cache itself point it at a temporary folder.
os.environ.setdefault("FLATNR_CACHE_DIR", str(pathlib.Path(__file__).resolve().parents[1] / ".pytest_cache" / "flatnr"))

TIME_SCALE = float(os.environ.get("FLATNR_TIME_SCALE", "10"))


def time_limit(seconds: float) -> float:
    return seconds * TIME_SCALE
