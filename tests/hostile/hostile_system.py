"""Hostile surroundings for the campaign: files flatnr must not overwrite (class 2), the file system
(FIFOs, devices, /proc, /sys, folders, links, read-only places: classes 7 and 9), multi-file output
killed or raced (class 8), reference tables (classes 9 and 10) and command-line values (classes 9, 10).
"""
from __future__ import annotations

import glob
import os
import shutil
import socket
import sys
import time

from hostile_run import Case, Workspace, flatnr_command, snapshot
from hostile_text import MODELS, ROOT, bundled, run_quietly, scan_tree, toml

DI = str(MODELS / "double_integrator.toml")
UNI = str(MODELS / "unicycle.toml")
QUAD = str(MODELS / "quadrotor.toml")
T = 60
REFUSE, ENV, BAD = frozenset({2}), frozenset({3}), frozenset({2, 3})
ANSWER = frozenset({0, 1})
#: run with the capabilities that let root ignore file permissions dropped (so read-only means read-only)
NO_OVERRIDE = (("setpriv", "--bounding-set=-dac_override,-dac_read_search,-fowner,-linux_immutable",
                "--inh-caps=-dac_override,-dac_read_search,-fowner,-linux_immutable", "--")
               if os.geteuid() == 0 and shutil.which("setpriv") else ())


def _fast(limit: float):
    """A check that the refusal came before the (long) work: within ``limit`` seconds."""
    def check(case, run):
        return [] if run.seconds < limit else [("unexpected", f"the refusal took {run.seconds:.1f} s: after the work")]
    return check


def _message(*fragments):
    def check(case, run):
        missing = [f for f in fragments if f not in run.stderr]
        return [("unexpected", f"the message lacks {missing}: {run.stderr.strip()[-200:]}")] if missing else []
    return check


def _both(*checks):
    def check(case, run):
        return [flag for c in checks for flag in c(case, run)]
    return check


def _fifo(path: str) -> str:
    if not os.path.exists(path):
        os.mkfifo(path)
    return path


def _socket(path: str) -> str:
    s = socket.socket(socket.AF_UNIX)
    s.bind(path)
    s.close()
    return path


# ----------------------------------------------------------------------------
# class 7 and 9: the file system
# ----------------------------------------------------------------------------
def fs_cases(ws: Workspace, quick: bool) -> list[Case]:
    cases = []
    f = ws.folder("fs")
    model = os.path.join(f, "m.toml")
    shutil.copy(DI, model)
    long_dir = os.path.join(f, *(["d" * 200] * 22))
    # longer than PATH_MAX: every system call on it fails with ENAMETOOLONG
    os.symlink("loop_b.toml", os.path.join(f, "loop_a.toml"))
    os.symlink("loop_a.toml", os.path.join(f, "loop_b.toml"))
    os.symlink("missing.toml", os.path.join(f, "dangling.toml"))
    os.symlink(_fifo(os.path.join(f, "fifo.toml")), os.path.join(f, "link_to_fifo.toml"))
    _socket(os.path.join(f, "sock.toml"))
    os.makedirs(os.path.join(f, "folder.toml"))
    noperm = os.path.join(f, "noperm")
    os.makedirs(noperm)
    shutil.copy(DI, os.path.join(noperm, "m.toml"))
    os.chmod(os.path.join(f, "noperm", "m.toml"), 0)
    locked = os.path.join(f, "locked")
    os.makedirs(locked)
    shutil.copy(DI, os.path.join(locked, "m.toml"))
    os.chmod(locked, 0)
    readonly = os.path.join(f, "readonly")
    os.makedirs(readonly)
    os.chmod(readonly, 0o555)
    open(os.path.join(f, "empty.toml"), "w").close()
    models = [(os.path.join(f, "fifo.toml"), REFUSE), (os.path.join(f, "link_to_fifo.toml"), REFUSE),
              ("/dev/zero", REFUSE), ("/dev/null", REFUSE), ("/dev/urandom", REFUSE), ("/dev/stdin", REFUSE),
              ("/dev/tty", BAD), ("/proc/self/status", REFUSE), ("/proc/self/mem", BAD), ("/proc/self/environ", BAD),
              ("/proc/kcore", BAD), ("/proc/self/fd/0", REFUSE), ("/sys/kernel/notes", BAD), ("/proc", REFUSE),
              (os.path.join(f, "loop_a.toml"), BAD), (os.path.join(f, "dangling.toml"), REFUSE),
              (os.path.join(long_dir, "m.toml"), BAD), (os.path.join(f, "x" * 300 + ".toml"), BAD),
              (os.path.join(model, "inside.toml"), REFUSE), (os.path.join(f, "sock.toml"), REFUSE),
              (os.path.join(f, "folder.toml"), REFUSE), (os.path.join(noperm, "m.toml"), ENV),
              (os.path.join(locked, "m.toml"), ENV), (os.path.join(f, "empty.toml"), REFUSE), ("", REFUSE),
              ("-", REFUSE), (model + "\n", REFUSE), ("~/m.toml", REFUSE)]
    for i, (path, expect) in enumerate(models):
        wrap = NO_OVERRIDE if "noperm" in path or "locked" in path else ()
        for command, extra in (("check", ()), ("verify", ("--duration", "1")),
                               ("codegen", ("--target", "c", "--out", os.path.join(f, f"o{i}")))):
            if command != "check" and i % 3:
                continue
            cases.append(Case(7 if "noperm" in path or "locked" in path or path.startswith("/proc") else 9,
                              f"model file {path[-60:]!r} ({command})", (command, path, *extra, "--timeout", T), expect,
                              cwd=f, limit=60, wrap=wrap, protect=(model,), quick=quick and i in (0, 7, 21)))
    # outputs
    for suffix in (".md", ".png", ".csv"):       # the same obstacle under each output's name
        fifo_out = _fifo(os.path.join(f, "out_fifo" + suffix))
        os.symlink(fifo_out, os.path.join(f, "link_fifo" + suffix))
        os.makedirs(os.path.join(f, "outdir" + suffix))
    fifo_out = os.path.join(f, "out_fifo.md")
    outputs = [(fifo_out, REFUSE), (os.path.join(f, "link_fifo.md"), REFUSE), ("/dev/null", REFUSE),
               ("/dev/full", REFUSE), ("/proc/self/status", BAD), ("/proc/self/fd/1", REFUSE),
               ("/proc/version.md", ENV), ("/sys/kernel/x.md", ENV), (os.path.join(f, "missing", "r.md"), ENV),
               (os.path.join(readonly, "r.md"), ENV), (os.path.join(f, "outdir.md"), REFUSE),
               (os.path.join(model, "r.md"), ENV), (os.path.join(f, "r.md") + "/", BAD), ("", BAD | ANSWER), (".", REFUSE),
               ("/", REFUSE), (os.path.join(f, "x" * 300 + ".md"), BAD), (os.path.join(long_dir, "r.md"), BAD)]
    for i, (path, expect) in enumerate(outputs):
        wrap = NO_OVERRIDE if path.startswith(readonly) else ()
        cases.append(Case(7 if expect == ENV else 9, f"report --out {path[-60:]!r}",
                          ("report", DI, "--out", path, "--timeout", T), expect, cwd=f, limit=60, wrap=wrap,
                          protect=(model,), check=_fast(30), quick=quick and i in (0, 9)))
        png = path[:-3] + ".png" if path.endswith(".md") else path
        cases.append(Case(7 if expect == ENV else 9, f"verify --plot {png[-60:]!r} (a long run: refused first)",
                          ("verify", QUAD, "--duration", "300", "--plot", png, "--timeout", 200), expect, cwd=f,
                          limit=240, wrap=wrap, check=_fast(40), quick=quick and i == 8))
        if i % 2 == 0:
            csv = path[:-3] + ".csv" if path.endswith(".md") else path
            cases.append(Case(7 if expect == ENV else 9, f"sweep --out {csv[-60:]!r}",
                              ("sweep", DI, "--alpha", "5:20:2", "--horizon", "0.1:0.3:2", "--duration", "1",
                               "--out", csv, "--timeout", T), expect, cwd=f, limit=90, wrap=wrap))
    for i, (out, expect) in enumerate([(model, REFUSE), (fifo_out, REFUSE), ("/proc/self", BAD), ("/sys/kernel", BAD),
                                       (os.path.join(readonly, "gen"), ENV), (readonly, ENV), ("/", BAD),
                                       (os.path.join(model, "sub"), BAD), ("/dev", BAD), ("/proc/new", BAD)]):
        cases.append(Case(7 if expect == ENV else 9, f"codegen --out {out[-60:]!r}",
                          ("codegen", DI, "--target", "c", "--out", out, "--timeout", T), expect, cwd=f, limit=90,
                          wrap=NO_OVERRIDE if out.startswith(readonly) else (), protect=(model,),
                          quick=quick and i == 4))
    one = os.path.join(f, "one_model")
    os.makedirs(one)
    shutil.copy(DI, one)
    cases.append(Case(7, "proofs --out a read-only folder", ("proofs", "--models", one, "--out", readonly), ENV, cwd=f,
                      wrap=NO_OVERRIDE, check=_fast(30)))
    cases.append(Case(9, "scenario run --plot FIFO", ("scenario", "run", "flat-unicycle", "--quick", "--plot", fifo_out), BAD, cwd=f,
                      limit=120))
    return cases


# ----------------------------------------------------------------------------
# class 2: files flatnr did not write, and edited ones
# ----------------------------------------------------------------------------
def _make(path: str, content: bytes) -> str:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "wb") as handle:
        handle.write(content)
    return path


#: the bytes of `flatnr report DI --out FILE` (deterministic), kept for the next build of the cases in this process
_GENERATED_REPORT: list[bytes] = []


def _generated_report(path: str, cwd: str) -> bool:
    """Write a report flatnr generated (for the double integrator) to ``path``: True when there is one.

    The command runs once per process; a second build of the cases (tests/test_hostile_campaign.py builds
    them three times) copies its bytes, the same file a second run would write."""
    if not _GENERATED_REPORT:
        proc = run_quietly([*flatnr_command(), "report", DI, "--out", path], cwd=cwd, timeout=300)
        if proc.returncode not in (0, 1) or not os.path.exists(path):
            return False
        _GENERATED_REPORT.append(open(path, "rb").read())
        return True
    _make(path, _GENERATED_REPORT[0])
    return True


def overwrite_cases(ws: Workspace, quick: bool) -> list[Case]:
    cases = []
    f = ws.folder("overwrite")
    readme = (ROOT / "README.md").read_bytes()
    cli = (ROOT / "flatnr" / "core" / "files.py").read_bytes()
    zeros = "0" * 64
    foreign = {
        "readme.md": readme,
        "cli.md": cli,
        "marker_anywhere.md": b"# notes\n\nthis was generated by flatnr once\n",
        "forged_header.md": f"<!-- generated by flatnr 0.1.0 sha256={zeros} -- x -->\nmine\n".encode(),
        "legacy.md": b"<!-- generated by flatnr -->\nmine\n",
        "empty.md": b"",
        "binary.md": bytes(range(256)) * 10,
        "header_second_line.md": f"mine\n<!-- generated by flatnr 0.1.0 sha256={zeros} -->\n".encode(),
        "foreign.json": b'{"generated_by": "flatnr", "mine": 1}\n',
        "forged.json": ('{"generated_by": "flatnr 0.1.0 sha256=' + zeros + '",\n"mine": 1}\n').encode(),
        "foreign.tex": b"% generated by flatnr\n\\documentclass{article}\n",
        "foreign.html": b"<!doctype html><p>mine</p>\n",
    }
    for i, (name, content) in enumerate(sorted(foreign.items())):
        path = _make(os.path.join(f, name), content)
        fmt = {".md": "md", ".json": "json", ".tex": "tex", ".html": "html"}[os.path.splitext(name)[1]]
        cases.append(Case(2, f"report --out a foreign file {name}", ("report", DI, "--format", fmt, "--out", path,
                                                                     "--timeout", T),
                          REFUSE, cwd=f, protect=(path,), quick=quick and i == 0))
    link = os.path.join(f, "link.md")
    os.symlink(os.path.join(f, "readme.md"), link)
    hard = os.path.join(f, "hard.md")
    os.link(os.path.join(f, "readme.md"), hard)
    for path in (link, hard):
        cases.append(Case(2, f"report --out {os.path.basename(path)} (to a foreign file)",
                          ("report", DI, "--out", path, "--timeout", T), REFUSE, cwd=f,
                          protect=(path, os.path.join(f, "readme.md"))))
    # generated, then edited
    edited = os.path.join(f, "edited.md")
    if _generated_report(edited, f):
        for k, change in enumerate((lambda b: b + b"\nmy note\n", lambda b: b.replace(b"\n", b"\r\n"),
                                    lambda b: b[:-1], lambda b: b"\n" + b)):
            path = _make(os.path.join(f, f"edited{k}.md"), change(open(edited, "rb").read()))
            cases.append(Case(2, f"report --out a generated file edited ({k})", ("report", DI, "--out", path,
                                                                                 "--timeout", T),
                              REFUSE, cwd=f, protect=(path,),
                              check=_message("--force") if k == 0 else None, quick=quick and k == 0))
        forced = _make(os.path.join(f, "forced.md"), open(edited, "rb").read() + b"x\n")
        cases.append(Case(2, "report --out an edited file --force", ("report", DI, "--out", forced, "--force",
                                                                     "--timeout", T), ANSWER, cwd=f))
    # verify --plot, sweep --out over foreign files
    png = _make(os.path.join(f, "mine.png"), b"\x89PNG\r\n\x1a\n" + b"\0" * 40)
    csv = _make(os.path.join(f, "mine.csv"), b"t,x\n0,1\n")
    npz = _make(os.path.join(f, "mine.npz"), b"PK\x05\x06" + b"\0" * 18)
    cases.append(Case(2, "verify --plot a foreign PNG", ("verify", DI, "--duration", "1", "--plot", png), REFUSE, cwd=f,
                      protect=(png,)))
    for path in (csv, npz):
        cases.append(Case(2, f"sweep --out a foreign {path[-3:]}", ("sweep", DI, "--alpha", "5:20:2", "--horizon",
                                                                    "0.1:0.3:2", "--duration", "1", "--out", path),
                          REFUSE, cwd=f, protect=(path,)))
    # codegen into folders holding foreign files
    for i, name in enumerate(("Makefile", "CMakeLists.txt", "main.c", "controller.json",
                              "double_integrator_controller.h", "double_integrator_controller.py")):
        out = os.path.join(f, f"gen_{i}")
        path = _make(os.path.join(out, name), b"# mine\n")
        keep = _make(os.path.join(out, "notes.txt"), b"keep me\n")
        target = "python" if name.endswith(".py") else "c"
        cases.append(Case(2, f"codegen --out a folder with a foreign {name}",
                          ("codegen", DI, "--target", target, "--out", out, "--timeout", T), REFUSE, cwd=f,
                          protect=(path, keep), quick=quick and i == 2))
    out = os.path.join(f, "gen_fifo")
    os.makedirs(out)
    fifo = _fifo(os.path.join(out, "main.c"))
    cases.append(Case(2, "codegen --out a folder with a FIFO named main.c", ("codegen", DI, "--target", "c", "--out", out,
                                                                              "--timeout", T),
                      REFUSE, cwd=f, protect=(fifo,), limit=60))
    out = os.path.join(f, "gen_dir")
    os.makedirs(os.path.join(out, "Makefile"))
    cases.append(Case(2, "codegen --out a folder with a folder named Makefile",
                      ("codegen", DI, "--target", "c", "--out", out, "--timeout", T), REFUSE, cwd=f,
                      protect=(os.path.join(out, "Makefile"),)))
    out = os.path.join(f, "gen_keep")
    keep = _make(os.path.join(out, "build", "obj.o"), b"\x7fELF")
    notes = _make(os.path.join(out, "README.txt"), b"mine\n")
    cases.append(Case(2, "codegen keeps the files it does not write", ("codegen", DI, "--target", "c", "--out", out,
                                                                        "--timeout", T),
                      ANSWER, cwd=f, protect=(keep, notes)))
    out = os.path.join(f, "gen_symlinked")
    target_dir = os.path.join(f, "gen_symlink_target")
    os.makedirs(target_dir)
    theirs = _make(os.path.join(target_dir, "theirs.txt"), b"mine\n")
    os.symlink(target_dir, out)
    cases.append(Case(2, "codegen --out a symlink to a folder", ("codegen", DI, "--target", "c", "--out", out),
                      ANSWER, cwd=f, protect=(theirs,)))
    models = os.path.join(f, "all_models")
    _make(os.path.join(models, "double_integrator.toml"), open(DI, "rb").read())
    out = os.path.join(f, "gen_all")
    mine = _make(os.path.join(out, "double_integrator", "Makefile"), b"# mine\n")
    cases.append(Case(2, "codegen --all over a foreign Makefile", ("codegen", "--all", "--models", models, "--out", out),
                      REFUSE, cwd=f, protect=(mine,)))
    proofs = os.path.join(f, "proofs_out")
    mine = _make(os.path.join(proofs, "double_integrator.md"), b"# my proof\n")
    cases.append(Case(2, "proofs --out over a foreign proof", ("proofs", "--models", models, "--out", proofs),
                      REFUSE, cwd=f, protect=(mine,), limit=600))
    # leftovers of killed runs
    for i, (label, content) in enumerate((("ours", None), ("foreign", b"mine\n"))):
        out = os.path.join(f, f"left_{label}")
        os.makedirs(out)
        tmp = os.path.join(f, f".left_{label}.flatnr-tmp-abcd1234")
        os.makedirs(tmp)
        protect = ()
        if content is not None:
            protect = (_make(os.path.join(tmp, "notes.txt"), content),)
        cases.append(Case(8, f"codegen next to a leftover temporary folder ({label})",
                          ("codegen", DI, "--target", "c", "--out", out, "--timeout", T),
                          ANSWER if content is None else REFUSE, cwd=f, protect=protect, check=_no_leftovers(f, out)
                          if content is None else None))
    named = _make(os.path.join(f, "tmpnames", ".flatnr-tmp-my-notes.txt"), b"mine\n")
    old = time.time() - 3600
    os.utime(named, (old, old))
    cases.append(Case(2, "report next to a user file named .flatnr-tmp-*", ("report", DI, "--out",
                                                                            os.path.join(f, "tmpnames", "r.md")),
                      ANSWER, cwd=f, protect=(named,)))
    return cases


def _no_leftovers(parent: str, out: str):
    def check(case, run):
        base = os.path.basename(out)
        left = [n for n in os.listdir(parent) if n.startswith(f".{base}.flatnr-")]
        return [("unexpected", f"leftovers after the run: {left}")] if left else []
    return check


# ----------------------------------------------------------------------------
# class 8: multi-file output killed at random moments, and concurrent runs
# ----------------------------------------------------------------------------
def tree_digests(folder: str) -> set:
    """The ``inputs sha256`` of every generated file of a codegen folder (one value: a consistent set)."""
    import re
    found = set()
    for path in glob.glob(os.path.join(folder, "*")):
        if os.path.isfile(path):
            with open(path, "rb") as handle:
                head = handle.read(4096).decode("utf-8", "replace")
            m = re.search(r"inputs sha256 ([0-9a-f]{16})|\"inputs_sha256\": \"([0-9a-f]+)", head)
            if m:
                found.add((m.group(1) or m.group(2))[:16])
    return found


def _consistent(folder: str) -> list[tuple[str, str]]:
    from flatnr.core.files import ownership
    problems = []
    if not os.path.isdir(folder):
        return problems
    digests = tree_digests(folder)
    if len(digests) > 1:
        problems.append(("touched", f"a mixed set of generated files: inputs {sorted(digests)}"))
    for path in glob.glob(os.path.join(folder, "*")):
        if os.path.isfile(path) and ownership(path) != "ours":
            problems.append(("touched", f"{os.path.basename(path)} is {ownership(path)}, not a complete generated file"))
    return problems


def kill_cases(ws: Workspace, quick: bool, rng) -> list[Case]:
    cases = []
    f = ws.folder("kill")
    out = os.path.join(f, "out")
    laws = ("dnrc", "snrc")
    times = [0.4, 0.8, 1.1, 1.4, 1.7, 2.0, 2.4, 3.0, 3.5, 4.5, 6.0, 8.0] + [rng.uniform(0.3, 5) for _ in range(8)]
    for i, after in enumerate(times):
        law = laws[i % 2]

        def check(case, run, law=law):
            problems = _consistent(out)
            rerun = run_quietly([*flatnr_command(), "codegen", UNI, "--target", "c", "--law", law,
                                 "--out", out, "--timeout", str(T)], cwd=f, timeout=300,
                                env=dict(os.environ, FLATNR_PROGRESS="0"))
            if rerun.returncode != 0:
                problems.append(("unexpected", f"the run after the kill failed: {rerun.stderr.strip()[-300:]}"))
            left = [n for n in os.listdir(f) if n.startswith(".out.flatnr-")]
            if left:
                problems.append(("unexpected", f"leftovers after the next run: {left}"))
            return problems + _consistent(out)
        cases.append(Case(8, f"codegen killed after {after:.2f} s (law {law}), then run again",
                          ("codegen", UNI, "--target", "c", "--law", law, "--out", out), frozenset({0}), cwd=f,
                          kill_after=after, check=check, quick=quick and i in (1, 5),
                          env=(("FLATNR_NO_CACHE", "1"),) if i % 3 == 0 else ()))
    # one file (write_atomic): killed at any moment, the file is absent, the old one or the new one
    report = os.path.join(f, "killed.md")
    for i, after in enumerate((1.5, 3.0, 4.5, 6.0, 8.0) if not quick else (3.0,)):
        def check_one(case, run):
            from flatnr.core.files import ownership
            state = ownership(report)
            return [] if state in ("absent", "ours") else [("touched", f"killed.md is {state} after the kill")]
        cases.append(Case(8, f"report --out killed after {after:g} s", ("report", UNI, "--format", "html", "--out",
                                                                       report, "--force"),
                          frozenset({0, 1}), cwd=f, kill_after=after, check=check_one, quick=quick and i == 0))
    # two runs racing for one folder
    race = os.path.join(f, "race")
    script = ("import subprocess, sys\n"
              f"cmd = lambda law: {flatnr_command()!r} + ['codegen', sys.argv[1], '--target', 'c', "
              "'--law', law, '--out', sys.argv[2]]\n"
              "ps = [subprocess.Popen(cmd(law), stdout=subprocess.PIPE, stderr=subprocess.PIPE) "
              "for law in ('dnrc', 'snrc', 'dnrc')]\n"
              "codes = [p.wait() for p in ps]\nprint(codes)\nsys.exit(0 if codes == [0, 0, 0] else 1)\n")
    for k in range(2 if quick else 4):
        cases.append(Case(8, f"three codegen runs racing for one folder ({k})", (sys.executable, "-c", script, UNI, race),
                          frozenset({0}), cwd=f, cli=False, limit=600, check=lambda c, r: _consistent(race),
                          quick=quick and k == 0))
    return cases


# ----------------------------------------------------------------------------
# classes 9 and 10: reference tables
# ----------------------------------------------------------------------------
def csv_cases(ws: Workspace, quick: bool) -> list[Case]:
    cases = []
    f = ws.folder("csv")
    bad = sorted(glob.glob(str(ROOT / "tests" / "bad_csv" / "*.csv")))
    for i, path in enumerate(bad):
        cases.append(Case(9, f"bad_csv/{os.path.basename(path)}", ("verify", UNI, "--reference", path, "--timeout", T),
                          REFUSE, cwd=f, limit=90, quick=quick and i % 10 == 0))
    rows = lambda n, t0=0.0, dt=0.1, v=0.01: "".join(f"{t0 + i * dt!r},{v * i!r},{v * i!r}\n" for i in range(n))  # noqa: E731
    header = "t,px,py\n"
    tables = {
        "cols_100k.csv": (("t,px,py," + ",".join(f"c{i}" for i in range(100_000)) + "\n").encode(), REFUSE),
        "cols_1024.csv": (("t,px,py," + ",".join(f"c{i}" for i in range(1021)) + "\n"
                           + "".join(f"{i},0,0," + ",".join("0" for _ in range(1021)) + "\n" for i in range(3))).encode(),
                          ANSWER),
        "dup_100k.csv": (("t,px,py," + ",".join("c" for _ in range(1020)) + "\n0,0,0\n").encode(), REFUSE),
        # 28 MB that take seconds to format: a function, written by the case's setup when the case runs (every
        # build of the campaign's cases, also of the --quick one that does not run it, paid for it)
        "rows_1000001.csv": (lambda: (header + rows(1_000_001, dt=1e-3)).encode(), REFUSE),
        "start_1000.csv": ((header + rows(50, t0=1000.0)).encode(), REFUSE),
        "start_negative.csv": ((header + rows(50, t0=-2.0)).encode(), ANSWER),
        "only_negative.csv": ((header + rows(5, t0=-10.0, dt=1.0)).encode(), frozenset({0, 1, 2})),
        "tiny_steps.csv": ((header + rows(50, dt=1e-12)).encode(), frozenset({0, 1, 2})),
        "subnormal_steps.csv": ((header + "0,0,0\n5e-324,0,0\n1e-323,0,0\n").encode(), frozenset({0, 1, 2})),
        "huge_values.csv": ((header + rows(30, v=1e300)).encode(), frozenset({1, 2})),
        "long_time.csv": ((header + "0,0,0\n1e9,1,1\n").encode(), REFUSE),
        "long_time_1e6.csv": ((header + "0,0,0\n1e6,1,1\n").encode(), REFUSE),
        "crlf.csv": ((header + rows(30)).replace("\n", "\r\n").encode(), ANSWER),
        "bom.csv": (b"\xef\xbb\xbf" + (header + rows(30)).encode(), ANSWER),
        "quoted.csv": (('"t","px","py"\n' + rows(30)).encode(), ANSWER),
        "spaces.csv": (("t , px , py\n" + rows(30).replace(",", " , ")).encode(), ANSWER),
        "reordered.csv": (("py,t,px\n" + "".join(f"0,{i * 0.1},0\n" for i in range(30))).encode(), ANSWER),
        "tabs.csv": ((header.replace(",", "\t") + rows(30).replace(",", "\t")).encode(), REFUSE),
        "trailing_comma.csv": (("t,px,py,\n" + rows(30).replace("\n", ",\n")).encode(), ANSWER),
        "unicode_header.csv": (("t,p\u0445,py\n" + rows(30)).encode(), REFUSE),
        "underscore_numbers.csv": ((header + "0,1_0,0\n1,2,2\n").encode(), frozenset({0, 1, 2})),
        "fullwidth_numbers.csv": ((header + "0,\uff11,0\n1,2,2\n").encode(), frozenset({0, 1, 2})),
        "nul_everywhere.csv": ((header + rows(5)).replace(",", ",\x00").encode(), REFUSE),
        "huge_field_quote.csv": ((header + '0,"' + "1" * 131072 + '",0\n').encode(), REFUSE),
        "unterminated_quote.csv": ((header + '0,"1,0\n1,2,2\n').encode(), REFUSE),
        "one_column.csv": (("t\n0\n1\n").encode(), REFUSE),
        "negative_zero.csv": ((header + "-0.0,0,0\n1,0,0\n").encode(), ANSWER),
    }
    for i, (name, (content, expect)) in enumerate(sorted(tables.items())):
        path, setup = os.path.join(f, name), None
        if callable(content):
            setup = lambda case, path=path, content=content: _make(path, content())  # noqa: E731
        else:
            _make(path, content)
        cases.append(Case(9 if name in ("cols_100k.csv", "rows_1000001.csv", "long_time.csv") else 10,
                          f"reference {name}", ("verify", UNI, "--reference", path, "--timeout", T, "--format", "json"),
                          expect, cwd=f, limit=120, check=_fast(60) if expect == REFUSE else None, setup=setup,
                          quick=quick and name in ("cols_100k.csv", "start_1000.csv", "huge_values.csv")))
    sparse = os.path.join(f, "sparse_65MB.csv")
    with open(sparse, "wb") as handle:
        handle.write(header.encode())
        handle.truncate(65 * 1024 * 1024)
    fifo = _fifo(os.path.join(f, "fifo.csv"))
    os.symlink("/dev/zero", os.path.join(f, "zero.csv"))
    os.symlink("/proc/self/status", os.path.join(f, "status.csv"))
    os.symlink(fifo, os.path.join(f, "link_fifo.csv"))
    for path, expect in ((sparse, REFUSE), (fifo, REFUSE), (os.path.join(f, "zero.csv"), REFUSE),
                         (os.path.join(f, "status.csv"), REFUSE), (os.path.join(f, "link_fifo.csv"), REFUSE),
                         (os.path.join(f, "missing.csv"), REFUSE), ("/etc/passwd", REFUSE), (f, REFUSE),
                         ("circle.csv", REFUSE), ("", REFUSE), ("circle\n", REFUSE), ("\u202ecircle", REFUSE),
                         ("x" * 100_000, REFUSE), ("../" * 50 + "etc/passwd.csv", REFUSE)):
        cases.append(Case(9, f"reference {path[-50:]!r}", ("verify", UNI, "--reference", path, "--timeout", T), expect,
                          cwd=f, limit=60, check=_fast(40)))
    cases.append(Case(9, "robustness --reference FIFO", ("robustness", UNI, "--reference", fifo, "--timeout", T),
                      REFUSE, cwd=f, limit=60))
    return cases


# ----------------------------------------------------------------------------
# classes 9 and 10: command-line values
# ----------------------------------------------------------------------------
def argv_cases(ws: Workspace, quick: bool) -> list[Case]:
    cases = []
    f = ws.folder("argv")
    numbers = ["0", "-1", "nan", "NaN", "inf", "-inf", "1e-300", "5e-324", "1e308", "1e9999", "0x10", " 5", "\uff15",
               "\u0663", "1_0", "", "abc", "1e", "--", "-0", "1e-7", "7" * 400]
    for i, value in enumerate(numbers):
        for option, command, extra, ok in (("--timeout", "check", (), ANSWER),
                                           ("--alpha", "verify", ("--duration", "1"), ANSWER),
                                           ("--horizon", "report", ("--format", "json"), ANSWER),
                                           ("--dt", "verify", ("--duration", "1"), ANSWER),
                                           ("--duration", "verify", (), ANSWER),
                                           ("--points", "check", (), ANSWER)):
            cases.append(Case(9, f"{command} {option} {value[:20]!r}",
                              (command, DI, *extra, option, value, *(("--timeout", T) if option != "--timeout" else ())),
                              ok | REFUSE, cwd=f, limit=200, quick=quick and i in (2, 8) and option == "--alpha"))
    sweep = ("sweep", DI, "--duration", "1", "--timeout", T)
    for i, (alpha, horizon) in enumerate((("1:100:1e9", "0.1:1:2"), ("1:100:0", "0.1:1:2"), ("1:0:5", "0.1:1:2"),
                                          ("nan:1:5", "0.1:1:2"), ("1:inf:5", "0.1:1:2"), ("a:b:c", "0.1:1:2"),
                                          ("::", "::"), ("1:100:-5", "0.1:1:2"), ("1e308:1e308:2", "0.1:1:2"),
                                          ("1:100:100000", "0.1:1:100000"), ("5:5:1", "0.1:0.1:1"),
                                          ("5e-324:1:2", "5e-324:1e-300:2"), ("1:2:3:4", "0.1:1:2"),
                                          ("1:100:2", "0.1:1e308:2"), ("-1:-2:2", "0.1:1:2"))):
        cases.append(Case(9, f"sweep --alpha {alpha} --horizon {horizon}", (*sweep, "--alpha", alpha, "--horizon", horizon),
                          ANSWER | REFUSE, cwd=f, limit=200, quick=quick and i == 0))
    for i, extra in enumerate((("--ic-samples", "0"), ("--ic-samples", "1000000000"), ("--ic-samples", "-1"),
                               ("--workers", "0"), ("--workers", "257"), ("--workers", "-1"),
                               ("--executor", "bogus"), ("--executor", "dask://127.0.0.1:1"),
                               ("--executor", "dask://[::1"), ("--dt", "1e-300"), ("--duration", "1e308"))):
        cases.append(Case(9, f"sweep {' '.join(extra)}", (*sweep, "--alpha", "5:20:2", "--horizon", "0.1:0.3:2", *extra),
                          ANSWER | BAD, cwd=f, limit=200))
    for i, argv in enumerate((("verify", DI, "--alpha", ",".join(["1"] * 65)), ("verify", DI, "--alpha", "1,2"),
                              ("verify", DI, "--alpha", ","), ("verify", DI, "--alpha", "1,,2"),
                              ("verify", DI, "--dt", "0.5", "--horizon", "0.1"), ("verify", DI, "--duration", "1e-300"),
                              ("verify", DI, "--duration", "1e9"), ("verify", DI, "--dt", "1e-6", "--duration", "1000"),
                              ("report", DI, "--dt", "1e-6"), ("report", DI, "--horizon", "1e15"),
                              ("verify", DI, "--law", "bogus"), ("verify", DI, "--format", "xml"),
                              ("codegen", DI, "--target", "rust", "--out", "o"), ("codegen", "--all", "--target", "c"),
                              ("codegen", DI, "--check"), ("codegen", DI), ("bogus",), ("check",), ("check", DI, DI),
                              ("check", DI, "--bogus"), ("scenario", "run", "../../etc/passwd"),
                              ("scenario", "run", "\u202ex"), ("scenario", "bogus"), ("--no-cache",), ("--debug",),
                              ("verify", DI, "--reference", "step", "--shape", "--duration", "1"),
                              ("verify", DI, "--law", "koopman", "--duration", "1"),
                              ("verify", DI, "--law", "linearised", "--duration", "1"),
                              ("codegen", DI, "--target", "c", "--law", "predictor_ff", "--out", "o_pf"),
                              ("report", DI, "--law", "predictor", "--alpha", "1e-300"))):
        cases.append(Case(10, f"{' '.join(argv)[:70]}", (*argv, *(("--timeout", T) if len(argv) > 2 and
                                                                   argv[0] != "scenario" else ())),
                          ANSWER | REFUSE, cwd=f, limit=250, quick=quick and i in (0, 7)))
    return cases


# ----------------------------------------------------------------------------
# class 7: a full disk (a small tmpfs; root only)
# ----------------------------------------------------------------------------
def _mounted(ws: Workspace, label: str, size: str) -> str | None:
    folder = ws.folder(label)
    if os.geteuid() != 0 or not shutil.which("mount"):
        return None
    proc = run_quietly(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", folder], cwd=ws.root, timeout=30)
    if proc.returncode != 0:
        return None
    ws.mounts.append(folder)
    return folder


def _fill(folder: str, leave: int) -> None:
    info = os.statvfs(folder)
    with open(os.path.join(folder, "filler.bin"), "wb") as handle:
        handle.write(b"\0" * max(0, info.f_bavail * info.f_frsize - leave))


def full_disk_cases(ws: Workspace, quick: bool) -> list[Case]:
    cases = []
    tiny = _mounted(ws, "fullfs-tiny", "64k")
    if tiny is None:
        return cases
    cases.append(Case(7, "report --out on a file system with 64 KiB free", ("report", DI, "--out",
                                                                          os.path.join(tiny, "r.md")),
                      ENV, cwd=tiny, check=_message("free"), quick=quick))
    full = _mounted(ws, "fullfs-codegen", "3m")
    out = os.path.join(full, "all")
    models = os.path.join(ws.folder("fullfs-models"), "models")
    shutil.copytree(MODELS, models)

    def setup(case):
        proc = run_quietly([*flatnr_command(), "codegen", "--all", "--models", os.path.join(models, "..", "one"),
                            "--out", out], cwd=full, timeout=300)
        _fill(full, int(1.1 * (1 << 20)))
        return proc

    os.makedirs(os.path.join(models, "..", "one"))
    shutil.copy(DI, os.path.join(models, "..", "one"))

    def check(case, run):
        problems = [("unexpected", f"leftovers on the full disk: {n}") for n in os.listdir(full) if ".flatnr-" in n]
        if os.path.isdir(os.path.join(out, "double_integrator")):
            problems += _consistent(os.path.join(out, "double_integrator"))
        else:
            problems.append(("touched", "the complete set written before is gone"))
        return problems
    cases.append(Case(7, "codegen --all (2.6 MB) onto a file system with 1.1 MiB free", ("codegen", "--all", "--models",
                                                                                        models, "--out", out),
                      ENV, cwd=full, setup=setup, check=check, limit=600))
    return cases


def all_cases(ws: Workspace, quick: bool, rng) -> list[Case]:
    return fs_cases(ws, quick) + overwrite_cases(ws, quick) + kill_cases(ws, quick, rng) + csv_cases(ws, quick) \
        + argv_cases(ws, quick) + full_disk_cases(ws, quick)


__all__ = ["all_cases", "snapshot", "scan_tree", "toml", "bundled", "tree_digests"]
