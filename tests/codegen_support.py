"""What the code-generation tests share: paths, the strict flags, a loader for generated modules and
the compiler helpers. The session fixtures ``generated`` and ``c_build`` built on them are in
conftest.py, so that every codegen test file on a worker shares one generation and one build."""
import importlib.util
import itertools
import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
BUNDLED = sorted(p.stem for p in MODELS.glob("*.toml"))
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
STANDARD_HEADERS = {"math.h", "string.h", "stdio.h"}
CODEGEN = ROOT / "codegen"
GCC = shutil.which("gcc")
MAKE = shutil.which("make")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc is not installed")
_counter = itertools.count()


def load_module(directory: Path, name: str):
    """Import a generated module by path under a unique name (instances of one module stay apart)."""
    path = directory / f"{name}_controller.py"
    spec = importlib.util.spec_from_file_location(f"_gen_{name}_{next(_counter)}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def run_gcc(args, cwd):
    """gcc with ``args`` in ``cwd``: it must succeed without a diagnostic."""
    proc = subprocess.run([GCC, *map(str, args)], check=False, cwd=cwd, capture_output=True, text=True)
    assert proc.returncode == 0, f"gcc {' '.join(map(str, args))}\n{proc.stderr}"
    assert proc.stderr == "", proc.stderr
