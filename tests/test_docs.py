"""The documentation: every example runs, every quoted message is the code's, the site builds.

The convention for code blocks in ``docs/**/*.md`` and ``README.md`` (the full text is the
docstring of ``docs/run_blocks.py``, which runs them):

* every fenced block marked ```` ```bash ```` or ```` ```python ```` runs, in page order, in a
  fresh temporary folder that holds a copy of ``models/``; the ``python`` blocks of one page
  share one namespace, like the cells of a notebook; a page fails at its first failing block;
* an HTML comment on the line before the opening fence changes that:
  ``<!-- docs-test: skip -->`` (shown, not run), ``<!-- docs-test: exit=N -->`` (the bash block
  must exit with N), ``<!-- docs-test: file=NAME -->`` (the block's text is written to NAME),
  ``<!-- docs-test: output -->`` before a ```` ```text ```` block (the previous block's output
  must contain these lines in order; ``...`` matches any text);
* installing and running the test suite are CI's job (``.ci/run``), so in a bash block a line
  ``pip install ...`` or ``pytest ...`` is not run, and a leading ``pip install ... &&`` is
  dropped from a line whose rest runs. That is how README.md's two commands are treated:
  ``pip install -e '.[dev]' && flatnr report models/unicycle.toml`` runs the report, ``pytest``
  is skipped. Indented (four-space) code in the README is not a fenced block and is not run.

Also here: the message table of ``docs/model-format.md`` against ``load_model`` on
``tests/bad_models/``, the CLI page against the argument parser, the runner's own failure
modes, and ``mkdocs build --strict`` (run by ``.ci/run`` after the suite with ``FLATNR_DOCS_BUILD=1``,
which installs the ``docs`` extra first, ``pip install -e '.[docs]'``; skipped otherwise). The tutorials
and the build are ``slow``.
"""
from __future__ import annotations

import argparse
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
DOCS = REPO / "docs"
RUNNER = DOCS / "run_blocks.py"

spec = importlib.util.spec_from_file_location("flatnr_docs_run_blocks", RUNNER)
run_blocks = importlib.util.module_from_spec(spec)
sys.modules[spec.name] = run_blocks
spec.loader.exec_module(run_blocks)


def _pages() -> list[Path]:
    return sorted(p for p in DOCS.rglob("*.md") if run_blocks.runnable(p))


def _param(page: Path):
    rel = page.relative_to(REPO).as_posix()
    marks = [pytest.mark.slow] if rel.startswith("docs/tutorials/") else []
    return pytest.param(page, id=rel, marks=marks)


PAGE_SECONDS = 1200


def _run_page(page: Path, workdir: Path) -> None:
    proc = subprocess.run([sys.executable, str(RUNNER), str(page), "--workdir", str(workdir)],
                          cwd=REPO, capture_output=True, text=True, timeout=PAGE_SECONDS)
    if proc.returncode != 0:
        pytest.fail(f"{page.relative_to(REPO)}: an example failed\n{proc.stderr[-6000:]}\n"
                    f"--- runner output (tail):\n{proc.stdout[-3000:]}", pytrace=False)


# --- the pages' examples -----------------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("page", [_param(p) for p in _pages()])
def test_page_examples_run(page, tmp_path):
    _run_page(page, tmp_path)


@pytest.mark.slow
def test_readme_examples_run(tmp_path):
    readme = REPO / "README.md"
    found = [b for b in run_blocks.blocks(readme.read_text(encoding="utf-8"))
             if b.language in run_blocks.RUN_LANGUAGES]
    if not found:
        pytest.skip("README.md has no fenced ```bash or ```python block (its code is indented, so "
                    "nothing there is run)")
    _run_page(readme, tmp_path)


# --- the model file format page ------------------------------------------------------------------

_ROW = re.compile(r"^\| (?P<mistake>[^|]+?) \| `(?P<file>[A-Za-z0-9_]+\.toml)` \| (?P<messages>.+) \|$")


def _messages(cell: str) -> list[str]:
    out = []
    for part in cell.split("<br>"):
        part = part.strip()
        if part.startswith("``"):
            part = part[2:-2].strip()
        else:
            part = part.strip("`")
        out.append(part.replace("\\|", "|"))
    return out


def _message_rows() -> list[tuple[str, str, list[str]]]:
    text = (DOCS / "model-format.md").read_text(encoding="utf-8")
    return [(m["file"], m["mistake"], _messages(m["messages"]))
            for m in map(_ROW.match, text.splitlines()) if m]


def test_model_format_quotes_bad_model_messages_exactly():
    from flatnr.core.errors import ModelError
    from flatnr.core.loader import load_model

    rows = _message_rows()
    assert len(rows) >= 40, "the message table of docs/model-format.md was not found"
    wrong = []
    for name, mistake, messages in rows:
        path = REPO / "tests" / "bad_models" / name
        assert path.is_file(), f"docs/model-format.md quotes tests/bad_models/{name}, which does not exist"
        try:
            load_model(path)
        except ModelError as exc:
            actual = [str(p).replace(str(path), name, 1) for p in exc.problems]
        else:
            actual = ["(loads without error)"]
        expected = [f"{name}: {m}" for m in messages]
        if expected != actual:
            wrong.append(f"{name} ({mistake}):\n  docs: {expected}\n  code: {actual}")
    assert not wrong, "docs/model-format.md quotes messages the loader no longer prints:\n" + "\n".join(wrong)


# --- the CLI page ----------------------------------------------------------------------------

def test_cli_page_covers_every_command_and_option():
    spec = importlib.util.spec_from_file_location("flatnr_docs_gen_cli", DOCS / "gen_cli.py")
    gen_cli = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen_cli)
    from flatnr.cli import build_parser

    text = gen_cli.render(build_parser())

    def walk(parser, prog):
        yield parser, prog
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for name, sub in action.choices.items():
                    yield from walk(sub, f"{prog} {name}")

    for parser, prog in walk(build_parser(), "flatnr"):
        assert f"`{prog}`" in text, f"no section for {prog}"
        for action in parser._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"<code>{option}" in text or f"<code>-{option.lstrip('-')}" in text, \
                        f"{prog} {option} is missing from the CLI page"


# --- the runner ------------------------------------------------------------------------------

def _page(tmp_path: Path, text: str) -> Path:
    page = tmp_path / "page.md"
    page.write_text(text, encoding="utf-8")
    return page


def test_runner_fails_on_a_failing_block(tmp_path):
    page = _page(tmp_path, "```bash\necho one\nfalse\necho never\n```\n")
    with pytest.raises(run_blocks.BlockFailure, match=r"page.md:1: bash block exited with 1"):
        run_blocks.run_page(page, tmp_path / "work")


def test_runner_fails_on_a_python_exception_and_shares_the_namespace(tmp_path):
    page = _page(tmp_path, "```python\nx = 2\n```\n\n```python\nassert x == 2\nraise ValueError('boom')\n```\n")
    with pytest.raises(run_blocks.BlockFailure, match=r"page.md:5: python block raised ValueError: boom"):
        run_blocks.run_page(page, tmp_path / "work")


def test_runner_checks_outputs_exit_codes_files_and_skips(tmp_path):
    page = _page(tmp_path, "\n".join([
        "<!-- docs-test: file=data.txt -->", "```text", "hello", "```",
        "<!-- docs-test: skip -->", "```bash", "false", "```",
        "<!-- docs-test: exit=3 -->", "```bash", "cat data.txt; echo took 1.5 s; exit 3", "```",
        "<!-- docs-test: output -->", "```text", "hello", "took ... s", "```", ""]))
    done = run_blocks.run_page(page, tmp_path / "work")
    assert [b.line for b, _ in done] == [10]
    bad = _page(tmp_path, "```bash\necho hello\n```\n<!-- docs-test: output -->\n```text\nbye\n```\n")
    with pytest.raises(run_blocks.BlockFailure, match="expected output line not found"):
        run_blocks.run_page(bad, tmp_path / "work2")


def test_runner_leaves_installation_and_the_test_suite_to_ci():
    code = "pip install -e '.[dev]' && flatnr report models/unicycle.toml\npytest\npytest -m 'not slow'\necho ok\n"
    kept = [line for line in run_blocks.bash_commands(code).splitlines() if not line.startswith("#")]
    assert kept == ["flatnr report models/unicycle.toml", "echo ok"]


# --- the site --------------------------------------------------------------------------------

_DOCS_EXTRA = ("mkdocs", "mkdocstrings", "mkdocstrings_handlers.python", "pymdownx", "latex2mathml")


#: the site build (about 13 s) is the step of ``.ci/run`` that follows the suite and installs the docs
#: extra; the suite itself runs it only when asked to: ``FLATNR_DOCS_BUILD=1 pytest tests/test_docs.py -k mkdocs``
#: (then a missing docs extra is a failure, not a skip)
DOCS_BUILD = os.environ.get("FLATNR_DOCS_BUILD", "").strip().lower() in ("1", "true", "yes")


@pytest.mark.slow
@pytest.mark.skipif(not DOCS_BUILD, reason="the site build is .ci/run's step after the suite; "
                    "FLATNR_DOCS_BUILD=1 runs it here")
def test_mkdocs_build_strict(tmp_path):
    missing = [name for name in _DOCS_EXTRA if importlib.util.find_spec(name.split(".")[0]) is None
               or importlib.util.find_spec(name) is None]
    if missing:     # asked for (FLATNR_DOCS_BUILD=1, as .ci/run does): a missing extra fails, it never skips
        pytest.fail(f"the docs extra is not installed ({', '.join(missing)} missing): pip install -e '.[docs]'")
    site = tmp_path / "site"
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
                          cwd=REPO, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
    for page in ("index.html", "cli.html", "theory.html", "model-format.html", "api/core.html",
                 "tutorials/report-to-c.html"):
        assert (site / page).is_file(), f"{page} was not built"
    cli = (site / "cli.html").read_text(encoding="utf-8")
    assert "flatnr sweep" in cli and "--executor" in cli
    theory = (site / "theory.html").read_text(encoding="utf-8")
    assert "<math" in theory and 'class="arithmatex"' not in theory
    assert "cdnjs" not in (site / "index.html").read_text(encoding="utf-8")
