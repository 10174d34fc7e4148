"""A griffe extension: the docstrings' Sphinx roles become links of the API reference.

flatnr's docstrings are NumPy style and cross-reference with Sphinx roles
(``:func:`derive_transform```, ``:mod:`flatnr.core.expr```, ``:class:`~flatnr.core.errors.ModelError```).
mkdocstrings renders Markdown, where such a role would show as raw text. This extension
rewrites each role, before rendering, into an autorefs link ``[`name`][full.path]``:

* the target is resolved in the scope of the documented object (its module's names and
  imports, a class's members), as Sphinx does; ``~`` shows only the last component;
* a target inside flatnr that is public becomes a link, which autorefs checks when the
  site is built (an unknown one fails ``mkdocs build --strict``);
* a target outside flatnr (``sympy.Piecewise``, ``dict``) or private (``_helper``) becomes
  plain code;
* a target that names nothing at all is a broken reference: a warning with the file and
  line (so ``--strict`` fails), shown as plain code.
"""
from __future__ import annotations

import logging
import re

import griffe

log = logging.getLogger("mkdocs.hooks.griffe_roles")

_ROLE = re.compile(r":(?:py:)?(?P<role>mod|func|class|data|meth|attr|obj|exc|const|type):`(?P<target>[^`]+)`")
ROOT = "flatnr"


class SphinxRoles(griffe.Extension):
    """Rewrite ``:role:`target``` in every docstring of the package into a link or code."""

    def on_package(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs) -> None:
        if pkg.path != ROOT:
            return
        for obj in _walk(pkg):
            if obj.docstring is not None and ":" in obj.docstring.value:
                obj.docstring.value = _ROLE.sub(lambda m: self._link(obj, m), obj.docstring.value)

    def on_package_loaded(self, *, pkg: griffe.Module, loader: griffe.GriffeLoader, **kwargs) -> None:
        """The same hook under its griffe 1.x name (the rewrite is idempotent if both run)."""
        self.on_package(pkg=pkg, loader=loader, **kwargs)

    def _link(self, obj: griffe.Object, match: re.Match) -> str:
        raw = match.group("target").strip()
        short = raw.startswith("~")
        target = raw.lstrip("~.").removesuffix("()")
        title = target.rsplit(".", 1)[-1] if short else target
        shown = f"`{title}()`" if match.group("role") in ("func", "meth") else f"`{title}`"
        path = _resolve(obj, target)
        if path is None:
            where = f"{obj.filepath}:{obj.docstring.lineno}" if obj.docstring else obj.path
            log.warning("%s: docstring of %s: the reference %s names nothing (no such object)",
                        where, obj.path, match.group(0))
            return shown
        if path.split(".")[0] != ROOT or any(part.startswith("_") for part in path.split(".")):
            return shown
        return f"[{shown}][{path}]"


def _walk(obj: griffe.Object):
    yield obj
    for member in obj.members.values():
        if member.is_alias:
            continue
        yield from _walk(member)


def _resolve(obj: griffe.Object, target: str) -> str | None:
    """The canonical path of ``target`` seen from ``obj``, or None when it names nothing.

    Names outside flatnr are not looked up: they resolve to themselves.
    """
    first, _, rest = target.partition(".")
    if first == ROOT:
        full = target
    else:
        scope = obj
        while scope is not None:
            try:
                full = scope.resolve(first) + (f".{rest}" if rest else "")
                break
            except (griffe.NameResolutionError, ValueError):
                scope = scope.parent
        else:
            found = _runtime(obj, f"{obj.module.path}.{target}")
            if found is not None:
                return found
            return target if not _looks_internal(obj, first) else None
    if full.split(".")[0] != ROOT:
        return full
    try:
        found = obj.modules_collection[full]
    except (KeyError, ValueError, griffe.AliasResolutionError):
        return _runtime(obj, full)
    if found.is_alias:
        try:
            return found.final_target.path
        except (griffe.AliasResolutionError, griffe.CyclicAliasError):
            return found.target_path
    return found.path


def _runtime(obj: griffe.Object, full: str) -> str | None:
    """Look ``full`` up by importing it, for what static analysis does not see: the names
    ``flatnr/__init__.py`` exports lazily (``flatnr.load_model``), constants bound by tuple
    unpacking (``A, B = 1, 2``). Returns the canonical path when griffe knows that object
    (a link), a private-marked path when it exists but is not rendered (plain code), or None
    when nothing has that name."""
    import importlib

    parts = full.split(".")
    for cut in range(len(parts), 0, -1):
        try:
            value = importlib.import_module(".".join(parts[:cut]))
        except ImportError:
            continue
        try:
            for attr in parts[cut:]:
                value = getattr(value, attr)
        except AttributeError:
            return None
        break
    else:
        return None
    module, qualname = getattr(value, "__module__", None), getattr(value, "__qualname__", None)
    if isinstance(module, str) and isinstance(qualname, str):
        canonical = f"{module}.{qualname}"
        try:
            obj.modules_collection[canonical]
            return canonical
        except (KeyError, ValueError, griffe.AliasResolutionError):
            pass
    return "_unrendered." + full          # exists, but the reference has no page: plain code


def _looks_internal(obj: griffe.Object, name: str) -> bool:
    """True for a bare name that is no builtin and no importable top-level package: a typo
    or a name that was renamed or removed."""
    import builtins
    import importlib.util

    if hasattr(builtins, name):
        return False
    try:
        return importlib.util.find_spec(name) is None
    except (ImportError, ValueError):
        return True
