"""The hostile-input campaign of issue 15 (tests/hostile/campaign.py), reduced: the first case of every class
of its quick campaign, through the real command line in subprocesses.  No run may end in a traceback, a
hang, an internal error, a non-finite or out-of-bounds controller output, a touched file or an escaped
payload.  The full campaign (about 1900 runs) is ``python tests/hostile/campaign.py``; its table is in
the issue's closing note.  The classifier itself is checked to catch each kind of defect.
"""
import importlib.util
import os
import re
import sys
from pathlib import Path

import pytest

HOSTILE = Path(__file__).resolve().parent / "hostile"


def _campaign():
    if str(HOSTILE) not in sys.path:
        sys.path.insert(0, str(HOSTILE))
    spec = importlib.util.spec_from_file_location("hostile_campaign", HOSTILE / "campaign.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def campaign():
    return _campaign()


def _reduced(campaign, ws, per_class: int = 1):
    """The first ``per_class`` cases of every class: one, each a separate process of up to 10 s (the fuzz
    runs); a second per class doubled the test's time and tried no class more.  The whole quick campaign
    is ``python tests/hostile/campaign.py --quick``."""
    cases, seen = [], {}
    for case in campaign.build_cases(ws, quick=True, seed=15):
        if seen.get(case.klass, 0) < per_class:
            seen[case.klass] = seen.get(case.klass, 0) + 1
            cases.append(case)
    return cases


@pytest.mark.slow
def test_a_reduced_campaign_has_no_defect(campaign, tmp_path):
    from hostile_run import Workspace

    ws = Workspace(str(tmp_path))
    try:
        cases = _reduced(campaign, ws)
        assert {c.klass for c in cases} == set(campaign.CLASSES), "every class of the issue is tried"
        runs = campaign.run_all(cases, ws, jobs=2)
    finally:
        ws.close()
    print("\n" + campaign.table(runs))
    defects = campaign.defects_text(runs)
    assert not defects, defects
    assert sum("refused" in r.flags for r in runs) >= len(runs) // 3      # most hostile inputs are refused


@pytest.mark.slow
def test_the_classifier_catches_every_kind_of_defect(campaign, tmp_path):
    """Each defect flag is raised by a run that has it (so a clean table is not a blind one)."""
    from hostile_run import Case, Workspace, run_case

    ws = Workspace(str(tmp_path))
    py = sys.executable
    victim = tmp_path / "victim.txt"
    victim.write_text("mine\n")
    payload = tmp_path / "gen"
    payload.mkdir()
    cases = {
        "traceback": Case(6, "t", (py, "-c", "raise ValueError('x')"), cli=False),
        "hang": Case(9, "h", (py, "-c", "import time; time.sleep(30)"), cli=False, limit=1.0),
        "internal": Case(6, "i", ("--version",), wrap=(py, "-c", "import sys; print('flatnr: internal error', "
                                                                 "file=sys.stderr); sys.exit(4)")),
        "touched": Case(2, "o", (py, "-c", f"open({str(victim)!r}, 'a').write('x')"), cli=False,
                        protect=(str(victim),)),
        "unexpected": Case(10, "u", ("--version",), expect=frozenset({2})),
    }
    for flag, case in cases.items():
        run = run_case(case, ws.cache)
        assert flag in run.flags, (flag, run.flags, run.stderr[-300:])
    crash = run_case(Case(6, "s", (py, "-c", "import os; os.kill(os.getpid(), 11)"), cli=False), ws.cache)
    assert "traceback" in crash.flags                                # a death by a signal
    from hostile_text import scan_tree
    (payload / "x.py").write_text('# header\nopen("PWNED_PY", "w").write("x")\n')
    (payload / "y.c").write_text("/* ok */\n#error PWNED_C\n")
    (payload / "z.md").write_text("text <img src=x onerror=alert(1)>\n")
    (payload / "w.html").write_text("<p>ok</p><script>PWNED()</script>\n")
    (payload / "v.tex").write_text("% ok\n\\input{PWNED_TEX}\n")
    (payload / "Makefile").write_text("# ok\n$(shell touch PWNED_MK)\n")
    (payload / "u.json").write_text('{"a": NaN}\n')
    (payload / "s.md").write_text("bidi \u202e here\n")
    found = {os.path.basename(d.split(":")[0].strip("'")) for _, d in scan_tree(str(payload))}
    assert found == {"x.py", "y.c", "z.md", "w.html", "v.tex", "Makefile", "u.json", "s.md"}, found
    (payload / "ok.py").write_text('# open("PWNED_PY", "w")\nx = \'text open("PWNED")\'\n')
    (payload / "ok.c").write_text('/* #error PWNED_C */\nconst char *s = "PWNED";\n')
    assert not [d for _, d in scan_tree(str(payload)) if "ok." in d]


@pytest.mark.slow
def test_the_campaign_covers_every_class_and_is_reproducible(campaign, tmp_path):
    from hostile_run import Workspace

    def names(root):
        ws = Workspace(str(root))
        try:            # building the cases mounts the full-disk file systems; close unmounts them
            return [(c.klass, re.sub(r"\S*?/cases/", "", c.name)) for c in
                    campaign.build_cases(ws, quick=False, seed=15)]
        finally:
            ws.close()
    a, b = names(tmp_path / "a"), names(tmp_path / "b")
    assert a == b and len(a) > 1000
    counts = {k: sum(1 for c, _ in a if c == k) for k in campaign.CLASSES}
    assert min(counts.values()) >= 10, counts
