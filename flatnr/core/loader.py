"""Model files (TOML) and Python dictionaries to validated :class:`Model` objects.

All checking of user input happens here, and every problem found is collected
so the user sees them all at once: ``path: key (line N): what is wrong``.
Expressions go through :mod:`flatnr.core.expr`, never through eval.

Limits (checked before any expression is parsed; the message names the limit):
:data:`MAX_FILE_BYTES` bytes per file, :data:`MAX_STATES` states,
:data:`MAX_INPUTS` inputs (and as many flat or tracked outputs),
:data:`MAX_PARAMETERS` parameters, :data:`MAX_CONDITIONS` region
inequalities; the controller step ``dt`` and the horizon are at least
:data:`MIN_DT` seconds; no number may be subnormal (nonzero and below
2.2e-308 in magnitude).  Only regular files are read (a FIFO or a device is
refused before it is opened, so it cannot block); a UTF-8 byte-order mark
at the start is accepted.
"""
from __future__ import annotations

import difflib
import errno
import math
import os
import re
import stat
import sys
from decimal import Decimal
from typing import Any, Mapping

import sympy

from flatnr.core.errors import ExpressionError, ModelError, Problem, UnreadableFileError
from flatnr.core.expr import nonsmooth_function, parse_condition, parse_expression, value_problem
from flatnr.core.lawnames import controller_keys, model_file_problem
from flatnr.core.names import identifier_problem
from flatnr.core.model import (
    PREDICTOR_METHODS,
    Condition,
    ControllerConfig,
    Input,
    Model,
    Output,
    Parameter,
    PredictorConfig,
    State,
    make_symbol,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

MAX_FILE_BYTES = 1_000_000
#: at most this many states, inputs, parameters and region inequalities in one model
MAX_STATES, MAX_INPUTS, MAX_PARAMETERS, MAX_CONDITIONS = 64, 64, 256, 256
#: the smallest controller step and horizon [s]
MIN_DT = 1e-6
#: the predictor laws integrate ``steps`` RK4/Euler steps of every state per controller step; the CasADi
#: graph (and the time to build it) grows with steps x states, which may be at most this
MAX_PREDICTOR_WORK = 2048
_TINY = sys.float_info.min          # below this (and nonzero) a double is subnormal
SECTIONS = ("name", "description", "states", "inputs", "parameters", "dynamics",
            "flat_outputs", "outputs", "assumptions", "controller")
#: every key some law reads (flatnr.core.lawnames): a file may configure a law that --law selects
CONTROLLER_KEYS = controller_keys()


class _Collector:
    """Accumulates problems with the file name and, where found, the line."""

    def __init__(self, source: str, lines: Mapping[str, int]):
        self.source = source
        self.lines = lines
        self.problems: list[Problem] = []

    def add(self, key: str, message: str) -> None:
        line = _line_of(key, self.lines)
        shown = f"{key} (line {line})" if line else key
        self.problems.append(Problem(self.source, shown, message))


def _line_of(key: str, lines: Mapping[str, int]) -> int | None:
    parts = key.split(".")
    while parts:
        found = lines.get(".".join(parts))
        if found:
            return found
        parts.pop()
    return None


_HEADER = re.compile(r"^\s*\[\s*([A-Za-z0-9_.\- ]+?)\s*\]\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-]+|\"[^\"]*\")\s*=")


def key_lines(text: str) -> dict[str, int]:
    """Map dotted keys ('dynamics.theta', 'states') to 1-based line numbers.

    tomllib does not report positions of keys, so we recover them with a
    line scanner; it only has to be good enough to point the user at a line.
    """
    out: dict[str, int] = {}
    section = ""
    in_string = False
    for number, line in enumerate(text.splitlines(), start=1):
        quotes = line.count('"""') + line.count("'''")
        if in_string:
            in_string = quotes % 2 == 0
            continue
        if quotes % 2 == 1:
            in_string = True  # the key on this line opens a multi-line string; its body is not TOML
        header = _HEADER.match(line)
        if header:
            section = header.group(1).replace(" ", "")
            out.setdefault(section, number)
            continue
        key = _KEY.match(line)
        if key:
            name = key.group(1).strip('"')
            out.setdefault(f"{section}.{name}" if section else name, number)
    return out


def load_model(path: str | os.PathLike) -> Model:
    """Read and validate a TOML model file.

    Raises
    ------
    ModelError
        With every problem found (unreadable file, TOML syntax, invalid keys,
        expressions, names); nothing is partially returned.
    """
    source = os.fspath(path)
    text = _read_text(source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ModelError([Problem(source, "", f"not valid TOML: {exc}; fix the syntax at that line")]) from None
    except ValueError as exc:  # e.g. Python's limit on the digits of an integer literal
        raise ModelError([Problem(source, "", f"a value is too large to read ({exc}); use a smaller number")]) from None
    except RecursionError:
        raise ModelError([Problem(source, "", "arrays or tables are nested too deeply; flatten them")]) from None
    return model_from_dict(data, source=source, lines=key_lines(text))


def regular_file(source: str, what: str = "model file", missing: str = "no such file; give the path of a model .toml file",
                 directory: str = "is a directory, not a model file; give a .toml file inside it") -> os.stat_result:
    """``os.stat`` of ``source`` when it is a regular file; else a :class:`ModelError` (exit 2) saying what it is.

    Checked before opening, so that a FIFO or a device never blocks the reader; a file that
    exists but cannot be examined (permissions, I/O) is an :class:`~flatnr.core.errors.UnreadableFileError` (exit 3).
    """
    try:
        info = os.stat(source)
    except FileNotFoundError:
        raise ModelError([Problem(source, "", missing)]) from None
    except NotADirectoryError:
        raise ModelError([Problem(source, "", f"no such file (a part of the path is not a folder); give the "
                                              f"path of a {what}")]) from None
    except (OSError, ValueError) as exc:
        raise UnreadableFileError([Problem(source, "", f"cannot read the file: {_os_reason(exc)}")]) from None
    kind = file_kind(info.st_mode)
    if kind == "directory":
        raise ModelError([Problem(source, "", directory)])
    if kind != "regular file":
        raise ModelError([Problem(source, "", f"is a {kind}, not a regular file; give the path of a {what} "
                                              "(flatnr reads regular files only)")])
    return info


def file_kind(mode: int) -> str:
    """``regular file``, ``directory``, ``FIFO (named pipe)``, ``socket``, ``character device``, ... of a mode."""
    for test, name in ((stat.S_ISREG, "regular file"), (stat.S_ISDIR, "directory"), (stat.S_ISFIFO, "FIFO (named pipe)"),
                       (stat.S_ISSOCK, "socket"), (stat.S_ISCHR, "character device"), (stat.S_ISBLK, "block device")):
        if test(mode):
            return name
    return "special file"


def _os_reason(exc: BaseException) -> str:
    return getattr(exc, "strerror", None) or str(exc) or type(exc).__name__


def read_regular(source: str, limit: int, what: str = "model file", **messages) -> bytes:
    """The bytes of the regular file ``source`` (at most ``limit``; larger files are refused before reading).

    ``messages``: ``missing`` and ``directory`` as for :func:`regular_file`.
    """
    info = regular_file(source, what, **messages)
    if info.st_size > limit:
        raise ModelError([Problem(source, "", f"file is {info.st_size} bytes; {what}s are limited to {limit} bytes")])
    try:
        fd = os.open(source, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise ModelError([Problem(source, "", messages.get("missing", f"no such file; give the path of a {what}"))]) \
            from None
    except OSError as exc:
        raise UnreadableFileError([Problem(source, "", f"cannot read the file: {_os_reason(exc)}")]) from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):        # replaced between the stat and the open
            raise ModelError([Problem(source, "", f"is not a regular file; give the path of a {what}")])
        chunks, size = [], 0
        while size <= limit:
            chunk = os.read(fd, min(1 << 20, limit + 1 - size))
            if not chunk:
                break
            chunks.append(chunk)
            size += len(chunk)
    except OSError as exc:
        if exc.errno == errno.EAGAIN:
            raise ModelError([Problem(source, "", f"is not a regular file; give the path of a {what}")]) from None
        raise UnreadableFileError([Problem(source, "", f"cannot read the file: {_os_reason(exc)}")]) from None
    finally:
        os.close(fd)
    raw = b"".join(chunks)
    if len(raw) > limit:       # a file that grows, or one whose size stat does not report (/proc)
        raise ModelError([Problem(source, "", f"file is more than {limit} bytes; {what}s are limited to "
                                              f"{limit} bytes")])
    return raw


def _read_text(source: str) -> str:
    raw = read_regular(source, MAX_FILE_BYTES)
    if raw.startswith(b"\xef\xbb\xbf"):           # a UTF-8 byte-order mark (Windows editors write one)
        raw = raw[3:]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError([Problem(source, "", f"not UTF-8 text (bad byte at offset {exc.start}); save the file as UTF-8")]) from None


def problem_at(model: Model, key: str, message: str, error: type = ModelError) -> ModelError:
    """A :class:`ModelError` (or ``error``) for ``key`` of ``model``'s file, with the key's line when the file
    is readable: ``path: key (line N): message``."""
    lines: Mapping[str, int] = {}
    if model.source and model.source != "<python>":
        try:
            lines = key_lines(_read_text(model.source))
        except ModelError:
            lines = {}
    col = _Collector(model.source, lines)
    col.add(key, message)
    return error(col.problems)


def predictor_problem(model: Model, law: str | None) -> ModelError | None:
    """The cap :data:`MAX_PREDICTOR_WORK` on the predictor laws (``law``, default the model's): a
    :class:`ModelError` naming ``controller.predictor.steps``, or None."""
    law = law or model.controller.law
    if law not in ("predictor", "predictor_ff"):
        return None
    steps = model.controller.predictor.steps
    work = steps * model.n
    if work <= MAX_PREDICTOR_WORK:
        return None
    return problem_at(model, "controller.predictor.steps",
                      f"{steps} steps x {model.n} states = {work} state updates per prediction; the {law} law allows "
                      f"at most {MAX_PREDICTOR_WORK} (steps x states, the cap on the predictor's size): use fewer steps")


def build_model(**sections: Any) -> Model:
    """Build a model from Python, with the same sections and checks as a TOML file.

    Examples
    --------
    >>> m = build_model(name="di", states={"p": "position", "w": "velocity"},
    ...                 inputs={"a": {"min": -1.0, "max": 1.0}},
    ...                 dynamics={"p": "w", "w": "a"}, flat_outputs={"y": "p"})
    >>> m.n, m.m
    (2, 1)
    """
    return model_from_dict(sections, source="<python>")


def model_from_dict(data: Mapping[str, Any], source: str = "<python>",
                    lines: Mapping[str, int] | None = None) -> Model:
    """Validate a dictionary with the model-file structure and build the model."""
    col = _Collector(source, lines or {})
    if not isinstance(data, Mapping):
        raise ModelError([Problem(source, "", "a model must be a table of sections")])
    _check_sizes(col, data)
    if col.problems:            # before any expression is parsed: the work is bounded by the caps
        raise ModelError(col.problems)
    for key in data:
        if key not in SECTIONS:
            col.add(str(key), f"unknown section{_suggest(str(key), SECTIONS)}; allowed: {', '.join(SECTIONS)}")

    name = _string(col, data, "name", required=True)
    if name is not None:
        problem = identifier_problem(name)
        if problem:
            col.add("name", f"model name {problem}")
    description = _string(col, data, "description") or ""

    taken: dict[str, str] = {}
    states = _states(col, data.get("states"), taken)
    inputs = _inputs(col, data.get("inputs"), taken)
    parameters = _parameters(col, data.get("parameters"), taken)

    symbols = {s.name: s.symbol for s in states}
    symbols.update({i.name: i.symbol for i in inputs})
    symbols.update({p.name: p.symbol for p in parameters})
    # names declared but rejected (invalid identifier, bad value) still parse, so that one mistake
    # is reported once and not again as "undeclared name" wherever the name is used
    for section in ("states", "inputs", "parameters"):
        table = data.get(section)
        for declared in table if isinstance(table, Mapping) else ():
            if isinstance(declared, str) and declared not in symbols:
                symbols[declared] = make_symbol(declared)
    input_symbols = {i.symbol for i in inputs}

    declared_states = [k for k in data["states"]] if isinstance(data.get("states"), Mapping) else []
    dynamics = _dynamics(col, data.get("dynamics"), states, symbols, declared_states)
    flat = _outputs(col, data, "flat_outputs", symbols, input_symbols, taken)
    n_flat = len(data["flat_outputs"]) if isinstance(data.get("flat_outputs"), Mapping) else 0
    n_inputs = len(data["inputs"]) if isinstance(data.get("inputs"), Mapping) else 0
    if n_flat and n_inputs and n_flat != n_inputs:
        col.add("flat_outputs", f"{n_flat} flat outputs declared for {n_inputs} inputs; "
                "a flat output has exactly one component per input")
    outputs = _outputs(col, data, "outputs", symbols, input_symbols, taken) or flat
    region = _region(col, data.get("assumptions"), symbols)
    controller = _controller(col, data.get("controller"), max(len(outputs), 1))

    values = {p.symbol: p.exact for p in parameters}
    checked = [(f"dynamics.{s.name}", e) for s, e in zip(states, dynamics) if e is not None]
    checked += [(f"flat_outputs.{o.name}", o.expr) for o in flat]
    checked += [(f"outputs.{o.name}", o.expr) for o in outputs if o not in flat]
    checked += [(f"assumptions.region[{i}]", c.expr) for i, c in enumerate(region)]
    for key, expr in checked if not col.problems else ():     # the parameter values, once everything parses
        problem = value_problem(expr, values)
        if problem:
            col.add(key, problem)
    if col.problems:
        raise ModelError(col.problems)
    return Model(name=name, description=description, states=states, inputs=inputs,
                 parameters=parameters, dynamics=dynamics, flat_outputs=flat,
                 outputs=outputs, region=region, controller=controller, source=source)


# --- sizes ---------------------------------------------------------------------

def _check_sizes(col, data: Mapping[str, Any]) -> None:
    """The caps on the number of entries (:data:`MAX_STATES` ...), checked before anything is parsed."""
    for section, limit, noun in (("states", MAX_STATES, "states"), ("inputs", MAX_INPUTS, "inputs"),
                                 ("parameters", MAX_PARAMETERS, "parameters"),
                                 ("flat_outputs", MAX_INPUTS, "flat outputs"), ("outputs", MAX_INPUTS, "outputs"),
                                 ("dynamics", MAX_STATES, "dynamics entries")):
        table = data.get(section)
        if isinstance(table, Mapping) and len(table) > limit:
            col.add(section, f"{len(table)} {noun} declared; flatnr handles at most {limit} "
                    f"(the cap on {noun} per model)")
    assumptions = data.get("assumptions")
    region = assumptions.get("region") if isinstance(assumptions, Mapping) else None
    if isinstance(region, list) and len(region) > MAX_CONDITIONS:
        col.add("assumptions.region", f"{len(region)} inequalities; flatnr handles at most {MAX_CONDITIONS} "
                "(the cap on region inequalities per model)")


# --- sections ------------------------------------------------------------------

def _suggest(word: str, choices) -> str:
    choices = list(choices)
    if len(choices) > 200:
        return ""  # difflib is quadratic in practice; huge files get no suggestions
    close = difflib.get_close_matches(word, choices, n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _string(col, data, key, required=False) -> str | None:
    if key not in data:
        if required:
            col.add(key, f"missing; add {key} = \"...\"")
        return None
    value = data[key]
    if not isinstance(value, str):
        col.add(key, f"must be a string, got {_kind(value)}")
        return None
    return value


def _kind(value: Any) -> str:
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def _table(col, value, key, required=True) -> Mapping[str, Any] | None:
    if value is None:
        if required:
            col.add(key, f"missing section; add a [{key}] table")
        return None
    if not isinstance(value, Mapping):
        col.add(key, f"must be a table, got {_kind(value)}")
        return None
    if required and not value:
        col.add(key, "is empty; declare at least one entry")
        return None
    return value


def _claim(col, taken: dict[str, str], section: str, name: str) -> bool:
    """Check a declared name is a valid identifier and not declared twice."""
    key = f"{section}.{name}"
    if not isinstance(name, str):
        col.add(key, f"names must be strings, got {_kind(name)}")
        return False
    problem = identifier_problem(name)
    if problem:
        col.add(key, problem)
        return False
    if name in taken:
        col.add(key, f"'{name}' is already declared in [{taken[name]}]; every name must be unique")
        return False
    taken[name] = section
    return True


def _description(col, key, value, allowed) -> tuple[str, Mapping[str, Any]]:
    """Entries are either "description" or a table with `description` and other keys."""
    if isinstance(value, str):
        return value, {}
    if isinstance(value, Mapping):
        for k in value:
            if k not in allowed:
                col.add(f"{key}.{k}", f"unknown key{_suggest(str(k), allowed)}; allowed: {', '.join(allowed)}")
        desc = value.get("description", "")
        if not isinstance(desc, str):
            col.add(f"{key}.description", f"must be a string, got {_kind(desc)}")
            desc = ""
        return desc, value
    col.add(key, f"must be a description string or a table, got {_kind(value)}")
    return "", {}


def _states(col, value, taken) -> tuple[State, ...]:
    table = _table(col, value, "states")
    out = []
    for name, entry in (table or {}).items():
        desc, _ = _description(col, f"states.{name}", entry, ("description",))
        if _claim(col, taken, "states", name):
            out.append(State(name, make_symbol(name), desc))
    return tuple(out)


def _digits(value: int) -> int:
    """Decimal digits of ``|value|`` without str() (Python refuses to print integers of more than 4300 digits)."""
    bits = abs(value).bit_length()
    if bits <= 4000:
        return len(str(abs(value)))
    return int(bits * math.log10(2)) + 1       # exact to one digit, enough for a message


def _show(value: Any, limit: int = 60) -> str:
    """A short, safe repr of a user value for messages (huge integers and long strings shortened)."""
    if isinstance(value, int) and not isinstance(value, bool) and abs(value).bit_length() > 200:
        return f"an integer of {_digits(value)} digits"
    text = repr(value)
    return text if len(text) <= limit else text[:limit - 3] + "..."


def _number(col, key, value, positive=False, minimum: float | None = None) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        col.add(key, f"must be a number, got {_kind(value)}")
        return None
    if isinstance(value, float) and not math.isfinite(value):
        col.add(key, f"must be finite, got {value}")
        return None
    if abs(value) > 1e15:  # before any float conversion: math.isfinite overflows on huge TOML integers
        col.add(key, f"{'a number with ' + str(_digits(value)) + ' digits' if isinstance(value, int) else value} "
                "is too large (|value| <= 1e15)")
        return None
    if value != 0 and abs(value) < _TINY:
        col.add(key, f"{value!r} is a subnormal number (nonzero but below {_TINY:.3g} in magnitude); "
                "use 0 or a larger value")
        return None
    if positive and value <= 0:
        col.add(key, f"must be positive, got {value}")
        return None
    if minimum is not None and value < minimum:
        col.add(key, f"{value:g} is below the smallest allowed value {minimum:g}")
        return None
    return float(value)


def _inputs(col, value, taken) -> tuple[Input, ...]:
    table = _table(col, value, "inputs")
    out = []
    for name, entry in (table or {}).items():
        key = f"inputs.{name}"
        desc, extra = _description(col, key, entry, ("description", "min", "max"))
        lo = _number(col, f"{key}.min", extra["min"]) if "min" in extra else None
        hi = _number(col, f"{key}.max", extra["max"]) if "max" in extra else None
        if lo is not None and hi is not None and not lo < hi:
            col.add(key, f"min ({lo:g}) must be less than max ({hi:g})")
        if _claim(col, taken, "inputs", name):
            out.append(Input(name, make_symbol(name), desc, lo, hi))
    return tuple(out)


def exact_number(value: float) -> sympy.Rational:
    """The exact rational of a number's shortest decimal text (0.3 -> 3/10)."""
    if isinstance(value, int):
        return sympy.Integer(value)
    return sympy.Rational(str(Decimal(repr(float(value)))))


def _parameters(col, value, taken) -> tuple[Parameter, ...]:
    table = _table(col, value, "parameters", required=False)
    out = []
    for name, entry in (table or {}).items():
        key = f"parameters.{name}"
        if isinstance(entry, Mapping):
            desc, extra = _description(col, key, entry, ("description", "value"))
            if "value" not in extra:
                col.add(key, "missing 'value'; write { value = 1.0, description = \"...\" }")
                continue
            raw = extra["value"]
            key = f"{key}.value"
        else:
            desc, raw = "", entry
        number = _number(col, key, raw)
        if number is not None and _claim(col, taken, "parameters", name):
            out.append(Parameter(name, make_symbol(name, number), number, exact_number(raw), desc))
    return tuple(out)


def _parse(col, key, text, symbols, condition=False):
    if not isinstance(text, str):
        col.add(key, f"must be an expression string, got {_kind(text)}")
        return None
    try:
        return (parse_condition if condition else parse_expression)(text, symbols)
    except ExpressionError as exc:
        col.add(key, str(exc))
        return None


def _dynamics(col, value, states, symbols, declared) -> tuple[sympy.Expr, ...]:
    table = _table(col, value, "dynamics")
    if table is None:
        return ()
    names = {str(n) for n in declared}
    for key in table:
        if key not in names:
            col.add(f"dynamics.{key}", f"'{key}' is not a declared state{_suggest(key, names)}")
    out = []
    for state in states:
        if state.name not in table:
            col.add("dynamics", f"missing the time derivative of state '{state.name}'; add {state.name} = \"...\"")
            continue
        out.append(_parse(col, f"dynamics.{state.name}", table[state.name], symbols))
    return tuple(out)


def _outputs(col, data, section, symbols, input_symbols, taken) -> tuple[Output, ...]:
    table = _table(col, data.get(section), section, required=False)
    out = []
    for name, text in (table or {}).items():
        key = f"{section}.{name}"
        expr = _parse(col, key, text, symbols)
        if section == "flat_outputs" and expr is not None and nonsmooth_function(expr):
            col.add(key, f"uses {nonsmooth_function(expr)}, which is not differentiable everywhere (its derivatives "
                    "are impulses; sympy writes sqrt(x**2) as abs(x)): a flat output is differentiated up to its "
                    "order, so write a smooth expression")
            expr = None
        if section == "flat_outputs":
            ok = _claim(col, taken, section, name)
        else:  # tracked outputs may reuse flat output names
            problem = identifier_problem(name)
            ok = problem is None and (taken.get(name) in (None, "flat_outputs"))
            if problem:
                col.add(key, problem)
            elif not ok:
                col.add(key, f"'{name}' is already declared in [{taken[name]}]")
        used_inputs = sorted(str(s) for s in expr.free_symbols & input_symbols) if expr is not None else []
        if used_inputs:
            col.add(key, f"depends on the input(s) {', '.join(used_inputs)}; outputs may use states and parameters only")
        elif expr is not None and ok:
            out.append(Output(name, expr, text))
    return tuple(out)


def _region(col, value, symbols) -> tuple[Condition, ...]:
    table = _table(col, value, "assumptions", required=False)
    if table is None:
        return ()
    for k in table:
        if k != "region":
            col.add(f"assumptions.{k}", f"unknown key{_suggest(str(k), ['region'])}; allowed: region")
    region = table.get("region", [])
    if isinstance(region, str):
        region = [region]
    if not isinstance(region, list):
        col.add("assumptions.region", f"must be an array of inequality strings, got {_kind(region)}")
        return ()
    out = []
    for i, text in enumerate(region):
        expr = _parse(col, f"assumptions.region[{i}]", text, symbols, condition=True)
        if expr is not None:
            out.append(Condition(expr, text))
    return tuple(out)


def _controller(col, value, n_outputs) -> ControllerConfig:
    table = _table(col, value, "controller", required=False)
    if table is None:
        return ControllerConfig()
    for k in table:
        if k not in CONTROLLER_KEYS:
            col.add(f"controller.{k}", f"unknown key{_suggest(str(k), CONTROLLER_KEYS)}; allowed: {', '.join(CONTROLLER_KEYS)}")
    base = ControllerConfig()
    law = table.get("law", base.law)
    problem = model_file_problem(law) if isinstance(law, str) else f"must be a string naming a law, got {_kind(law)}"
    if problem:
        col.add("controller.law", problem)
        law = base.law
    horizon = (_number(col, "controller.horizon", table["horizon"], positive=True, minimum=MIN_DT)
               if "horizon" in table else base.horizon)
    dt = _number(col, "controller.dt", table["dt"], positive=True, minimum=MIN_DT) if "dt" in table else base.dt
    alpha = _alpha(col, table.get("alpha", list(base.alpha)), n_outputs)
    if horizon and dt and dt > horizon:
        col.add("controller.dt", f"the controller step dt = {dt:g} exceeds the horizon T = {horizon:g}")
    predictor = _predictor(col, table.get("predictor"))
    gamma = None
    if "icbf" in table:
        icbf = table["icbf"]
        if isinstance(icbf, Mapping) and set(icbf) <= {"gamma"}:
            gamma = _number(col, "controller.icbf.gamma", icbf.get("gamma", 1.0), positive=True)
        else:
            col.add("controller.icbf", "must be a table { gamma = <positive number> }")
    return ControllerConfig(law=law, horizon=horizon or base.horizon, alpha=alpha, dt=dt or base.dt,
                            predictor=predictor, icbf_gamma=gamma)


def _alpha(col, value, n_outputs) -> tuple[float, ...]:
    values = value if isinstance(value, list) else [value]
    if isinstance(value, list) and len(values) not in (1, n_outputs):
        col.add("controller.alpha", f"give one alpha or one per output ({n_outputs}), got {len(values)}")
        return ControllerConfig().alpha
    out = [_number(col, "controller.alpha", v, positive=True) for v in values]
    return tuple(v for v in out if v is not None) or ControllerConfig().alpha


def _predictor(col, value) -> PredictorConfig:
    if value is None:
        return PredictorConfig()
    if not isinstance(value, Mapping):
        col.add("controller.predictor", "must be a table { method = \"rk4\", steps = 8 }")
        return PredictorConfig()
    for k in value:
        if k not in ("method", "steps"):
            col.add(f"controller.predictor.{k}", "unknown key; allowed: method, steps")
    method = value.get("method", "rk4")
    if not isinstance(method, str) or method not in PREDICTOR_METHODS:
        col.add("controller.predictor.method", f"unknown method {_show(method)}; choose one of "
                f"{', '.join(PREDICTOR_METHODS)}")
        method = "rk4"
    steps = value.get("steps", 8)
    if isinstance(steps, bool) or not isinstance(steps, int) or not 1 <= steps <= 10_000:
        col.add("controller.predictor.steps", f"must be an integer from 1 to 10000, got {_show(steps)}")
        steps = 8
    return PredictorConfig(method, steps)
