"""Speed of the generated controllers, every figure with its ratio, measured side by side in one run.

    python bench/codegen_speed.py            # everything (a few minutes)
    python bench/codegen_speed.py --quick    # fewer models for float32 precision, the quick NMPC configurations

C steps are timed by the harnesses in bench/c/ in thread CPU time, the fastest of 300 rounds over
the points, each executable run three times in turn (a busy machine slows some rounds, rarely all);
Python steps by process time, the fastest of five passes.  What the figures mean and how close the
quadrotor step is to what its arithmetic needs: bench/README.md.

1. quadrotor predictor step (RK4 x 8 over T = 0.8 s, dg/du by forward AD, 4x4 solve, I-CBF) in C:
   flatnr's printed core portable (-O2; run-time dispatch to its AVX copy), SSE2 only
   (-DQUADROTOR_NO_DISPATCH: 2 lanes per register) and -O2 -march=native (AVX: 4 lanes), the
   exact build (-D<NAME>_EXACT: CasADi's arithmetic bit for bit), and CasADi's own C of the same
   step -- bar: <= 2 us; its operation count;
2. the generated Python module's step (CPython extension; ctypes beside it) against the C step of
   the same build -- bar: within 1 us;
3. unicycle SNRC: generated C against the hand-written C of bench/c/ (same law, checks and
   saturation), interleaved: the median ratio of rounds that time both back to back -- bar: <= 1.2x;
4. the PX4 controller's algorithm (bench/models/quadrotor_px4.toml, convention per_input): flatnr's C
   and Python steps against the JAX implementation of bench/jax_peer.py (jitted, one CPU thread;
   skipped without jax) -- bar: >= 70x; the same numbers to 1e-9;
5. float32 (--real float): step time against double, stack bytes and code size from the header,
   closed-loop relative RMSE against the double build on the bundled models -- bar: <= 1e-3;
6. NR against NMPC (also given the flat feedforward): the nmpc-comparison scenario's table;
7. closed-loop verification of 60 s of unicycle circle tracking -- bar: >= 300x real time.
"""
from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter

import casadi as ca
import numpy as np

import flatnr
from flatnr.artifacts.codegen import core_unit, generate
from flatnr.control.laws import law_from_model
from flatnr.control.registry import build_law
from flatnr.core.casadi_bridge import C_WARNING_PRAGMAS, codegen_options
from flatnr.core.region import sample_region

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
NATIVE = ["-march=native"]
_OPS = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_") and isinstance(getattr(ca, n), int)}


def _load(path: str):
    return flatnr.load_model(path if os.path.isabs(path) else os.path.join(ROOT, path))


# ----------------------------------------------------------------------------
# points, builds, runs
# ----------------------------------------------------------------------------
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
    rows = ",\n".join("{" + ", ".join(repr(float(v)) for v in row) + "}" for row in np.atleast_2d(arr))
    return f"static const double {name}[{len(arr)}][{np.atleast_2d(arr).shape[1]}] = {{\n{rows}}};\n"


def _write_points(folder, X, U, Z, R, nu):
    with open(os.path.join(folder, "points.h"), "w") as fh:
        fh.write(f"#define NPTS {len(X)}\n#define NU {nu}\n")
        for label, arr in (("POINT_X", X), ("POINT_U", U), ("POINT_Z", Z), ("POINT_REF", R)):
            fh.write(_c_array(label, arr))


def _compile(folder, sources, out, flags=()):
    subprocess.run(["gcc", *FLAGS, *flags, "-o", out, *sources, "-lm"], cwd=folder, check=True)


#: the CPU the peer comparison runs its C harness and the JAX peer on (one of this process's)
PEER_CPU = max(os.sched_getaffinity(0))


def _one_cpu():
    """A ``preexec_fn`` pinning the child (and every thread it starts) to ``PEER_CPU``."""
    return os.sched_setaffinity(0, {PEER_CPU})


def _best(folder, exes: dict, args=(), rounds=3, pin=False) -> dict:
    """Each executable run ``rounds`` times in turn (``pin``: on one CPU); the smallest first number each printed."""
    best = {k: float("inf") for k in exes}
    for _ in range(rounds):
        for label, exe in exes.items():
            out = subprocess.run([f"./{exe}", *args], cwd=folder, check=True, capture_output=True, text=True,
                                 preexec_fn=_one_cpu if pin else None).stdout
            best[label] = min(best[label], float(out.split()[0]))
    return best


def _module(folder, name, tag=""):
    spec = importlib.util.spec_from_file_location(f"{name}_controller{tag}", os.path.join(folder, f"{name}_controller.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _python_us(ctrl, X, R, u0=None, reps=5):
    """Per-step process time of one controller stepped through the points (reset to ``u0`` before
    each pass: the C harness's seq mode), the fastest of ``reps`` passes."""
    best = 1e9
    for _ in range(reps):
        if u0 is not None:
            ctrl.reset(u0)
        t0 = time.process_time()
        for x, r in zip(X, R):
            ctrl.step_status(x, r)
        best = min(best, (time.process_time() - t0) / len(X))
    return 1e6 * best


def _c_tree(tmp, model, law, label, real="double"):
    folder = os.path.join(tmp, label)
    generate(model, "c", folder, law=law, real=real)
    X, U, Z, R = _points(model, law)
    _write_points(folder, X, U, Z, R, model.m)
    shutil.copy(os.path.join(HERE, "c", "generic_harness.c"), folder)
    return folder, (X, U, Z, R)


def _harness(folder, name, out, flags=(), real="double"):
    _compile(folder, ["generic_harness.c", f"{name}_controller.c", f"-DCTRL={name}",
                      f'-DCTRL_HEADER="{name}_controller.h"', f"-DREAL={real}"], out, flags)


def _casadi_raw(folder, law, name):
    """CasADi's own C of law.raw (codegen_options) and the raw harness: the CasADi baseline."""
    fn = ca.Function("caraw", law.raw.sx_in(), law.raw.call(law.raw.sx_in()))
    gen = ca.CodeGenerator("caraw.c", codegen_options())
    gen.add(fn)
    gen.generate(folder + os.sep)
    with open(os.path.join(folder, "caraw.c")) as fh:
        text = fh.read()
    with open(os.path.join(folder, "caraw.c"), "w") as fh:
        fh.write(C_WARNING_PRAGMAS + text)
    d = law.defaults
    lo = ", ".join("-1e300" if not np.isfinite(v) else repr(float(v)) for v in law.umin)
    hi = ", ".join("1e300" if not np.isfinite(v) else repr(float(v)) for v in law.umax)
    with open(os.path.join(folder, "defaults.h"), "w") as fh:
        fh.write(f"static const double DEF_P[] = {{{', '.join(repr(float(v)) for v in d['p']) or '0'}}};\n"
                 f"static const double DEF_ALPHA[] = {{{', '.join(repr(float(v)) for v in d['alpha'])}}};\n"
                 f"static const double DEF_T = {d['T']!r}, DEF_DT = {d['dt']!r};\n"
                 f"static const double DEF_UMIN[] = {{{lo}}}, DEF_UMAX[] = {{{hi}}};\n"
                 f"#define SZ_IW {max(1, fn.sz_iw())}\n#define SZ_W {max(1, fn.sz_w())}\n")
    shutil.copy(os.path.join(HERE, "c", "raw_harness.c"), folder)
    _compile(folder, ["raw_harness.c", "caraw.c", "-DRAW=caraw", "-Wno-unused-parameter"], "bench_casadi", NATIVE)


def _op_counts(law) -> tuple[int, Counter]:
    """SX operations of the step as printed (the kernel's block counts once: its lanes share it)."""
    parts = [law.kernel.seeds, law.kernel.block, law.kernel.post] if law.kernel is not None else [law.raw]
    counts = Counter()
    for fn in parts:
        for k in range(fn.n_instructions()):
            op = _OPS.get(fn.instruction_id(k), str(fn.instruction_id(k)))
            if op not in ("input", "output", "const"):
                counts[op] += 1
    return sum(counts.values()), counts


# ----------------------------------------------------------------------------
# the sections
# ----------------------------------------------------------------------------
def quadrotor(tmp) -> dict:
    model = _load("models/quadrotor.toml")
    law = law_from_model(model)
    folder, pts = _c_tree(tmp, model, law, "quadrotor")
    _harness(folder, "quadrotor", "bench_portable")
    _harness(folder, "quadrotor", "bench_sse2", ["-DQUADROTOR_NO_DISPATCH"])
    _harness(folder, "quadrotor", "bench_native", NATIVE)
    _harness(folder, "quadrotor", "bench_exact", NATIVE + ["-DQUADROTOR_EXACT"])
    _casadi_raw(folder, law, "quadrotor")
    t = _best(folder, {"portable": "bench_portable", "sse2": "bench_sse2", "native": "bench_native",
                       "exact": "bench_exact", "casadi": "bench_casadi"}, args=("1",))
    total, counts = _op_counts(law)
    source = core_unit(law, "quadrotor")[0]
    trig = source.count("quadrotor_sincos4(") - 1
    lanes = law.kernel.lanes
    print(f"1. quadrotor predictor step in C: {t['portable'] / 1e3:.2f} us (-O2 portable: the AVX copy chosen at run "
          f"time when the CPU has AVX; bar <= 2 us), {t['native'] / 1e3:.2f} us (-O2 -march=native), "
          f"{t['sse2'] / 1e3:.2f} us (-O2 -DQUADROTOR_NO_DISPATCH: SSE2 only, as on a CPU without AVX), "
          f"exact build {t['exact'] / 1e3:.2f} us; "
          f"CasADi's own C of the same step {t['casadi'] / 1e3:.2f} us -> {t['casadi'] / t['native']:.2f}x "
          f"(native), {t['casadi'] / t['portable']:.2f}x (portable) faster")
    top = ", ".join(f"{k} {v}" for k, v in counts.most_common(8))
    print(f"   operations: {total} SX operations printed once for the {lanes} lanes of dg/du ({top}); "
          f"{trig} four-wide sincos calls replace {counts['sin'] + counts['cos']} sin/cos and {counts['tan']} tan "
          "(bench/README.md: what the arithmetic needs)")
    return {"c_native_us": t["native"] / 1e3, "c_portable_us": t["portable"] / 1e3, "folder": folder, "points": pts,
            "model": model, "law": law}


def python_steps(tmp, quad) -> None:
    """The Python loop steps one controller through the points; the C harness does the same (seq)."""
    for name, folder, model, law, pts, _ in _python_targets(tmp, quad):
        generate(model, "python", folder, law=law)
        X, U, Z, R = pts
        ext = _module(folder, name)
        ctrl = ext.Controller()
        os.environ["FLATNR_CTYPES"] = "1"
        try:
            slow = _module(folder, name, "_ctypes").Controller()
        finally:
            del os.environ["FLATNR_CTYPES"]
        c_us = py_us = ct_us = float("inf")
        for _ in range(3):          # interleaved: the machine's load changes within seconds
            c_us = min(c_us, _best(folder, {"seq": "bench_native"}, args=("1", "seq"), rounds=1)["seq"] / 1e3)
            py_us = min(py_us, _python_us(ctrl, X, R, U[0]))
            ct_us = min(ct_us, _python_us(slow, X, R, U[0]))
        print(f"2. {name}: Python step {py_us:.2f} us ({ctrl.backend}), C step {c_us:.2f} us (same build: -O2 "
              f"-march=native) -> {py_us - c_us:.2f} us more (bar <= 1 us); through ctypes {ct_us:.2f} us")


def _python_targets(tmp, quad):
    yield "quadrotor", quad["folder"], quad["model"], quad["law"], quad["points"], quad["c_native_us"]
    model = _load("models/unicycle.toml")
    law = law_from_model(model)
    folder, pts = _c_tree(tmp, model, law, "unicycle")
    _harness(folder, "unicycle", "bench_native", NATIVE)
    c_ns = _best(folder, {"native": "bench_native"}, args=("20",))["native"]
    yield "unicycle", folder, model, law, pts, c_ns / 1e3


def unicycle_hand(tmp) -> None:
    model = _load("models/unicycle.toml")
    folder = os.path.join(tmp, "hand")
    generate(model, "c", folder, law="snrc")
    for f in ("unicycle_snrc_hand.c", "unicycle_snrc_hand.h", "harness.c"):
        shutil.copy(os.path.join(HERE, "c", f), folder)
    sources = ["harness.c", "unicycle_controller.c", "unicycle_snrc_hand.c"]
    _compile(folder, sources, "bench")
    _compile(folder, sources, "bench_native", NATIVE)
    runs = {"portable": [], "native": []}
    for _ in range(5):              # processes in turn: a process's code and stack placement shifts its figures
        for label, exe in (("portable", "bench"), ("native", "bench_native")):
            out = subprocess.run([f"./{exe}", "5"], cwd=folder, check=True, capture_output=True, text=True).stdout
            runs[label].append(out.split())
    for label, outs in runs.items():
        ratios = sorted(float(o[7]) for o in outs)
        gen, hand = min(float(o[0]) for o in outs), min(float(o[1]) for o in outs)
        out = outs[0]
        print(f"3. unicycle SNRC step ({label}): generated / hand-written C {float(np.median(ratios)):.3f} (bar <= 1.2; "
              f"median over 5 processes of each one's median ratio over 400 interleaved rounds, range "
              f"{ratios[0]:.3f}-{ratios[-1]:.3f}); fastest rounds {gen:.1f} ns and {hand:.1f} ns; statuses "
              f"ok/saturated/other {out[4]}/{out[5]}/{out[6]}, max input difference {float(out[2]):.1e}")


def peer(tmp) -> None:
    model = _load("bench/models/quadrotor_px4.toml")
    law = build_law(model)
    rng = np.random.default_rng(11)
    n = 128
    X = np.array([[0, 0, -1, 0, 0, 0, 0.01, 0.02, 0.1]]) + np.hstack(
        [rng.normal(scale=0.3, size=(n, 6)), rng.normal(scale=0.1, size=(n, 3))])
    U = np.column_stack([rng.uniform(16, 26, n), rng.uniform(-0.7, 0.7, (n, 3))])
    R = np.array([[1, 0, -1.5, 0.2]]) + rng.normal(scale=0.5, size=(n, 4))
    folder = os.path.join(tmp, "px4")
    generate(model, "c", folder, law=law)
    _write_points(folder, X, U, U, R, model.m)
    shutil.copy(os.path.join(HERE, "c", "generic_harness.c"), folder)
    _harness(folder, model.name, "bench_native", NATIVE)
    c_us = _best(folder, {"native": "bench_native"}, args=("2",), pin=True)["native"] / 1e3
    generate(model, "python", folder, law=law)
    ctrl = _module(folder, model.name).Controller()
    flat_u, statuses = [], []
    for x, u, r in zip(X, U, R):
        ctrl.set_z(u)
        u_new, status = ctrl.step_status(x, r)
        flat_u.append(u_new)
        statuses.append(status)
    ok = np.array(statuses) == 0
    py_us = c_seq = float("inf")
    for _ in range(3):              # interleaved, as in section 2
        c_seq = min(c_seq, _best(folder, {"seq": "bench_native"}, args=("2", "seq"), rounds=1)["seq"] / 1e3)
        py_us = min(py_us, _python_us(ctrl, X, R, U[0]))
    try:
        sys.path.insert(0, HERE)
        import jax_peer
    except ImportError as exc:
        print(f"4. PX4 peer: flatnr C {c_us:.2f} us, Python {py_us:.2f} us; the JAX baseline skipped ({exc}; "
              "pip install 'flatnr[jax]')")
        return
    flat_u = np.array(flat_u)
    diffs = {label: float(np.max(np.abs(np.array([fn(x, u, r) for x, u, r in zip(X, U, R)]) - flat_u)[ok]))
             for label, fn in (("static", jax_peer.run), ("runtime", jax_peer.run_runtime))}  # status 5: clipped
    case = jax_peer.CASE
    issue = float(np.max(np.abs(jax_peer.run(*case[:3]) - case[3])))
    np.savez(os.path.join(folder, "peer_points.npz"), X=X, U=U, R=R)
    out = subprocess.run([sys.executable, os.path.join(HERE, "jax_peer.py"), "--points", "peer_points.npz"],
                         cwd=folder, check=True, capture_output=True, text=True,
                         env={**os.environ, "FLATNR_PEER_CPU": str(PEER_CPU)}).stdout
    times = json.loads(out.strip().splitlines()[-1])
    (_, lean), (_, rt) = times["static"], times["runtime"]        # process CPU time, as the C harness's
    print(f"4. PX4 peer (per-input convention), each on one CPU, CPU time of the fastest round over {n} "
          f"points: JAX {lean:.1f} us with the horizon fixed at trace time, {rt:.1f} us with the horizon, "
          "stage and mass as run-time arguments and the quaternion yaw error (the public package's structure); "
          f"flatnr C {c_us:.2f} us -> "
          f"{lean / c_us:.0f}x and {rt / c_us:.0f}x (bar >= 70x; the issue's 146 us -> {146 / c_us:.0f}x), "
          f"flatnr Python {py_us:.2f} us ({ctrl.backend}) -> {lean / py_us:.0f}x and {rt / py_us:.0f}x "
          f"(C on the same sequence {c_seq:.2f} us: {py_us - c_seq:.2f} us more); "
          f"max input difference flatnr - JAX {diffs['static']:.1e} and {diffs['runtime']:.1e} over the "
          f"{int(ok.sum())} of {n} points flatnr did not clip (status 5, saturated: "
          f"{int(np.sum(np.array(statuses) == 5))}), JAX - issue {issue:.1e}")


def float32(tmp, quick: bool) -> None:
    from flatnr.artifacts.codegen_precision import compare_precision
    model = _load("models/quadrotor.toml")
    law = law_from_model(model)
    folder, _ = _c_tree(tmp, model, law, "quadrotor_float", real="float")
    _harness(folder, "quadrotor", "bench_native", NATIVE, real="float")
    t_float = _best(folder, {"f": "bench_native"}, args=("1",))["f"]
    dfolder, _ = _c_tree(tmp, model, law, "quadrotor_double")
    _harness(dfolder, "quadrotor", "bench_native", NATIVE)
    t_double = _best(dfolder, {"d": "bench_native"}, args=("1",))["d"]
    with open(os.path.join(folder, "quadrotor_controller.h")) as fh:
        header = fh.read()
    stack = re.search(r"stack per step <= (\d+) bytes", header)
    size = re.search(r"code size: (\d+) bytes text, (\d+) bytes data", header)
    print(f"5. float32 quadrotor step {t_float / 1e3:.2f} us, double {t_double / 1e3:.2f} us "
          f"({t_double / t_float:.2f}x); header: stack per step <= {stack.group(1) if stack else '?'} bytes, "
          f"code {size.group(1) if size else '?'} bytes text (x86-64 here; CC=<cross compiler> for a target)")
    names = ["unicycle", "quadrotor"] if quick else sorted(
        f[:-5] for f in os.listdir(os.path.join(ROOT, "models")) if f.endswith(".toml"))
    rows = []
    for name in names:
        m = _load(f"models/{name}.toml")
        try:
            law_from_model(m)
        except (ValueError, flatnr.FlatnrError) as exc:
            rows.append(f"{name}: skipped ({str(exc)[:60]})")
            continue
        p = compare_precision(m)
        if not p.tracks:
            rows.append(f"{name}: its example does not track in double either (final error "
                        f"{p.final_error_double:.2g}), {p.worst:.1e} says nothing")
            continue
        rows.append(f"{name} {p.law} {p.worst:.1e}{' (bar <= 1e-3)' if p.worst > 1e-3 else ''}")
    print("   float against double, closed-loop relative RMSE of outputs and inputs (example run): " + "; ".join(rows))


def _nr_in_c(tmp, system: str, T: float, dt: float) -> tuple[float, float, float]:
    """(NR step, shaping function, largest difference of the printed shaping from CasADi's value) in C,
    microseconds: the generated step of the scenario's law (alpha = 1/dt, horizon T, RK4 on NMPC's grid:
    T/dt steps) and the flat-shaped target printed as the controller's core is (:func:`flatnr.artifacts.codegen.function_unit`: shared
    trigonometry), both -O2 -march=native.  The target alone (``target_function``): the Newton design
    has no feedforward, so it never needs the rate."""
    from flatnr.artifacts.codegen import function_unit
    from flatnr.studies.aerial import comparison_design, comparison_model, comparison_system
    bundled, _, _, path = comparison_system(system)
    model = comparison_model(bundled, T, dt)            # the predictor on NMPC's grid, as the study's
    law = law_from_model(model, "predictor", icbf=False)
    folder = os.path.join(tmp, f"nmpc-{system}-{T:g}")
    generate(model, "c", folder, law=law, alpha=1.0 / dt, horizon=T, dt=dt)
    X, U, Z, R = _points(model, law)
    _write_points(folder, X, U, Z, R, model.m)
    shutil.copy(os.path.join(HERE, "c", "generic_harness.c"), folder)
    _harness(folder, model.name, "bench_native", NATIVE)
    target, _ = comparison_design(model, path, T, dt)
    fn = target.target_function
    unit = function_unit(fn, "shaping")
    for ext, text in ((".c", unit.source), (".h", unit.header)):
        with open(os.path.join(folder, "shaping_casadi" + ext), "w") as fh:
            fh.write(text)
    shutil.copy(os.path.join(HERE, "c", "shaping_harness.c"), folder)
    _compile(folder, ["shaping_harness.c", "shaping_casadi.c"], "bench_shaping",
             [*NATIVE, f"-DWIDTH={fn.numel_out(0)}"])
    printed = subprocess.run(["./bench_shaping", "check"], cwd=folder, check=True, capture_output=True,
                             text=True).stdout.split()
    exact = target.value(0.05 * np.arange(16)).ravel()              # time by time, as printed
    t = _best(folder, {"step": "bench_native", "shaping": "bench_shaping"}, args=("1",))
    return t["step"] / 1e3, t["shaping"] / 1e3, float(np.max(np.abs(np.array(printed, float) - exact)))


def nmpc(tmp, quick: bool) -> None:
    from flatnr.studies.aerial import nmpc_comparison
    result = nmpc_comparison(quick)
    rows = [r for r in result.rows if r["controller"] == "nr"]
    ff = {(r["system"], r["T"]): r for r in result.rows if r["controller"] == "nmpc_ff"}
    for r in rows:
        step_c, shaping_c, differs = _nr_in_c(tmp, r["system"], r["T"], r["dt"])
        mpc_us = ff[r["system"], r["T"]]["compute_us_median"]
        print(f"6. {r['system']} T = {r['T']:g} s (RK4 x {round(r['T'] / r['dt'])} in NR's predictor and NMPC's "
              f"shooting): NR RMSE {r['rmse']:.2e}, {r['rmse_over_nmpc']:.3g}x NMPC's, "
              f"{r['rmse_over_nmpc_ff']:.3g}x NMPC-with-feedforward's (bar <= 1.2); NMPC-with-feedforward update "
              f"{mpc_us / 1e3:.2f} ms: {r['nmpc_ff_time_over_nr']:.0f}x NR's update from Python (step + shaping), "
              f"{mpc_us / (step_c + shaping_c):.0f}x in C (step {step_c:.2f} us + shaping {shaping_c:.2f} us, "
              f"the printed shaping within {differs:.1e} of CasADi's value; bar >= 1000x)")
    for text, holds in result.claims:
        print(f"   [{'holds' if holds else 'FAILS'}] {text}")


def verification():
    from flatnr.sim.verify import verify
    model = _load("models/unicycle.toml")
    verify(model, duration=60.0)                         # graphs built once
    best = 1e9
    for _ in range(5):
        t0 = time.perf_counter()
        v = verify(model, duration=60.0)
        best = min(best, time.perf_counter() - t0)
    print(f"7. verify: 60 s of unicycle circle tracking at dt = 0.01 s in {best:.3f} s = "
          f"{60.0 / best:.0f}x real time (bar >= 300x), verdict {v.verdict}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer models for float32, quick NMPC configurations")
    args = parser.parse_args()
    if shutil.which("gcc") is None:
        sys.exit("bench/codegen_speed.py needs gcc")
    with tempfile.TemporaryDirectory() as tmp:
        os.environ.setdefault("FLATNR_CACHE_DIR", os.path.join(tmp, "cache"))
        quad = quadrotor(tmp)
        python_steps(tmp, quad)
        unicycle_hand(tmp)
        peer(tmp)
        float32(tmp, args.quick)
        nmpc(tmp, args.quick)
    verification()


if __name__ == "__main__":
    main()
