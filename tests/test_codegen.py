"""Code generation: compiled C and Python controllers, equivalence with the CasADi law, statuses,
reproducibility, one digest and one C tree per controller, the self-contained Python module,
generate_all and the layout of codegen/."""
import importlib.util
import itertools
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from conftest import time_limit

import flatnr
from flatnr.artifacts.codegen import example_point, generate, generate_all, render, render_all, render_tree
from flatnr.artifacts.codegen_files import TARGETS, stale_paths, target_files, tree_files
from flatnr.core.errors import FlatnrError
from flatnr.core.files import MARKER, is_ours, is_stamped, syntax_of
from flatnr.control.laws import law_from_model
from flatnr.core.region import sample_region

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
BUNDLED = sorted(p.stem for p in MODELS.glob("*.toml"))
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic"]
STANDARD_HEADERS = {"math.h", "string.h", "stdio.h"}
CODEGEN = ROOT / "codegen"
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc is not installed")
_counter = itertools.count()


def _load_module(directory: Path, name: str):
    """Import a generated module by path under a unique name (instances of one module stay apart)."""
    path = directory / f"{name}_controller.py"
    spec = importlib.util.spec_from_file_location(f"_gen_{name}_{next(_counter)}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="session")
def generated(tmp_path_factory):
    """name -> model, law, the generated c/ and python/ folders and the imported module (once per session).

    The modules compile into the tests' cache folder (conftest.py), beside the shared derivations; the
    build itself is tested against fresh folders below."""
    done = {}

    def get(name):
        if name not in done:
            model = flatnr.load_model(MODELS / f"{name}.toml")
            try:
                law = law_from_model(model)
            except (ValueError, FlatnrError) as exc:       # generate_all skips it too (index.json says why)
                pytest.skip(f"{name}: its default law cannot be built: {str(exc)[:120]}")
            root = tmp_path_factory.mktemp(f"gen-{name}")
            generate(model, "c", str(root / "c"), law=law)
            generate(model, "python", str(root / "python"), law=law)
            done[name] = SimpleNamespace(model=model, law=law, root=root,
                                         module=_load_module(root / "python", name))
        return done[name]
    return get


def _gcc(args, cwd):
    proc = subprocess.run([GCC, *map(str, args)], check=False, cwd=cwd, capture_output=True, text=True)
    assert proc.returncode == 0, f"gcc {' '.join(map(str, args))}\n{proc.stderr}"
    assert proc.stderr == "", proc.stderr


MAKE = shutil.which("make")


@pytest.fixture(scope="session")
def c_build(generated, tmp_path_factory):
    """name -> the C target compiled with the strict flags (no CasADi include path), once per session:
    by its own Makefile (`make CC=gcc CFLAGS=<strict> all` in a copy of the tree), so the strict-compile,
    symbol and linking tests and test_every_bundled_example_builds_with_make_and_runs share one build of
    the same sources with the same flags (the quadrotor's 500 kB took about 20 s a build); with gcc
    alone where make is missing."""
    done = {}

    def get(name):
        if name not in done:
            g = generated(name)
            out = tmp_path_factory.mktemp(f"build-{name}") / "c"
            shutil.copytree(g.root / "c", out)
            sources = (f"{name}_controller.c", f"{name}_casadi.c", f"{name}_plant_casadi.c", "main.c")
            objects = {src: out / (src[:-2] + ".o") for src in sources}
            start = time.perf_counter()
            if MAKE is not None:
                proc = subprocess.run([MAKE, f"CC={GCC}", f"CFLAGS={' '.join(STRICT)}", "all"], check=False, cwd=out,
                                      capture_output=True, text=True, timeout=time_limit(120))
                assert proc.returncode == 0, proc.stdout + proc.stderr
                assert proc.stderr == "", proc.stderr
                example = out / f"{name}_example"
            else:
                for src in sources:
                    _gcc([*STRICT, "-c", "-o", objects[src], out / src], out)
                example = out / "example"
                _gcc([*STRICT, "-o", example, *objects.values(), "-lm"], out)
            seconds = time.perf_counter() - start
            assert all(o.is_file() for o in objects.values()) and example.is_file()
            done[name] = SimpleNamespace(dir=out, objects=objects, example=example, seconds=seconds)
        return done[name]
    return get


# ----------------------------------------------------------------------------
# C
# ----------------------------------------------------------------------------
@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_c_example_compiles_strictly_and_runs(name, generated, c_build):
    g = generated(name)
    for path in (g.root / "c").iterdir():
        if path.suffix in (".c", ".h"):
            includes = re.findall(r'#include\s*[<"]([^>"]+)[>"]', path.read_text())
            local = {p.name for p in (g.root / "c").iterdir()}
            assert set(includes) <= STANDARD_HEADERS | local, (path.name, includes)
    b = c_build(name)
    proc = subprocess.run([str(b.example)], check=False, capture_output=True, text=True, timeout=time_limit(10))
    print(f"\n{name}: compiled in {b.seconds:.1f} s; {proc.stdout.strip()}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    final = float(re.search(r"final error (\S+)", proc.stdout).group(1))
    assert np.isfinite(final) and final < 1e-2           # started 1e-2 away


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_c_symbols_are_prefixed_and_step_time(name, generated, c_build):
    b, g = c_build(name), generated(name)
    for src in (f"{name}_controller.c", f"{name}_casadi.c", f"{name}_plant_casadi.c"):
        out = subprocess.run(["nm", "-g", "--defined-only", str(b.objects[src])], check=False, capture_output=True, text=True)
        symbols = [line.split()[-1] for line in out.stdout.splitlines() if line.strip()]
        assert symbols and all(s.startswith(f"{name}_") for s in symbols), symbols
    x0, u0 = example_point(g.law.model)
    bench = b.dir / "bench.c"
    N = name.upper()
    bench.write_text(textwrap.dedent(f"""\
        #include <stdio.h>
        #include <time.h>
        #include "{name}_controller.h"
        int main(void) {{
            static const double x[{N}_NX] = {{ {", ".join(repr(float(v)) for v in x0)} }};
            static const double u0[{N}_NU] = {{ {", ".join(repr(float(v)) for v in u0)} }};
            double ref[{N}_NREF] = {{ 0 }}, u[{N}_NU], z[{N}_NZ];
            {name}_t c;
            int i, n = 20000, bad = 0;
            clock_t t0;
            {name}_init(&c, 0, u0);
            bad += {name}_step(&c, x, ref, u) != 0;
            {name}_get_state(&c, z);
            t0 = clock();
            for (i = 0; i < n; ++i) {{ {name}_set_state(&c, z); bad += {name}_step(&c, x, ref, u) != 0; }}
            printf("%.3f %d\\n", 1e6 * (double) (clock() - t0) / CLOCKS_PER_SEC / n, bad);
            return 0;
        }}
        """))
    _gcc([*STRICT, f"-I{g.root / 'c'}", "-o", b.dir / "bench", bench, b.objects[f"{name}_controller.c"],
          b.objects[f"{name}_casadi.c"], "-lm"], b.dir)
    us, _ = subprocess.run([str(b.dir / "bench")], check=False, capture_output=True, text=True).stdout.split()
    print(f"\n{name}: C step {float(us):.3f} us")


@needs_gcc
@pytest.mark.slow
def test_two_controllers_link_into_one_program(generated, c_build, tmp_path):
    uni, quad = c_build("unicycle"), c_build("quadrotor")
    src = tmp_path / "both.c"
    src.write_text(textwrap.dedent("""\
        #include <stdio.h>
        #include "unicycle_controller.h"
        #include "quadrotor_controller.h"
        int main(void) {
            unicycle_t a; quadrotor_t b;
            double xa[UNICYCLE_NX] = {0, 0, 0}, ra[UNICYCLE_NREF] = {0.1, 0}, ua[UNICYCLE_NU] = {1, 0};
            double xb[QUADROTOR_NX] = {0}, rb[QUADROTOR_NREF] = {0.1, 0, 0, 0}, ub[QUADROTOR_NU] = {9.81, 0, 0, 0};
            unicycle_init(&a, 0, ua); quadrotor_init(&b, 0, ub);
            return unicycle_step(&a, xa, ra, ua) + quadrotor_step(&b, xb, rb, ub);
        }
        """))
    args = [*STRICT, f"-I{generated('unicycle').root / 'c'}", f"-I{generated('quadrotor').root / 'c'}",
            "-o", tmp_path / "both", src]
    for b, name in ((uni, "unicycle"), (quad, "quadrotor")):
        args += [b.objects[f"{name}_controller.c"], b.objects[f"{name}_casadi.c"]]
    _gcc([*args, "-lm"], tmp_path)
    assert subprocess.run([str(tmp_path / "both")], check=False).returncode == 0


# ----------------------------------------------------------------------------
# numeric equivalence with the CasADi law
# ----------------------------------------------------------------------------
def _equivalence(g, n: int, seed: int = 0):
    model, law = g.law.model, g.law
    rng = np.random.default_rng(seed)
    pts = sample_region(model, n, rng)
    X = np.array([pts[s] for s in model.x]).T
    U = np.array([pts[s] for s in model.u]).T
    d = law.defaults
    Z = np.array(law.init.map(n)(X.T, U.T, d["p"])).T
    from flatnr.core.plant import output_function
    Y = np.array(output_function(model, law.output_names).map(n)(X.T, d["p"])).T
    R = Y + rng.normal(scale=0.1, size=Y.shape) * (1 + np.abs(Y))
    if law.kind == "predictor_ff":
        R = np.hstack([R, rng.normal(size=Y.shape)])
    out = law.step.map(n)(Z.T, X.T, R.T, d["p"], d["alpha"], d["T"], d["dt"], law.umin, law.umax)
    Zn, Un, Sn = (np.array(o).T for o in out)
    for i in range(0, n, max(1, n // 50)):           # the mapped function is law.run_step, point by point
        zi, ui, si = law.run_step(Z[i], X[i], R[i])
        assert si == Sn[i, 0] and np.array_equal(ui, Un[i]) and np.array_equal(zi, Zn[i])
    # the generated step clips a successful input to the bounds (status 5) and keeps it in z
    lo, hi = np.asarray(law.umin, float), np.asarray(law.umax, float)
    clipped = np.clip(Un, lo, hi)
    saturated = (Sn[:, 0] == 0) & np.any(clipped != Un, axis=1)
    Sn[saturated, 0] = 5
    Zn[saturated, law.nz - law.m:], Un = clipped[saturated], np.where(Sn[:, :1] == 5, clipped, Un)
    # how far a relative 1e-13 change of the measured state moves the law's result: the scale of
    # rounding differences (the generated step's trigonometry and reciprocals differ from CasADi's
    # by a few units in the last place, which an ill-conditioned dg/du amplifies like this)
    Xp = X * (1 + 1e-13 * rng.choice([-1.0, 1.0], size=X.shape))
    outp = law.step.map(n)(Z.T, Xp.T, R.T, d["p"], d["alpha"], d["T"], d["dt"], law.umin, law.umax)
    Zp, Up = (np.array(o).T for o in outp[:2])
    # and, for a predictor law, how ill-conditioned dg/du is: a relative rounding error of dg/du
    # reaches the input amplified by its condition number (the solve), which no change of x shows
    tolerance = np.full(n, 1e-12)
    if law.kernel is not None:
        from flatnr.control.laws import predictor_function
        G = np.array(predictor_function(model).map(n)(X.T, Z[:, -law.m:].T, d["p"], d["T"])[1]).T
        G = G.reshape(n, law.m, law.m).transpose(0, 2, 1)
        kappa = np.linalg.cond(G)
        tolerance = np.maximum(tolerance, 1e-15 * np.nan_to_num(kappa, nan=np.inf, posinf=np.inf))
    ctrl = g.module.Controller()
    Ug, Zg, Sg = np.empty_like(Un), np.empty_like(Zn), np.empty(n, dtype=int)
    for i in range(n):
        ctrl.set_z(Z[i])
        Ug[i], Sg[i] = ctrl.step_status(X[i], R[i])
        Zg[i] = ctrl.z
    wrong = np.flatnonzero(Sg != Sn[:, 0])
    assert wrong.size == 0, (wrong[0], Sg[wrong[0]], Sn[wrong[0], 0])
    statuses = {int(s): int(c) for s, c in zip(*np.unique(Sg, return_counts=True))}
    # the comparison of every point at once (it was point by point, 2 s of numpy calls a model): a
    # point whose excess is NaN in any component is skipped, as max(worst, nan) skipped it
    worst = 0.0
    with np.errstate(invalid="ignore"):
        for a, b, bp in ((Ug, Un, np.clip(Up, lo, hi)), (Zg, Zn, Zp)):
            scale = np.maximum(1.0, np.abs(b))
            excess = np.abs(a - b) - np.nan_to_num(np.abs(bp - b), nan=0.0)
            per_point = np.max(np.maximum(excess, 0) / scale, axis=1) * 1e-12 / tolerance
            per_point = per_point[~np.isnan(per_point)]
            if per_point.size:
                worst = max(worst, float(np.max(per_point)))
    return worst, statuses


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_c_step_equals_law_step(name, generated):
    """The generated step (extension, default arithmetic) is the law's to 1e-12 beyond what a 1e-13
    relative change of the state moves it -- to 1e-15 cond(dg/du) where that is larger (an
    ill-conditioned solve) -- reported in units of 1e-12; the exact build is bit for bit
    (test_codegen_cemit.py)."""
    worst, statuses = _equivalence(generated(name), 10_000)
    print(f"\n{name}: max relative difference beyond the conditioning {worst:.1e} over 10000 points; statuses {statuses}")
    assert worst <= 1e-12


@pytest.mark.slow
@needs_gcc
@pytest.mark.parametrize("name", [n for n in BUNDLED if n not in ("unicycle", "quadrotor")])
def test_c_step_equals_law_step_every_model(name, generated):
    """As test_c_step_equals_law_step (which checks the unicycle and the quadrotor at 10,000 points) for every
    other bundled model."""
    worst, statuses = _equivalence(generated(name), 10_000, seed=1)
    print(f"\n{name}: max relative difference beyond the conditioning {worst:.1e}; statuses {statuses}")
    assert worst <= 1e-12


# ----------------------------------------------------------------------------
# statuses and instances
# ----------------------------------------------------------------------------
@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_nan_state_gives_status_1_and_holds_the_input(name, generated):
    g = generated(name)
    mod, law = g.module, g.law
    x0, u0 = example_point(law.model)
    ctrl = mod.Controller(u0=u0)
    ref = np.zeros(len(law.ref_names))
    ctrl.step(x0, ref)
    z = ctrl.z
    bad = x0.copy()
    bad[0] = np.nan
    u, status = ctrl.step_status(bad, ref)
    held = np.clip(z[-law.m:], law.umin, law.umax)
    assert status == 1 and np.array_equal(u, held) and np.array_equal(ctrl.z, z)
    with pytest.raises(mod.ControllerStatusError) as info:
        ctrl.step(x0, np.full(len(ref), np.inf))
    assert info.value.status == 1 and np.array_equal(info.value.u, held) and "non-finite" in info.value.message


@needs_gcc
def test_unicycle_at_zero_speed_is_singular(generated):
    mod = generated("unicycle").module
    ctrl = mod.Controller()
    ctrl.reset([0.0, 0.5])          # v = 0: the flat map theta = atan2(y', x') is singular
    with pytest.raises(mod.ControllerStatusError) as info:
        ctrl.step([0.0, 0.0, 0.3], [0.1, 0.1])
    assert info.value.status == 3 and list(info.value.u) == [0.0, 0.5]
    assert ctrl.z is None          # not initialised: the next step starts again from u0
    ctrl.reset([1.0, 0.5])
    assert ctrl.step_status([0.0, 0.0, 0.3], [0.2, 0.1])[1] == 0 and ctrl.z is not None


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_two_instances_do_not_interfere(name, generated):
    g = generated(name)
    mod, model = g.module, g.law.model
    pts = sample_region(model, 40, np.random.default_rng(3))
    X = np.array([pts[s] for s in model.x]).T
    _, u0 = example_point(model)
    refs = np.random.default_rng(4).normal(scale=0.05, size=(40, len(g.law.ref_names)))

    def make(k):
        return mod.Controller(alpha=[5.0, 20.0][k], horizon=[0.3, 0.2][k], u0=u0)

    separate = []
    for k in range(2):
        c = make(k)
        separate.append([c.step_status(X[i], refs[i]) for i in range(40)])
    a, b = make(0), make(1)
    for i in range(40):
        for k, c in enumerate((a, b)):
            u, s = c.step_status(X[i], refs[i])
            assert s == separate[k][i][1] and np.array_equal(u, separate[k][i][0])
    assert not np.array_equal(separate[0][-1][0], separate[1][-1][0])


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
    mod = _load_module(copy, "unicycle")
    first = mod.build()
    assert mod.build() == first
    with open(copy / "unicycle_controller.c", "a") as handle:
        handle.write("/* edited */\n")
    assert mod.build() != first and os.path.exists(mod.build())


def test_python_module_without_compiler_says_so(generated, tmp_path, monkeypatch):
    mod = _load_module(generated("unicycle").root / "python", "unicycle")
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


# ----------------------------------------------------------------------------
# files: reproducibility, headers, refusal, generate_all
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_regeneration_is_byte_identical(name, generated, tmp_path):
    g = generated(name)
    for target in TARGETS:
        again = render(g.model, target, law=g.law)
        for fn, text in again.items():
            assert (g.root / target / fn).read_text() == text, fn
            assert is_stamped(text, syntax_of(fn)), fn            # flatnr's header with the body's sha256
            if fn == "controller.json":
                meta = json.loads(text)
                assert meta["generated_by"].startswith(f"flatnr {flatnr.__version__} sha256=")
                assert meta["flatnr_version"] == flatnr.__version__
                assert re.fullmatch(r"[0-9a-f]{16}", meta["inputs_sha256"])
                continue
            first, head = text.splitlines()[0], "\n".join(text.splitlines()[:3])
            assert first.lstrip("/*#% ").startswith(f"generated by flatnr {flatnr.__version__} sha256=")
            assert re.search(r"inputs sha256 [0-9a-f]{16}\b", head)
        assert sorted(p.name for p in (g.root / target).iterdir()) == sorted(again)


def test_regeneration_in_another_process_is_byte_identical(generated, tmp_path):
    g = generated("unicycle")
    code = (f"import flatnr; from flatnr.artifacts.codegen import generate; "
            f"generate(flatnr.load_model({str(MODELS / 'unicycle.toml')!r}), 'c', {str(tmp_path)!r})")
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    subprocess.run([sys.executable, "-c", code], check=True, env=env, cwd=tmp_path, timeout=time_limit(30))
    for path in (g.root / "c").iterdir():
        assert (tmp_path / path.name).read_bytes() == path.read_bytes(), path.name


def test_inputs_change_the_hash(generated):
    g = generated("unicycle")
    base = render(g.model, "c", law=g.law)
    other = render(g.model, "c", law=g.law, alpha=[10.0, 20.0], dt=0.02)
    h = [re.search(r"inputs sha256 (\w+)", t["unicycle_controller.h"]).group(1) for t in (base, other)]
    assert h[0] != h[1]
    assert "params->alpha[0] = 10.0;" in other["unicycle_controller.c"]
    assert "params->dt = 0.02;" in other["unicycle_controller.c"]


def _digests(files: dict) -> set:
    """Every inputs digest the files carry (banner lines and controller.json)."""
    found = {m for text in files.values() for m in re.findall(r"inputs sha256 ([0-9a-f]{16})\b", text[:600])}
    return found | {json.loads(files["controller.json"])["inputs_sha256"]}


def test_one_digest_per_controller_whatever_the_target(generated):
    """The digest and the library files do not depend on the target (they did: one digest per target)."""
    g = generated("unicycle")
    c, py = (render(g.model, t, law=g.law) for t in TARGETS)
    shared = set(c) & set(py)
    assert shared == {"unicycle_controller.h", "unicycle_controller.c", "unicycle_casadi.h", "unicycle_casadi.c",
                      "controller.json"}
    assert [fn for fn in sorted(shared) if c[fn] != py[fn]] == []
    assert len(_digests(c) | _digests(py)) == 1
    for fn in shared:       # the generated folders too, byte for byte
        assert (g.root / "c" / fn).read_bytes() == (g.root / "python" / fn).read_bytes(), fn
    assert sorted(c) == list(target_files("unicycle", "c")) and sorted(py) == list(target_files("unicycle", "python"))


def test_both_targets_share_one_folder(generated, tmp_path):
    """Writing the other target into a target's folder rewrites nothing and gives the whole tree."""
    g = generated("unicycle")
    generate(g.model, "c", str(tmp_path), law=g.law)
    before = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    generate(g.model, "python", str(tmp_path), law=g.law)
    after = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    assert {fn: after[fn] for fn in before} == before
    tree = render_tree(g.model, law=g.law)
    assert sorted(tree) == sorted(after) == list(tree_files("unicycle"))
    assert all((tmp_path / fn).read_text() == text for fn, text in tree.items())


def test_controller_json_describes_the_controller(generated):
    g = generated("quadrotor")
    meta = json.loads((g.root / "c" / "controller.json").read_text())
    law, mod = g.law, g.module
    assert meta["generated_by"].startswith("flatnr ") and is_ours(str(g.root / "c" / "controller.json"))
    assert [s["code"] for s in meta["status"]] == list(range(7)) and meta["max_magnitude"] == mod.MAX_MAGNITUDE
    assert (meta["name"], meta["law"], meta["flatnr_version"]) == ("quadrotor", law.kind, flatnr.__version__)
    assert meta["inputs_sha256"] == mod.INPUTS_SHA256
    assert meta["dims"] == dict(zip(("nx", "nu", "ny", "nref", "nz", "np"), (mod.NX, mod.NU, mod.NY, mod.NREF,
                                                                                mod.NZ, mod.NP)))
    assert meta["names"] == {"x": list(mod.STATE_NAMES), "u": list(mod.INPUT_NAMES), "y": list(mod.OUTPUT_NAMES),
                             "ref": list(mod.REF_NAMES), "z": list(mod.Z_NAMES), "p": list(mod.PARAMETER_NAMES)}
    d = meta["defaults"]
    assert (tuple(d["alpha"]), d["horizon"], d["dt"], d["params"]) == \
        (mod.DEFAULT_ALPHA, mod.DEFAULT_HORIZON, mod.DEFAULT_DT, mod.DEFAULT_PARAMS)
    inf = float("inf")
    assert tuple(inf if v is None else v for v in d["umax"]) == mod.UMAX
    assert tuple(-inf if v is None else v for v in d["umin"]) == mod.UMIN
    assert {s["code"]: s["message"] for s in meta["status"]} == mod.STATUS
    assert all(f"#define {s['macro']} {s['code']}" in (g.root / "c" / "quadrotor_controller.h").read_text()
               for s in meta["status"])
    assert meta["targets"] == {t: list(target_files("quadrotor", t)) for t in TARGETS}


@needs_gcc
def test_python_target_is_self_contained_and_runs_from_another_folder(generated, tmp_path, capsys):
    """`flatnr codegen MODEL --target python --out DIR`, moved elsewhere, builds and runs from its own folder."""
    from flatnr.cli import main

    g = generated("unicycle")
    out = tmp_path / "gen"
    assert main(["codegen", str(MODELS / "unicycle.toml"), "--target", "python", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == list(target_files("unicycle", "python"))
    moved = tmp_path / "elsewhere" / "ctrl"
    shutil.move(str(out), str(moved))
    (tmp_path / "cwd").mkdir()
    code = textwrap.dedent(f"""
        import json, sys
        sys.path.insert(0, {str(moved)!r})
        import unicycle_controller as m
        c = m.Controller(u0=[1.5, 0.0])
        print(json.dumps([c.step([0.0, 0.0, 0.0], [0.31, 0.01]).tolist(), m.build()]))
        """)
    env = {**os.environ, "PYTHONPATH": "", "FLATNR_CACHE_DIR": str(tmp_path / "fresh-cache")}
    proc = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True,
                          cwd=tmp_path / "cwd", env=env, timeout=time_limit(30))
    assert proc.returncode == 0, proc.stderr
    u, library = json.loads(proc.stdout)
    assert library.startswith(str(tmp_path / "fresh-cache"))      # compiled here, from the moved folder
    expect = g.law.run_step(g.law.initial_state([0, 0, 0], [1.5, 0]), np.zeros(3), np.array([0.31, 0.01]))[1]
    assert np.array_equal(np.array(u), expect)


def _without_banner(text: str) -> str:
    return "\n".join(line for line in text.splitlines() if MARKER not in line and "inputs sha256" not in line)


def _generated_in_codegen() -> list[Path]:
    return sorted(p for p in CODEGEN.rglob("*") if p.is_file() and is_ours(str(p)))


def test_no_generated_file_in_codegen_is_stored_twice():
    """One C tree per controller: no two generated files in codegen/ with the same content (banner aside)."""
    seen = {}
    for path in _generated_in_codegen():
        key = _without_banner(path.read_text())
        assert key not in seen, f"{path.relative_to(CODEGEN)} repeats {seen[key].relative_to(CODEGEN)}"
        seen[key] = path
    nested = [p for p in _generated_in_codegen() if len(p.relative_to(CODEGEN).parts) > 2]
    assert nested == [], "codegen/<model>/ has no subfolders of generated files"


def test_codegen_folder_holds_one_tree_and_one_digest_per_controller():
    index = json.loads((CODEGEN / "index.json").read_text())
    assert set(index["models"]) | set(index["skipped"]) == set(BUNDLED)
    for name, entry in index["models"].items():
        folder = CODEGEN / name
        files = {p.name: p.read_text() for p in folder.iterdir() if p.is_file() and is_ours(str(p))}
        assert entry["files"] == sorted(files) == list(tree_files(name)), name
        assert _digests(files) == {entry["inputs_sha256"]}, name
    generated_dirs = {p.relative_to(CODEGEN).parts[0] for p in _generated_in_codegen() if p.parent != CODEGEN}
    assert generated_dirs == set(index["models"])


def test_refuses_to_overwrite_a_foreign_file(generated, tmp_path):
    g = generated("unicycle")
    foreign = tmp_path / "unicycle_controller.h"
    foreign.write_text("/* my own header */\n")
    with pytest.raises(FlatnrError, match="not generated by flatnr"):
        generate(g.model, "c", str(tmp_path), law=g.law)
    assert [p.name for p in tmp_path.iterdir()] == ["unicycle_controller.h"]
    assert foreign.read_text() == "/* my own header */\n"
    generate(g.model, "c", str(tmp_path), law=g.law, force=True)
    assert "generated by flatnr" in foreign.read_text()


def test_bad_options_are_user_errors(generated, tmp_path):
    g = generated("unicycle")
    with pytest.raises(FlatnrError, match="unknown target"):
        render(g.model, "rust", law=g.law)
    with pytest.raises(FlatnrError, match="alpha needs one value or one per tracked output"):
        render(g.model, "c", law=g.law, alpha=[1.0, 2.0, 3.0])
    with pytest.raises(FlatnrError, match="horizon must be a positive"):
        render(g.model, "c", law=g.law, horizon=-1)
    model = flatnr.build_model(name="di", states={"s": "position", "w": "velocity"}, inputs={"a": "acceleration"},
                               parameters={"dt": {"value": 1.0}}, dynamics={"s": "w", "w": "dt*a"},
                               flat_outputs={"y": "s"}, controller={"law": "predictor"})
    with pytest.raises(FlatnrError, match="parameters.dt: the name collides"):
        render(model, "c")


def test_generate_all_check_and_skips(tmp_path):
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(MODELS / "double_integrator.toml", models)
    text = (MODELS / "cart_pole.toml").read_text().replace('law = "predictor"', 'law = "dnrc"')
    (models / "cart_pole.toml").write_text(text)     # not flat: a flat default law cannot be built
    out = tmp_path / "codegen"
    with pytest.warns(UserWarning, match="skipped model 'cart_pole'"):
        missing = generate_all(str(models), str(out), check=True, workers=1)
    assert not out.exists()
    files, skipped = render_all(str(models), workers=1)
    assert set(skipped) == {"cart_pole"} and "not flat" in skipped["cart_pole"]
    assert sorted(missing) == sorted(str(out / rel) for rel in files)
    tree = out / "double_integrator"
    assert sorted(files) == sorted(["index.json", *(f"{tree.name}/{fn}" for fn in tree_files(tree.name))])
    assert {str(tree / "main.c"), str(tree / "double_integrator_controller.py"), str(tree / "controller.json")} \
        <= set(missing)
    with pytest.warns(UserWarning):
        written = generate_all(str(models), str(out), workers=1)
    assert sorted(written) == sorted(missing)
    index = json.loads((out / "index.json").read_text())
    assert index["skipped"] == skipped
    entry = index["models"]["double_integrator"]
    assert entry["files"] == list(tree_files("double_integrator"))
    assert entry["inputs_sha256"] == json.loads((tree / "controller.json").read_text())["inputs_sha256"]
    with pytest.warns(UserWarning):
        assert generate_all(str(models), str(out), check=True, workers=1) == []


def test_generate_all_reports_and_removes_the_old_layout(tmp_path):
    """A leftover <name>/c/ or <name>/python/ of generated files is stale; files flatnr did not write are not."""
    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(MODELS / "double_integrator.toml", models)
    out = tmp_path / "codegen"
    generate_all(str(models), str(out), workers=1)
    tree = out / "double_integrator"
    old_c, old_py = tree / "c", tree / "python"
    old_c.mkdir()
    for fn in ("main.c", "double_integrator_casadi.c"):
        shutil.copy(tree / fn, old_c / fn)
    old_py.mkdir()
    shutil.copy(tree / "double_integrator_controller.py", old_py)
    (old_py / "notes.txt").write_text("mine\n")
    (tree / "main.o").write_bytes(b"\x7fELF build output")     # build artefacts are not stale
    (tree / "build").mkdir()
    (tree / "build" / "CMakeCache.txt").write_text("# cmake\n")
    shutil.copy(tree / "main.c", tree / "old_name_controller.c")   # a generated file no longer written
    stale = [str(old_c), str(old_py), str(tree / "old_name_controller.c")]
    assert generate_all(str(models), str(out), check=True, workers=1) == sorted(stale)
    with pytest.warns(UserWarning) as record:
        generate_all(str(models), str(out), workers=1)
    assert {str(w.message) for w in record} == {
        f"codegen: removed stale {old_c}", f"codegen: removed stale {tree / 'old_name_controller.c'}",
        f"codegen: {old_py} is stale but holds files flatnr did not write; left it"}
    assert not old_c.exists() and not (tree / "old_name_controller.c").exists()
    assert sorted(p.name for p in old_py.iterdir()) == ["notes.txt"]
    assert (tree / "main.o").exists() and (tree / "build" / "CMakeCache.txt").exists()
    assert generate_all(str(models), str(out), check=True, workers=1) == []
    assert stale_paths(str(tmp_path / "nowhere"), []) == []


def test_the_cli_check_reports_an_old_layout_folder(tmp_path, capsys):
    from flatnr.cli import main

    models = tmp_path / "models"
    models.mkdir()
    shutil.copy(MODELS / "double_integrator.toml", models)
    out = tmp_path / "codegen"
    generate_all(str(models), str(out), workers=1)
    (out / "double_integrator" / "c").mkdir()
    shutil.copy(out / "double_integrator" / "Makefile", out / "double_integrator" / "c" / "Makefile")
    capsys.readouterr()
    assert main(["codegen", "--all", "--check", "--models", str(models), "--out", str(out)]) == 1
    assert f"stale: {out / 'double_integrator' / 'c'} " in capsys.readouterr().out


# That codegen/ matches a fresh generation of every bundled model is .ci/run's `flatnr codegen --all --check`
# (it was also a test here, rendering every model again: 21 s); the check itself is tested above on a copy.


@pytest.mark.slow
@needs_gcc
@pytest.mark.parametrize("name", BUNDLED)
def test_every_bundled_example_builds_with_make_and_runs(name, c_build):
    """`make all` with the strict flags (the c_build fixture, in a copy of the generated tree), then
    `make run`: the example runs and every step succeeds."""
    if MAKE is None:
        pytest.skip("make is not installed")
    b = c_build(name)
    proc = subprocess.run([MAKE, f"CC={GCC}", f"CFLAGS={' '.join(STRICT)}", "run"], check=False, cwd=b.dir,
                          capture_output=True, text=True, timeout=time_limit(120))
    print(f"\n{name}: {proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else ''}")
    assert proc.returncode == 0, proc.stdout + proc.stderr


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("cmake") is None or GCC is None, reason="cmake or gcc missing")
def test_cmake_builds_the_example(generated, tmp_path):
    src = generated("unicycle").root / "c"
    build = tmp_path / "build"
    for cmd in (["cmake", "-S", str(src), "-B", str(build)], ["cmake", "--build", str(build)]):
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=time_limit(60))
        assert proc.returncode == 0, proc.stdout + proc.stderr
    assert subprocess.run([str(build / "unicycle_example")], check=False, capture_output=True).returncode == 0


def test_the_example_starts_in_equilibrium_where_the_model_has_one():
    """pvtol_rotors: the middle of the rotor-force box is twice the hover thrust; the example holds
    the plant at rest with the hover input instead (an equilibrium inside the region). The unicycle
    has none with v > 0 and keeps the middle of its box."""
    from flatnr.core.plant import plant_of
    rotors = flatnr.load_model("models/pvtol_rotors.toml")
    x0, u0 = example_point(rotors)
    plant = plant_of(rotors)
    assert np.max(np.abs(np.array(plant.f_function(x0, u0, plant.p_nominal)))) <= 1e-9
    assert np.allclose(u0, [4.905, 4.905], atol=1e-9)
    x0, u0 = example_point(flatnr.load_model("models/unicycle.toml"))
    assert u0[0] > 0.5
