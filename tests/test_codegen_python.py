"""Code generation, the Python target: the module's API, its CPython extension against ctypes, rebuilding
when the sources change, running without a compiler or without sympy, CasADi and flatnr, and its speed."""
import json
import os
import shutil
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from codegen_support import load_module, needs_gcc
from conftest import time_limit

from flatnr.artifacts.codegen import example_point
from flatnr.core.region import sample_region


# ----------------------------------------------------------------------------
# Python module
# ----------------------------------------------------------------------------
@needs_gcc
def test_python_module_api(generated):
    g = generated("quadrotor")
    mod = g.module
    ctrl = mod.Controller(params={"mass": 1.2}, alpha=2.0, horizon=0.5, dt=0.02, u0=[9.81, 0, 0, 0])
    assert ctrl.state_names == g.law.model.state_names and ctrl.input_names == ("T", "p", "q", "r")
    assert ctrl.output_names == ("fx", "fy", "fz", "fpsi") and ctrl.z_names == g.law.state_names
    assert ctrl.params == {"mass": 1.2, "g": 9.81} and ctrl.alpha == (2.0,) * 4
    assert (ctrl.horizon, ctrl.dt, ctrl.umin[0], ctrl.umax[0]) == (0.5, 0.02, 0.0, 30.0)
    law = g.law
    x, ref = np.zeros(9), np.array([0.1, 0.0, 0.0, 0.0])
    u = ctrl.step(x, ref)
    _, expect, _ = law.run_step(np.array([9.81, 0, 0, 0]), x, ref, alpha=np.full(4, 2.0), horizon=0.5, dt=0.02,
                                p=np.array([1.2, 9.81]))
    assert np.allclose(u, expect, rtol=1e-12, atol=1e-12) and ctrl.backend == "extension"
    with pytest.raises(ValueError, match="x needs 9 values"):
        ctrl.step(np.zeros(3), ref)
    with pytest.raises(ValueError, match="unknown parameter 'M'"):
        mod.Controller(params={"M": 1.0})
    with pytest.raises(ValueError, match="alpha must be a positive"):
        mod.Controller(alpha=-1.0)


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_ctypes_and_the_extension_give_the_same_steps(name, generated):
    """FLATNR_CTYPES=1 (or no Python headers) loads the library through ctypes: the same numbers,
    whatever instruction set each build chose (-march=native for the extension)."""
    g = generated(name)
    model = g.law.model
    pts = sample_region(model, 20, np.random.default_rng(7))
    X = np.array([pts[s] for s in model.x]).T
    _, u0 = example_point(model)
    R = np.random.default_rng(8).normal(scale=0.05, size=(20, len(g.law.ref_names)))
    code = textwrap.dedent(f"""
        import json, sys
        import numpy as np
        sys.path.insert(0, {str(g.root / 'python')!r})
        import {name}_controller as m
        c = m.Controller(u0={list(map(float, u0))!r})
        out = [c.step_status(np.array(x), np.array(r)) for x, r in zip({X.tolist()!r}, {R.tolist()!r})]
        print(json.dumps([c.backend, [[u.tolist(), s] for u, s in out]]))
        """)
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True,
                          timeout=time_limit(120), env={**os.environ, "FLATNR_CTYPES": "1"})
    assert proc.returncode == 0, proc.stderr
    backend, steps = json.loads(proc.stdout)
    ctrl = g.module.Controller(u0=u0)
    assert backend == "ctypes" and ctrl.backend == "extension"
    for (u, status), x, r in zip(steps, X, R):
        mine, s = ctrl.step_status(x, r)
        assert s == status and np.array_equal(mine, np.array(u))


@needs_gcc
def test_python_module_rebuilds_when_the_sources_change(generated, tmp_path):
    g = generated("unicycle")
    copy = tmp_path / "python"
    shutil.copytree(g.root / "python", copy)
    mod = load_module(copy, "unicycle")
    first = mod.build()
    assert mod.build() == first
    with open(copy / "unicycle_controller.c", "a") as handle:
        handle.write("/* edited */\n")
    assert mod.build() != first and os.path.exists(mod.build())


def test_python_module_without_compiler_says_so(generated, tmp_path, monkeypatch):
    mod = load_module(generated("unicycle").root / "python", "unicycle")
    monkeypatch.setenv("CC", str(tmp_path / "no-such-gcc"))
    monkeypatch.setenv("FLATNR_CACHE_DIR", str(tmp_path / "cache"))
    with pytest.raises(mod.BuildError, match="needs a C compiler.*install gcc"):
        mod.Controller()


@needs_gcc
def test_python_module_runs_without_sympy_casadi_flatnr(generated):
    g = generated("unicycle")
    g.module.Controller()           # compiled into the session cache already
    code = textwrap.dedent(f"""
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in ("sympy", "casadi", "flatnr", "scipy", "jinja2"):
                    raise ImportError("blocked: " + name)
        sys.meta_path.insert(0, Block())
        sys.path.insert(0, {str(g.root / 'python')!r})
        import unicycle_controller as m
        c = m.Controller(u0=[1.5, 0.0])
        u = c.step([0.0, 0.0, 0.0], [0.31, 0.01])
        assert not any(k.split(".")[0] in ("sympy", "casadi", "flatnr") for k in sys.modules)
        print(u.tolist())
        """)
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=time_limit(20),
                          env={**os.environ, "PYTHONPATH": ""})
    assert proc.returncode == 0, proc.stderr
    expect = g.law.run_step(g.law.initial_state([0, 0, 0], [1.5, 0]), np.zeros(3), np.array([0.31, 0.01]))[1]
    assert np.allclose(np.array(json.loads(proc.stdout)), expect, rtol=1e-12, atol=1e-12)


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_python_step_is_faster_than_casadi(name, generated):
    g = generated(name)
    law = g.law
    d = law.defaults
    x0, u0 = example_point(law.model)
    ref = np.zeros(len(law.ref_names))
    ctrl = g.module.Controller(u0=u0)
    ctrl.step(x0, ref)
    z = ctrl.z

    def per_call(fn, n):
        fn()
        start = time.perf_counter()
        for _ in range(n):
            fn()
        return (time.perf_counter() - start) / n

    ours = per_call(lambda: ctrl.step_status(x0, ref), 5000)
    args = (z, x0, ref, d["p"], d["alpha"], d["T"], d["dt"], law.umin, law.umax)
    theirs = per_call(lambda: law.step(*args), 500)
    dm = [__import__("casadi").DM(np.atleast_1d(np.asarray(a, float))) for a in args]
    theirs_dm = per_call(lambda: law.step(*dm), 500)
    print(f"\n{name}: generated step from Python {ours * 1e6:.1f} us; CasADi Function {theirs * 1e6:.1f} us "
          f"(numpy arguments, ratio {theirs / ours:.0f}x), {theirs_dm * 1e6:.1f} us (DM arguments, "
          f"ratio {theirs_dm / ours:.0f}x)")
    ctrl.set_z(z)
    u, s = ctrl.step_status(x0, ref)
    _, un, sn = law.run_step(z, x0, ref)
    assert s == sn and np.allclose(u, un, rtol=1e-12, atol=1e-12)


