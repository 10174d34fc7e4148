"""A mkdocs hook: every module of a layer on that layer's API page, found when the site is built.

An API page (``docs/api/<layer>.md``) holds a hand-written introduction and the marker line
``<!-- api-modules: flatnr.<layer> -->``. The hook replaces the marker with one mkdocstrings
directive (``::: flatnr.<layer>.<module>``) per public module of the package folder, in
alphabetical order, so a module added to the package appears in the reference without an
edit here. Modules are listed from the file system, not imported.
"""
from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
_MARKER = re.compile(r"^<!-- api-modules: (?P<package>flatnr(?:\.[a-z_]+)*) -->$", re.M)


def modules(package: str) -> list[str]:
    """The public modules of ``package`` (``flatnr.core`` -> ``flatnr.core.cache``, ...)."""
    folder = ROOT.joinpath(*package.split("."))
    if not (folder / "__init__.py").is_file():
        raise ValueError(f"{package} is not a package folder ({folder})")
    return [f"{package}.{path.stem}" for path in sorted(folder.glob("*.py"))
            if not path.stem.startswith("_")]


def expand(markdown: str) -> str:
    def directives(match: re.Match) -> str:
        return "\n\n".join(f"::: {name}" for name in modules(match.group("package")))
    return _MARKER.sub(directives, markdown)


def on_page_markdown(markdown, page, config, files):
    return expand(markdown) if "<!-- api-modules:" in markdown else markdown
