"""Tokenizer of the model-file expression language (see :mod:`flatnr.core.expr`).

A regular expression splits the text into numbers, names and operators; the
first character or operator the language does not have becomes a "bad" token
that carries the message the parser raises when it reaches it.
"""
from __future__ import annotations

import re
from typing import NamedTuple

__all__ = ["Token", "tokenize", "ALLOWED", "REGION"]

class Token(NamedTuple):
    kind: str          # "num", "name", "op", "bad" (carries a message) or "end"
    text: str
    pos: int
    message: str = ""


TOKEN_RE = re.compile(r"""
    (?P<space>[ \t\r\n]+)
  | (?P<num>(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?)(?P<tail>[A-Za-z0-9_.]*)
  | (?P<name>[A-Za-z_][A-Za-z0-9_]*)
  | (?P<bad>==|!=|//|&&|\|\|)
  | (?P<op>\*\*|<=|>=|[-+*/(),<>])
  | (?P<char>.)
""", re.VERBOSE | re.DOTALL)
ALLOWED = "allowed are numbers, names, + - * / **, < <= > >=, and, or, not, parentheses and commas"
REGION = "conditions describe operating regions, use < <= > >="
BAD_MESSAGES = {
    "^": "use ** for powers, not '^'", ".": "'.' is not allowed here (no attribute access)",
    "[": "indexing with '[' is not allowed", "]": "indexing with ']' is not allowed",
    "{": "braces are not allowed", "}": "braces are not allowed",
    '"': "string literals are not allowed", "'": "string literals are not allowed",
    "@": "'@' is not an operator here; use * to multiply", ";": "';' is not allowed; write a single expression",
    "=": "'=' (assignment) is not allowed in an expression",
    "==": f"'==' is not allowed: {REGION}", "!=": f"'!=' is not allowed: {REGION}",
    "!": "'!' is not allowed; use 'not'", "~": "use 'not' to negate a condition",
    "&": "use 'and' to combine conditions", "&&": "use 'and' to combine conditions",
    "|": "use 'or' to combine conditions", "||": "use 'or' to combine conditions",
    "//": "'//' (floor division) is not supported; use /", "%": "'%' (modulo) is not supported",
    "#": "comments are not allowed in expressions", ":": "':' is not allowed (no lambdas or slices)",
}


def tokenize(text: str) -> list[Token]:
    """Split ``text`` into tokens; the first problem becomes a "bad" token, raised when reached."""
    tokens: list[Token] = []
    for m in TOKEN_RE.finditer(text):
        kind, word, message = m.lastgroup, m.group(), ""
        if kind == "space":
            continue
        if kind == "tail":  # a number, plus any letters, digits or dots glued to it
            kind = "bad" if m.group("tail") else "num"
            message = f"malformed number '{word[:40]}' (put * between a number and a name)"
        elif kind == "char":
            kind = "bad"
            message = BAD_MESSAGES.get(word, f"unexpected character {word!r} (U+{ord(word):04X}); {ALLOWED}")
        elif kind == "bad":
            message = BAD_MESSAGES[word]
        tokens.append(Token(kind, word, m.start(), message))
        if kind == "bad":
            break
    tokens.append(Token("end", "", len(text)))
    return tokens
