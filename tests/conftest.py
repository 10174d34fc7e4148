"""Shared test settings.

Tiers: ``pytest -m 'not slow'`` is the quick loop; ``pytest`` (README, CI) runs everything.

Wall-clock limits in tests only guard against hangs: the machines are shared
and noisy, so speed is measured by the benchmarks in bench/, not asserted
here. ``time_limit(seconds)`` scales a nominal limit by FLATNR_TIME_SCALE
(default 10).
"""
import os
import pathlib

import pytest

# Derivations are shared across test modules (and across runs) through flatnr's persistent
# derivation cache (flatnr.core.cache); tests keep it beside pytest's own cache, not in the
# user's, and tests of the cache itself point it at a temporary folder.
os.environ.setdefault("FLATNR_CACHE_DIR", str(pathlib.Path(__file__).resolve().parents[1] / ".pytest_cache" / "flatnr"))

TIME_SCALE = float(os.environ.get("FLATNR_TIME_SCALE", "10"))


def time_limit(seconds: float) -> float:
    return seconds * TIME_SCALE


#: parametrized cases moved to the slow tier to keep the quick loop under 90 s: each family keeps at
#: least one quick case (the first listed parameter, or the lower orders), the rest run in the full suite
QUICK_LOOP_EXCLUDED = (
    "test_nrpoly.py::test_snrc_hurwitz_against_numpy[9]", "test_nrpoly.py::test_snrc_hurwitz_against_numpy[10]",
    "test_nrpoly.py::test_snrc_hurwitz_against_numpy[11]", "test_nrpoly.py::test_snrc_hurwitz_against_numpy[12]",
    "test_nrpoly.py::test_linear_loop_of_integrator_chain_gives_dnrc_polynomial[8]",
    "test_nrpoly.py::test_timing_per_order",
    "test_sampled.py::test_exact_set_agrees_with_eigenvalues[4]", "test_sampled.py::test_exact_set_agrees_with_eigenvalues[5]",
    "test_sweep.py::test_numeric_map_agrees_with_the_symbolic_verdict[kinematic_bicycle-snrc]",
    "test_sweep.py::test_numeric_map_agrees_with_the_symbolic_verdict[double_integrator-predictor]",
    "test_local.py::test_nonlinear_loop_has_the_linear_poles_as_dt_shrinks[predictor_ff]",
    "test_local.py::test_nonlinear_loop_has_the_linear_poles_as_dt_shrinks[snrc]",
    "test_cli_errors.py::test_every_writing_command_rejects_every_bad_model[command1]",
    "test_cli_errors.py::test_every_writing_command_rejects_every_bad_model[command2]",
    "test_cli_errors.py::test_every_writing_command_rejects_every_bad_model[command3]",
    "test_cli_errors.py::test_every_writing_command_rejects_every_bad_model[command4]",
    "test_expr.py::test_random_trees_match_python_math[real]",
    "test_fuzz.py::test_the_driver_catches_a_broken_controller[no parameter check]",
    "test_fuzz.py::test_the_driver_catches_a_broken_controller[set_state takes NaN]",
    "test_fuzz.py::test_the_driver_catches_a_broken_controller[no clipping]",
    "test_fuzz.py::test_the_driver_catches_a_broken_controller[parameters trusted once checked]",
    "test_flatsys.py::test_bicycle_lane_change_point_to_point",
    "test_codegen_layout.py::test_regeneration_in_another_process_is_byte_identical",      # a separate process
    "test_sweep.py::test_plot_is_replaced_but_a_foreign_png_is_not",
    "test_koopman.py::test_held_out_one_step_error_is_small[van_der_pol]",
    "test_codegen_cemit.py::test_the_sincos_kernel_is_within_two_ulp_of_libm",
    "test_orders.py::test_symbolic_minors_equal_explicit_hurwitz_minors[1]",
)


def pytest_collection_modifyitems(config, items):
    excluded = set(QUICK_LOOP_EXCLUDED)
    for item in items:
        if item.nodeid.split("/")[-1] in excluded:
            item.add_marker(pytest.mark.slow)


# --- code generation: one generation and one strict build per model per worker, shared by the codegen
# test files (tests/codegen_support.py holds the paths and helpers they use)
@pytest.fixture(scope="session")
def generated(tmp_path_factory):
    """name -> model, law, the generated c/ and python/ folders and the imported module (once per session).

    The modules compile into the tests' cache folder (above), beside the shared derivations; the
    build itself is tested against fresh folders in test_codegen_python.py."""
    from types import SimpleNamespace

    import flatnr
    from codegen_support import MODELS, load_module
    from flatnr.artifacts.codegen import generate
    from flatnr.control.laws import law_from_model
    from flatnr.core.errors import FlatnrError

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
                                         module=load_module(root / "python", name))
        return done[name]
    return get


@pytest.fixture(scope="session")
def c_build(generated, tmp_path_factory):
    """name -> the C target compiled with the strict flags (no CasADi include path), once per session:
    by its own Makefile (`make CC=gcc CFLAGS=<strict> all` in a copy of the tree), so the strict-compile,
    symbol and linking tests and test_every_bundled_example_builds_with_make_and_runs share one build of
    the same sources with the same flags (the quadrotor's 500 kB took about 20 s a build); with gcc
    alone where make is missing."""
    import shutil
    import subprocess
    import time
    from types import SimpleNamespace

    from codegen_support import GCC, MAKE, STRICT, run_gcc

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
                    run_gcc([*STRICT, "-c", "-o", objects[src], out / src], out)
                example = out / "example"
                run_gcc([*STRICT, "-o", example, *objects.values(), "-lm"], out)
            seconds = time.perf_counter() - start
            assert all(o.is_file() for o in objects.values()) and example.is_file()
            done[name] = SimpleNamespace(dir=out, objects=objects, example=example, seconds=seconds)
        return done[name]
    return get
