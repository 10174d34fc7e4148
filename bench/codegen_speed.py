"""Speed of the generated controllers, every figure a ratio measured side by side in one run.

    python bench/codegen_speed.py

1. unicycle flat SNRC step: generated C vs the hand-written C in bench/c/ (same law and
   status checks; interleaved rounds, best of 7) -- bar: generated <= 1.5x hand-written;
2. quadrotor predictor NR step (9 states, RK4 with 8 steps over T = 0.8 s, 4x4 solve,
   I-CBF) and the unicycle's default DNRC step: generated C vs calling the equivalent
   CasADi Function (law.step) from Python -- bar: C >= 20x faster (quadrotor);
3. the generated Python module's step vs the CasADi Function from Python, both models --
   bar: >= 5x faster;
4. closed-loop verification of 60 s of unicycle circle tracking at dt = 0.01 s -- bar:
   >= 300x faster than real time.
"""
from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

import flatnr
from flatnr.artifacts.codegen import generate
from flatnr.control.laws import law_from_model
from flatnr.core.region import sample_region

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]


def _points(model, law, n=256, seed=0):
    rng = np.random.default_rng(seed)
    pts = sample_region(model, n, rng)
    X = np.array([[pts[s][i] for s in model.x] for i in range(n)])
    U = np.array([[pts[s][i] for s in model.u] for i in range(n)])
    Z = np.array([law.initial_state(x, u) for x, u in zip(X, U)])
    from flatnr.core.plant import output_function
    h = output_function(model, law.output_names)
    Y = np.array([np.array(h(x, law.defaults["p"])).ravel() for x in X])
    R = Y + rng.normal(0, 0.1, Y.shape)
    if law.kind == "predictor_ff":
        R = np.hstack([R, rng.normal(0, 0.1, Y.shape)])
    return X, U, Z, R


def _c_array(name, arr):
    rows = ",\n".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in arr)
    return f"static const double {name}[{arr.shape[0]}][{arr.shape[1]}] = {{\n{rows}}};\n"


def _compile(folder, sources, out):
    subprocess.run(["gcc", *FLAGS, "-o", out, *sources, "-lm"], cwd=folder, check=True)


def unicycle_hand(tmp):
    model = flatnr.load_model(os.path.join(ROOT, "models", "unicycle.toml"))
    folder = os.path.join(tmp, "hand")
    os.makedirs(folder)
    generate(model, "c", folder, law="snrc")
    for f in ("unicycle_snrc_hand.c", "unicycle_snrc_hand.h", "harness.c"):
        shutil.copy(os.path.join(HERE, "c", f), folder)
    _compile(folder, ["harness.c", "unicycle_controller.c", "unicycle_casadi.c", "unicycle_snrc_hand.c"], "bench")
    out = subprocess.run(["./bench", "2000"], cwd=folder, check=True, capture_output=True, text=True).stdout.split()
    gen, hand, diff = float(out[0]), float(out[1]), float(out[2])
    print(f"1. unicycle SNRC step: generated C {gen:.1f} ns, hand-written C {hand:.1f} ns, "
          f"ratio {gen / hand:.2f} (bar <= 1.5); max input difference {diff:.1e}")


def _casadi_us(law, X, Z, R, reps=3):
    d = law.defaults
    args = (d["p"], d["alpha"], d["T"], d["dt"], np.array(law.umin), np.array(law.umax))
    best = 1e9
    for _ in range(reps):
        t0 = time.perf_counter()
        for x, z, r in zip(X, Z, R):
            law.step(z, x, r, *args)
        best = min(best, (time.perf_counter() - t0) / len(X))
    return 1e6 * best


def _python_us(module, X, Z, R, reps=3):
    ctrl = module.Controller()
    best = 1e9
    for _ in range(reps):
        t0 = time.perf_counter()
        for x, z, r in zip(X, Z, R):
            ctrl.step_status(x, r)
        best = min(best, (time.perf_counter() - t0) / len(X))
    return 1e6 * best


def compare(tmp, name):
    model = flatnr.load_model(os.path.join(ROOT, "models", f"{name}.toml"))
    law = law_from_model(model)
    X, U, Z, R = _points(model, law)
    folder = os.path.join(tmp, name)
    os.makedirs(folder)
    generate(model, "c", folder)
    with open(os.path.join(folder, "points.h"), "w") as fh:
        fh.write(f"#define NPTS {len(X)}\n#define NU {model.m}\n")
        for label, arr in (("POINT_X", X), ("POINT_U", U), ("POINT_Z", Z), ("POINT_REF", R)):
            fh.write(_c_array(label, arr))
    shutil.copy(os.path.join(HERE, "c", "generic_harness.c"), folder)
    _compile(folder, ["generic_harness.c", f"{name}_controller.c", f"{name}_casadi.c", f"-DCTRL={name}", f'-DCTRL_HEADER="{name}_controller.h"'], "bench")
    c_ns = float(subprocess.run(["./bench", "200"], cwd=folder, check=True, capture_output=True,
                                text=True).stdout.split()[0])
    generate(model, "python", folder)     # the binding joins the C tree (as in codegen/<name>/) and compiles it
    spec = importlib.util.spec_from_file_location(f"{name}_controller", os.path.join(folder, f"{name}_controller.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.Controller().step_status(X[0], R[0])           # builds the shared library once
    ca_us = _casadi_us(law, X, Z, R)
    py_us = _python_us(module, X, Z, R)
    print(f"2./3. {name} ({law.description.split(':')[0]}): C step {c_ns / 1e3:.2f} us, "
          f"generated Python step {py_us:.2f} us, CasADi Function from Python {ca_us:.1f} us -> "
          f"C {ca_us * 1e3 / c_ns:.0f}x, Python {ca_us / py_us:.1f}x faster than CasADi from Python")


def verification():
    from flatnr.sim.verify import verify
    model = flatnr.load_model(os.path.join(ROOT, "models", "unicycle.toml"))
    verify(model, duration=60.0)                         # graphs built once
    best = 1e9
    for _ in range(5):
        t0 = time.perf_counter()
        v = verify(model, duration=60.0)
        best = min(best, time.perf_counter() - t0)
    print(f"4. verify: 60 s of unicycle circle tracking at dt = 0.01 s in {best:.3f} s = "
          f"{60.0 / best:.0f}x real time (bar >= 300x), verdict {v.verdict}")


def main() -> None:
    if shutil.which("gcc") is None:
        sys.exit("bench/codegen_speed.py needs gcc")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("FLATNR_CACHE_DIR", os.path.join(tmp, "cache"))
        unicycle_hand(tmp)
        for name in ("unicycle", "quadrotor"):
            compare(tmp, name)
    verification()


if __name__ == "__main__":
    main()
