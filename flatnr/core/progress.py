"""Progress feedback for commands that take more than a few seconds.

    with progress("proofs", total=len(models)) as step:
        for name in models:
            ...
            step(name)              # "proofs: 3/11 quadrotor (12 s)"

On a terminal one line is rewritten in place (carriage return); otherwise (a pipe, a log file,
CI) every step is one plain line, so logs stay readable.  Everything goes to stderr, so the
command's own output (stdout, a report, JSON) is unchanged.  ``FLATNR_PROGRESS=0`` silences it.
"""
from __future__ import annotations

import contextlib
import os
import sys
import time
from typing import Callable, Iterator, TextIO

__all__ = ["progress", "enabled"]


def enabled() -> bool:
    return os.environ.get("FLATNR_PROGRESS", "1") not in ("0", "")


@contextlib.contextmanager
def progress(what: str, total: int | None = None, stream: TextIO | None = None) -> Iterator[Callable[[str], None]]:
    """A ``step(label)`` callable that reports one finished item of ``what`` (``total`` items)."""
    out = sys.stderr if stream is None else stream
    tty = bool(getattr(out, "isatty", lambda: False)())
    start = time.monotonic()
    done = [0]

    def step(label: str = "") -> None:
        done[0] += 1
        if not enabled():
            return
        count = f"{done[0]}/{total}" if total else str(done[0])
        line = f"{what}: {count} {label} ({time.monotonic() - start:.0f} s)"
        if tty:
            out.write("\r\x1b[K" + line)
        else:
            out.write(line + "\n")
        out.flush()

    try:
        yield step
    finally:
        if tty and done[0] and enabled():
            out.write("\n")
            out.flush()
