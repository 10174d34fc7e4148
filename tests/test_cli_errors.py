"""The CLI on malformed and hostile input: the documented exit code, a message, never a traceback.

Every file in ``tests/bad_models/`` holds one mistake; ``tests/bad_models/EXPECTED.toml``
maps each file name to a fragment its error message must contain: a string (every command
that reads a model refuses the file at load time, exit 2) or a table
``{ message = "...", exit = 2, command = ["report", ...] }`` (only the listed commands are
checked: a cap or a problem that only their work meets; without ``command`` every command).
The generated files come from tests/make_bad_models.py.  Load-time validation fails before
any flatness derivation starts, so each of those runs takes milliseconds.  Below: the options,
the exit codes 3 and 4, the command-line caps and --timeout, and model files the hostile campaign
found.  Every case runs in-process through ``flatnr.cli.main``; a few run once more as a separate
process (the exit status a shell sees, no traceback on a real stderr).  The file-system cases
(FIFOs, folders, /proc, read-only and missing folders) are in tests/test_cli_errors_files.py.
"""
from __future__ import annotations

from conftest import time_limit
import errno
import os
import re
import subprocess
import sys
import time
import tomllib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest

import flatnr
from cli_run import BAD, DOUBLE_INTEGRATOR, REPO, TESTS, TIME_LIMIT, UNICYCLE, run_in_process

EXPECTED_RAW = tomllib.loads((BAD / "EXPECTED.toml").read_text(encoding="utf-8"))
#: the commands that read a model file
MODEL_COMMANDS = ("check", "report", "codegen", "verify", "sweep", "robustness")


def _entry(value) -> tuple[str, int, tuple[str, ...] | None]:
    """(fragment, exit code, commands or None for every command) of one EXPECTED.toml entry."""
    if isinstance(value, str):
        return value, 2, None
    command = value.get("command")
    return value["message"], int(value.get("exit", 2)), (None if command is None else
                                                        tuple([command] if isinstance(command, str) else command))


ENTRIES = {name: _entry(value) for name, value in EXPECTED_RAW.items()}
EXPECTED = {name: entry[0] for name, entry in ENTRIES.items()}

# Files that expose loader bugs: the CLI crashes with a Python traceback instead of exit 2.
KNOWN_BUGS: dict[str, str] = {}  # file name -> reason, for loader bugs not fixed yet
# Three also run as a separate process through `python -m flatnr.cli` (about 1.5 s each: an interpreter
# start and the sympy import): a refusal's exit status 2 as a shell sees it, a message with bytes that are not
# UTF-8 written to a real stderr, and a deep TOML nesting under a fresh interpreter's recursion limit.  The
# other files' refusals take the same path to the exit status; they are checked in-process only.
SUBPROCESS_FILES = ["attribute_access.toml", "non_utf8.toml", "deep_toml_nesting.toml"]


def bad_files() -> list[str]:
    return sorted(p.name for p in BAD.iterdir() if p.suffix == ".toml" and p.name != "EXPECTED.toml")


def marked(names):
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=KNOWN_BUGS[n])) if n in KNOWN_BUGS
            else n for n in names]


def _spawn(args):
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "flatnr.cli", *args], capture_output=True, text=True,
                          cwd=REPO, timeout=60)
    return proc, time.perf_counter() - start


# The separate-process runs (each pays an interpreter start and the sympy import, about 1.5 s)
# are started together, a few at a time, the first time a test asks for one.
_PROCESS_RUNS: dict[tuple[str, ...], tuple] = {}


def _process_cases(tmp: Path) -> list[tuple[str, ...]]:
    """One process per concern: exit 2 (the bad models), 0 (--version), 2 without blocking on a FIFO, 3 (the
    environment); the other spellings of each (a missing file, a bad --timeout, a FIFO as --out or --reference)
    take the same path to the exit status and are checked in-process, here and in test_cli_errors_files.py."""
    return ([("check", str(BAD / name)) for name in SUBPROCESS_FILES]
            + [("--version",), ("check", str(tmp / "fifo.toml")),
               ("verify", str(DOUBLE_INTEGRATOR), "--plot", str(tmp / "missing" / "v.png"))])


def _make_fifos(tmp: Path) -> None:
    if not (tmp / "fifo.toml").exists():
        os.mkfifo(tmp / "fifo.toml")


@pytest.fixture(scope="module")
def process_tmp(tmp_path_factory):
    return tmp_path_factory.mktemp("cli")


def run_process(tmp: Path, *args):
    """Result of ``python -m flatnr.cli *args`` as (CompletedProcess, seconds)."""
    if not _PROCESS_RUNS:
        _make_fifos(tmp)
        cases = _process_cases(tmp)
        with ThreadPoolExecutor(max_workers=3) as pool:
            _PROCESS_RUNS.update(zip(cases, pool.map(_spawn, cases)))
    return _PROCESS_RUNS[tuple(args)]


# ------------------------------------------------------------------ the bad_models folder

def test_at_least_150_bad_models():
    assert len(bad_files()) >= 150


def test_expected_lists_exactly_the_bad_models():
    assert sorted(EXPECTED) == bad_files()
    for name, (fragment, code, commands) in ENTRIES.items():
        assert isinstance(fragment, str) and fragment, name
        assert code in (1, 2, 3), name
        assert commands is None or (commands and set(commands) <= set(MODEL_COMMANDS)), name


def test_the_generator_reproduces_the_generated_files():
    """tests/make_bad_models.py wrote the generated files: they are what it writes now."""
    import importlib.util
    spec = importlib.util.spec_from_file_location("make_bad_models", TESTS / "make_bad_models.py")
    gen = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(gen)
    for name, content, fragment, code, command in gen.CASES:
        data = content if isinstance(content, bytes) else content.encode("utf-8")
        assert (BAD / name).read_bytes() == data, name
        assert ENTRIES[name] == (fragment, code, None if command is None else tuple(command)), name


def applies(name: str, command: str) -> bool:
    commands = ENTRIES[name][2]
    return commands is None or command in commands


def test_known_bugs_are_bad_models():
    assert set(KNOWN_BUGS) <= set(bad_files())
    assert set(SUBPROCESS_FILES) <= set(bad_files())


@pytest.mark.parametrize("name", marked([n for n in bad_files() if applies(n, "check")]))
def test_check_bad_model_in_process(capsys, name):
    path = str(BAD / name)
    fragment, expected, commands = ENTRIES[name]
    code, out, err, elapsed = run_in_process(capsys, ["check", path])
    assert code == expected, err
    assert out == ""
    assert path in err
    assert fragment in err
    assert "Traceback" not in out + err
    assert elapsed < time_limit(TIME_LIMIT if commands is None else 5 * TIME_LIMIT)


@pytest.mark.slow  # separate processes; the same files are checked in-process above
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


# ------------------------------------------------------------------ options and commands

def test_version(capsys):
    code, out, err, _ = run_in_process(capsys, ["--version"])
    assert code == 0
    assert out.strip() == f"flatnr {flatnr.__version__}"


@pytest.mark.slow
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


@pytest.mark.parametrize("argv", [[], ["--debug"], ["--no-cache"]])
def test_no_command_exits_2_with_a_message(capsys, argv):
    code, out, err, _ = run_in_process(capsys, argv)
    assert code == 2
    assert "usage: flatnr" in out + err
    assert "error: no command given" in err          # a refusal names its cause on stderr (campaign class 10)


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
    """The expected exit code and fragment, the file in the message, no traceback, nothing written,
    within the time limit (load-time refusals: milliseconds)."""
    checked = 0
    for name in bad_files():
        if name in KNOWN_BUGS or not applies(name, command[0]):
            continue
        fragment, expected, commands = ENTRIES[name]
        out = tmp_path / name.replace(".", "_")
        out.mkdir()
        path = str(BAD / name)
        args = [command[0], path] + [a.format(out=out) for a in command[1:]]
        code, stdout, err, elapsed = run_in_process(capsys, args)
        assert code == expected, (name, err)
        assert fragment in err, (name, err)
        assert path in err and "Traceback" not in stdout + err, (name, err)
        assert list(out.iterdir()) == [], (name, list(out.iterdir()))
        assert elapsed < time_limit(TIME_LIMIT if commands is None else 5 * TIME_LIMIT), (name, elapsed)
        checked += 1
    assert checked >= 150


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


@pytest.mark.slow
def test_fifos_and_missing_folders_in_separate_processes(process_tmp):
    tmp = process_tmp
    for args, code, fragment in [(("check", str(tmp / "fifo.toml")), 2, "is a FIFO (named pipe)"),
                                 (("verify", str(DOUBLE_INTEGRATOR), "--plot", str(tmp / "missing" / "v.png")), 3,
                                  "does not exist; create it first")]:
        proc, _ = run_process(tmp, *args)
        assert proc.returncode == code, (args, proc.stderr[-2000:])
        assert fragment in proc.stderr and "Traceback" not in proc.stderr + proc.stdout


# ------------------------------------------------------------------ exit codes 3 and 4

def test_an_internal_error_is_one_line_and_exit_4(capsys, monkeypatch):
    import flatnr.sim.verify as verify

    def broken(*a, **k):
        raise KeyError("a bug\nover two lines")
    monkeypatch.setattr(verify, "verify", broken)
    code, out, err, _ = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR)])
    assert code == 4 and out == ""
    assert err.count("\n") == 1 and err.startswith("flatnr: internal error in `flatnr verify` (KeyError: ")
    assert err.rstrip().endswith("please report it with --debug output") and "Traceback" not in err
    code, out, err, _ = run_in_process(capsys, ["--debug", "verify", str(DOUBLE_INTEGRATOR)])
    assert code == 4 and "Traceback (most recent call last)" in err and "flatnr: internal error" in err


def test_a_full_disk_and_a_missing_compiler_are_the_environment(capsys, tmp_path, monkeypatch):
    import flatnr.core.files as files
    import flatnr.sim.verify as verify

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "r.md"))
    monkeypatch.setattr(files, "write_atomic", full)
    code, out, err, _ = run_in_process(capsys, ["report", str(DOUBLE_INTEGRATOR), "--out", str(tmp_path / "r.md")])
    assert code == 3 and f"{tmp_path / 'r.md'}: No space left on device" in err, err

    def no_compiler(*a, **k):
        raise RuntimeError(".../casadi/solvers/shell_compiler.cpp:245: Compilation failed. Tried \"gcc -O2\"")
    monkeypatch.setattr(verify, "verify", no_compiler)
    code, out, err, _ = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR)])
    assert code == 3 and "the system C compiler is missing or failed" in err and "Traceback" not in err


def test_out_of_memory_is_a_message(capsys, monkeypatch):
    import flatnr.sim.verify as verify

    def huge(*a, **k):
        raise MemoryError()
    monkeypatch.setattr(verify, "verify", huge)
    code, out, err, _ = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR)])
    assert code == 2 and "out of memory" in err and "Traceback" not in err


def test_the_exit_codes_are_documented():
    import flatnr.cli as cli
    parser = cli.build_parser()
    for text in (cli.__doc__, parser.format_help()):
        for code in ("0", "1", "2", "3", "4", "130"):
            assert re.search(rf"^\s*{code}\s+\S", text, re.M), (code, text)
    assert "internal error" in parser.format_help() and "--debug" in parser.format_help()


# ------------------------------------------------------------------ time limits and caps on the command line

def _options(parser) -> dict[str, set[str]]:
    import argparse
    out = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                out[name] = {o for a in sub._actions for o in a.option_strings}
                for key, value in _options(sub).items():
                    out[f"{name} {key}"] = value
    return out


def test_every_command_that_derives_or_simulates_has_a_timeout():
    from flatnr.cli import build_parser
    options = _options(build_parser())
    for command in ("check", "report", "sweep", "verify", "robustness", "codegen", "proofs", "scenario run"):
        assert "--timeout" in options[command], command


def test_every_option_a_message_names_exists():
    """Messages advised `raise --timeout` on commands without one: every --option in flatnr's text is real."""
    from flatnr.cli import build_parser
    parser = build_parser()
    known = {o for opts in _options(parser).values() for o in opts} | {o for a in parser._actions
                                                                       for o in a.option_strings}
    unknown = {}
    for path in (REPO / "flatnr").rglob("*.py"):
        for option in re.findall(r"(?<![\w-])--([a-z][a-z0-9-]+)", path.read_text(encoding="utf-8")):
            if f"--{option}" not in known:
                unknown.setdefault(f"--{option}", []).append(str(path.relative_to(REPO)))
    # not options of flatnr: compiler and tool flags inside generated code and docstrings
    allowed = {"--std", "--strict", "--trace"}   # --trace: an option of the generated example program
    assert not {k: v for k, v in unknown.items() if k not in allowed}, unknown


@pytest.mark.slow
def test_the_timeout_covers_the_simulation(capsys):
    # 400 000 controller steps: 8-16 s on this 2-core machine as one CasADi call, which a time limit cannot
    # interrupt; the loop runs 2,000 steps per call (flatnr.sim.simulate.CHUNK_STEPS), so the limit is
    # honoured within one chunk (0.8 s for the whole command, imports included, idle)
    code, out, err, elapsed = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR), "--duration", "400",
                                                      "--dt", "0.001", "--timeout", "0.5"])
    assert code == 1 and out == "", err
    assert "flatnr verify: not finished within 0.5 s (raise --timeout to allow more time)" in err
    assert elapsed < 0.5 + time_limit(0.2)


@pytest.mark.parametrize("args, code, fragment", [
    (["sweep", "{di}", "--alpha", "1:10:1000", "--horizon", "0.1:1:1000"], 2,
     "1000 x 1000 = 1000000 cells; a sweep has at most 10000 (the cap on grid cells)"),
    (["sweep", "{di}", "--alpha", "1:10:100", "--horizon", "0.1:1:100", "--ic-samples", "11"], 2,
     "runs; a sweep has at most 100000 (the cap on runs)"),
    (["sweep", "{di}", "--alpha", "1:10:2", "--horizon", "0.1:1:2", "--ic-samples", "5000"], 2,
     "--ic-samples 5000: at most 1000 initial conditions per cell"),
    (["sweep", "{di}", "--alpha", "1:10:100", "--horizon", "0.1:1:100", "--duration", "600"], 2,
     "(the cap on simulated steps)"),
    (["sweep", "{di}", "--alpha", "1:10:2", "--horizon", "0.1:1:2", "--workers", "100000"], 2,
     "--workers must be from 1 to 256"),
    (["sweep", "{di}", "--alpha", "1:10:" + "9" * 5000, "--horizon", "0.1:1:2"], 2, "expected LO:HI:N"),
    (["verify", "{di}", "--duration", "1e15"], 2, "controller steps; at most 1000000 are simulated"),
    (["verify", "{di}", "--dt", "1e-6"], 2, "controller steps; at most 1000000 are simulated"),
    (["verify", "{di}", "--dt", "1e-300"], 2, "argument --dt: must be from 1e-06 to 1e+15, got 1e-300"),
    (["verify", "{di}", "--dt", "4e-320"], 2, "argument --dt: must be from 1e-06 to 1e+15"),
    (["robustness", "{di}", "--duration", "1e12"], 2, "shorten --duration or raise controller.dt in the model file"),
    (["report", "{di}", "--dt", "1e-6"], 2, "(the cap on the response run)"),
    (["report", "{di}", "--horizon", "1e14"], 2, "(the cap on the response run)"),
    # below MIN_DT the predictor's coefficients a k!/T^(r-k) overflow (a LinAlgError traceback, campaign class 9)
    (["report", "{di}", "--horizon", "1e-300"], 2, "argument --horizon: must be from 1e-06 to 1e+15"),
    (["report", "{di}", "--horizon", "5e-324"], 2, "argument --horizon: must be from 1e-06 to 1e+15"),
    (["report", "{di}", "--horizon", "1e300"], 2, "argument --horizon: must be from 1e-06 to 1e+15"),
    (["verify", "{di}", "--alpha", "1,1e-310"], 2, "argument --alpha: must be from 2.23e-308 to 1e+15"),
    (["sweep", "{di}", "--alpha", "5e-324:1:2", "--horizon", "5e-324:1e-300:2"], 2,
     "--alpha '5e-324:1:2': every value must be from 2.23e-308 to 1e+15"),
    (["sweep", "{di}", "--alpha", "1:2:2", "--horizon", "1e-7:1:2"], 2,
     "--horizon '1e-7:1:2': every value must be from 1e-06 to 1e+15"),
    (["sweep", "{di}", "--alpha", "1:2:2", "--horizon", "0.1:1:2", "--executor", "dask://[::1"], 2,
     "argument --executor: 'dask://[::1': use 'local' or 'dask://HOST:PORT'"),     # a ValueError (exit 4)
    (["sweep", "{di}", "--alpha", "1:2:2", "--horizon", "0.1:1:2", "--executor", "dask://h:99999"], 2,
     "use 'local' or 'dask://HOST:PORT'"),
    (["check", "{di}", "--points", "1000000000"], 2, "--points must be from 1 to 100000"),
    (["check", "{di}", "--points", "0"], 2, "--points must be from 1 to 100000"),
    (["verify", "{di}", "--alpha", ",".join(["1"] * 100)], 2, "give at most 64"),
    (["verify", "{di}", "--timeout", "nan"], 2, "must be a positive finite number"),
])
def test_caps_on_command_line_values(capsys, args, code, fragment):
    argv = [a.format(di=DOUBLE_INTEGRATOR) for a in args]
    got, out, err, elapsed = run_in_process(capsys, argv)
    assert got == code, err
    assert fragment in err and "Traceback" not in err
    assert elapsed < time_limit(TIME_LIMIT)


def test_a_huge_timeout_is_no_limit_at_all(capsys):
    """--timeout 1e308 overflowed setitimer's time_t: exit 4 (campaign class 9)."""
    code, out, err, _ = run_in_process(capsys, ["check", str(DOUBLE_INTEGRATOR), "--timeout", "1e308"])
    assert code == 0, err
    assert "certificate" in out and err == ""


@pytest.mark.parametrize("command", [pytest.param("report", marks=pytest.mark.slow), "verify"])   # report: 12 s
def test_atan2_of_two_states_in_the_dynamics(capsys, tmp_path, command):
    """atan2(w, p) is singular at the region's centre, where the equilibrium search starts: a traceback
    ("array must not contain infs or NaNs") under report and verify."""
    path = tmp_path / "atan2.toml"
    path.write_text(DOUBLE_INTEGRATOR.read_text().replace('w = "a"', 'w = "a + atan2(w, p)"')
                    .replace('law = "dnrc"', 'law = "predictor"'))
    code, out, err, _ = run_in_process(capsys, [command, str(path)] + (["--duration", "5"] if command == "verify" else []))
    assert code in (0, 1, 2), err
    assert "Traceback" not in err and "internal error" not in err


# ---------------------------------------------------------------------------- time limits through C extensions
def test_an_expiry_a_c_extension_wraps_is_still_the_time_limit():
    """CasADi turns an exception raised in its Python callbacks into SystemError("... returned a result with
    an exception set"): an internal error (exit 4) under `sweep --timeout` (campaign class 6)."""
    from flatnr.core.errors import DerivationTimeout
    from flatnr.core.timeout import time_limit

    start = time.monotonic()
    with pytest.raises(DerivationTimeout):
        with time_limit(0.05, "the wrapped block"):
            while time.monotonic() < start + 5:
                try:
                    time.sleep(0.005)
                except BaseException as exc:
                    raise SystemError("<function DM.__array__> returned a result with an exception set") from exc
    assert time.monotonic() - start < 2


def test_an_expiry_a_c_extension_swallows_is_raised_again():
    """PyErr_Clear in a C extension dropped the expiry; SIGALRM stayed blocked and the limit never ended the
    block (a hang of 150 s under `check --timeout 60`, campaign class 6)."""
    from flatnr.core.errors import DerivationTimeout
    from flatnr.core.timeout import REDELIVER_AFTER, time_limit

    start, swallowed = time.monotonic(), []
    with pytest.raises(DerivationTimeout):
        with time_limit(0.05, "the swallowing block"):
            while time.monotonic() < start + 5:
                try:
                    time.sleep(0.005)
                except BaseException:
                    if swallowed:
                        raise
                    swallowed.append(time.monotonic())
    assert swallowed and time.monotonic() - start < 0.05 + REDELIVER_AFTER + 1.0


# ---------------------------------------------------------------------------- model files found by the campaign
def _mutated(model: str, old: str, new: str, tmp_path) -> str:
    text = (REPO / "models" / f"{model}.toml").read_text(encoding="utf-8")
    assert old in text, old
    path = tmp_path / f"{model}_mutated.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return str(path)


@pytest.mark.slow
@pytest.mark.parametrize("model, old, new", [
    # zero_proof rebuilt a Piecewise from its (expr, condition) pairs: TypeError ExprCondPair.__new__ (exit 4)
    ("van_der_pol", 'x1 = "x2"', 'x1 = "if_else(x1 < 0, x2, -(x2))"'),
    # the flat-output search read a Piecewise's pair as an expression: AttributeError is_polynomial (exit 4)
    ("hill_rendezvous", 'x = "vx"', 'x = "if_else(x < 0, vx, -(vx))"'),
    # Newton on a flag that is NaN where x < 0: lstsq's "SVD did not converge" (exit 4)
    ("car_trailer", 'x = "v*cos(theta0)"', 'x = "v*cos(theta0) + x**(1/3)"'),
])
def test_non_smooth_or_complex_dynamics_give_an_answer(capsys, tmp_path, model, old, new):
    path = _mutated(model, old, new, tmp_path)
    code, out, err, _ = run_in_process(capsys, ["--no-cache", "check", path, "--points", "50", "--timeout", "60"])
    assert code in (0, 1, 2), err
    assert "internal error" not in err and "Traceback" not in err


#: the flag y = p, p' = w, w' = 1e12 sqrt(p) (v, a never reached): entries 1 and 1e12 at once, so the floating-point
#: rank is ill-conditioned and the high-precision rank test runs, at a region point where p < 0 (sqrt(p) complex)
COMPLEX_FLAG = """name = "complex_flag"
[states]
p = "position"
w = "velocity"
v = "other"
[inputs]
a = { description = "input", min = -5.0, max = 5.0 }
[dynamics]
p = "w"
w = "1e12*p**0.5"
v = "a"
[flat_outputs]
y = "p"
[assumptions]
region = ["abs(p) < 1", "abs(w) < 1", "abs(v) < 1"]
[controller]
law = "dnrc"
horizon = 0.2
alpha = 20.0
dt = 0.01
"""


def test_a_complex_flag_at_the_high_precision_rank_point_is_undecided(capsys, tmp_path):
    """The exact rank test converted a complex value to an mpmath real: ValueError, exit 4 (campaign class 6,
    first met as models/dynamic_bicycle.toml with `X = "... + X**0.5"`, a 35 s check).  This three-state model
    meets the same value within a second (the code before the fix gives exit 4 on it); the answer is
    "undecided", not a crash."""
    path = tmp_path / "complex_flag.toml"
    path.write_text(COMPLEX_FLAG, encoding="utf-8")
    code, out, err, _ = run_in_process(capsys, ["--no-cache", "check", str(path), "--points", "50", "--timeout", "60"])
    assert code == 1 and "internal error" not in err and "Traceback" not in err, err
    assert "flat: undecided" in out and "or the flag is not real at its test point" in out, out
