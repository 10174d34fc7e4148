"""Scenario registry, results and the shared measurement helpers."""
from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from flatnr.core.errors import FlatnrError

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SCENARIOS: dict[str, "Scenario"] = {}


@dataclass(frozen=True)
class ScenarioResult:
    name: str
    title: str
    rows: tuple[dict, ...]
    notes: tuple[str, ...] = ()
    claims: tuple[tuple[str, bool], ...] = ()          # (statement, holds)
    plots: dict = field(default_factory=dict)           # file stem -> PNG bytes
    elapsed: float = 0.0

    def to_dict(self) -> dict:
        return {"name": self.name, "title": self.title, "rows": list(self.rows), "notes": list(self.notes),
                "claims": [{"claim": c, "holds": bool(h)} for c, h in self.claims],
                "elapsed_s": round(self.elapsed, 2)}


@dataclass(frozen=True)
class Scenario:
    name: str
    title: str
    run: Callable[[bool], ScenarioResult]


def scenario(name: str, title: str):
    def register(fn):
        SCENARIOS[name] = Scenario(name, title, fn)
        return fn
    return register


def list_scenarios() -> list[str]:
    return list(SCENARIOS)


def run_scenario(name: str, quick: bool = False) -> ScenarioResult:
    if name not in SCENARIOS:
        raise FlatnrError(f"unknown scenario {name!r}; `flatnr scenario list` prints the names")
    t0 = time.perf_counter()
    res = SCENARIOS[name].run(quick)
    return ScenarioResult(res.name, res.title, res.rows, res.notes, res.claims, res.plots,
                          time.perf_counter() - t0)


def model(name: str):
    from flatnr.core.loader import load_model
    return load_model(os.path.join(ROOT, "models", f"{name}.toml"))


@lru_cache(maxsize=16)
def transform(name: str):
    from flatnr.flat.derive import derive_transform
    return derive_transform(model(name), timeout=600)


def _fmt(v) -> str:
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return "-" if not np.isfinite(v) else f"{float(v):.3g}"
    return "-" if v is None else str(v)


def format_markdown(res: ScenarioResult, plot_dir: str | None = None) -> str:
    cols: list[str] = []
    for r in res.rows:
        cols += [k for k in r if k not in cols]
    lines = [f"## {res.name}: {res.title}", ""]
    lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for r in res.rows:
        lines.append("| " + " | ".join(_fmt(r.get(c)) for c in cols) + " |")
    lines.append("")
    for c, ok in res.claims:
        lines.append(f"- claim: {c}: **{'holds' if ok else 'DOES NOT HOLD'}**")
    for n in res.notes:
        lines.append(f"- {n}")
    if plot_dir is not None:
        for stem in sorted(res.plots):
            lines.append(f"\n![{stem}]({plot_dir}/{stem}.png)")
    return "\n".join(lines) + "\n"


def curve(label: str, t, values, dashed: bool = False, colour: int | None = None, points: int = 800) -> dict:
    """A :func:`flatnr.artifacts.plots.curves_png` series over time, thinned to about ``points`` samples; a 2-D
    ``values`` (one column per output) is drawn as its row norm."""
    t, v = np.asarray(t, float), np.asarray(values, float)
    n = min(len(t), len(v))
    t, v = t[:n], (np.linalg.norm(v[:n], axis=1) if v.ndim == 2 else v[:n])
    stride = max(1, n // points)
    out = {"label": label, "x": t[::stride].tolist(), "y": v[::stride].tolist(), "dashed": dashed}
    if colour is not None:
        out["colour"] = colour
    return out


def rmse(err: np.ndarray) -> float:
    e = np.linalg.norm(np.atleast_2d(err).reshape(len(err), -1), axis=1)
    return float(np.sqrt(np.mean(e ** 2))) if np.all(np.isfinite(e)) else float("inf")


@lru_cache(maxsize=32)
def _module(mdl, law):
    """The generated Python controller of a model and a law (built once per process)."""
    import importlib.util
    from flatnr.artifacts.codegen import generate
    folder = tempfile.mkdtemp(prefix=f"flatnr-scenario-{mdl.name}-")
    generate(mdl, "python", folder, law=law)
    spec = importlib.util.spec_from_file_location(f"{mdl.name}_controller",
                                                  os.path.join(folder, f"{mdl.name}_controller.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@lru_cache(maxsize=32)
def _bundled_law(model_name: str, law_kind: str | None, icbf: bool):
    from flatnr.control.laws import law_from_model
    mdl = model(model_name)
    flat = law_kind in ("dnrc", "snrc") or (law_kind is None and mdl.controller.law in ("dnrc", "snrc"))
    return mdl, law_from_model(mdl, law_kind, transform=transform(model_name) if flat else None, icbf=icbf)


def step_timing(model_name, law_kind, xs: np.ndarray, refs: np.ndarray, icbf: bool = False,
                alpha=None, horizon=None, dt=None, law=None) -> dict:
    """Update times of the generated controller (C through ctypes) replaying the closed loop's
    measured states and references: ``{"median_us", "max_us", "cpu_median_us"}`` (wall time by
    ``perf_counter``, CPU time by ``process_time``, per call).  ``model_name`` is a bundled model's
    name, or a Model together with ``law``."""
    if law is None:
        mdl, law = _bundled_law(model_name, law_kind, icbf)
    else:
        mdl = model_name
    ctrl = _module(mdl, law).Controller(alpha=alpha, horizon=horizon, dt=dt)
    wall, cpu = np.empty(len(xs)), np.empty(len(xs))
    for k, (x, r) in enumerate(zip(xs, refs)):
        c0, t0 = time.process_time(), time.perf_counter()
        ctrl.step_status(x, r)
        wall[k], cpu[k] = time.perf_counter() - t0, time.process_time() - c0
    return _summary(wall, cpu)


def _summary(wall: np.ndarray, cpu: np.ndarray) -> dict:
    return {"median_us": float(1e6 * np.median(wall)), "max_us": float(1e6 * np.max(wall)),
            "cpu_median_us": float(1e6 * np.median(cpu))}


def step_time_us(model_name, law_kind, xs: np.ndarray, refs: np.ndarray, icbf: bool = False,
                 alpha=None, horizon=None, dt=None, law=None) -> float:
    """Median update time [us] of :func:`step_timing`."""
    return step_timing(model_name, law_kind, xs, refs, icbf, alpha, horizon, dt, law)["median_us"]


def compiled_timing(function, args: np.ndarray) -> dict:
    """Per-call times of ``function`` (one input) compiled by the system C compiler
    (:func:`flatnr.core.casadi_bridge.jit_function`), called through CasADi's buffer interface once per
    row of ``args`` (a 1-D array for a scalar input), summarised as in :func:`step_timing`."""
    if function.n_in() != 1:
        raise ValueError(f"compiled_timing times functions of one input, {function.name()} has {function.n_in()}")
    from flatnr.core.casadi_bridge import jit_function
    ins = function.sx_in()
    compiled = jit_function(f"timed_{function.name()}", ins, function.call(ins))
    rows = np.ascontiguousarray(np.atleast_2d(np.asarray(args, float).T).T)
    arg = np.zeros(rows.shape[1])
    outs = [np.zeros(compiled.size1_out(i) * compiled.size2_out(i)) for i in range(compiled.n_out())]
    buf, evaluate = compiled.buffer()
    buf.set_arg(0, memoryview(arg))
    for i, o in enumerate(outs):
        buf.set_res(i, memoryview(o))
    wall, cpu = np.empty(len(rows)), np.empty(len(rows))
    for k, row in enumerate(rows):
        c0, t0 = time.process_time(), time.perf_counter()
        arg[:] = row
        evaluate()
        wall[k], cpu[k] = time.perf_counter() - t0, time.process_time() - c0
    return _summary(wall, cpu)


def reference_ahead(ref_fn, rate_fn, t, horizon, feedforward: bool) -> np.ndarray:
    r = ref_fn(t + horizon)
    return np.hstack([r, rate_fn(t + horizon)]) if feedforward else r
