"""Progress feedback: a counter on a terminal, nothing on a pipe unless asked, never on stdout.

The long commands (proofs, codegen --all, scenario run all, robustness) are run with a
terminal-like stderr and with a plain one: standard output and the files written are the same
byte for byte, and only the terminal run shows the counter.
"""
import io
import os
import re
import shutil
import sys
import time
from pathlib import Path

import pytest

from flatnr.core.parallel import process_map
from flatnr.core.progress import mode, progress, terminal_stream

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"


class Tty(io.StringIO):
    def isatty(self):
        return True


@pytest.fixture(autouse=True)
def _auto(monkeypatch):
    monkeypatch.delenv("FLATNR_PROGRESS", raising=False)


# ------------------------------------------------------------------ the progress line itself

def test_terminal_counter_starts_at_zero_rewrites_and_ends_the_line():
    out = Tty()
    with progress("codegen", total=2, stream=out) as step:
        assert out.getvalue().startswith("\r\x1b[Kcodegen: 0/2 (")
        step("x")
        step("y")
        ended = out.getvalue()
    shown = [part.split(" (")[0] for part in ended.split("\r\x1b[K") if part]
    assert shown == ["codegen: 0/2", "codegen: 1/2 x", "codegen: 2/2 y"]
    assert ended.endswith("\n") and ended.count("\n") == 1 and out.getvalue() == ended   # ended once, at 2/2


def test_a_pipe_gets_nothing_unless_asked(monkeypatch):
    out = io.StringIO()
    with progress("proofs", total=3, stream=out) as step:
        for name in ("a", "b", "c"):
            step(name)
    assert out.getvalue() == "" and mode(out) == "off"
    monkeypatch.setenv("FLATNR_PROGRESS", "1")
    with progress("proofs", total=3, stream=out) as step:
        for name in ("a", "b", "c"):
            step(name)
    lines = out.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["proofs: 1/3 a", "proofs: 2/3 b", "proofs: 3/3 c"]
    assert "\r" not in out.getvalue() and mode(out) == "lines"


def test_off_silences_a_terminal(monkeypatch):
    monkeypatch.setenv("FLATNR_PROGRESS", "0")
    out = Tty()
    with progress("robustness", total=1, stream=out) as step:
        step("only")
    assert out.getvalue() == "" and mode(out) == "off" and terminal_stream(out) is None


def test_the_line_is_ended_when_the_block_is_left_early():
    out = Tty()
    with pytest.raises(RuntimeError):
        with progress("proofs", total=5, stream=out) as step:
            step("a")
            raise RuntimeError("boom")
    assert out.getvalue().endswith("proofs: 1/5 a (0 s)\n")


def test_a_long_label_is_cut_to_the_terminal_width(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    out = Tty()
    with progress("scenario", total=1, stream=out) as step:
        step("x" * 200)
    assert all(len(part.rstrip("\n")) <= 39 for part in out.getvalue().split("\r\x1b[K"))
    assert "scenario: 1/1 xxx" in out.getvalue() and "..." in out.getvalue()


def test_terminal_stream_is_for_terminals_only():
    tty, pipe = Tty(), io.StringIO()
    assert terminal_stream(tty) is tty and terminal_stream(pipe) is None and mode(tty) == "tty"


# ------------------------------------------------------------------ process_map's callback

def _sleepy(item):
    name, seconds = item
    time.sleep(seconds)
    return name, os.getpid()


def _failing(item):
    name, seconds = item
    time.sleep(seconds)
    raise (ValueError if name == "first" else KeyError)(name)


def test_process_map_reports_in_completion_order_and_keeps_the_item_order():
    done = []
    items = [("slow", 0.6), ("fast", 0.0)]
    results = process_map(_sleepy, items, workers=2, progress=lambda item: done.append((item[0], os.getpid())))
    assert [name for name, _ in results] == ["slow", "fast"]                 # the order of items
    assert [name for name, _ in done] == ["fast", "slow"]                   # the order they finished
    assert {pid for _, pid in done} == {os.getpid()}                        # called in this process
    assert os.getpid() not in {pid for _, pid in results}                   # the work ran in workers


def test_process_map_in_one_process_reports_every_item():
    done = []
    assert process_map(_sleepy, [("a", 0), ("b", 0)], workers=1, progress=done.append) == [
        ("a", os.getpid()), ("b", os.getpid())]
    assert done == [("a", 0), ("b", 0)]
    assert process_map(_sleepy, [], progress=done.append) == [] and len(done) == 2


def test_process_map_raises_the_first_failing_item_in_order_not_in_time():
    done = []
    with pytest.raises(ValueError, match="first"):       # "second" failed earlier
        process_map(_failing, [("first", 0.4), ("second", 0.0)], workers=2, progress=done.append)
    assert done == []


# ------------------------------------------------------------------ the commands

def _run(argv, monkeypatch, capsys, tty: bool):
    """flatnr ``argv`` with a terminal-like or a plain stderr: (exit code, stdout, stderr)."""
    from flatnr.cli import main

    capsys.readouterr()
    err, saved = (Tty() if tty else io.StringIO()), sys.stderr
    sys.stderr = err
    try:
        code = main(argv)
    finally:
        sys.stderr = saved
    return code, capsys.readouterr().out, err.getvalue()


def _tree(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _both(argv_of, monkeypatch, capsys, tmp_path):
    """Run ``argv_of(folder)`` into two fresh folders, plain then terminal: both results."""
    plain = _run(argv_of(tmp_path / "plain"), monkeypatch, capsys, tty=False)
    terminal = _run(argv_of(tmp_path / "tty"), monkeypatch, capsys, tty=True)
    return plain, terminal


def _counter(err: str, what: str, total: int) -> list[str]:
    shown = [part.split(" (")[0] for part in err.split("\r\x1b[K") if part.startswith(what)]
    assert shown[0] == f"{what}: 0/{total}" and shown[-1].startswith(f"{what}: {total}/{total}"), err
    return shown


def _fake_scenarios(monkeypatch):
    from flatnr.studies import common

    def make(name, holds):
        def run(quick):
            return common.ScenarioResult(name, f"{name} title", ({"rmse": 0.5, "quick": quick},),
                                         notes=("a note",), claims=(("it works", holds),))
        return common.Scenario(name, f"{name} title", run)
    monkeypatch.setattr(common, "SCENARIOS", {"alpha": make("alpha", True), "beta": make("beta", True)})


def test_scenario_run_all_counts_on_a_terminal_only(monkeypatch, capsys, tmp_path):
    _fake_scenarios(monkeypatch)
    argv = lambda folder: ["scenario", "run", "all", "--out", str(folder)]                 # noqa: E731
    (code0, out0, err0), (code1, out1, err1) = _both(argv, monkeypatch, capsys, tmp_path)
    assert code0 == code1 == 0 and err0 == ""
    assert _counter(err1, "scenario", 2) == ["scenario: 0/2", "scenario: 1/2 alpha", "scenario: 2/2 beta"]
    timing = re.compile(r"\(\d+\.\d s\)")
    assert timing.sub("", out0).replace("plain", "X") == timing.sub("", out1).replace("tty", "X")
    assert "scenario:" not in out1 and "\r" not in out1
    assert _tree(tmp_path / "plain") == _tree(tmp_path / "tty")


def test_one_scenario_shows_no_counter(monkeypatch, capsys):
    _fake_scenarios(monkeypatch)
    code, out, err = _run(["scenario", "run", "alpha"], monkeypatch, capsys, tty=True)
    assert code == 0 and err == "" and "## alpha: alpha title" in out


@pytest.mark.slow
def test_robustness_counts_its_conditions_and_prints_the_same(monkeypatch, capsys):
    from flatnr.sim.robustness import CONDITIONS

    argv = ["robustness", str(MODELS / "double_integrator.toml"), "--duration", "3", "--format", "json"]
    code0, out0, err0 = _run(argv, monkeypatch, capsys, tty=False)
    code1, out1, err1 = _run(argv, monkeypatch, capsys, tty=True)
    assert code0 == code1 == 0 and out0 == out1 and err0 == ""
    assert _counter(err1, "robustness", 6)[1:] == [f"robustness: {i + 1}/6 {c}" for i, c in enumerate(CONDITIONS)]


def test_robustness_reports_each_row_as_it_is_done():
    import flatnr
    from flatnr.sim.robustness import CONDITIONS, robustness

    done = []
    table = robustness(flatnr.load_model(str(MODELS / "double_integrator.toml")), duration=2.0, progress=done.append)
    assert done == [r.condition for r in table.rows] == list(CONDITIONS)


@pytest.mark.slow
def test_codegen_all_counts_models_and_writes_the_same_files(monkeypatch, capsys, tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(MODELS / "double_integrator.toml", models)
    argv = lambda out: ["codegen", "--all", "--models", str(models), "--out", str(out)]     # noqa: E731
    (code0, out0, err0), (code1, out1, err1) = _both(argv, monkeypatch, capsys, tmp_path)
    assert code0 == code1 == 0 and err0 == "" and out0.replace("plain", "X") == out1.replace("tty", "X")
    assert _counter(err1, "codegen", 1) == ["codegen: 0/1", "codegen: 1/1 double_integrator"]
    assert _tree(tmp_path / "plain") == _tree(tmp_path / "tty") and _tree(tmp_path / "tty")
    code, out, err = _run(["codegen", "--all", "--check", "--models", str(models), "--out", str(tmp_path / "tty")],
                          monkeypatch, capsys, tty=True)
    assert code == 0 and out == "" and "codegen: 1/1" in err


class _Row(dict):
    """A row of a stand-in orders table: every field it was not given reads "$x$" (the template prints text)."""

    def __missing__(self, key):
        return "$x$"


def _small_orders(rmax: int = 8) -> dict:
    """A stand-in for proofs.orders_data: one row of each of its tables."""
    from flatnr import __version__

    return {"version": __version__, "rows": [_Row(r=1)], "orders": [_Row(r=1, tex=_Row())], "general": _Row(),
            "sampled": [_Row(r=1, cells=["$x$"])], "sampled_deltas": ["1/10"], "boundary": [_Row(r=1)]}


@pytest.mark.slow
def test_proofs_count_models_and_write_the_same_files(monkeypatch, capsys, tmp_path):
    import flatnr.artifacts.proofs as proofs

    # the model-independent orders tables (10-20 s cold of exact sampled sets and boundary simulations, the
    # subject of tests/test_proofs.py) count no model and print no progress: both runs get one small table
    monkeypatch.setattr(proofs, "orders_data", _small_orders)
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(MODELS / "double_integrator.toml", models)
    argv = lambda out: ["proofs", "--models", str(models), "--out", str(out)]               # noqa: E731
    (code0, out0, err0), (code1, out1, err1) = _both(argv, monkeypatch, capsys, tmp_path)
    assert code0 == code1 == 0 and err0 == "" and out0.replace("plain", "X") == out1.replace("tty", "X")
    assert _counter(err1, "proofs", 1) == ["proofs: 0/1", "proofs: 1/1 double_integrator"]
    assert _tree(tmp_path / "plain") == _tree(tmp_path / "tty") and "double_integrator.md" in _tree(tmp_path / "tty")
    assert "orders.md" in _tree(tmp_path / "tty")
