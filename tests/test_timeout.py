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


class _SlowExit:
    """A context manager whose __exit__ takes a while (an expiry unwinding through it must not re-fire)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        _spin(0.2)
        return False


def test_slow_unwinding_gets_one_clean_timeout_and_leaves_no_timer():
    import signal

    before = signal.getsignal(signal.SIGALRM)
    for _ in range(3):
        with pytest.raises(DerivationTimeout):
            with time_limit(0.05, "outer"):
                with _SlowExit():
                    try:
                        attempt(10.0, _spin, 5.0)
                    finally:
                        _spin(0.2)            # unwinding takes four times the old 50 ms re-fire
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)
    assert signal.getsignal(signal.SIGALRM) is before
    assert signal.SIGALRM not in signal.pthread_sigmask(signal.SIG_BLOCK, [])


def test_many_expiries_in_a_process_never_kill_it():
    import subprocess
    import sys

    code = """
import time
from flatnr.core.errors import DerivationTimeout
from flatnr.core.timeout import attempt, time_limit
def spin(s):
    end = time.monotonic() + s
    while time.monotonic() < end:
        pass
hits = 0
for i in range(40):
    try:
        with time_limit(0.002 * (1 + i % 3)):
            try:
                attempt(0.001 * (1 + i % 2), spin, 0.05)
                spin(0.05)
            finally:
                spin(0.01)
    except DerivationTimeout:
        hits += 1
spin(0.2)          # a stray timer would end the process here ("Alarm clock")
print("ok", hits)
"""
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.startswith("ok") and "Traceback" not in run.stderr


def test_no_second_expiry_while_the_first_is_being_handled(monkeypatch):
    import flatnr.core.timeout as tm

    class SlowTimeout(DerivationTimeout):
        def __init__(self, *args):
            _spin(0.3)                    # the owner's own except clause takes a while
            super().__init__(*args)
    monkeypatch.setattr(tm, "DerivationTimeout", SlowTimeout)
    with pytest.raises(SlowTimeout):
        with time_limit(0.05, "outer"):
            _spin(2.0)
