"""Fuzzing the generated C controllers under AddressSanitizer and UndefinedBehaviorSanitizer.

tests/fuzz/fuzz_controller.c drives each controller in codegen/<name>/ with random states and
references (ordinary, huge, denormal, NaN, +-Inf) and checks finite inputs, the documented
hold on a non-zero status, no heap allocation in the step, and two non-interfering
instances. The default run fuzzes the unicycle with 1e5 inputs; the slow run every bundled
controller with 1e6.
"""
import os
import shutil
import subprocess

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DRIVER = os.path.join(ROOT, "tests", "fuzz", "fuzz_controller.c")
#: every generated controller: codegen/<name>/ holds its C library once
NAMES = sorted(d for d in os.listdir(os.path.join(ROOT, "codegen"))
               if os.path.isfile(os.path.join(ROOT, "codegen", d, f"{d}_controller.h")))
FLAGS = ["-std=c99", "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-fsanitize=address,undefined",
         "-fno-sanitize-recover=all", "-fno-omit-frame-pointer",
         "-Wl,--wrap=malloc,--wrap=calloc,--wrap=realloc"]

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="needs gcc")


def _fuzz(name: str, tmp_path, n: int) -> str:
    src = os.path.join(ROOT, "codegen", name)
    exe = tmp_path / f"fuzz_{name}"
    cmd = ["gcc", *FLAGS, f"-DCTRL={name}", f"-DCTRL_UPPER={name.upper()}", f'-DCTRL_HEADER="{name}_controller.h"',
           f"-I{src}", "-o", str(exe), DRIVER, os.path.join(src, f"{name}_controller.c"),
           os.path.join(src, f"{name}_casadi.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True, text=True)
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0", UBSAN_OPTIONS="print_stacktrace=1")
    run = subprocess.run([str(exe), str(n)], capture_output=True, text=True, env=env, timeout=900)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "runtime error" not in run.stderr and "ERROR: AddressSanitizer" not in run.stderr
    return run.stdout


def test_every_generated_controller_is_fuzzed():
    import json
    with open(os.path.join(ROOT, "codegen", "index.json"), encoding="utf-8") as handle:
        assert NAMES == sorted(json.load(handle)["models"])


def test_fuzz_unicycle(tmp_path):
    assert _fuzz("unicycle", tmp_path, 100_000).strip() == "ok 100000"


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_fuzz_every_controller_a_million_times(name, tmp_path):
    assert _fuzz(name, tmp_path, 1_000_000).strip() == "ok 1000000"


def test_the_driver_catches_a_broken_controller(tmp_path):
    """A controller that emits NaN on a failed step must be caught (the harness can fail)."""
    src = tmp_path / "src"
    shutil.copytree(os.path.join(ROOT, "codegen", "unicycle"), src)
    c = (src / "unicycle_controller.c").read_text()
    broken = c.replace("        unicycle_hold(ctrl, u);\n        return code;", "        if (u) u[0] = NAN;\n        return code;")
    assert broken != c
    (src / "unicycle_controller.c").write_text(broken)
    exe = tmp_path / "fuzz_broken"
    subprocess.run(["gcc", *[f for f in FLAGS if f != "-Werror"], "-DCTRL=unicycle", "-DCTRL_UPPER=UNICYCLE",
                    '-DCTRL_HEADER="unicycle_controller.h"', f"-I{src}", "-o", str(exe), DRIVER,
                    str(src / "unicycle_controller.c"), str(src / "unicycle_casadi.c"), "-lm"],
                   check=True, capture_output=True)
    run = subprocess.run([str(exe), "20000"], capture_output=True, text=True)
    assert run.returncode == 1 and "non-finite" in run.stdout
