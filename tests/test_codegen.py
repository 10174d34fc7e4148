"""Code generation, the C target: strict builds, symbols, linking two controllers, equivalence with the
CasADi law at random points, statuses, instances, the example built by make and by CMake."""
import re
import shutil
import subprocess
import textwrap

import numpy as np
import pytest
from codegen_support import BUNDLED, GCC, STANDARD_HEADERS, STRICT, MAKE, needs_gcc, run_gcc
from conftest import time_limit

import flatnr
from flatnr.artifacts.codegen import example_point
from flatnr.core.region import sample_region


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
    run_gcc([*STRICT, f"-I{g.root / 'c'}", "-o", b.dir / "bench", bench, b.objects[f"{name}_controller.c"],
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
    run_gcc([*args, "-lm"], tmp_path)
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
