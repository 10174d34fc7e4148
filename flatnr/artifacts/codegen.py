"""Code generation of fast, self-contained NR controllers (C and Python).

    generate(model, "c", out)        -> paths written (C library, controller.json, example, Makefile, CMakeLists.txt)
    generate(model, "c", out, real="float")   -> the same in single precision (microcontrollers)
    generate(model, "python", out)   -> paths written (module + its CPython extension, the C library, controller.json)
    generate_all()                   -> every bundled model into codegen/<name>/: one tree, both targets

The layout and the file roles are :mod:`flatnr.artifacts.codegen_files`'s.

The hand-off follows acados_template: a :class:`~flatnr.control.laws.Law` becomes a
plain dict (:func:`context`), which jinja2 templates named after their target
(``controller.h.j2`` ...) render with ``StrictUndefined``.  The numeric core
is the law's CasADi graph (its raw ``step`` and ``init``) printed as C by
:mod:`flatnr.artifacts.cemit` -- the predictor laws' sensitivities in vector lanes, shared
trigonometry (:func:`core_unit`; CasADi's own generator for a graph it cannot print) -- in
one translation unit ``<name>_casadi.c`` whose exported symbols all start with
``<name>_`` (two controllers link into one program); ``<name>_controller.c`` includes it
so that the step inlines into the wrapper.  The example plant
(``<name>_plant_casadi.c``: ``f``, the tracked outputs ``h`` and their rate)
is CasADi's C.  Generated code includes standard headers only (the Python extension also
Python's and numpy's).

Every file's first line is flatnr's header with the sha256 of the rest of the file
(:mod:`flatnr.core.files`; for ``controller.json`` its ``generated_by`` key); a banner
below it gives the sha256 (16 hex digits) of the file's inputs: the model file text, the
law, alpha, horizon, dt, the flatnr and CasADi versions and the templates
(``controller.json`` holds it as ``inputs_sha256``).  There is one digest per
controller: nothing a template sees depends on the target, so the library
files are byte-identical whichever target wrote them.  CasADi's C is
deterministic (no timestamps or addresses; checked across processes with
different hash seeds), so regenerating is byte-identical.  A folder is written
as one transaction (:func:`flatnr.core.files.write_tree`).

Everything from the model that reaches a file -- names, the model file's name,
descriptions, numbers -- goes through :mod:`flatnr.core.sanitize` for the place it
goes (C comment, C string, identifier, Python comment or string, Makefile, CMake).

The generated step (``<name>_step``) adds to the law's statuses (:data:`STATUS`):
``SATURATED`` (5) when the law's input is outside ``[umin, umax]``: the input is
clipped, *and the controller state keeps the clipped input* (its last NU
entries); ``INVALID_PARAMS`` (6) when a run-time parameter is not valid
(alpha, horizon, dt finite and > 0, umin <= umax, no NaN bound, model
parameters finite).  Clipping is the wrapper's, not the law's: the CasADi law
is what the stability analysis, the local linearisation and the sweeps are
about (unsaturated), and simulations model saturation as the actuator's
(:mod:`flatnr.sim.loop`).  Status 0 and 5 imply a finite input inside the
bounds; on every other status the last input is held (the safe input --
mid-range of finite bounds, else 0 clipped to them -- when it is not finite).
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import tempfile
import warnings
from collections.abc import Sequence
from functools import cache, lru_cache
from importlib import resources

import casadi as ca
import jinja2
import numpy as np

from flatnr.artifacts.cemit import REALS, SINCOS_LIMIT, emit_unit, unsupported
from flatnr.artifacts.codegen_example import example_point
from flatnr.artifacts.codegen_files import (METADATA, METADATA_SCHEMA, TARGETS, library_headers, library_sources,
                                            metadata_json, read_text, stale_paths, tree_files, write_all)
from flatnr.artifacts.codegen_resources import resources as measured_resources
from flatnr.control.laws import MAX_MAGNITUDE, STATUS, Law, law_from_model
from flatnr.core import sanitize
from flatnr.core.casadi_bridge import C_WARNING_PRAGMAS, codegen_options
from flatnr.core.errors import FlatnrError
from flatnr.core.files import is_stamped, stamp, syntax_of
from flatnr.core.model import Model
from flatnr.core.names import identifier_problem
from flatnr.core.parallel import process_map
from flatnr.core.plant import plant_of
from flatnr.core.version import __version__

__all__ = ["REALS", "STATUS_MACROS", "TARGETS", "context", "core_unit", "example_point", "function_unit", "generate",
           "generate_all", "inputs_digest", "render", "render_all", "render_tree"]

#: macro suffix of each status code in the generated header (``<NAME>_STATUS_OK`` ...)
STATUS_MACROS = {0: "OK", 1: "NONFINITE_INPUT", 2: "SINGULAR_JACOBIAN", 3: "SINGULAR_FLAT", 4: "NONFINITE_RESULT",
                 5: "SATURATED", 6: "INVALID_PARAMS"}
#: the header's note on every generated file
NOTE = "do not edit; regenerate with flatnr codegen"
#: fields of ``<name>_params_t`` besides the model parameters
FIXED_FIELDS = ("alpha", "horizon", "dt", "umin", "umax")
#: example main.c: closed loop for EXAMPLE_DURATION s, EXAMPLE_SUBSTEPS Euler steps per controller step
EXAMPLE_DURATION = 5.0
EXAMPLE_SUBSTEPS = 10
#: the example's reference moves by this fraction of max(1, |y0|) away from the initial output, along a
#: smoothstep over EXAMPLE_RAMP s (a step would ask for more than the input bounds of e.g. the crane allow)
EXAMPLE_STEP = 0.01
EXAMPLE_RAMP = 2.0
_IDENT = re.compile(r"[A-Za-z][A-Za-z0-9_]*\Z")
_REF = re.compile(r"[A-Za-z][A-Za-z0-9_]*'?\(t\+T\)\Z")
#: object-like macros of the standard headers we include (some only outside strict C99) and of CasADi's headers
_C_MACROS = re.compile(r"(M_\w+|FP_\w+|HUGE_VAL\w*|MATH_ERR\w+|math_errhandling|BUFSIZ|FILENAME_MAX|FOPEN_MAX"
                       r"|L_tmpnam|SEEK_\w+|TMP_MAX|P_tmpdir|(?i:casadi_\w*))\Z")
_TEMPLATES = ("controller.h.j2", "controller.c.j2", "main.c.j2", "Makefile.j2", "CMakeLists.txt.j2",
              "controller.py.j2", "controller_ext.c.j2", "sincos4.c.j2")


# ----------------------------------------------------------------------------
# templates: every value through flatnr.core.sanitize
# ----------------------------------------------------------------------------
def _real_number(value, real: str = "double") -> str:
    """A C literal of the library's real type (``1.5f`` for float; infinities as macros)."""
    text = sanitize.c_number(value)
    if real == "float" and np.isfinite(float(value)):
        text = text + ("f" if any(c in text for c in ".eE") else ".0f")
    return text


@cache
def _env() -> jinja2.Environment:
    loader = jinja2.FileSystemLoader(str(resources.files("flatnr.artifacts") / "templates"))
    env = jinja2.Environment(loader=loader, undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             trim_blocks=True, lstrip_blocks=True, autoescape=False)
    env.filters.update(cnum=sanitize.c_number, rnum=_real_number, pynum=sanitize.py_number, comment=sanitize.c_comment,
                       pycomment=sanitize.py_comment, mkcomment=sanitize.make_comment,
                       cmcomment=sanitize.cmake_comment, cstr=sanitize.c_string, pystr=sanitize.py_string,
                       cident=sanitize.c_identifier, mkword=sanitize.make_word)
    return env


@cache
def _templates_digest() -> str:
    folder = resources.files("flatnr.artifacts") / "templates"
    h = hashlib.sha256()
    for name in _TEMPLATES:
        h.update(name.encode() + b"\0" + (folder / name).read_bytes() + b"\0")
    return h.hexdigest()


# ----------------------------------------------------------------------------
# inputs: validation and digest
# ----------------------------------------------------------------------------
def _positive(what: str, value) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise FlatnrError(f"{what} must be a number, got {sanitize.line(repr(value))}") from None
    if not (np.isfinite(value) and value > 0):
        raise FlatnrError(f"{what} must be a positive finite number, got {value!r}")
    return value


def _alpha(alpha, default: np.ndarray) -> tuple[float, ...]:
    if alpha is None:
        return tuple(float(a) for a in default)
    values = [alpha] if np.ndim(alpha) == 0 else list(alpha)
    if len(values) == 1:
        values = values * len(default)
    if len(values) != len(default):
        raise FlatnrError(f"alpha needs one value or one per tracked output ({len(default)}), got {len(values)}")
    return tuple(_positive("alpha", a) for a in values)


def _check_names(model: Model, law: Law) -> None:
    """Names reach C and Python only as validated identifiers (and never collide with our fields)."""
    declared = [("model name", model.name)] + [("state", n) for n in model.state_names] + \
        [("input", n) for n in model.input_names] + [("parameter", q.name) for q in model.parameters]
    for kind, name in declared:
        problem = identifier_problem(name) if isinstance(name, str) else "it is not a string"
        if not problem and _C_MACROS.match(name) or name.upper().startswith(model.name.upper() + "_"):
            problem = "it is (or may be) a macro name of the C headers the generated code includes; rename it"
        if problem or not _IDENT.match(name):
            raise FlatnrError(f"{model.source}: {kind} '{name}' cannot be used in generated code: "
                              f"{problem or 'not a plain identifier'}")
    for kind, names in (("controller state", law.state_names), ("output", law.output_names)):
        for name in names:
            if not _IDENT.match(name):
                raise FlatnrError(f"{model.source}: {kind} name {name!r} is not a C identifier; rename it")
    for name in law.ref_names:
        if not _REF.match(name):
            raise FlatnrError(f"{model.source}: reference name {name!r} is not of the form y(t+T)")
    for q in model.parameters:
        if q.name in FIXED_FIELDS:
            raise FlatnrError(f"{model.source}: parameters.{q.name}: the name collides with the field "
                              f"'{q.name}' of {model.name}_params_t in generated code; rename the parameter")


def _model_text(model: Model) -> str:
    """The model file's text, or a canonical dump of a model built in Python."""
    if model.source and os.path.isfile(model.source):
        with open(model.source, encoding="utf-8") as handle:
            return handle.read()
    data = {"name": model.name, "description": model.description,
            "states": [[s.name, s.description] for s in model.states],
            "inputs": [[i.name, i.description, i.min, i.max] for i in model.inputs],
            "parameters": [[q.name, q.value, q.description] for q in model.parameters],
            "dynamics": [str(e) for e in model.dynamics],
            "flat_outputs": [[o.name, str(o.expr)] for o in model.flat_outputs],
            "outputs": [[o.name, str(o.expr)] for o in model.outputs],
            "region": [c.text for c in model.region], "controller": repr(model.controller)}
    return json.dumps(data, sort_keys=True)


def inputs_digest(model: Model, law: Law, alpha, horizon: float, dt: float, real: str = "double") -> str:
    """sha256 (16 hex digits) of everything a generated file depends on (one per controller, any target)."""
    data = {"model": _model_text(model), "law": law.kind, "icbf_gamma": law.icbf_gamma,
            "alpha": list(alpha), "horizon": horizon, "dt": dt, "flatnr": __version__, "casadi": ca.__version__,
            "templates": _templates_digest(), "metadata_schema": METADATA_SCHEMA}
    if law.convention != "per_output":
        data["convention"] = law.convention
    if real != "double":
        data["real"] = real
    return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]


# ----------------------------------------------------------------------------
# CasADi C sources
# ----------------------------------------------------------------------------
def _renamed(function: ca.Function, name: str) -> ca.Function:
    sx_in = function.sx_in()
    return ca.Function(name, sx_in, function.call(sx_in), function.name_in(), function.name_out())


def _casadi_c(functions: Sequence[ca.Function], stem: str, banner: str, real: str = "double") -> dict[str, str]:
    """CasADi's C of ``functions`` in one translation unit ``stem.c`` / ``stem.h``, with our banner."""
    with tempfile.TemporaryDirectory(prefix="flatnr-codegen-") as tmp:
        generator = ca.CodeGenerator(f"{stem}.c", codegen_options(real))
        for f in functions:
            generator.add(f)
        generator.generate(tmp + os.sep)
        texts = {}
        for ext in (".c", ".h"):
            with open(os.path.join(tmp, stem + ext), encoding="utf-8") as handle:
                texts[stem + ext] = handle.read()
    for fn, text in texts.items():
        if re.search(r"0x[0-9a-fA-F]{6,}", text):      # a pointer value would make the file irreproducible
            raise RuntimeError(f"CasADi's {fn} contains what looks like an address; cannot generate reproducibly")
    return {f"{stem}.c": banner + C_WARNING_PRAGMAS + texts[f"{stem}.c"], f"{stem}.h": banner + texts[f"{stem}.h"]}


def _outputs(law: Law) -> tuple:
    """The law's tracked outputs, in its order."""
    return plant_of(law.model).outputs_named(law.output_names)


def _plant_functions(law: Law, name: str) -> list[ca.Function]:
    """``f(x, u, p)``, ``h(x, p)`` and ``h_x f`` (the outputs' rate) for the example plant."""
    x, u, p, f, h = plant_of(law.model).graphs(_outputs(law))
    return [ca.Function(f"{name}_plant_f", [x, u, p], [f], ["x", "u", "p"], ["xdot"]),
            ca.Function(f"{name}_plant_h", [x, p], [h], ["x", "p"], ["y"]),
            ca.Function(f"{name}_plant_hdot", [x, u, p], [ca.jtimes(h, x, f)], ["x", "u", "p"], ["ydot"])]


def _work(functions: Sequence[ca.Function]) -> dict:
    """Work-array sizes (at least 1: C has no zero-length arrays)."""
    return {k: max([1] + [int(getattr(f, f"sz_{k}")()) for f in functions]) for k in ("arg", "res", "iw", "w")}


@cache
def _kernel_source(name: str) -> str:
    return _env().get_template("sincos4.c.j2").render(prefix=name, PREFIX=name.upper(), limit=SINCOS_LIMIT)


def function_unit(fn: ca.Function, c_name: str, real: str = "double"):
    """:class:`flatnr.artifacts.cemit.Unit` of one SX function printed as the controllers' core is
    (shared trigonometry, ``<c_name>_direct``), in ``<c_name>_casadi.c``/``.h`` form: e.g. a shaped
    target (:mod:`flatnr.control.shaping`) for the same target as the controller.  Raises
    ``ValueError`` for a graph with an operation the printer has no C for."""
    missing = unsupported([fn])
    if missing is not None:
        raise ValueError(f"{fn.name()}: {missing}")
    P = c_name.upper()
    comment = (f"/* {fn.name()}: compiled on its own this file exports both calling conventions; a file that\n"
               f" * includes it to inline the function defines {P}_CORE_INCLUDED and {P}_CORE_API static first. */\n")
    return emit_unit(c_name, [(c_name, fn)], real, _kernel_source, comment=comment)


@lru_cache(maxsize=16)
def core_unit(law: Law, name: str, real: str = "double") -> tuple[str, str, dict, str]:
    """``(<name>_casadi.c text, .h text, work sizes, printer)`` of the law's step and init, without banner.

    The law's graph printed by :mod:`flatnr.artifacts.cemit` (its kernel in vector lanes when it has
    one); CasADi's own generator (``printer`` ``"casadi"``) for a graph with an operation the
    printer has no C for.
    """
    step, init = _step_of(law), law.init
    if unsupported([step, init]) is None:
        entry = law.kernel if law.kernel is not None and law.kernel.lanes > 1 else step
        unit = emit_unit(name, [(f"{name}_casadi_step", entry), (f"{name}_casadi_init", init)], real,
                         _kernel_source)
        return unit.source, unit.header, dict(unit.sizes), "flatnr"
    functions = [_renamed(step, f"{name}_casadi_step"), _renamed(init, f"{name}_casadi_init")]
    texts = _casadi_c(functions, f"{name}_casadi", "", real)
    source, header = texts[f"{name}_casadi.c"].replace(C_WARNING_PRAGMAS, "", 1), texts[f"{name}_casadi.h"]
    direct = [_direct_wrapper(f, real) for f in functions]
    guard = "#ifdef __cplusplus\n} /* extern \"C\" */\n#endif\n"
    source = source.replace(guard, "".join(text for text, _ in direct) + guard) if guard in source else \
        source + "".join(text for text, _ in direct)
    header = header.replace(guard, "".join(decl for _, decl in direct) + guard) if guard in header else \
        header + "".join(decl for _, decl in direct)
    return source, header, _work(functions), "casadi"


def _direct_wrapper(fn: ca.Function, real: str) -> tuple[str, str]:
    """``<name>_direct(a0, ..., r0, ...)`` around CasADi's generated ``<name>`` (work arrays on the stack)."""
    n_in, n_out, c = fn.n_in(), fn.n_out(), fn.name()
    sig = f"int {c}_direct(" + ", ".join([f"const {real}* a{i}" for i in range(n_in)] +
                                         [f"{real}* r{o}" for o in range(n_out)]) + ")"
    body = (f"{sig} {{\n    const {real}* arg[{max(1, fn.sz_arg())}] = {{{', '.join(f'a{i}' for i in range(n_in))}}};\n"
            f"    {real}* res[{max(1, fn.sz_res())}] = {{{', '.join(f'r{o}' for o in range(n_out))}}};\n"
            f"    long long int iw[{max(1, fn.sz_iw())}];\n    {real} w[{max(1, fn.sz_w())}];\n"
            f"    return {c}(arg, res, iw, w, 0);\n}}\n\n")
    return body, f"{sig};\n"


# ----------------------------------------------------------------------------
# context and rendering
# ----------------------------------------------------------------------------
def _banner(digest: str, source: str, what: str) -> list[str]:
    """The banner below the header: raw text, each template sanitises it for its language."""
    return [f"inputs sha256 {digest} (model {source}, {what})"]


def _c_banner(banner: Sequence[str]) -> str:
    return "/* " + "\n * ".join(sanitize.c_comment(line) for line in banner) + "\n */\n"


def _real(real) -> str:
    if real not in REALS:
        raise FlatnrError(f"--real must be one of {', '.join(REALS)}, got {sanitize.line(repr(real))}")
    return real


def context(model: Model, law: Law, alpha=None, horizon=None, dt=None, real: str = "double") -> dict:
    """Everything the templates need, as a plain dict of strings, numbers and lists.

    It does not know the target: whatever is rendered from it is the same for both.
    ``real``: the C type of every state, input and parameter of the library (``float``:
    single precision throughout, :mod:`flatnr.artifacts.cemit`).
    """
    _check_names(model, law)
    real = _real(real)
    d = law.defaults
    alpha = _alpha(alpha, np.asarray(d["alpha"], float))
    horizon = _positive("horizon", d["T"] if horizon is None else horizon)
    dt = _positive("dt", d["dt"] if dt is None else dt)
    lm = law.model
    name = model.name
    digest = inputs_digest(model, law, alpha, horizon, dt, real)
    source = os.path.basename(model.source) if model.source else "<python>"
    what = f"law {law.kind}, alpha {list(alpha)}, horizon {horizon!r}, dt {dt!r}" + \
        (f", convention {law.convention}" if law.convention != "per_output" else "") + \
        (f", real {real}" if real != "double" else "")
    x0, u0 = example_point(lm)
    outputs = _outputs(law)
    line = sanitize.line                 # one printable line; each template applies its language's filter
    return {
        "name": sanitize.c_identifier(name, "model name"), "NAME": name.upper(), "version": __version__,
        "casadi_version": ca.__version__, "digest": digest, "banner": _banner(digest, source, what),
        "metadata_file": METADATA, "sources": list(library_sources(name)), "headers": list(library_headers(name)),
        "model_file": source, "description": sanitize.lines(model.description.strip()) or [""], "law": law.kind,
        "law_description": sanitize.lines(law.description.strip()) or [""], "icbf_gamma": law.icbf_gamma,
        "nx": lm.n, "nu": lm.m, "ny": len(law.output_names), "nref": len(law.ref_names), "nz": law.nz,
        "np": len(lm.parameters), "np_alloc": max(1, len(lm.parameters)), "max_magnitude": MAX_MAGNITUDE,
        "states": [{"name": s.name, "description": line(s.description)} for s in lm.states],
        "inputs": [{"name": i.name, "description": line(i.description), "min": lo, "max": hi}
                   for i, lo, hi in zip(lm.inputs, law.umin, law.umax)],
        "outputs": [{"name": o.name, "expr": line(o.text or o.expr)} for o in outputs],
        "refs": list(law.ref_names), "z_names": list(law.state_names),
        "parameters": [{"name": q.name, "value": q.value, "description": line(q.description)}
                       for q in lm.parameters],
        "alpha": list(alpha), "horizon": horizon, "dt": dt,
        "status": [{"code": c, "macro": STATUS_MACROS[c], "message": m} for c, m in sorted(STATUS.items())],
        "work": core_unit(law, sanitize.c_identifier(name, "model name"), real)[2],
        "printer": core_unit(law, sanitize.c_identifier(name, "model name"), real)[3],
        "lanes": law.kernel.lanes if law.kernel is not None and law.kernel.lanes > 1 else 1,
        "convention": law.convention, "alpha_per": "input" if law.convention == "per_input" else "tracked output",
        "real": real, "fsuf": "f" if real == "float" else "", "resources": None,
        "feedforward": law.kind == "predictor_ff",
        "example": {"x0": list(x0), "u0": list(u0), "duration": EXAMPLE_DURATION,
                    "substeps": EXAMPLE_SUBSTEPS, "step": EXAMPLE_STEP, "ramp": EXAMPLE_RAMP},
    }


def _step_of(law: Law) -> ca.Function:
    """The raw step when the law has one: the C wrapper selects (holds the last input on a
    non-zero status) with a branch, where the guarded SX graph evaluates both sides."""
    return law.raw if law.raw is not None else law.step


def _render_law(model: Model, law: Law, targets: Sequence[str], alpha=None, horizon=None,
                dt=None, real: str = "double") -> dict[str, str]:
    """File name -> text of the union of ``targets``' files (:func:`tree_files`), sorted by name.

    With ``real="float"`` the C header states the stack bytes of one step and the code size, as
    measured by the C compiler here (:func:`flatnr.artifacts.codegen_resources.resources`).
    """
    ctx = context(model, law, alpha, horizon, dt, real)
    if real != "double" and "python" in targets:
        raise FlatnrError(f"--real {real} is for the C target: the Python module is double precision "
                          "(generate --target c, or --real double for Python)")
    env, name = _env(), model.name
    c_banner = _c_banner(ctx["banner"])
    source, header, _, printer = core_unit(law, ctx["name"], real)
    pragmas = C_WARNING_PRAGMAS if printer == "casadi" else ""
    files = {f"{name}_controller.c": env.get_template("controller.c.j2").render(**ctx),
             f"{name}_casadi.c": c_banner + pragmas + source, f"{name}_casadi.h": c_banner + header,
             METADATA: metadata_json(ctx)}
    if real != "double":
        ctx = {**ctx, "resources": measured_resources({**files, f"{name}_controller.h":
                                                       env.get_template("controller.h.j2").render(**ctx)},
                                                      ctx["name"], unity=printer == "flatnr")}
    files[f"{name}_controller.h"] = env.get_template("controller.h.j2").render(**ctx)
    if "c" in targets:
        plant = _plant_functions(law, name)
        files.update(_casadi_c(plant, f"{name}_plant_casadi", c_banner))
        example = {**ctx, "plant_work": _work(plant)}
        files["main.c"] = env.get_template("main.c.j2").render(**example)
        files["Makefile"] = env.get_template("Makefile.j2").render(**example)
        files["CMakeLists.txt"] = env.get_template("CMakeLists.txt.j2").render(**example)
    if "python" in targets:
        files[f"{name}_controller.py"] = env.get_template("controller.py.j2").render(**ctx)
        files[f"{name}_pyext.c"] = env.get_template("controller_ext.c.j2").render(**ctx)
    if sorted(files) != list(tree_files(name, targets)):
        raise AssertionError(f"rendered {sorted(files)}, the layout says {list(tree_files(name, targets))}")
    files = {fn: stamp(text, syntax_of(fn), NOTE) for fn, text in files.items()}
    if not all(is_stamped(text, syntax_of(fn)) for fn, text in files.items()):
        raise AssertionError("a generated file lacks flatnr's header")
    return dict(sorted(files.items()))


def _law_of(model: Model, law: str | Law | None, transform) -> Law:
    return law if isinstance(law, Law) else law_from_model(model, kind=law, transform=transform)


def render(model: Model, target: str, law: str | Law | None = None, alpha=None, horizon=None, dt=None,
           transform=None, real: str = "double") -> dict[str, str]:
    """File name -> text of the controller for ``target`` (nothing is written)."""
    if target not in TARGETS:
        raise FlatnrError(f"unknown target {target!r}; choose one of {', '.join(TARGETS)}")
    return _render_law(model, _law_of(model, law, transform), (target,), alpha, horizon, dt, real)


def render_tree(model: Model, law: str | Law | None = None, alpha=None, horizon=None, dt=None,
                transform=None) -> dict[str, str]:
    """File name -> text of every target's files: one controller folder (as in ``codegen/<name>/``)."""
    return _render_law(model, _law_of(model, law, transform), TARGETS, alpha, horizon, dt)


def generate(model: Model, target: str, out_dir: str, law: str | Law | None = None, alpha=None,
             horizon=None, dt=None, force: bool = False, transform=None, real: str = "double") -> list[str]:
    """Generate the controller of ``model`` for ``target`` ("c" or "python") into ``out_dir``.

    Parameters
    ----------
    model : Model
    target : str
        ``"c"``: the library ``<name>_controller.h/.c`` and ``<name>_casadi.c/.h``,
        ``controller.json``, the example ``main.c`` with its plant
        ``<name>_plant_casadi.c/.h``, a Makefile and a CMakeLists.txt.
        ``"python"``: ``<name>_controller.py`` with the library it compiles on
        first use and ``controller.json`` (a self-contained folder).  The shared
        files are byte-identical, so both targets may go into one folder.
    out_dir : str
        Created if missing.
    law : str or Law, optional
        Law kind (default: the model's ``[controller]`` law, with its I-CBF), or a built law.
    alpha, horizon, dt : optional
        Defaults baked into ``<name>_default_params`` (alpha: one value or one per output).
    force : bool
        Overwrite files flatnr did not generate (otherwise nothing is written).
    transform : FlatTransform, optional
        A derived transform for the flat laws (saves the derivation).
    real : str
        ``"double"`` (default) or ``"float"``: the C type of the library (``float``: single
        precision throughout, C target only; the header states the stack bytes of one step and
        the code size as the C compiler here measures them).

    Returns
    -------
    list of str
        The paths of the generated files (files whose content is unchanged are left untouched).
    """
    files = render(model, target, law, alpha, horizon, dt, transform, real)
    return write_all(out_dir, files, force)


# ----------------------------------------------------------------------------
# every bundled model
# ----------------------------------------------------------------------------
def _render_model(path: str) -> tuple[str, str, dict[str, str] | None, str]:
    """(name, law kind, file name -> text of its tree, skip reason) of one model file with its default controller."""
    from flatnr.core.loader import load_model

    from flatnr.core.errors import DerivationTimeout
    from flatnr.flat.derive import derive_transform

    model = load_model(path)
    try:
        # the proofs' limit, not the single command's 60 s: which models are generated must not depend on
        # the machine's speed or load; a derivation past it stops the whole run instead of a skip
        law = law_from_model(model, transform=derive_transform(model, timeout=600))
    except DerivationTimeout:
        raise
    except (ValueError, FlatnrError, NotImplementedError) as exc:
        return model.name, model.controller.law, None, f"{type(exc).__name__}: {exc}"
    return model.name, law.kind, _render_law(model, law, TARGETS), ""


def render_all(models_dir: str = "models", workers: int | None = None,
               progress=None) -> tuple[dict[str, str], dict[str, str]]:
    """(relative path -> text of every generated file incl. ``index.json``, model name -> skip reason).

    Each model's files go to ``<name>/`` (see :mod:`flatnr.artifacts.codegen_files`).
    """
    paths = sorted(os.path.join(models_dir, f) for f in os.listdir(models_dir) if f.endswith(".toml"))
    results = process_map(_render_model, paths, workers, progress=progress)   # progress(path) per model
    files, skipped, models = {}, {}, {}
    for path, (name, kind, rendered, reason) in zip(paths, results):
        if rendered is None:
            skipped[name] = reason
            continue
        files.update({f"{name}/{fn}": text for fn, text in rendered.items()})
        models[name] = {"model_file": os.path.basename(path), "law": kind,
                        "inputs_sha256": json.loads(rendered[METADATA])["inputs_sha256"],
                        "files": sorted(rendered)}
    index = {"version": __version__, "models": models, "skipped": skipped}
    files["index.json"] = stamp(json.dumps(index, indent=2, sort_keys=True) + "\n", "json", NOTE)
    return files, skipped


def generate_all(models_dir: str = "models", out_dir: str = "codegen", check: bool = False,
                 force: bool = False, workers: int | None = None, progress=None) -> list[str]:
    """Every model file's controller into ``out_dir/<name>/`` (the C library, both targets, one copy).

    Models whose default law cannot be built (e.g. a flat law on a non-flat
    model) are skipped with a warning; ``out_dir/index.json`` records them
    with the reason.  With ``check=True`` nothing is written and the paths
    that are missing, differ from a fresh generation or are stale are
    returned; stale are files flatnr generated that a fresh generation does
    not write, e.g. a leftover ``<name>/c/`` or ``<name>/python/`` folder of
    the former layout (reported as the folder).  Without ``check`` the stale
    generated files are removed (with a warning each); files flatnr did not
    write are left alone.  The whole of ``out_dir`` is one transaction.
    """
    files, skipped = render_all(models_dir, workers, progress=progress)
    for name, reason in skipped.items():
        warnings.warn(f"codegen: skipped model '{name}': {reason}", stacklevel=2)
    full = {os.path.join(out_dir, *rel.split("/")): text for rel, text in files.items()}
    stale = stale_paths(out_dir, full)
    if check:
        return [p for p, text in full.items() if read_text(p) != text] + stale
    written = write_all(out_dir, files, force, drop=stale)
    removed = [p for p in stale if not os.path.exists(p)]
    kept = [p for p in stale if os.path.exists(p)]
    for path in removed:
        warnings.warn(f"codegen: removed stale {path}", stacklevel=2)
    for path in kept:
        warnings.warn(f"codegen: {path} is stale but holds files flatnr did not write; left it", stacklevel=2)
    return written
