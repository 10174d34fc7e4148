"""The persistent derivation cache: keys, hits, corruption, foreign folders, concurrency, --no-cache."""
import os
import pathlib
import stat
import subprocess
import sys

import pytest

import flatnr
from flatnr.core import cache
from flatnr.flat.derive import derive_transform

ROOT = pathlib.Path(__file__).resolve().parents[1]
UNICYCLE = str(ROOT / "models" / "unicycle.toml")


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("FLATNR_CACHE_DIR", str(folder))
    monkeypatch.delenv("FLATNR_NO_CACHE", raising=False)
    return folder


def _entries(folder):
    return sorted(folder.glob("*.pickle")) if folder.is_dir() else []


def test_second_derivation_comes_from_the_cache_and_equals_the_first(cache_dir):
    model = flatnr.load_model(UNICYCLE)
    first = derive_transform(model)
    assert not first.from_cache and len(_entries(cache_dir)) == 1
    second = derive_transform(model)
    assert second.from_cache and second.model is model
    assert second.state_map == first.state_map and second.input_map == first.input_map
    assert second.orders == first.orders and second.certificate == first.certificate


def test_key_depends_on_content_options_and_parameters(cache_dir):
    from dataclasses import replace

    import sympy

    a = flatnr.load_model(str(ROOT / "models" / "kinematic_bicycle.toml"))
    q = a.parameters[0]
    b = replace(a, parameters=(replace(q, value=q.value * 2, exact=q.exact * 2),) + a.parameters[1:])
    c = replace(a, dynamics=(a.dynamics[0] + sympy.Integer(0) * a.x[0] + a.x[1],) + a.dynamics[1:])
    fa, fb, fc = (cache.model_fingerprint(m) for m in (a, b, c))
    assert len({fa, fb, fc}) == 3
    assert fa == cache.model_fingerprint(flatnr.load_model(str(ROOT / "models" / "kinematic_bicycle.toml")))
    assert cache.cache_key("transform", fa, "x") != cache.cache_key("transform", fa, "y")
    assert cache.cache_key("transform", fa, "x") == cache.cache_key("transform", fa, "x")


def test_corrupt_and_truncated_entries_are_misses_and_removed(cache_dir):
    model = flatnr.load_model(UNICYCLE)
    derive_transform(model)
    (entry,) = _entries(cache_dir)
    data = entry.read_bytes()
    entry.write_bytes(data[:len(data) // 2])                  # truncated: checksum fails
    again = derive_transform(model)
    assert not again.from_cache
    (entry,) = _entries(cache_dir)
    payload = bytearray(entry.read_bytes())
    payload[-5] ^= 0xFF                                       # one flipped byte
    entry.write_bytes(bytes(payload))
    assert cache.load(entry.stem) is None and not entry.exists()


def test_a_folder_others_can_write_is_not_used(cache_dir, capsys):
    cache_dir.mkdir(mode=0o700)
    os.chmod(cache_dir, 0o777)
    assert not cache.store("k" * 64, {"a": 1})
    assert cache.load("k" * 64) is None
    assert "not private" in capsys.readouterr().err
    os.chmod(cache_dir, 0o700)
    assert cache.store("k" * 64, {"a": 1}) and cache.load("k" * 64) == {"a": 1}
    assert stat.S_IMODE(os.stat(cache_dir).st_mode) == 0o700


def test_disabled_cache_reads_and_writes_nothing(cache_dir, monkeypatch):
    monkeypatch.setenv("FLATNR_NO_CACHE", "1")
    derive_transform(flatnr.load_model(UNICYCLE))
    assert _entries(cache_dir) == []


@pytest.mark.slow
def test_concurrent_writers_leave_one_valid_entry(cache_dir):
    code = ("import sys, flatnr; from flatnr.flat.derive import derive_transform;"
            "t = derive_transform(flatnr.load_model(sys.argv[1])); print(t.orders)")
    procs = [subprocess.Popen([sys.executable, "-c", code, UNICYCLE], stdout=subprocess.PIPE, text=True,
                              env={**os.environ}) for _ in range(3)]
    outs = [p.communicate(timeout=300)[0] for p in procs]
    assert all(p.returncode == 0 for p in procs) and len(set(outs)) == 1
    assert len(_entries(cache_dir)) == 1 and not list(cache_dir.glob(".tmp-*"))
    assert derive_transform(flatnr.load_model(UNICYCLE)).from_cache


@pytest.mark.slow
def test_cli_check_answers_from_the_cache_and_no_cache_bypasses_it(cache_dir, capsys):
    """In-process (flatnr.cli.main): the cache is the folder, not the process; test_concurrent_writers_leave_one_
    valid_entry has separate processes sharing it, and the CLI's exit status in a real process is
    tests/test_cli_errors.py's."""
    from flatnr.cli import main

    def check(*argv):
        code = main(list(argv))
        return code, capsys.readouterr().out

    first, second = check("check", UNICYCLE), check("check", UNICYCLE)
    assert first[0] == second[0] == 0
    assert first[1] == second[1]
    before = set(_entries(cache_dir))
    fresh = check("--no-cache", "check", UNICYCLE)
    assert fresh[0] == 0 and "from the cache" not in fresh[1]
    assert set(_entries(cache_dir)) == before
    # the cached answer never hides an edited model file: the key is the file's content
    edited = cache_dir.parent / "edited.toml"
    edited.write_text(pathlib.Path(UNICYCLE).read_text().replace('px = "x"', 'px = "x + y"'))
    other = check("check", str(edited))
    assert other[1] != first[1]


def test_code_digest_covers_the_derivation_modules():
    names = set()
    for package in cache.CODE_PACKAGES:
        names |= {p.name for p in (ROOT / "flatnr" / package).glob("*.py")}
    assert {"solve.py", "derive.py", "certificate.py", "model.py", "loader.py"} <= names
