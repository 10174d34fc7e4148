"""Wall-clock limits for symbolic work.

sympy is pure Python, so an interval timer that raises in the main thread
interrupts any step of it. Limits nest: an inner limit never extends an outer
one. Outside the main thread (where signals are unavailable) the limit is not
enforced; the CLI always runs derivations in the main thread.
"""
from __future__ import annotations

import contextlib
import signal
import threading
import time

from flatnr.core.errors import DerivationTimeout


class _Expired(BaseException):
    """Raised by the timer; a BaseException so that broad `except Exception` in sympy does not swallow it."""

    def __init__(self, token: object):
        self.token = token


_deadlines: list[tuple[float, object]] = []


def _arm() -> None:
    if not _deadlines:
        signal.setitimer(signal.ITIMER_REAL, 0)
        return
    remaining = min(d for d, _ in _deadlines) - time.monotonic()
    signal.setitimer(signal.ITIMER_REAL, max(remaining, 1e-4))


def _handler(signum, frame):  # pragma: no cover - timing dependent
    now = time.monotonic()
    expired = [t for d, t in _deadlines if d <= now + 1e-4]
    if expired:
        # fire again soon: an exception raised while Python runs a gc callback or a destructor is
        # printed and dropped, and the expired block would otherwise run on without a limit
        signal.setitimer(signal.ITIMER_REAL, 0.05)
        raise _Expired(expired[0])
    _arm()


@contextlib.contextmanager
def _limit(seconds: float | None):
    """Arm a deadline; yields a token, and a timer expiry raises ``_Expired(token)``."""
    if seconds is None or threading.current_thread() is not threading.main_thread():
        yield None
        return
    token = object()
    previous = signal.signal(signal.SIGALRM, _handler)
    _deadlines.append((time.monotonic() + seconds, token))
    _arm()
    try:
        yield token
    finally:
        _deadlines[:] = [(d, t) for d, t in _deadlines if t is not token]
        _arm()
        if not _deadlines:
            signal.signal(signal.SIGALRM, previous)


@contextlib.contextmanager
def time_limit(seconds: float | None, what: str = "derivation"):
    """Raise :class:`DerivationTimeout` if the block runs longer than ``seconds``."""
    with _limit(seconds) as token:
        try:
            yield
        except _Expired as exc:
            if token is None or exc.token is not token:
                raise
            raise DerivationTimeout(what, seconds) from None


#: Inner time limits (:func:`attempt`) are safety nets against a pathological sympy call, not a
#: work budget: a limit that expires on a loaded machine but not on an idle one would make the
#: derived formulas (and the generated proofs) depend on the load.  The slowest inner call on the
#: bundled models takes about 2 s (a cancel on the quadrotor); the real bounds are the
#: operation-count caps of the callers, and the outer ``--timeout`` still applies.
SAFETY_SECONDS = 10.0


def attempt(seconds: float, fn, *args, default=None, **kwargs):
    """Run ``fn`` under an inner limit of ``seconds``; return ``default`` if it expires.

    An expiring outer limit still propagates.
    """
    with _limit(seconds) as token:
        try:
            return fn(*args, **kwargs)
        except _Expired as exc:
            if token is None or exc.token is not token:
                raise
            return default
