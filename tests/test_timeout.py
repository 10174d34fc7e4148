"""Time limits: nesting, and an expiry that lands where Python drops exceptions."""
from __future__ import annotations

import gc
import time

import pytest

from flatnr.core.errors import DerivationTimeout
from flatnr.core.timeout import attempt, time_limit


def _spin(seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        pass
    return "done"


def test_attempt_returns_default_on_expiry_and_result_otherwise():
    assert attempt(0.1, _spin, 2.0, default="cut") == "cut"
    assert attempt(2.0, _spin, 0.01, default="cut") == "done"


def test_inner_limit_never_extends_the_outer_one():
    start = time.monotonic()
    with pytest.raises(DerivationTimeout):
        with time_limit(0.2, "outer"):
            attempt(10.0, _spin, 5.0, default="inner")
    assert time.monotonic() - start < 2.0


@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_expiry_inside_a_gc_callback_is_not_lost():
    # the first expiry may land in this callback, where Python ignores exceptions; the limit must
    # still end the block
    calls = []

    def slow_callback(phase, info):
        # the first collection is slow, so the expiry at 0.1 s lands inside it
        if phase == "start":
            _spin(0.3 if not calls else 0.001)
            calls.append(phase)
    gc.callbacks.append(slow_callback)
    try:
        def churn():
            end = time.monotonic() + 5.0
            while time.monotonic() < end:
                gc.collect()
                _spin(0.05)  # mostly Python work, as in real derivations
            return "ran to the end"
        start = time.monotonic()
        assert attempt(0.1, churn, default="cut") == "cut"
        assert time.monotonic() - start < 3.0
    finally:
        gc.callbacks.remove(slow_callback)
