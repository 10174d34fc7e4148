"""Shared model text and helpers of the loader tests."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from flatnr.core.errors import ModelError, Problem
from flatnr.core.loader import load_model

# A valid two-state, two-input model; tests edit it by text replacement.
BASE = '''name = "base"
description = "a valid model the tests break one piece at a time"

[states]
x = "position [m]"
v = "velocity [m/s]"

[inputs]
a = { description = "acceleration [m/s^2]", min = -1.0, max = 1.0 }
b = { description = "bias [m/s]", min = -2.0, max = 2.0 }

[parameters]
k = { value = 0.5, description = "gain [-]" }

[dynamics]
x = "v + b"
v = "k*a"

[flat_outputs]
y1 = "x"
y2 = "v"

[controller]
law = "dnrc"
horizon = 0.2
alpha = 20.0
dt = 0.01
'''

LINE = re.compile(r" \(line (\d+)\)$")


def write(tmp_path: Path, text: str, name: str = "model.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def problems_of(tmp_path: Path, text: str) -> tuple[Problem, ...]:
    path = write(tmp_path, text)
    with pytest.raises(ModelError) as info:
        load_model(path)
    for p in info.value.problems:
        assert p.source == str(path)
        assert str(p).startswith(f"{path}: ")
    return info.value.problems


def bare(key: str) -> str:
    """The key without its ' (line N)' suffix."""
    return LINE.sub("", key)


def line_of(problem: Problem) -> int | None:
    found = LINE.search(problem.key)
    return int(found.group(1)) if found else None


def only(problems, key: str) -> Problem:
    """The single problem with the bare ``key``."""
    matches = [p for p in problems if bare(p.key) == key]
    assert len(matches) == 1, [str(p) for p in problems]
    return matches[0]


def check(tmp_path, text, key, fragment, count: int | None = 1) -> Problem:
    """Load ``text``; assert one problem at ``key`` whose message contains ``fragment``."""
    problems = problems_of(tmp_path, text)
    problem = only(problems, key)
    assert fragment in problem.message, str(problem)
    if count is not None:
        assert len(problems) == count, [str(p) for p in problems]
    return problem


def sub(old: str, new: str, text: str = BASE) -> str:
    assert text.count(old) == 1, old
    return text.replace(old, new)


def drop_section(name: str, text: str = BASE) -> str:
    """Remove the [name] header and its entries."""
    return re.sub(rf"\[{name}\]\n(?:[^\[\n].*\n)*\n?", "", text)
