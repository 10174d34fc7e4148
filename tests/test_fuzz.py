"""The generated controllers' contract, and fuzzing them under AddressSanitizer and UndefinedBehaviorSanitizer.

Contract (codegen/<name>/<name>_controller.h): status 0 and 5 (SATURATED) give a finite input inside
[umin, umax] and keep it in the controller state; every other status holds the last input (the safe
input when that is not finite) and leaves the state; invalid run-time parameters give 6; an entry of
x or ref beyond MAX_MAGNITUDE gives 1 and never reaches the state; reset/set_z refuse non-finite
values. The tests below check it directly (double integrator, unicycle), then
tests/fuzz/fuzz_controller.c drives a controller with random operations -- steps from regular points
of the model's region and with hostile entries, perturbed params structs, resets with hostile u0,
hostile set_state and direct writes into z and u0 -- checking the contract after every one, no heap
allocation, and two non-interfering instances. Default run: the unicycle with 1e5 operations (it
reaches status 0: it starts from its region, v > 0); slow run: every bundled controller with 1e5
(FLATNR_FUZZ_STEPS; .ci/run repeats it with 1e6, reusing these builds through tests/cbuild.py).
The harness catches deliberately broken controllers.
"""
import importlib.util
import itertools
import json
import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from flatnr.artifacts.codegen_files import core_included

if os.path.dirname(os.path.abspath(__file__)) not in sys.path:     # tests/hostile loads this file by its path
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import cbuild  # noqa: E402  (tests/cbuild.py: the shared, content-keyed C build cache)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DRIVER = os.path.join(ROOT, "tests", "fuzz", "fuzz_controller.c")
CODEGEN = os.path.join(ROOT, "codegen")
#: every generated controller: codegen/<name>/ holds its C library once
NAMES = sorted(d for d in os.listdir(CODEGEN) if os.path.isfile(os.path.join(CODEGEN, d, f"{d}_controller.h")))
#: -g1: line tables only, all a sanitizer's report uses (file:line of every frame); full -g (variable
#: locations, for a debugger) took 3.5 times as long to compile the quadrotor and finds nothing more
FLAGS = ["-std=c99", "-O1", "-g1", "-Wall", "-Wextra", "-Werror", "-fsanitize=address,undefined",
         "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
         "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc"]
_counter = itertools.count()

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def points_header(name: str, folder, n: int = 64, src: str | None = None, model_file: str | None = None) -> str:
    """A header of regular points of the model's region: fuzz_x, fuzz_u and the tracked outputs fuzz_y.

    ``src`` is the controller's folder (default codegen/NAME), ``model_file`` its model (default the
    bundled model its controller.json names); tests/hostile/campaign.py fuzzes controllers of its own."""
    import flatnr
    from flatnr.core.plant import output_function
    from flatnr.core.region import sample_region

    src = src or os.path.join(CODEGEN, name)
    meta = json.loads(open(os.path.join(src, "controller.json"), encoding="utf-8").read())
    from flatnr.flat.derive import serving_model

    # a linear model without declared outputs is served with its derived flat outputs (three_cart_chain: y1..y3)
    model = serving_model(flatnr.load_model(model_file or os.path.join(ROOT, "models", meta["model_file"])))
    pts = sample_region(model, n, np.random.default_rng(7))
    X = np.array([pts[s] for s in model.x]).T
    U = np.array([pts[s] for s in model.u]).T
    p = np.array([q.value for q in model.parameters])
    Y = np.array(output_function(model, tuple(meta["names"]["y"])).map(n)(X.T, p)).T

    def rows(a):
        return ",\n".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in a)
    path = pathlib.Path(folder) / f"points_{name}.h"
    path.write_text(f"#define FUZZ_NPTS {n}\n"
                    f"static const double fuzz_x[{n}][{X.shape[1]}] = {{\n{rows(X)}}};\n"
                    f"static const double fuzz_u[{n}][{U.shape[1]}] = {{\n{rows(U)}}};\n"
                    f"static const double fuzz_y[{n}][{Y.shape[1]}] = {{\n{rows(Y)}}};\n")
    return str(path)


def build_driver(name: str, src: str, tmp_path, flags=FLAGS, model_file: str | None = None) -> str:
    """The fuzz driver compiled against the controller in ``src`` (sanitizers on); the executable's path.

    Built through tests/cbuild.py: the same driver, controller, points and flags are compiled once and
    the executable is shared (the 10^6-operation run of .ci/run reuses the suite's builds). Every
    bundled controller includes its numeric core (``#include "<name>_casadi.c"``, its functions
    static): the controller's translation unit is then the whole step, and the core's own unit (which
    only exports the core to other callers, never called by the driver) is not compiled again."""
    with open(os.path.join(src, "controller.json"), encoding="utf-8") as handle:
        law = json.load(handle).get("law")
    if law == "snrc":           # the SNRC law reads no alpha: its controller does not check it (the header says so)
        flags = [*flags, "-DFUZZ_ALPHA_UNUSED"]
    files = {fn: pathlib.Path(src, fn) for fn in sorted(os.listdir(src)) if fn.endswith((".c", ".h"))}
    controller, core = f"{name}_controller.c", f"{name}_casadi.c"
    included = core_included(src, name)
    points = points_header(name, tmp_path, src=src, model_file=model_file)
    files.update({"fuzz_controller.c": pathlib.Path(DRIVER), "fuzz_points.h": pathlib.Path(points)})
    exe = f"fuzz_{name}"
    cmd = ["gcc", *flags, f"-DCTRL={name}", f"-DCTRL_UPPER={name.upper()}", f'-DCTRL_HEADER="{name}_controller.h"',
           '-DFUZZ_POINTS="fuzz_points.h"', "-I.", "-o", exe, "fuzz_controller.c", controller,
           *([] if included else [core]), "-lm"]
    proc = cbuild.build(cmd, files, exe)
    assert proc.returncode == 0, proc.stderr
    return proc.path


def run_driver(exe: str, n: int):
    """Run the driver for ``n`` operations: prints "ok N" and the status counts, or the first failure."""
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
    return subprocess.run([exe, str(n)], capture_output=True, text=True, env=env, timeout=1800)


def _fuzz(name: str, tmp_path, n: int) -> list[int]:
    run = run_driver(build_driver(name, os.path.join(CODEGEN, name), tmp_path), n)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "runtime error" not in run.stderr and "ERROR: AddressSanitizer" not in run.stderr
    first, counts = run.stdout.strip().splitlines()
    assert first == f"ok {n}"
    counts = [int(c) for c in counts.split()[1:]]
    print(f"\n{name}: statuses 0..6 over {n} operations: {counts}")
    return counts


def test_every_generated_controller_is_fuzzed():
    with open(os.path.join(CODEGEN, "index.json"), encoding="utf-8") as handle:
        assert NAMES == sorted(json.load(handle)["models"])


def test_fuzz_unicycle(tmp_path):
    counts = _fuzz("unicycle", tmp_path, 100_000)
    assert counts[0] > 10_000 and counts[5] > 100 and counts[6] > 100 and counts[1] > 100   # every regime reached


#: operations per controller in the full suite; `.ci/run` runs this test again with FLATNR_FUZZ_STEPS=1000000
#: (10^6 per controller under ASan/UBSan, about 5 minutes: beyond the full suite's 8-minute budget)
FUZZ_STEPS = int(os.environ.get("FLATNR_FUZZ_STEPS", "100000"))


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_fuzz_every_controller(name, tmp_path):
    counts = _fuzz(name, tmp_path, FUZZ_STEPS)
    assert counts[0] + counts[5] > 0, "never a successful step: the fuzz does not reach the controller"


BROKEN = {   # (what is broken, the replacement in unicycle_controller.c, what the driver reports)
    "the hold emits NaN": ("        unicycle_hold(ctrl, u);\n        return code;",
                           "        if (u) u[0] = NAN;\n        return code;", "non-finite"),
    "no clipping": ("v = unicycle_clip(ctrl->work.u[i], ctrl->params.umin[i], ctrl->params.umax[i]);",
                    "v = ctrl->work.u[i];", "outside"),
    "no parameter check": ("        if (!unicycle_params_ok(&ctrl->params)) {\n            unicycle_hold",
                           "        if (0) {\n            unicycle_hold", "invalid parameters"),
    "parameters trusted once checked": ("memcmp(&ctrl->params, &ctrl->work.checked, sizeof ctrl->params) == 0",
                                        "1", "invalid parameters"),
    "a non-finite held input": ("v = fabs(last[i]) <= UNICYCLE_MAX_MAGNITUDE ? last[i] : unicycle_safe(lo, hi);",
                                "v = last[i];", "expected the held"),
    "set_state takes NaN": ("if (!z || !unicycle_in_range(z, UNICYCLE_NZ)) return", "if (!z) return", "set_state"),
}


@pytest.mark.parametrize("what", sorted(BROKEN))
def test_the_driver_catches_a_broken_controller(what, tmp_path):
    old, new, message = BROKEN[what]
    src = tmp_path / "src"
    shutil.copytree(os.path.join(CODEGEN, "unicycle"), src)
    c = (src / "unicycle_controller.c").read_text()
    assert old in c
    (src / "unicycle_controller.c").write_text(c.replace(old, new))
    run = run_driver(build_driver("unicycle", str(src), tmp_path, [f for f in FLAGS if f != "-Werror"]), 100_000)
    assert run.returncode == 1 and message in run.stdout, run.stdout + run.stderr


# ----------------------------------------------------------------------------
# the contract, directly (the Python binding of the bundled controllers)
# ----------------------------------------------------------------------------
def _module(name: str, tmp_path, monkeypatch):
    monkeypatch.setenv("FLATNR_CACHE_DIR", str(tmp_path / "cache"))
    spec = importlib.util.spec_from_file_location(f"_fz_{name}_{next(_counter)}",
                                                  os.path.join(CODEGEN, name, f"{name}_controller.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _reinit(ctrl, u0, **changes):
    """Change fields of the controller's params (lists: entry 0) and re-initialise the C controller with them."""
    for field, value in changes.items():
        if isinstance(getattr(ctrl._params, field), float):
            setattr(ctrl._params, field, value)
        else:
            getattr(ctrl._params, field)[0] = value
    if ctrl.backend == "extension":       # the CPython extension's init: the C status, no Python-side checks
        return ctrl._core.init(ctrl._params, [float(v) for v in u0])
    ctrl._u0[:] = u0
    return ctrl._init(ctrl._c, ctrl._params, ctrl._u0p)


def test_status_0_never_leaves_the_bounds_and_saturation_is_reported(tmp_path, monkeypatch):
    """The double integrator with bounds +-5 returned status 0 with u = 18 for x = (0, 0), ref = 1."""
    mod = _module("double_integrator", tmp_path, monkeypatch)
    ctrl = mod.Controller()
    u, status = ctrl.step_status([0.0, 0.0], [1.0])
    assert status == mod.SATURATED == 5 and u.tolist() == [5.0] and ctrl.z[-1] == 5.0
    assert mod.STATUS[5].startswith("saturated")
    assert ctrl.step([0.0, 0.0], [1.0]).tolist() == [5.0]           # saturation is not an error
    ctrl.reset([0.0])
    u, status = ctrl.step_status([0.0, 0.0], [1e-4])
    assert status == 0 and -5.0 <= u[0] <= 5.0


def test_an_absurd_measurement_never_poisons_later_steps(tmp_path, monkeypatch):
    """x0 = 1e150 gave status 0 and u = -2e151, stored in z: every later step returned status 2."""
    mod = _module("double_integrator", tmp_path, monkeypatch)
    ctrl = mod.Controller(u0=[0.0])
    assert ctrl.step_status([0.0, 0.0], [1e-3])[1] == 0
    z = ctrl.z
    for bad in (1e150, -1e150, 1.01 * mod.MAX_MAGNITUDE):
        u, status = ctrl.step_status([bad, 0.0], [1e-3])
        assert status == 1 and np.array_equal(ctrl.z, z) and np.array_equal(u, z[-1:])
    assert ctrl.step_status([0.0, 0.0], [1e-3])[1] == 0              # the next regular step works


def test_the_hold_path_is_finite_for_unbounded_inputs(tmp_path, monkeypatch):
    """An input without bounds held NaN as -inf (fmin(fmax(NaN, -inf), inf)); reset([nan]) was accepted."""
    monkeypatch.setenv("FLATNR_CTYPES", "1")     # the ctypes binding: the test corrupts the C struct's memory
    mod = _module("unicycle", tmp_path, monkeypatch)
    assert mod.Controller().backend == "ctypes"
    ctrl = mod.Controller(u0=[1.0, 0.0])
    for bad in (np.nan, np.inf, -np.inf, 1e300):
        with pytest.raises(ValueError, match="u0 must be finite"):
            ctrl.reset([bad, 0.0])
        with pytest.raises(ValueError, match="z must be finite"):
            ctrl.set_z([bad] + [0.0] * (mod.NZ - 1))
    assert ctrl.z is None and ctrl.step_status([0.0, 0.0, 0.3], [0.2, 0.1])[1] == 0   # refusals changed nothing
    assert _reinit(ctrl, [np.nan, 0.0], umin=-np.inf, umax=np.inf) == 1      # no bounds; the C API refuses NaN
    ctrl._mem[mod.NZ] = np.nan                                               # u0[0] corrupted in the C struct
    u, status = ctrl.step_status([0.0, 0.0, np.nan], [0.1, 0.1])
    assert status == 1 and u.tolist() == [0.0, 0.0]                          # the safe input: 0 (no finite bounds)
    assert _reinit(ctrl, [1.0, 0.0], umin=1.0, umax=3.0) == 0
    ctrl._mem[mod.NZ] = np.inf
    assert ctrl.step_status([0.0, 0.0, np.nan], [0.1, 0.1])[0].tolist() == [2.0, 0.0]   # mid-range of [1, 3]


@pytest.mark.parametrize("field, value", [("alpha", -20.0), ("dt", -0.01), ("horizon", -0.2), ("horizon", np.nan),
                                          ("umin", np.nan), ("umax", -np.inf), ("dt", np.inf)])
def test_invalid_run_time_parameters_are_refused(field, value, tmp_path, monkeypatch):
    """The C step accepted alpha = -20, dt = -0.01, horizon = -0.2 with status 0."""
    mod = _module("double_integrator", tmp_path, monkeypatch)
    ctrl = mod.Controller(u0=[1.0])
    assert _reinit(ctrl, [1.0], **{field: value}) == 6
    u, status = ctrl.step_status([0.0, 0.0], [1e-3])
    assert status == 6 and np.isfinite(u).all() and ctrl.z is None
    assert "invalid run-time parameters" in mod.STATUS[6]


def test_nan_bounds_give_a_finite_input(tmp_path, monkeypatch):
    """Run-time bounds umin = umax = NaN gave u = NaN."""
    mod = _module("double_integrator", tmp_path, monkeypatch)
    ctrl = mod.Controller(u0=[2.0])
    assert _reinit(ctrl, [2.0], umin=np.nan, umax=np.nan) == 6
    u, status = ctrl.step_status([0.0, 0.0], [1e-3])
    assert status == 6 and u.tolist() == [2.0]
