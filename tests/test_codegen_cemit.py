"""flatnr.artifacts.cemit: every printed operation against CasADi's virtual machine (special values
included) in every configuration, the sincos kernel against libm, lanes and the exact build."""
import ctypes
import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import flatnr
from flatnr.artifacts.cemit import emit_unit, lane_macros, unsupported
from flatnr.artifacts.codegen import core_unit, function_unit
from flatnr.control.laws import law_from_model

import cbuild

GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc is not installed")
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-fPIC", "-shared"]
#: (label, extra flags): the configurations of the printed C
CONFIGS = [("default", []), ("scalar", ["-DT_NO_VECTOR"]), ("exact", ["-DT_EXACT"]), ("native", ["-march=native"])]
SPECIAL = [0.0, -0.0, 1.0, -1.0, 0.5, -2.5, 3.0, 1e-300, 1e300, np.inf, -np.inf, np.nan, 0.7853981633974483, 1e5]


def _ops(x, y):
    """Every operation the printer knows, on two inputs (and constants)."""
    return [x + y, x - y, x * y, x / y, x < y, x <= y, x == y, x != y, ca.logic_and(x, y), ca.logic_or(x, y),
            ca.if_else(x < y, x, y, False), ca.fmin(x, y), ca.fmax(x, y), ca.power(ca.fabs(x), y), x ** 3.5,
            ca.atan2(x, y), ca.fmod(x, y), ca.copysign(x, y), ca.hypot(x, y), ca.remainder(x, y), -x, x * x,
            2 * x, 1 / x, ca.logic_not(x), ca.sign(x), ca.exp(x), ca.log(x), ca.sqrt(x), ca.sin(x), ca.cos(x),
            ca.tan(x), ca.asin(x), ca.acos(x), ca.atan(x), ca.floor(x), ca.ceil(x), ca.fabs(x), ca.erf(x),
            ca.sinh(x), ca.cosh(x), ca.tanh(x), ca.asinh(x), ca.acosh(x), ca.atanh(x), ca.log1p(x), ca.expm1(x)]


def _build(unit_source: str, unit_header: str, flags) -> ctypes.CDLL:
    """The unit built as a shared library through tests/cbuild.py (content-keyed: the quadrotor's
    default and -march=native builds are compiled once for the two tests that load them)."""
    proc = cbuild.build([GCC, *STRICT, *flags, "-o", "t.so", "t_casadi.c", "-lm"],
                        {"t_casadi.c": unit_source, "t_casadi.h": unit_header}, "t.so")
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    return ctypes.CDLL(proc.path)


def _call(lib, name: str, fn: ca.Function, inputs: list[np.ndarray]) -> list[np.ndarray]:
    arrays = [np.ascontiguousarray(a, dtype=float) for a in inputs]
    outs = [np.zeros(fn.numel_out(i)) for i in range(fn.n_out())]
    arg = (ctypes.c_void_p * len(arrays))(*[a.ctypes.data for a in arrays])
    res = (ctypes.c_void_p * len(outs))(*[o.ctypes.data for o in outs])
    assert getattr(lib, name)(arg, res, None, None, 0) == 0
    return outs


def _same(a, b) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


@needs_gcc
@pytest.mark.parametrize("label,flags", CONFIGS)
def test_every_operation_is_casadis_arithmetic(label, flags):
    x, y = ca.SX.sym("x"), ca.SX.sym("y")
    fn = ca.Function("ops", [x, y], [ca.vertcat(*_ops(x, y))])
    assert unsupported([fn]) is None
    unit = emit_unit("t", [("t_ops", fn)])
    lib = _build(unit.source, unit.header, flags)
    trig = {29, 30, 31}                      # sin, cos, tan: the kernel's (within 2 ulp) unless exact
    for a in SPECIAL:
        for b in SPECIAL:
            got = _call(lib, "t_ops", fn, [np.array([a]), np.array([b])])[0]
            want = np.array(fn(a, b)).ravel()
            for k, (g, w) in enumerate(zip(got, want)):
                if k in trig and label != "exact" and np.isfinite(w) and abs(a) < 1e5:
                    assert abs(g - w) <= 2 * np.spacing(max(abs(w), 1.0)), (k, a, b, g, w)
                else:
                    assert _same(g, w), (label, k, a, b, g, w)


@needs_gcc
def test_the_build_cache_is_keyed_by_content_and_keeps_the_diagnostics(tmp_path, monkeypatch):
    """tests/cbuild.py: a hit returns the same file and the first build's warnings; another source,
    header or flag is another build; a failed build is not kept; two writers of one entry agree."""
    import concurrent.futures

    monkeypatch.setenv("FLATNR_CACHE_DIR", str(tmp_path / "cache"))
    header = "#define K 2\n"
    source = '#include "k.h"\nint f(int x) { int unused; return K * x; }\n'
    argv = [GCC, "-std=c99", "-Wall", "-fPIC", "-shared", "-o", "k.so", "k.c"]
    first = cbuild.build(argv, {"k.c": source, "k.h": header}, "k.so")
    assert first.returncode == 0 and not first.cached and "unused" in first.stderr
    again = cbuild.build(argv, {"k.c": source, "k.h": header}, "k.so")
    assert again.cached and again.path == first.path and again.stderr == first.stderr
    assert ctypes.CDLL(again.path).f(21) == 42
    other = {"header": cbuild.build(argv, {"k.c": source, "k.h": "#define K 3\n"}, "k.so"),
             "source": cbuild.build(argv, {"k.c": source + "\n", "k.h": header}, "k.so"),
             "flag": cbuild.build([*argv, "-O1"], {"k.c": source, "k.h": header}, "k.so")}
    assert all(not b.cached and b.path != first.path for b in other.values())
    assert ctypes.CDLL(other["header"].path).f(21) == 63
    bad = {"k.c": "int f(void) { return }\n", "k.h": header}
    assert cbuild.build(argv, bad, "k.so").returncode != 0 and cbuild.build(argv, bad, "k.so").returncode != 0
    racing = {"k.c": source.replace("K * x", "K * x + 1"), "k.h": header}
    with concurrent.futures.ThreadPoolExecutor(4) as pool:
        paths = set(pool.map(lambda _: cbuild.build(argv, racing, "k.so").path, range(4)))
    assert len(paths) == 1 and ctypes.CDLL(paths.pop()).f(1) == 3
    assert not [p for p in (tmp_path / "cache" / "cbuild").iterdir() if p.name.startswith(".tmp-")]


@needs_gcc
def test_a_single_function_prints_with_shared_trigonometry_and_casadis_values():
    t = ca.SX.sym("t")
    a, b = 0.3 * t, 0.3 * t + 1
    f = ca.Function("g", [t], [ca.vertcat(ca.sin(a) * ca.cos(b), ca.atan2(ca.sin(b), ca.cos(a)), ca.tan(a) + t)])
    unit = function_unit(f, "t")
    assert "t_sincos4" in unit.source                # the four sines and cosines share one call
    lib = _build(unit.source, unit.header, [])
    for x in (0.0, 0.7, -3.1, 250.0):
        np.testing.assert_allclose(_call(lib, "t", f, [np.array([x])])[0], np.array(f(x), float).ravel(),
                                   rtol=1e-15, atol=1e-15)
    with pytest.raises(ValueError, match="erfinv"):
        function_unit(ca.Function("h", [t], [ca.erfinv(t)]), "h")


def test_unsupported_operations_are_named():
    x = ca.SX.sym("x")
    assert unsupported([ca.Function("f", [x], [ca.erfinv(x)])]) == "erfinv"
    assert unsupported([ca.Function("f", [x], [x + 1])]) is None


@needs_gcc
def test_the_sincos_kernel_is_within_two_ulp_of_libm():
    """Batches of four angles (one sin and cos each at one trigonometric depth) against libm."""
    xs = ca.SX.sym("x", 4)
    fn = ca.Function("trig", [xs], [ca.vertcat(*[ca.sin(xs[i]) for i in range(4)], *[ca.cos(xs[i]) for i in range(4)])])
    unit = emit_unit("t", [("t_trig", fn)], kernel_source=core_kernel())
    assert "t_sincos4(" in unit.source
    rng = np.random.default_rng(0)
    samples = np.concatenate([rng.uniform(-0.785, 0.785, 4000), rng.uniform(-10, 10, 4000), rng.uniform(-1e5, 1e5, 4000),
                              np.arange(-40, 41) * np.pi / 4, [0.0, -0.0, 1e-310, 2e5, np.inf, np.nan]])
    for label, flags in CONFIGS:
        lib = _build(unit.source, unit.header, flags)
        for chunk in np.array_split(samples, len(samples) // 4):
            arg = np.resize(chunk, 4)
            got = _call(lib, "t_trig", fn, [arg])[0]
            with np.errstate(invalid="ignore"):
                want = np.concatenate([np.sin(arg), np.cos(arg)])
            finite = np.isfinite(want)
            assert np.all(np.isnan(got[~finite])), label
            err = np.abs(got[finite] - want[finite]) / np.spacing(np.maximum(np.abs(want[finite]), 1.0))
            assert err.max() <= (0 if label == "exact" else 2), (label, chunk)


def core_kernel() -> str:
    from flatnr.artifacts.codegen import SINCOS_LIMIT
    import jinja2
    from importlib import resources
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(resources.files("flatnr.artifacts") / "templates")),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    return env.get_template("sincos4.c.j2").render(prefix="t", PREFIX="T", limit=SINCOS_LIMIT)


def test_kernel_constants_are_the_taylor_coefficients_and_pi_split():
    """The constants of sincos4.c.j2, recomputed: 1/(2k+1)!, 1/(2k)!, pi/2 in three parts, 2/pi."""
    import mpmath
    mpmath.mp.prec = 200
    text = core_kernel()
    for k in range(1, 9):
        assert float((-1) ** k / mpmath.factorial(2 * k + 1)).hex() in text, k
    for k in range(2, 10):
        assert float((-1) ** k / mpmath.factorial(2 * k)).hex().lstrip("-") in text, k
    p1 = float.fromhex("0x1.921fb54400000p+0")
    p2 = float.fromhex("0x1.0b4611a600000p-34")
    p3 = float.fromhex("0x1.3198a2e037073p-69")
    assert abs(mpmath.mpf(p1) + p2 + p3 - mpmath.pi / 2) < mpmath.mpf(2) ** -120
    assert p1 == float.fromhex(p1.hex()) and (int(p1 * 2 ** 32) == p1 * 2 ** 32)      # 33 bits: k * p1 exact
    assert float(2 / mpmath.pi).hex() in text


def test_lane_macros_cover_every_configuration():
    text = lane_macros("t", 4, "double")
    assert text.count("typedef") == 3 and "vector_size(32)" in text and "vector_size(16)" in text
    for op in ("LADD", "LSUB", "LMUL", "LDIV", "LSMUL", "LDIVS", "LSDIV", "LADDS", "LSUBS", "LSSUB", "LNEG", "LTWICE",
               "LSQ", "LCOPY", "LSEED", "LGET0", "LGET3"):
        assert text.count(f"#define T_{op}(") == 3, op
    assert "vector_size(32)" in lane_macros("t", 8, "float")


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("pvtol", marks=pytest.mark.slow),
                                  pytest.param("quadrotor", marks=pytest.mark.slow)])
def test_the_printed_step_is_the_law_in_every_configuration(name):
    """The step in lanes (pvtol predictor_ff: 3 lanes; quadrotor: 4) against law.raw: bit for bit when
    exact, within a few roundings otherwise (and a status for a status)."""
    model = flatnr.load_model(f"models/{name}.toml")
    law = law_from_model(model, "predictor_ff" if name == "pvtol" else None)
    source, header, _, printer = core_unit(law, "t")
    assert printer == "flatnr"
    step = law.raw
    d = law.defaults
    from flatnr.core.region import sample_region
    rng = np.random.default_rng(1)
    pts = sample_region(model, 60, rng)
    X = np.array([pts[s] for s in model.x]).T
    U = np.array([pts[s] for s in model.u]).T
    for label, flags in CONFIGS:
        lib = _build(source, header, flags)
        worst = 0.0
        for x, u in zip(X, U):
            z = law.initial_state(x, u)
            ref = rng.normal(scale=0.2, size=step.size1_in(2))
            args = [z, x, ref, d["p"], d["alpha"], np.array([d["T"]]), np.array([d["dt"]]),
                    np.nan_to_num(np.array(law.umin), neginf=-1e300), np.nan_to_num(np.array(law.umax), posinf=1e300)]
            got = _call(lib, "t_casadi_step", step, args)
            want = [np.array(o).ravel() for o in step(*args)]
            assert got[2][0] == want[2][0], (label, x, u)
            if want[2][0] != 0:
                continue
            for g, w in zip(got[:2], want[:2]):
                if label == "exact":
                    assert _same(g, w), (label, g, w)
                worst = max(worst, float(np.max(np.abs(g - w) / np.maximum(1.0, np.abs(w)))))
        print(f"\n{name} {label}: max relative difference {worst:.1e}")
        assert worst <= 1e-10, label


def _has_avx() -> bool:
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return any(line.startswith("flags") and " avx" in line for line in flags.splitlines())


@pytest.mark.slow
@needs_gcc
def test_the_portable_build_dispatches_to_an_avx_copy_with_the_same_results():
    """A double kernel of four lanes (the quadrotor predictor) has an AVX copy in the portable build:
    chosen at run time (its ymm instructions are in the object), the results bit for bit those of
    the baseline alone (-DT_NO_DISPATCH) and of -march=native; a float core has no copy."""
    model = flatnr.load_model("models/quadrotor.toml")
    law = law_from_model(model)
    source, header, _, _ = core_unit(law, "t")
    assert "t_casadi_step_avx_direct" in source and "#pragma GCC target(\"avx\")" in source
    assert "_avx_direct" not in core_unit(law, "t", "float")[0]
    from flatnr.core.region import sample_region
    rng = np.random.default_rng(3)
    pts = sample_region(model, 40, rng)
    X = np.array([pts[s] for s in model.x]).T
    U = np.array([pts[s] for s in model.u]).T
    d, step = law.defaults, law.raw
    calls = [[law.initial_state(x, u), x, rng.normal(scale=0.2, size=step.size1_in(2)), d["p"], d["alpha"],
              np.array([d["T"]]), np.array([d["dt"]]), np.nan_to_num(np.array(law.umin), neginf=-1e300),
              np.nan_to_num(np.array(law.umax), posinf=1e300)] for x, u in zip(X, U)]
    results = {}
    for label, flags in (("portable", []), ("baseline", ["-DT_NO_DISPATCH"]), ("native", ["-march=native"])):
        lib = _build(source, header, flags)
        if label == "portable" and shutil.which("objdump") and _has_avx():
            dis = subprocess.run(["objdump", "-d", lib._name], capture_output=True, text=True, check=True).stdout
            assert "%ymm" in dis
        results[label] = np.array([np.concatenate(_call(lib, "t_casadi_step", step, args)) for args in calls])
    assert np.all(np.isfinite(results["baseline"]))
    assert _same(results["portable"], results["baseline"]) and _same(results["portable"], results["native"])
