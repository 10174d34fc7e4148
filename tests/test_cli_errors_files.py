"""The CLI on file-system hazards: the model file, the CSV reference, --out and --plot.

FIFOs (refused without blocking), folders, /proc and /sys paths, missing, read-only and unwritable
folders, files over the size cap, a byte order mark: the documented exit code (2 bad input, 3 the
environment), a message naming the path, never a traceback, and nothing written.  Every case runs
in-process through ``flatnr.cli.main``; tests/test_cli_errors.py runs a FIFO and a missing folder
through a separate process as well.
"""
from __future__ import annotations

from conftest import time_limit
import errno
import os
from pathlib import Path

import pytest

from cli_run import DOUBLE_INTEGRATOR, REPO, TIME_LIMIT, run_in_process

MODEL_COMMANDS = ("check", "report", "codegen", "verify", "sweep", "robustness")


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


# ------------------------------------------------------------------ file-system cases

def _di_args(command: str, out: Path) -> list[str]:
    """A command on the double integrator whose work is quick, writing into ``out``."""
    return {"check": ["check", str(DOUBLE_INTEGRATOR)],
            "report": ["report", str(DOUBLE_INTEGRATOR)],
            "verify": ["verify", str(DOUBLE_INTEGRATOR), "--duration", "1"],
            "robustness": ["robustness", str(DOUBLE_INTEGRATOR), "--duration", "1"],
            "codegen": ["codegen", str(DOUBLE_INTEGRATOR), "--target", "c", "--out", str(out / "gen")],
            "sweep": ["sweep", str(DOUBLE_INTEGRATOR), "--alpha", "5:10:2", "--horizon", "0.2:0.3:2",
                      "--duration", "1"]}[command]


@pytest.mark.parametrize("command", MODEL_COMMANDS)
def test_a_fifo_as_model_file_is_refused_without_blocking(capsys, tmp_path, command):
    fifo = tmp_path / "model.toml"
    os.mkfifo(fifo)
    args = _di_args(command, tmp_path)
    args[1] = str(fifo)
    code, out, err, elapsed = run_in_process(capsys, args)
    assert (code, out) == (2, ""), err
    assert f"{fifo}: is a FIFO (named pipe), not a regular file" in err and "Traceback" not in err
    assert elapsed < time_limit(TIME_LIMIT)


@pytest.mark.parametrize("command", MODEL_COMMANDS)
def test_a_folder_and_a_proc_path_as_model_file(capsys, tmp_path, command):
    args = _di_args(command, tmp_path)
    args[1] = str(tmp_path)
    code, out, err, _ = run_in_process(capsys, args)
    assert (code, out) == (2, "") and "is a directory, not a model file" in err, err
    args[1] = "/proc/self/status"            # a regular file of /proc: read, and refused as TOML
    code, out, err, _ = run_in_process(capsys, args)
    assert (code, out) == (2, "") and "/proc/self/status: not valid TOML" in err, err
    assert "Traceback" not in err


def test_a_model_file_that_cannot_be_read_is_the_environment(capsys, tmp_path, monkeypatch):
    from flatnr.core import loader
    path = tmp_path / "m.toml"
    path.write_text(DOUBLE_INTEGRATOR.read_text())

    def denied(*a, **k):
        raise PermissionError(errno.EACCES, "Permission denied", str(path))
    monkeypatch.setattr(loader.os, "open", denied)
    code, out, err, _ = run_in_process(capsys, ["check", str(path)])
    assert (code, out) == (3, "") and f"{path}: cannot read the file: Permission denied" in err, err


def test_a_utf8_byte_order_mark_is_accepted(capsys, tmp_path):
    path = tmp_path / "bom.toml"
    path.write_bytes(b"\xef\xbb\xbf" + DOUBLE_INTEGRATOR.read_bytes())
    code, out, err, _ = run_in_process(capsys, ["check", str(path), "--points", "20"])
    assert code == 0, err
    assert "flat: yes" in out


OUTPUTS = {  # command -> (arguments writing FILE, what the file must be called)
    "report": lambda f: ["report", str(DOUBLE_INTEGRATOR), "--out", f],
    "verify": lambda f: ["verify", str(DOUBLE_INTEGRATOR), "--duration", "1", "--plot", f],
    "sweep-out": lambda f: _di_args("sweep", Path(f).parent) + ["--out", f],
    "sweep-plot": lambda f: _di_args("sweep", Path(f).parent) + ["--plot", f],
}
SUFFIX = {"report": ".md", "verify": ".png", "sweep-out": ".csv", "sweep-plot": ".png"}


def _never(*a, **k):
    raise AssertionError("the command started its work before checking its output")


@pytest.fixture
def no_work(monkeypatch):
    """Fail if a command reaches its simulation or analysis (the outputs are checked before)."""
    import flatnr.analysis.report as report
    import flatnr.analysis.sweep as sweep
    import flatnr.sim.verify as verify
    monkeypatch.setattr(report, "report_data", _never)
    monkeypatch.setattr(verify, "verify", _never)
    monkeypatch.setattr(sweep, "run_sweep", _never)


@pytest.mark.parametrize("which", sorted(OUTPUTS))
def test_an_output_that_is_a_folder_or_a_fifo_is_refused_before_the_work(capsys, tmp_path, which, no_work):
    folder = tmp_path / ("dir" + SUFFIX[which])
    folder.mkdir()
    code, out, err, _ = run_in_process(capsys, OUTPUTS[which](str(folder)))
    assert code == 2 and f"{folder}: is a folder; give a file name for the output" in err, err
    assert "not generated by flatnr" not in err
    fifo = tmp_path / ("fifo" + SUFFIX[which])
    os.mkfifo(fifo)
    code, out, err, elapsed = run_in_process(capsys, OUTPUTS[which](str(fifo)))
    assert code == 2 and f"{fifo}: is a FIFO (named pipe), not a regular file" in err, err
    assert elapsed < time_limit(TIME_LIMIT) and "Traceback" not in err


@pytest.mark.parametrize("which", sorted(OUTPUTS))
def test_a_missing_output_folder_is_the_environment_before_the_work(capsys, tmp_path, which, no_work):
    target = tmp_path / "missing" / ("out" + SUFFIX[which])
    code, out, err, elapsed = run_in_process(capsys, OUTPUTS[which](str(target)))
    assert code == 3, err
    assert f"{target}: the folder {target.parent} does not exist; create it first" in err
    assert not target.parent.exists() and elapsed < time_limit(TIME_LIMIT)


@pytest.mark.parametrize("which", sorted(OUTPUTS))
def test_an_unwritable_output_folder_is_the_environment(capsys, tmp_path, which, no_work):
    for folder in ("/proc/self", "/sys/kernel"):        # no file can be created there, even by root
        if not os.path.isdir(folder):
            continue
        target = os.path.join(folder, "flatnr-out" + SUFFIX[which])
        code, out, err, _ = run_in_process(capsys, OUTPUTS[which](target))
        assert code == 3, err
        assert f"{target}: cannot write in the folder {folder}: " in err and "Traceback" not in err


@pytest.mark.parametrize("which", sorted(OUTPUTS))
def test_a_read_only_folder_is_the_environment(capsys, tmp_path, monkeypatch, which, no_work):
    import tempfile

    def read_only(*a, **k):
        raise OSError(errno.EROFS, "Read-only file system")
    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    target = tmp_path / ("out" + SUFFIX[which])
    code, out, err, _ = run_in_process(capsys, OUTPUTS[which](str(target)))
    assert code == 3 and "Read-only file system" in err, err
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a folder without write permission")
def test_a_folder_without_write_permission_is_the_environment(capsys, tmp_path, no_work):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        code, out, err, _ = run_in_process(capsys, OUTPUTS["report"](str(folder / "r.md")))
    finally:
        folder.chmod(0o755)
    assert code == 3 and "Permission denied" in err, err


@pytest.mark.parametrize("command", ["codegen", "proofs", "scenario"])
def test_output_folders_are_checked_before_the_work(capsys, tmp_path, monkeypatch, command):
    import flatnr.artifacts.codegen as codegen
    import flatnr.artifacts.proofs as proofs
    import flatnr.studies as studies
    monkeypatch.setattr(codegen, "generate", _never)
    monkeypatch.setattr(proofs, "write_proofs", _never)
    monkeypatch.setattr(studies, "run_scenario", _never)
    afile = tmp_path / "file"
    afile.write_text("x")
    base = {"codegen": ["codegen", str(DOUBLE_INTEGRATOR), "--target", "c", "--out"],
            "proofs": ["proofs", "--models", str(REPO / "models"), "--out"],
            "scenario": ["scenario", "run", "all", "--out"]}[command]
    code, out, err, _ = run_in_process(capsys, base + [str(afile)])
    assert code == 2 and f"{afile}: exists and is not a folder" in err, err
    code, out, err, _ = run_in_process(capsys, base + ["/proc/self/flatnr"])
    assert code == 3 and "cannot write in the folder /proc/self" in err, err


def test_a_fifo_csv_reference_is_refused_without_blocking(capsys, tmp_path):
    fifo = tmp_path / "ref.csv"
    os.mkfifo(fifo)
    code, out, err, elapsed = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR), "--reference", str(fifo)])
    assert (code, out) == (2, "") and f"{fifo}: is a FIFO (named pipe), not a regular file" in err, err
    assert elapsed < time_limit(TIME_LIMIT)
    folder = tmp_path / "table.csv"
    folder.mkdir()
    code, out, err, _ = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR), "--reference", str(folder)])
    assert code == 2 and f"{folder}: is a directory, not a reference table" in err, err
    code, out, err, _ = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR), "--reference", "/proc/self/status"])
    assert code == 2 and "/proc/self/status: line 1: missing column 't'" in err, err
    code, out, err, _ = run_in_process(capsys, ["verify", str(DOUBLE_INTEGRATOR), "--reference", str(fifo) + "x"])
    assert code == 2 and "unknown reference" in err and "Traceback" not in err


def test_report_out_a_folder_says_so(capsys, tmp_path):
    code, out, err, _ = run_in_process(capsys, ["report", str(DOUBLE_INTEGRATOR), "--out", str(tmp_path)])
    assert code == 2 and f"{tmp_path}: is a folder; give a file name for the output" in err, err
