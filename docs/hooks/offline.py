"""A mkdocs hook: the site needs nothing from a CDN.

* Math: ``pymdownx.arithmatex`` (generic mode) protects ``$...$`` and ``$$...$$`` from
  Markdown; this hook turns each protected formula into MathML with ``latex2mathml`` at
  build time, which browsers render natively (no MathJax, no KaTeX, no network). A formula
  latex2mathml cannot convert is a warning, so ``mkdocs build --strict`` fails on it.
  Without latex2mathml installed the formulas stay as LaTeX text (and a warning says so).
* Code: the built-in theme's highlight.js comes from a CDN and is switched off in
  ``mkdocs.yml``; Pygments highlights at build time and this hook writes its stylesheet as
  ``css/pygments.css``.
"""
from __future__ import annotations

import html
import logging
import re

log = logging.getLogger("mkdocs.hooks.offline")

_INLINE = re.compile(r'<span class="arithmatex">\\\((?P<tex>.*?)\\\)</span>', re.S)
_BLOCK = re.compile(r'<div class="arithmatex">\\\[(?P<tex>.*?)\\\]</div>', re.S)
_BLOCK_ENV = re.compile(r'<div class="arithmatex">(?P<tex>\\begin\{(?P<env>[a-z*]+)\}.*?\\end\{(?P=env)\})</div>', re.S)

try:
    from latex2mathml.converter import convert as _convert
except ImportError:  # pragma: no cover - the docs extra installs it
    _convert = None


def to_mathml(tex: str, display: bool) -> str:
    """MathML of a LaTeX formula (``display``: a block formula)."""
    return _convert(tex, display="block" if display else "inline")


def _replace(page_name: str, display: bool):
    def replace(match: re.Match) -> str:
        tex = html.unescape(match.group("tex")).strip()
        try:
            mathml = to_mathml(tex, display)
        except Exception as exc:  # noqa: BLE001 - latex2mathml raises many types
            log.warning("%s: cannot convert the formula %r to MathML: %s", page_name, tex[:80], exc)
            return match.group(0)
        cls = "math-block" if display else "math-inline"
        return f'<span class="{cls}" title="{html.escape(tex)}">{mathml}</span>' if not display else \
            f'<div class="{cls}">{mathml}</div>'
    return replace


_WARNED: list[bool] = []


def on_page_content(html_text, page, config, files):
    if 'class="arithmatex"' not in html_text:
        return html_text
    if _convert is None:
        if not _WARNED:
            log.warning("latex2mathml is not installed (pip install -e '.[docs]'): math stays LaTeX text")
            _WARNED.append(True)
        return html_text
    name = page.file.src_uri
    html_text = _BLOCK_ENV.sub(_replace(name, True), html_text)
    html_text = _BLOCK.sub(_replace(name, True), html_text)
    html_text = _INLINE.sub(_replace(name, False), html_text)
    if 'class="arithmatex"' in html_text:
        log.warning("%s: a formula was left unconverted (check its $ delimiters)", name)
    return html_text


def on_files(files, config):
    """Add ``css/pygments.css`` (the Pygments style of the code blocks)."""
    from mkdocs.structure.files import File
    from pygments.formatters import HtmlFormatter

    css = HtmlFormatter(style="friendly").get_style_defs(".highlight")
    path = "css/pygments.css"
    existing = files.get_file_from_path(path)
    if existing is not None:
        files.remove(existing)
    files.append(File.generated(config, path, content=css))
    return files
