"""Names a model may declare (flatnr.core.names)."""
from __future__ import annotations

import pytest

from flatnr.core.expr import RESERVED_NAMES
from flatnr.core.names import identifier_problem


# ---------------------------------------------------------------- identifier_problem

@pytest.mark.parametrize("name", ["theta", "v_max", "L", "x1", "px", "px_d", "dx_dt", "a" * 64, "Theta_0"])
def test_identifier_accepted(name):
    assert identifier_problem(name) is None


@pytest.mark.parametrize("name, fragment", [
    ("for", "Python keyword"), ("lambda", "Python keyword"), ("match", "Python keyword"),
    ("None", "Python keyword"), ("int", "C keyword"), ("double", "C keyword"), ("NULL", "C"),
    ("main", "C"), ("sin", "function"), ("if_else", "function"), ("pi", "reserved"),
    ("e", "reserved"), ("E", "reserved"), ("I", "reserved"), ("oo", "reserved"), ("nan", "reserved"),
    ("inf", "reserved"), ("zoo", "reserved"), ("S", "reserved"), ("N", "reserved"),
    ("__x", "double underscore"), ("x__y", "double underscore"), ("1x", "start with a letter"),
    ("_x", "start with a letter"), ("px_d1", "derivative"), ("v_d12", "derivative"), ("a" * 65, "65 characters"),
    ("naïve", "'ï'"), ("x-y", "'-'"), ("x y", "' '"), ("", "empty"), ("θ", "ASCII"),
])
def test_identifier_rejected(name, fragment):
    problem = identifier_problem(name)
    assert problem is not None and fragment in problem
    assert "rename" in problem or "use" in problem or "shorten" in problem or "give" in problem


def test_every_reserved_name_is_rejected():
    for name in RESERVED_NAMES:
        assert identifier_problem(name) is not None
