"""Which names a model may declare.

Declared names become sympy symbols, and later C and Python identifiers in
generated controllers, so they must be plain ASCII identifiers that collide
with no keyword of either language, no function or constant of the
expression language (flatnr.core.expr) and no derivative symbol (``px_d2``).
"""
from __future__ import annotations

import re

from flatnr.core.expr import PYTHON_KEYWORDS, FUNCTIONS, RESERVED_NAMES

__all__ = ["identifier_problem", "MAX_NAME_LENGTH"]

MAX_NAME_LENGTH = 64
_C_NAMES = frozenset("""
    auto break case char const continue default do double else enum extern float for goto if inline int
    long register restrict return short signed sizeof static struct switch typedef union unsigned void
    volatile while _Bool _Complex _Imaginary _Alignas _Alignof _Atomic _Generic _Noreturn _Static_assert
    _Thread_local NULL main bool true false assert errno EOF FILE stdin stdout stderr INFINITY NAN
    HUGE_VAL M_PI M_E size_t
""".split())


def identifier_problem(name: str) -> str | None:
    """Say why ``name`` cannot be declared in a model, or return None if it can.

    Parameters
    ----------
    name : str
        A proposed symbol name (state, input, parameter, ...).

    Returns
    -------
    str or None
        One sentence naming the problem and what to do, or None if allowed.
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__}")
    bad = next((c for c in name if not (c.isascii() and (c.isalnum() or c == "_"))), None)
    checks = [
        (not name, "the name is empty; give the symbol a name such as 'x1'"),
        (len(name) > MAX_NAME_LENGTH, f"'{name[:20]}...' is {len(name)} characters long "
                                      f"(limit {MAX_NAME_LENGTH}); shorten it"),
        (bad is not None, f"{name!r} contains {bad!r}; use only ASCII letters, digits and underscores"),
        ("__" in name, f"'{name}' contains a double underscore, which is reserved; use single underscores"),
        (not name[:1].isalpha(), f"'{name}' does not start with a letter; rename it to start with one"),
        (name in PYTHON_KEYWORDS, f"'{name}' is a Python keyword; rename it"),
        (name in _C_NAMES, f"'{name}' is a C keyword or standard C name and would break generated code; "
                           "rename it"),
        (name in FUNCTIONS, f"'{name}' is a function of the expression language; rename it"),
        (name in RESERVED_NAMES, f"'{name}' is a reserved constant name (sympy treats it specially); rename it"),
        (re.search(r"_d[0-9]+\Z", name) is not None,
         f"'{name}' ends in _d<digits>, which is reserved for derivative symbols; rename it"),
    ]
    return next((message for failed, message in checks if failed), None)
