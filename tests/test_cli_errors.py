"""The CLI on malformed and hostile model files: exit code 2, a message, never a traceback.

Every file in ``tests/bad_models/`` holds one mistake; ``tests/bad_models/EXPECTED.toml``
maps each file name to a fragment its error message must contain. Validation
fails before any flatness derivation starts, so each run takes milliseconds.
"""
from __future__ import annotations

from conftest import time_limit
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import flatnr
from flatnr.cli import main

TESTS = Path(__file__).resolve().parent
REPO = TESTS.parent
BAD = TESTS / "bad_models"
EXPECTED = tomllib.loads((BAD / "EXPECTED.toml").read_text(encoding="utf-8"))
UNICYCLE = REPO / "models" / "unicycle.toml"
TIME_LIMIT = 2.0

# Files that expose loader bugs: the CLI crashes with a Python traceback instead of exit 2.
KNOWN_BUGS: dict[str, str] = {}  # file name -> reason, for loader bugs not fixed yet
# A handful also run as a separate process through `python -m flatnr.cli`.
SUBPROCESS_FILES = ["attribute_access.toml", "huge_power.toml", "non_utf8.toml", "deep_toml_nesting.toml"]


def bad_files() -> list[str]:
    return sorted(p.name for p in BAD.iterdir() if p.suffix == ".toml" and p.name != "EXPECTED.toml")


def marked(names):
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[n])) if n in KNOWN_BUGS
            else n for n in names]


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


def _spawn(args):
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flatnr.cli", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    return proc, time.perf_counter() - start


# The separate-process runs (each pays an interpreter start and the sympy import, about 1.5 s)
# are started together, a few at a time, the first time a test asks for one.
_PROCESS_RUNS: dict[tuple[str, ...], tuple] = {}


def _process_cases(tmp: Path) -> list[tuple[str, ...]]:
    return ([("check", str(BAD / name)) for name in SUBPROCESS_FILES]
            + [("check", str(tmp / "nope.toml")), ("--version",),
               ("check", "models/unicycle.toml", "--timeout", "-1")])


@pytest.fixture(scope="module")
def process_tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


def run_process(tmp: Path, *args):
    """Result of ``python -m flatnr.cli *args`` as (CompletedProcess, seconds)."""
    if not _PROCESS_RUNS:
        cases = _process_cases(tmp)
        with ThreadPoolExecutor(max_workers=3) as pool:
            _PROCESS_RUNS.update(zip(cases, pool.map(_spawn, cases)))
    return _PROCESS_RUNS[tuple(args)]


# ------------------------------------------------------------------ the bad_models folder

def test_at_least_25_bad_models():
    assert len(bad_files()) >= 25


def test_expected_lists_exactly_the_bad_models():
    assert sorted(EXPECTED) == bad_files()
    assert all(isinstance(v, str) and v for v in EXPECTED.values())


def test_known_bugs_are_bad_models():
    assert set(KNOWN_BUGS) <= set(bad_files())
    assert set(SUBPROCESS_FILES) <= set(bad_files())


@pytest.mark.parametrize("name", marked(bad_files()))
def test_check_bad_model_in_process(capsys, name):
    path = str(BAD / name)
    code, out, err, elapsed = run_in_process(capsys, ["check", path])
    assert code == 2, err
    assert out == ""
    assert path in err
    assert EXPECTED[name] in err
    assert "Traceback" not in out + err
    assert elapsed < time_limit(TIME_LIMIT)


@pytest.mark.parametrize("name", marked(SUBPROCESS_FILES))
def test_check_bad_model_subprocess(process_tmp, name):
    path = str(BAD / name)
    proc, elapsed = run_process(process_tmp, "check", path)
    assert "Traceback" not in proc.stdout + proc.stderr
    assert proc.returncode == 2, proc.stderr[-2000:]
    assert proc.stdout == ""
    assert path in proc.stderr
    assert EXPECTED[name] in proc.stderr
    # a hang guard only: this includes the interpreter start and sympy import, and several
    # processes run at once; the 2 s limit on the check itself is tested in-process above
    assert elapsed < time_limit(10 * TIME_LIMIT)


def test_json_format_errors_also_go_to_stderr(capsys):
    path = str(BAD / "attribute_access.toml")
    code, out, err, _ = run_in_process(capsys, ["check", path, "--format", "json"])
    assert (code, out) == (2, "")
    assert path in err and "no attribute access" in err


def test_several_problems_one_per_line(capsys, tmp_path):
    path = tmp_path / "two.toml"
    path.write_text('name = "m"\n[states]\nx = "a"\n[inputs]\nu = "b"\n[dynamics]\nx = "u.real"\n'
                    '[controller]\nlaw = "pid"\n', encoding="utf-8")
    code, out, err, _ = run_in_process(capsys, ["check", str(path)])
    assert (code, out) == (2, "")
    lines = err.strip().splitlines()
    assert lines[0] == "flatnr check: error:"
    assert len(lines) == 3
    assert all(line.startswith(f"{path}: ") for line in lines[1:])


# ------------------------------------------------------------------ file-level errors

def test_missing_file(capsys, tmp_path):
    path = str(tmp_path / "nope.toml")
    code, out, err, _ = run_in_process(capsys, ["check", path])
    assert (code, out) == (2, "")
    assert path in err and "no such file" in err
    assert "Traceback" not in err


def test_directory(capsys, tmp_path):
    code, out, err, _ = run_in_process(capsys, ["check", str(tmp_path)])
    assert (code, out) == (2, "")
    assert str(tmp_path) in err and "is a directory" in err


def test_file_over_one_megabyte(capsys, tmp_path):
    path = tmp_path / "big.toml"
    path.write_text("# " + "x" * 1_000_001 + "\n", encoding="utf-8")
    code, out, err, elapsed = run_in_process(capsys, ["check", str(path)])
    assert (code, out) == (2, "")
    assert str(path) in err and "limited to 1000000 bytes" in err
    assert elapsed < time_limit(TIME_LIMIT)


def test_missing_file_subprocess(process_tmp):
    path = str(process_tmp / "nope.toml")
    proc, _ = run_process(process_tmp, "check", path)
    assert proc.returncode == 2
    assert path in proc.stderr and "no such file" in proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""


# ------------------------------------------------------------------ options and commands

def test_version(capsys):
    code, out, err, _ = run_in_process(capsys, ["--version"])
    assert code == 0
    assert out.strip() == f"flatnr {flatnr.__version__}"


def test_version_subprocess(process_tmp):
    proc, _ = run_process(process_tmp, "--version")
    assert proc.returncode == 0
    assert proc.stdout.strip() == f"flatnr {flatnr.__version__}"


def test_help(capsys):
    code, out, _, _ = run_in_process(capsys, ["--help"])
    assert code == 0
    assert "usage: flatnr" in out and "check" in out


def test_check_help(capsys):
    code, out, _, _ = run_in_process(capsys, ["check", "--help"])
    assert code == 0
    assert "usage: flatnr check" in out
    assert "--timeout" in out and "--format" in out


def test_no_command_exits_2(capsys):
    code, out, err, _ = run_in_process(capsys, [])
    assert code == 2
    assert "usage: flatnr" in out + err


@pytest.mark.parametrize("value, fragment", [("-1", "must be a positive finite number"),
                                             ("0", "must be a positive finite number"),
                                             ("inf", "must be a positive finite number"),
                                             ("abc", "is not a number")])
def test_bad_timeout_exits_2(capsys, value, fragment):
    code, out, err, elapsed = run_in_process(capsys, ["check", str(UNICYCLE), "--timeout", value])
    assert code == 2
    assert out == ""
    assert "--timeout" in err and fragment in err
    assert "Traceback" not in err
    assert elapsed < time_limit(TIME_LIMIT)


def test_bad_timeout_subprocess(process_tmp):
    proc, _ = run_process(process_tmp, "check", "models/unicycle.toml", "--timeout", "-1")
    assert proc.returncode == 2
    assert "--timeout" in proc.stderr and "positive" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_bad_format_exits_2(capsys):
    code, _, err, _ = run_in_process(capsys, ["check", str(UNICYCLE), "--format", "xml"])
    assert code == 2
    assert "--format" in err


def test_unknown_command_exits_2(capsys):
    code, _, err, _ = run_in_process(capsys, ["chekc", str(UNICYCLE)])
    assert code == 2
    assert "invalid choice" in err


@pytest.mark.parametrize("command", [["report", "--format", "html", "--out", "{out}/r.html"],
                                     ["codegen", "--target", "c", "--out", "{out}/gen"],
                                     ["verify", "--plot", "{out}/v.png"], ["robustness"],
                                     ["sweep", "--alpha", "1:10:2", "--horizon", "0.1:1:2", "--out", "{out}/s.csv"]])
def test_every_writing_command_rejects_every_bad_model(capsys, tmp_path, command):
    """exit 2, the file in the message, no traceback, nothing written, within the time limit."""
    for name in bad_files():
        if name in KNOWN_BUGS:
            continue
        out = tmp_path / name.replace(".", "_")
        out.mkdir()
        path = str(BAD / name)
        args = [command[0], path] + [a.format(out=out) for a in command[1:]]
        code, stdout, err, elapsed = run_in_process(capsys, args)
        assert code == 2, (name, err)
        assert path in err and "Traceback" not in stdout + err, (name, err)
        assert list(out.iterdir()) == [], (name, list(out.iterdir()))
        assert elapsed < time_limit(TIME_LIMIT), (name, elapsed)


@pytest.mark.parametrize("command", [["report"], ["verify"], ["robustness"],
                                     ["codegen", "--target", "c", "--out", "{out}"],
                                     ["sweep", "--alpha", "1:10:2", "--horizon", "0.1:1:2"]])
def test_a_law_some_command_cannot_run_is_refused_at_load_time_by_every_command(capsys, tmp_path, command):
    """koopman runs in verify and robustness only (flatnr.core.lawnames): no model file may name it, even
    for those two, so that a file's law works in every command that takes it."""
    path = str(BAD / "koopman_law.toml")
    code, stdout, err, _ = run_in_process(capsys, [command[0], path] + [a.format(out=tmp_path) for a in command[1:]])
    assert (code, stdout) == (2, "")
    assert f"{path}: controller.law (line 13): the koopman law cannot be named in a model file" in err
    assert "choose one of dnrc, snrc, predictor, predictor_ff" in err and "Traceback" not in err
