"""The package's structure: layers, no cycles, no private names across modules, lazy start-up.

The layer order and the acyclicity of every package are import-linter contracts
(``[tool.importlinter]`` in pyproject.toml, run by ``lint-imports`` in .ci/run);
what import-linter cannot express is checked here on the source itself.
"""
import ast
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "flatnr"


def _module_name(path: pathlib.Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: pathlib.Path):
    """(line, imported module, name) for every ``from ... import name`` in the file, at any depth."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                yield node.lineno, module, alias.name


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_no_private_name_crosses_a_module():
    offenders = []
    for path in MODULES:
        for line, module, name in _imports(path):
            if module.startswith("flatnr") and name.startswith("_") and not name.startswith("__"):
                offenders.append(f"{path.relative_to(ROOT)}:{line}: from {module} import {name}")
    assert not offenders, "\n".join(offenders)


def test_no_relative_imports_outside_a_package():
    # every import of flatnr's own modules is absolute, so that a module moved between layers
    # cannot silently change what it imports
    rel = [f"{p.relative_to(ROOT)}:{n.lineno}" for p in MODULES for n in ast.walk(ast.parse(p.read_text()))
           if isinstance(n, ast.ImportFrom) and n.level]
    assert not rel, rel


def test_the_private_name_check_can_fail(tmp_path):
    bad = tmp_path / "flatnr" / "x.py"
    bad.parent.mkdir()
    bad.write_text("def f():\n    from flatnr.control.laws import _secret\n")
    global ROOT
    saved, ROOT = ROOT, tmp_path
    try:
        found = [name for _, _, name in _imports(bad)]
    finally:
        ROOT = saved
    assert found == ["_secret"]


def test_import_contracts_hold():
    lint = pathlib.Path(sys.executable).with_name("lint-imports")
    if not lint.exists():
        pytest.skip("import-linter is not installed (pip install -e '.[dev]')")
    run = subprocess.run([str(lint), "--no-cache"], cwd=ROOT, capture_output=True, text=True)
    assert run.returncode == 0, run.stdout[-3000:]


def test_cli_help_does_not_import_the_heavy_libraries():
    code = ("import sys, flatnr.cli\n"
            "try:\n    flatnr.cli.main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print(sorted(m for m in ('sympy', 'casadi', 'scipy', 'matplotlib', 'numpy') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert out.stdout.strip().splitlines()[-1] == "[]", out.stdout + out.stderr
