"""The generated tree of one controller: which file belongs to which target, ``controller.json``,
writing it safely and finding what a fresh generation no longer writes.

One controller is one folder (acados' ``c_generated_code`` in spirit)::

    <name>_controller.h  <name>_controller.c      the C API (params/state structs, init, step)
    <name>_casadi.h      <name>_casadi.c          CasADi's C of the law's step and init
    controller.json                               the metadata (names, dimensions, defaults, digest)
    <name>_plant_casadi.h  <name>_plant_casadi.c  the example plant (CasADi C of f, h, h_x f)
    main.c  Makefile  CMakeLists.txt              the closed-loop example and its builds
    <name>_controller.py  <name>_pyext.c          the Python binding: a CPython extension over the library
                                                  of its folder, compiled on first use (ctypes without one)

``target_files(name, "c")`` is everything but the ``.py``; ``target_files(name, "python")`` is the
``.py`` with the library and the metadata it needs.  Both share the library files, whose text does
not depend on the target, so either target can be written into the other's folder.  A folder is
written as one transaction (:func:`flatnr.core.files.write_tree`): a reader, or a run killed
half-way, sees the old set or the new one, never a mix.
"""
from __future__ import annotations

import json
import os
from collections.abc import Iterable, Mapping

from flatnr.core.errors import FlatnrError
from flatnr.core.files import is_ours, write_tree

__all__ = ["METADATA", "METADATA_SCHEMA", "TARGETS", "core_included", "library_headers", "library_sources", "metadata",
           "metadata_json",
           "read_text", "stale_paths", "target_files", "tree_files", "write_all"]

TARGETS = ("c", "python")
#: the metadata file of every generated controller
METADATA = "controller.json"
#: version of the layout of controller.json (part of the content digest); 2: the generated_by key is
#: the header (flatnr VERSION sha256=...), statuses 5 and 6; 3: real, convention, printer, lanes
METADATA_SCHEMA = 3


# ----------------------------------------------------------------------------
# file names by role
# ----------------------------------------------------------------------------
def library_sources(name: str) -> tuple[str, ...]:
    """The C sources of the controller library (what the Python binding compiles)."""
    return f"{name}_controller.c", f"{name}_casadi.c"


def core_included(folder: str, name: str) -> bool:
    """True when ``<name>_controller.c`` in ``folder`` includes its numeric core (flatnr's printer, the
    core's functions static): the controller's unit is then the whole step, and the core's own unit,
    which only exports the core to other callers, need not be compiled into an executable."""
    with open(os.path.join(folder, f"{name}_controller.c"), encoding="utf-8") as handle:
        return f'#include "{name}_casadi.c"' in handle.read()


def library_headers(name: str) -> tuple[str, ...]:
    return f"{name}_controller.h", f"{name}_casadi.h"


def _example_files(name: str) -> tuple[str, ...]:
    return f"{name}_plant_casadi.c", f"{name}_plant_casadi.h", "main.c", "Makefile", "CMakeLists.txt"


def target_files(name: str, target: str) -> tuple[str, ...]:
    """The file names ``target`` ("c" or "python") consists of, sorted."""
    if target not in TARGETS:
        raise FlatnrError(f"unknown target {target!r}; choose one of {', '.join(TARGETS)}")
    extra = _example_files(name) if target == "c" else (f"{name}_controller.py", f"{name}_pyext.c")
    return tuple(sorted(library_headers(name) + library_sources(name) + (METADATA,) + extra))


def tree_files(name: str, targets: Iterable[str] = TARGETS) -> tuple[str, ...]:
    """The union of the targets' files, sorted (every target by default: a ``codegen/<name>/`` folder)."""
    return tuple(sorted({fn for t in targets for fn in target_files(name, t)}))


# ----------------------------------------------------------------------------
# controller.json
# ----------------------------------------------------------------------------
def _bound(value: float) -> float | None:
    """JSON has no infinity: an absent bound is null."""
    return None if abs(value) == float("inf") else value


def metadata(ctx: Mapping) -> dict:
    """The content of ``controller.json`` from a rendering context (:func:`flatnr.artifacts.codegen.context`).

    Target-independent, like every library file: it lists the files of both targets. The
    ``generated_by`` key is the header :func:`flatnr.core.files.stamp` puts first.
    """
    name = ctx["name"]
    return {
        "flatnr_version": ctx["version"], "casadi_version": ctx["casadi_version"],
        "schema": METADATA_SCHEMA, "inputs_sha256": ctx["digest"],
        "name": name, "model_file": ctx["model_file"], "law": ctx["law"], "icbf_gamma": ctx["icbf_gamma"],
        "convention": ctx["convention"], "real": ctx["real"], "printer": ctx["printer"], "lanes": ctx["lanes"],
        "dims": {k: ctx[k] for k in ("nx", "nu", "ny", "nref", "nz", "np")},
        "names": {"x": [s["name"] for s in ctx["states"]], "u": [i["name"] for i in ctx["inputs"]],
                  "y": [o["name"] for o in ctx["outputs"]], "ref": list(ctx["refs"]), "z": list(ctx["z_names"]),
                  "p": [q["name"] for q in ctx["parameters"]]},
        "defaults": {"alpha": list(ctx["alpha"]), "horizon": ctx["horizon"], "dt": ctx["dt"],
                     "params": {q["name"]: q["value"] for q in ctx["parameters"]},
                     "umin": [_bound(i["min"]) for i in ctx["inputs"]],
                     "umax": [_bound(i["max"]) for i in ctx["inputs"]]},
        "status": [{"code": s["code"], "macro": f"{ctx['NAME']}_STATUS_{s['macro']}", "message": s["message"]}
                   for s in ctx["status"]],
        "max_magnitude": ctx["max_magnitude"],
        "c_api": {"sources": list(library_sources(name)), "headers": list(library_headers(name)),
                  "prefix": f"{name}_", "params_t": f"{name}_params_t", "controller_t": f"{name}_t"},
        "targets": {t: list(target_files(name, t)) for t in TARGETS},
    }


def metadata_json(ctx: Mapping) -> str:
    """``controller.json``'s text: sorted keys, two-space indent, strict JSON (no NaN or infinity)."""
    return json.dumps(metadata(ctx), indent=2, sort_keys=True, allow_nan=False) + "\n"


# ----------------------------------------------------------------------------
# writing
# ----------------------------------------------------------------------------
def read_text(path: str) -> str | None:
    """The text of ``path``, or None when it is missing or not UTF-8."""
    try:
        with open(path, encoding="utf-8") as handle:
            return handle.read()
    except (OSError, UnicodeDecodeError):
        return None


def write_all(out_dir: str, files: Mapping[str, str], force: bool, drop: Iterable[str] = ()) -> list[str]:
    """Write ``files`` (path relative to ``out_dir`` -> stamped text) into ``out_dir`` as one transaction.

    Every target is checked first (a refusal writes nothing); unchanged files are kept as they
    are; the generated files under the paths in ``drop`` (:func:`stale_paths`) are removed.
    """
    return write_tree(out_dir, files, force=force, drop=drop)


# ----------------------------------------------------------------------------
# stale files: generated by flatnr, but no longer part of a fresh generation
# ----------------------------------------------------------------------------
def _ancestors(path: str) -> list[str]:
    """The folders containing ``path``, innermost first (relative paths stop at the first part)."""
    out, folder = [], os.path.dirname(path)
    while folder and folder not in out:
        out.append(folder)
        folder = os.path.dirname(folder)
    return out


def _ours_below(folder: str) -> list[str]:
    """The flatnr-generated files anywhere below ``folder``."""
    return sorted(os.path.join(d, f) for d, _, names in os.walk(folder) for f in names
                  if is_ours(os.path.join(d, f)))


def stale_paths(out_dir: str, expected: Iterable[str]) -> list[str]:
    """Paths under ``out_dir`` that flatnr generated and a fresh generation of ``expected`` does not write.

    A folder holding no expected file (e.g. the old ``<name>/c/`` and ``<name>/python/``, or the
    folder of a model that is gone) is reported as the folder itself when it holds any generated
    file.  Files flatnr did not write -- build output, a user's notes -- are never stale.
    """
    expected = {os.path.normpath(p) for p in expected}
    keep = {d for p in expected for d in _ancestors(p)}       # folders on the way to an expected file
    root = os.path.normpath(out_dir)
    if not os.path.isdir(root):
        return []
    stale = []
    for folder, subdirs, names in os.walk(root):
        for sub in sorted(subdirs):
            path = os.path.join(folder, sub)
            if path not in keep and _ours_below(path):
                stale.append(path)
        subdirs[:] = sorted(s for s in subdirs if os.path.join(folder, s) in keep)
        stale += [os.path.join(folder, f) for f in sorted(names)
                  if os.path.join(folder, f) not in expected and is_ours(os.path.join(folder, f))]
    return sorted(stale)
