"""How far a single-precision controller (``--real float``) strays from the double one in closed loop.

Both builds of one controller are generated, compiled with the shipped flags and run as the
generated example (``main.c --trace``: the plant simulated in double precision, the controller in
its own real type, the same reference); the traces of the tracked outputs and the inputs are
compared.  The figure is the relative RMSE per channel, ``rms(a_float - a_double) / rms(a_double)``
(a channel whose double trace is nearly zero is measured against a thousandth of the largest
channel's RMS), the largest over the channels.  A comparison only measures precision where the
example's loop tracks (:attr:`Precision.tracks`).
"""
from __future__ import annotations

import os
import shlex
import shutil
import subprocess
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from flatnr.artifacts.codegen import generate
from flatnr.artifacts.codegen_files import core_included
from flatnr.core.errors import FlatnrError
from flatnr.core.model import Model

__all__ = ["FLAGS", "Precision", "compare_precision", "example_sources", "relative_rmse"]

#: the shipped build (Makefile: -std=c99 -O2 -Wall -Wextra -pedantic), warnings as errors
FLAGS = ("-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic")


@dataclass(frozen=True)
class Precision:
    """The float build against the double build of one controller over the example's run."""

    model: str
    law: str
    steps: int
    outputs_rmse: float          # relative RMSE of the tracked outputs (largest channel)
    inputs_rmse: float           # relative RMSE of the inputs
    final_error_double: float
    final_error_float: float
    initial_error: float         # the example's reference offset

    @property
    def worst(self) -> float:
        return max(self.outputs_rmse, self.inputs_rmse)

    @property
    def tracks(self) -> bool:
        """The double build ends closer to the reference than it started (else the example's loop
        itself does not track -- saturated or unstable -- and the two builds' traces part ways as any
        two perturbations of a diverging run do: the comparison then says nothing about precision)."""
        return bool(self.final_error_double <= self.initial_error)


def relative_rmse(a: np.ndarray, b: np.ndarray) -> float:
    """Largest per-channel ``rms(a - b) / rms(b)`` of two ``(steps, channels)`` traces (see the module)."""
    rms_b = np.sqrt(np.mean(b ** 2, axis=0))
    floor = max(1e-3 * float(rms_b.max(initial=0.0)), 1e-12)
    return float(np.max(np.sqrt(np.mean((a - b) ** 2, axis=0)) / np.maximum(rms_b, floor)))


def example_sources(folder: str, name: str) -> list[str]:
    """The C files of the generated example's executable: main.c, the controller and the plant; the
    numeric core's own unit only when the controller does not include it (flatnr's printer: it does,
    with its functions static, and that unit then only exports the core to other callers -- the
    Makefile's example links the library archive, from which the linker takes no object of it)."""
    core = [] if core_included(folder, name) else [f"{name}_casadi.c"]
    return ["main.c", f"{name}_controller.c", *core, f"{name}_plant_casadi.c"]


def _trace(folder: str, name: str, cc: list[str], cflags: Sequence[str]) -> tuple[np.ndarray, float]:
    sources = example_sources(folder, name)
    proc = subprocess.run([*cc, *FLAGS, *cflags, "-o", "example", *sources, "-lm"], cwd=folder, capture_output=True,
                          text=True, check=False)
    if proc.returncode != 0:
        raise FlatnrError(f"{name}: the generated example does not compile in {folder}: {proc.stderr.strip()[:500]}")
    run = subprocess.run(["./example", "--trace"], cwd=folder, capture_output=True, text=True, check=False)
    lines = run.stdout.strip().splitlines()
    rows = np.array([[float(v) for v in line.split()] for line in lines[:-1] if not line.startswith(name)])
    final = [line for line in lines if "final error" in line]
    error = float(final[-1].split("final error")[1].split()[0]) if final else float("nan")
    start = float(final[-1].split("initial error")[1].split(",")[0]) if final else float("nan")
    return rows, (error, start)


def compare_precision(model: Model, law=None, workdir: str | None = None, cflags: Sequence[str] = ()) -> Precision:
    """Generate, build and run the double and the float controller of ``model``; compare their traces.

    ``cflags``: compiler flags added to :data:`FLAGS` for both builds (e.g. ``-D<NAME>_NO_DISPATCH``)."""
    cc = shlex.split(os.environ.get("CC") or "gcc")
    if not cc or shutil.which(cc[0]) is None:
        raise FlatnrError("comparing precisions needs a C compiler (gcc, or set CC)")
    with tempfile.TemporaryDirectory(prefix="flatnr-precision-", dir=workdir) as tmp:
        traces = {}
        for real in ("double", "float"):
            folder = os.path.join(tmp, real)
            generate(model, "c", folder, law=law, real=real)
            traces[real] = _trace(folder, model.name, cc, tuple(cflags))
    (d, (e_d, start)), (f, (e_f, _)) = traces["double"], traces["float"]
    ny = (d.shape[1] - 1 - model.m)
    return Precision(model.name, str(law.kind if law is not None and not isinstance(law, str) else
                                     law or model.controller.law), len(d),
                     relative_rmse(f[:, 1:1 + ny], d[:, 1:1 + ny]), relative_rmse(f[:, 1 + ny:], d[:, 1 + ny:]),
                     e_d, e_f, start)
