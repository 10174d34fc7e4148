"""A content-keyed cache of C builds shared by the tests (and by xdist workers, and by runs).

``build(argv, sources, output)`` runs the compiler command ``argv`` in a fresh folder holding
``sources`` (file name -> a path, a text or bytes) under those names, and keeps the file ``output`` it makes
under ``$FLATNR_CACHE_DIR/cbuild/<key>/``. The key is a SHA-256 of the compiler's identity (its
resolved path, size, mtime and ``--version``; the CPU's flags, for ``-march=native``; the
environment variables gcc reads), the command line and the name and bytes of every source and
header: the same key is the same build, so a later test (or worker, or run) with the same key
gets the same file without compiling. Every file the compiler reads besides the system headers
must be in ``sources`` (the command names them relatively; nothing else is in the folder).

The compiler's diagnostics are kept with the output and returned again, so a test that asserts a
warning-free build still sees the warnings of a cached one. A failed build is never kept. An entry
is written atomically: built in a private ``.tmp-*`` folder inside the cache, then renamed into
place (one rename; when another worker got there first, its entry is used and ours is dropped).
Without a writable cache folder the build happens in a temporary folder, uncached.
"""
from __future__ import annotations

import functools
import hashlib
import os
import pathlib
import shutil
import subprocess
import tempfile
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from flatnr.core import cache

#: environment variables that change what gcc compiles (they are part of the key)
_COMPILER_ENV = ("CPATH", "C_INCLUDE_PATH", "GCC_EXEC_PREFIX", "COMPILER_PATH", "LIBRARY_PATH", "SOURCE_DATE_EPOCH")


@dataclass(frozen=True)
class Built:
    """A build's outcome, shaped like the ``subprocess.CompletedProcess`` of the compiler."""

    path: str | None        # the output file (in the cache), None when the compiler failed
    returncode: int
    stdout: str
    stderr: str
    cached: bool            # True: the file came from the cache (nothing was compiled)


def cache_root() -> pathlib.Path:
    """``cbuild/`` in flatnr's derivation cache folder (tests/conftest.py points FLATNR_CACHE_DIR beside
    pytest's cache)."""
    return cache.cache_dir() / "cbuild"


@functools.lru_cache(maxsize=None)
def _compiler_identity(compiler: str) -> str:
    path = shutil.which(compiler)
    if path is None:
        return f"missing {compiler}"
    real = os.path.realpath(path)
    stat = os.stat(real)
    version = subprocess.run([path, "--version"], capture_output=True, text=True, check=False).stdout
    return f"{real}\n{stat.st_size}\n{stat.st_mtime_ns}\n{version}"


@functools.lru_cache(maxsize=None)
def _machine() -> str:
    try:
        text = pathlib.Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    return next((line for line in text.splitlines() if line.startswith("flags")), "")


def _content(source) -> bytes:
    if isinstance(source, os.PathLike):
        return pathlib.Path(source).read_bytes()
    return source.encode("utf-8") if isinstance(source, str) else bytes(source)


def key(argv: Sequence[str], contents: Mapping[str, bytes]) -> str:
    """The cache key of a build (see the module docstring)."""
    h = hashlib.sha256()
    for part in (_compiler_identity(argv[0]), _machine(),
                 *(f"{v}={os.environ.get(v)}" for v in _COMPILER_ENV), *argv):
        h.update(part.encode("utf-8", "surrogateescape") + b"\0")
    for name in sorted(contents):
        h.update(name.encode("utf-8") + b"\0" + hashlib.sha256(contents[name]).digest())
    return h.hexdigest()[:40]


def _compile(argv, contents, folder: pathlib.Path, output: str) -> subprocess.CompletedProcess:
    for name, data in contents.items():
        (folder / name).write_bytes(data)
    proc = subprocess.run(list(argv), cwd=folder, capture_output=True, text=True, check=False)
    for name in contents:                     # the entry keeps the output and the diagnostics only
        (folder / name).unlink()
    if proc.returncode == 0 and not (folder / output).exists():
        return subprocess.CompletedProcess(proc.args, 1, proc.stdout, proc.stderr + f"\nno {output} was made")
    return proc


def build(argv: Sequence[str], sources: Mapping[str, object], output: str) -> Built:
    """Run ``argv`` (file names relative) beside ``sources`` (name -> a ``pathlib.Path``, a text or
    bytes); the cached ``output`` and the compiler's diagnostics (see the module docstring)."""
    contents = {name: _content(src) for name, src in sources.items()}
    root = cache_root()
    entry = root / key(argv, contents)
    if (entry / output).is_file() and (entry / "stderr").is_file():
        return Built(str(entry / output), 0, (entry / "stdout").read_text(), (entry / "stderr").read_text(), True)
    try:
        root.mkdir(parents=True, exist_ok=True)
        staging = pathlib.Path(tempfile.mkdtemp(prefix=".tmp-", dir=root))
    except OSError:                           # no writable cache: build uncached
        staging, entry = pathlib.Path(tempfile.mkdtemp(prefix="cbuild-")), None
    proc = _compile(argv, contents, staging, output)
    if proc.returncode != 0:
        shutil.rmtree(staging, ignore_errors=True)
        return Built(None, proc.returncode, proc.stdout, proc.stderr, False)
    if entry is None:
        return Built(str(staging / output), 0, proc.stdout, proc.stderr, False)
    (staging / "stdout").write_text(proc.stdout)
    (staging / "stderr").write_text(proc.stderr)
    try:
        os.rename(staging, entry)             # atomic: the whole entry appears at once
    except OSError:                           # another worker made the same entry first: use it
        shutil.rmtree(staging, ignore_errors=True)
        if not (entry / output).is_file():
            raise
    return Built(str(entry / output), 0, proc.stdout, proc.stderr, False)
