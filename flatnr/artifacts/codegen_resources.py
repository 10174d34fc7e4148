"""Stack bytes of one step and code size of a generated C library, as the C compiler here measures them.

``flatnr codegen --real float`` (microcontroller builds) states both in ``<name>_controller.h``:
the library is compiled with ``$CC`` (default gcc) ``-std=c99 -O2 -fstack-usage -c``; the stack
figure is an upper bound, the sum of the frames of ``<name>_step``, the numeric functions it calls
and every helper that was not inlined;
the code size is the ``text`` and ``data`` of the object that holds the step -- ``<name>_controller.o``,
which includes the numeric core (binutils ``size``, the one beside a cross compiler:
``CC=arm-none-eabi-gcc`` measures for a Cortex-M).  Without a compiler the
header says so instead.
"""
from __future__ import annotations

import os
import re
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Mapping

from flatnr.artifacts.codegen_files import library_sources

__all__ = ["FLAGS", "resources"]

#: flags of the measurement (the shipped build's, plus -fstack-usage)
FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-fstack-usage")
#: API functions of <name>_controller.c that are not on the step's call path
_NOT_ON_PATH = ("init", "set_state", "get_state", "status_message", "size", "params_size", "dimensions",
                "default_params")


def _frames(su_text: str) -> dict[str, tuple[int, str]]:
    """function -> (bytes, qualifiers) from a ``.su`` file (``file:line:col:function<TAB>bytes<TAB>kind``)."""
    out = {}
    for line in su_text.splitlines():
        parts = line.split("\t")
        if len(parts) == 3 and parts[1].isdigit():
            out[parts[0].rsplit(":", 1)[-1]] = (int(parts[1]), parts[2])
    return out


def _size_tool(cc: list[str]) -> str | None:
    tool = re.sub(r"(gcc|cc|clang)(-[0-9.]+)?$", "size", os.path.basename(cc[0]))
    candidate = os.path.join(os.path.dirname(cc[0]), tool) if os.path.dirname(cc[0]) else tool
    return shutil.which(candidate) or shutil.which("size")


def resources(files: Mapping[str, str], name: str, unity: bool = True) -> dict:
    """``{"stack": bytes, "frames": {...}, "text": bytes, "data": bytes, "compiler": ..., "flags": ...}``
    for the library in ``files`` (file name -> text), or ``{"error": why}``.

    ``unity``: ``<name>_controller.c`` includes the numeric core (flatnr's printer), so its object
    alone is the step (stack and size from it; ``<name>_casadi.o`` only serves other callers).
    """
    cc = shlex.split(os.environ.get("CC") or "gcc")
    if not cc or shutil.which(cc[0]) is None:
        return {"error": f"not measured: no C compiler ('{cc[0] if cc else ''}') where the code was generated"}
    sources = library_sources(name)
    with tempfile.TemporaryDirectory(prefix="flatnr-resources-") as tmp:
        for fn, text in files.items():
            with open(os.path.join(tmp, fn), "w", encoding="utf-8") as handle:
                handle.write(text)
        # with unity the controller's unit includes the core: only that unit is compiled and measured
        measured = sources[:1] if unity else sources
        for src in measured:
            proc = subprocess.run([*cc, *FLAGS, "-c", src], cwd=tmp, capture_output=True, text=True, check=False)
            if proc.returncode != 0:
                return {"error": f"not measured: {cc[0]} failed on {src}: {proc.stderr.strip()[:300]}"}
        frames: dict[str, tuple[int, str]] = {}
        for src in measured:
            su = os.path.join(tmp, src[:-2] + ".su")
            if os.path.exists(su):
                with open(su, encoding="utf-8") as handle:
                    frames.update(_frames(handle.read()))
        objects = [src[:-2] + ".o" for src in measured]
        text = data = None
        tool = _size_tool(cc)
        if tool:
            proc = subprocess.run([tool, *objects], cwd=tmp, capture_output=True, text=True, check=False)
            rows = [line.split() for line in proc.stdout.splitlines()[1:] if line.split()]
            if proc.returncode == 0 and rows and all(r[0].isdigit() for r in rows):
                text, data = sum(int(r[0]) for r in rows), sum(int(r[1]) + int(r[2]) for r in rows)
        version = subprocess.run([*cc, "--version"], capture_output=True, text=True, check=False).stdout
    off_path = {f"{name}_{f}" for f in _NOT_ON_PATH}
    on_path = {fn: b for fn, (b, _) in frames.items() if fn not in off_path}
    dynamic = sorted(f"{fn} ({kind})" for fn, (_, kind) in frames.items() if "dynamic" in kind and fn in on_path)
    return {"stack": sum(on_path.values()), "frames": dict(sorted(on_path.items())), "dynamic": dynamic,
            "text": text, "data": data, "compiler": (version.splitlines() or [cc[0]])[0].strip(),
            "flags": " ".join(FLAGS), "objects": [o for o in objects]}
