"""A mkdocs hook: with ``FLATNR_DOCS_EXECUTE=1``, run every page's code blocks during the build.

By default the examples are run by ``tests/test_docs.py`` (part of ``pytest``), and the build only
renders them. With ``FLATNR_DOCS_EXECUTE=1 mkdocs build --strict`` each page that has runnable
blocks is also run, in a fresh folder, by ``docs/run_blocks.py`` (the same runner and
convention), and a failing example fails the build.
"""
from __future__ import annotations

import logging
import os
import subprocess
import sys
from pathlib import Path

from mkdocs.exceptions import PluginError

log = logging.getLogger("mkdocs.hooks.execute")
RUNNER = Path(__file__).resolve().parent.parent / "run_blocks.py"


def _enabled() -> bool:
    return os.environ.get("FLATNR_DOCS_EXECUTE", "").strip().lower() in ("1", "true", "yes")


def on_page_markdown(markdown, page, config, files):
    if not _enabled() or page.file.abs_src_path is None or "```" not in markdown:
        return markdown
    proc = subprocess.run([sys.executable, str(RUNNER), page.file.abs_src_path],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise PluginError(f"{page.file.src_uri}: an example failed\n{proc.stderr[-4000:]}")
    log.info("%s: %s", page.file.src_uri, proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "ran")
    return markdown
