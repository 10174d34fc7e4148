"""Run the fenced code blocks of a Markdown page in order, as a reader following it would.

Used by ``tests/test_docs.py`` (every page of ``docs/`` and ``README.md``), by the build when
``FLATNR_DOCS_EXECUTE=1`` (``docs/hooks/execute.py``) and by hand::

    python docs/run_blocks.py docs/tutorials/first-model.md [--workdir DIR]

The convention
--------------
* Fenced blocks marked ``bash`` or ``python`` run, in page order, in one fresh folder per
  page that holds a copy of the repository's ``models/`` folder. ``bash`` blocks run with
  ``bash -euo pipefail``; the ``python`` blocks of a page share one interpreter and one
  namespace (as the cells of a notebook do). ``flatnr`` and ``python`` are the ones of the
  interpreter that runs this script. Every other fence (``toml``, ``c``, ``text``, ...) is
  only shown.
* A directive is an HTML comment on the line right before an opening fence (invisible on
  the site); several may be combined, separated by spaces:

  ``<!-- docs-test: skip -->``
      the block is shown, not run;
  ``<!-- docs-test: exit=N -->``
      the (bash) block must exit with status N instead of 0;
  ``<!-- docs-test: file=NAME -->``
      the block's text is written to the file NAME (any fence language) and not run;
  ``<!-- docs-test: output -->``
      on a ``text`` block right after a run block: that block's output (stdout and stderr
      of a bash block, interleaved as on a terminal; what a python block prints) must
      contain these lines in this order, compared without leading and trailing blanks;
      ``...`` inside a line matches any text;
  ``<!-- docs-test: timeout=S -->``
      seconds the block may take (default 300).
* Installation and the test suite are CI's job (``.ci/run``), not the docs': in a bash block
  a line ``pip install ...`` or ``pytest ...`` is dropped, and a leading
  ``pip install ... &&`` is removed from a line (the rest of the line runs).
"""
from __future__ import annotations

import argparse
import contextlib
import io
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import traceback
from dataclasses import dataclass, field
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
RUN_LANGUAGES = ("bash", "python")
DEFAULT_TIMEOUT = 300.0

_FENCE = re.compile(r"^(?P<indent>[ ]{0,3})(?P<fence>`{3,}|~{3,})\s*(?P<info>[^`]*)$")
_DIRECTIVE = re.compile(r"^\s*<!--\s*docs-test:\s*(?P<body>.*?)\s*-->\s*$")


class BlockFailure(AssertionError):
    """A block failed: the message names the page, the line and what happened."""


@dataclass
class Block:
    """One fenced block: its language, text, 1-based line of the opening fence and directives."""

    language: str
    code: str
    line: int
    directives: dict[str, str] = field(default_factory=dict)

    @property
    def runs(self) -> bool:
        return self.language in RUN_LANGUAGES and "skip" not in self.directives and "file" not in self.directives


def parse_directives(text: str) -> dict[str, str]:
    out = {}
    for word in text.split():
        key, _, value = word.partition("=")
        if key not in ("skip", "exit", "file", "output", "timeout"):
            raise ValueError(f"unknown docs-test directive {word!r}")
        out[key] = value
    return out


def blocks(markdown: str) -> list[Block]:
    """The fenced blocks of ``markdown`` (CommonMark fences; indented blocks are not collected)."""
    lines = markdown.splitlines()
    out: list[Block] = []
    i = 0
    while i < len(lines):
        m = _FENCE.match(lines[i])
        if not m:
            i += 1
            continue
        fence, indent = m.group("fence"), len(m.group("indent"))
        info = m.group("info").strip()
        language = info.split()[0].lstrip(".").lower() if info else ""
        language = language.strip("{}")
        directives: dict[str, str] = {}
        if i > 0:
            d = _DIRECTIVE.match(lines[i - 1])
            if d:
                directives = parse_directives(d.group("body"))
        body = []
        j = i + 1
        while j < len(lines):
            close = lines[j].strip()
            if close.startswith(fence[0] * len(fence)) and set(close) == {fence[0]}:
                break
            text = lines[j]
            body.append(text[indent:] if text[:indent].strip() == "" else text.lstrip())
            j += 1
        out.append(Block(language, "\n".join(body) + "\n", i + 1, directives))
        i = j + 1
    return out


def bash_commands(code: str) -> str:
    """The bash text to run: installation and test-suite lines dropped (see the module docstring)."""
    kept = []
    for line in code.splitlines():
        stripped = line.strip()
        m = re.match(r"^(python -m )?pip install [^&;|]*&&\s*(?P<rest>.*)$", stripped)
        if m:
            kept.append(m.group("rest"))
        elif re.match(r"^((python -m )?pip install|pytest)(\s|$)", stripped):
            kept.append(f"# (not run by the docs tests) {stripped}")
        else:
            kept.append(line)
    return "\n".join(kept) + "\n"


def match_output(expected: str, actual: str) -> str | None:
    """None when every non-blank line of ``expected`` matches a line of ``actual`` in order."""
    want = [w.strip() for w in expected.splitlines() if w.strip()]
    have = [h.strip() for h in actual.splitlines()]
    k = 0
    for w in want:
        pattern = re.compile(".*".join(re.escape(part) for part in w.split("...")))
        while k < len(have) and not pattern.fullmatch(have[k]):
            k += 1
        if k == len(have):
            return f"expected output line not found (in order): {w!r}"
        k += 1
    return None


class _Tee(io.TextIOBase):
    """Writes to the real stream and keeps a copy."""

    def __init__(self, stream):
        self.stream, self.copy = stream, io.StringIO()

    def write(self, text):
        self.stream.write(text)
        self.copy.write(text)
        return len(text)

    def flush(self):
        self.stream.flush()


def environment() -> dict[str, str]:
    """The blocks' environment: this interpreter's ``bin`` first on PATH, a headless plot backend."""
    env = dict(os.environ)
    bindir = str(Path(sys.executable).parent)
    env["PATH"] = bindir + os.pathsep + env.get("PATH", "")
    env.setdefault("MPLBACKEND", "Agg")
    env["PYTHONUNBUFFERED"] = "1"
    return env


def prepare(workdir: Path) -> None:
    """A reader's folder: a copy of the bundled models."""
    workdir.mkdir(parents=True, exist_ok=True)
    if not (workdir / "models").exists():
        shutil.copytree(REPO / "models", workdir / "models")


def run_page(page: str | os.PathLike, workdir: str | os.PathLike, log=None) -> list[tuple[Block, float]]:
    """Run every runnable block of ``page`` in ``workdir`` (prepared with :func:`prepare`).

    Returns the blocks run with their seconds; raises :class:`BlockFailure` at the first block
    that fails (non-zero or unexpected exit, exception, output mismatch, time-out).
    """
    page = Path(page).resolve()
    workdir = Path(workdir).resolve()
    prepare(workdir)
    log = log or sys.stdout
    env = environment()
    namespace: dict = {"__name__": "__main__"}
    done: list[tuple[Block, float]] = []
    previous_output: str | None = None
    name = os.path.relpath(page, REPO) if page.resolve().is_relative_to(REPO) else str(page)
    old_cwd = os.getcwd()
    os.chdir(workdir)
    old_env = dict(os.environ)
    os.environ.update(env)
    try:
        for block in blocks(page.read_text(encoding="utf-8")):
            where = f"{name}:{block.line}"
            d = block.directives
            if "output" in d:
                if previous_output is None:
                    raise BlockFailure(f"{where}: an output block must follow a block that runs")
                problem = match_output(block.code, previous_output)
                if problem:
                    raise BlockFailure(f"{where}: {problem}\n--- the block printed:\n{previous_output}")
                continue
            if "file" in d:
                target = workdir / d["file"]
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_text(block.code, encoding="utf-8")
                print(f"[{where}] wrote {d['file']}", file=log)
                continue
            if not block.runs:
                continue
            timeout = float(d.get("timeout") or DEFAULT_TIMEOUT)
            print(f"[{where}] {block.language}", file=log)
            start = time.perf_counter()
            if block.language == "bash":
                want = int(d.get("exit") or 0)
                try:
                    proc = subprocess.run(["bash", "-euo", "pipefail", "-c", bash_commands(block.code)],
                                          cwd=workdir, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                          text=True, timeout=timeout)
                except subprocess.TimeoutExpired:
                    raise BlockFailure(f"{where}: did not finish within {timeout:g} s") from None
                previous_output = proc.stdout
                log.write(previous_output)
                if proc.returncode != want:
                    raise BlockFailure(f"{where}: bash block exited with {proc.returncode}, expected {want}\n"
                                       f"{block.code}--- output:\n{previous_output}")
            else:
                if "exit" in d:
                    raise BlockFailure(f"{where}: exit=N is for bash blocks")
                out, err = _Tee(sys.stdout), _Tee(sys.stderr)
                try:
                    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                        exec(compile(block.code, where, "exec"), namespace)  # noqa: S102 - our own docs
                except BaseException as exc:  # noqa: BLE001 - report any failure of the block
                    raise BlockFailure(f"{where}: python block raised {type(exc).__name__}: {exc}\n"
                                       + "".join(traceback.format_exception(exc)[-6:])) from None
                previous_output = out.copy.getvalue() + err.copy.getvalue()
            seconds = time.perf_counter() - start
            if seconds > timeout:
                raise BlockFailure(f"{where}: took {seconds:.1f} s, more than {timeout:g} s")
            done.append((block, seconds))
    finally:
        os.chdir(old_cwd)
        os.environ.clear()
        os.environ.update(old_env)
    return done


def runnable(page: str | os.PathLike) -> bool:
    """True when ``page`` has a block that runs or writes a file."""
    return any(b.runs or "file" in b.directives for b in blocks(Path(page).read_text(encoding="utf-8")))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run the bash/python code blocks of Markdown pages.")
    parser.add_argument("pages", nargs="+", help="Markdown files")
    parser.add_argument("--workdir", help="folder to run in (default: a fresh temporary folder per page)")
    args = parser.parse_args(argv)
    for page in args.pages:
        with contextlib.ExitStack() as stack:
            workdir = args.workdir or stack.enter_context(tempfile.TemporaryDirectory(prefix="flatnr-docs-"))
            start = time.perf_counter()
            try:
                done = run_page(page, workdir)
            except BlockFailure as exc:
                print(f"FAILED {exc}", file=sys.stderr)
                return 1
            print(f"ok {page}: {len(done)} blocks in {time.perf_counter() - start:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
