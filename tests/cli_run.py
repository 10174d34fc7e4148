"""Shared by the CLI error tests (tests/test_cli_errors*.py): paths, the nominal time limit, and
``run_in_process``, which runs ``flatnr.cli.main`` in this process (no interpreter start, no import)."""
from __future__ import annotations

import time
from pathlib import Path

import pytest

from flatnr.cli import main

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
BAD = TESTS / "bad_models"
UNICYCLE = REPO / "models" / "unicycle.toml"
DOUBLE_INTEGRATOR = REPO / "models" / "double_integrator.toml"
#: the nominal limit (seconds) of a load-time refusal, scaled by conftest.time_limit
TIME_LIMIT = 2.0


def run_in_process(capsys, argv):
    """Run ``flatnr.cli.main(argv)``; return (exit code, stdout, stderr, seconds).

    An exception escaping ``main`` is what a user would see as a traceback; it is
    reported as a short test failure (pytest would spend many seconds formatting
    the traceback of a RecursionError).
    """
    escaped = None
    start = time.perf_counter()
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse exits for --help, --version and usage errors
        code = exc.code
    except Exception as exc:  # noqa: BLE001 - any escape is the failure under test
        escaped = f"{type(exc).__name__}: {str(exc)[:200]}"
    elapsed = time.perf_counter() - start
    out, err = capsys.readouterr()
    if escaped is not None:
        pytest.fail(f"main({argv!r}) raised {escaped} (the CLI would print a traceback)", pytrace=False)
    return code, out, err, elapsed
