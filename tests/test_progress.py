"""Progress lines: one per step on a pipe, one rewritten line on a terminal, silent when disabled."""
import io

from flatnr.core.progress import progress


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_pipe_gets_one_line_per_step(monkeypatch):
    monkeypatch.delenv("FLATNR_PROGRESS", raising=False)
    out = io.StringIO()
    with progress("proofs", total=3, stream=out) as step:
        for name in ("a", "b", "c"):
            step(name)
    lines = out.getvalue().splitlines()
    assert [line.split(" (")[0] for line in lines] == ["proofs: 1/3 a", "proofs: 2/3 b", "proofs: 3/3 c"]
    assert "\r" not in out.getvalue()


def test_terminal_rewrites_one_line_and_ends_it(monkeypatch):
    monkeypatch.delenv("FLATNR_PROGRESS", raising=False)
    out = _Tty()
    with progress("codegen", total=2, stream=out) as step:
        step("x")
        step("y")
    text = out.getvalue()
    assert text.count("\r\x1b[K") == 2 and text.endswith("\n") and text.count("\n") == 1


def test_disabled_prints_nothing(monkeypatch):
    monkeypatch.setenv("FLATNR_PROGRESS", "0")
    out = io.StringIO()
    with progress("robustness", total=1, stream=out) as step:
        step("only")
    assert out.getvalue() == ""
