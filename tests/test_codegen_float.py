"""--real float: single-precision C that builds with -Werror, states its stack and code size, and
tracks like the double build in closed loop (relative RMSE); the Python target stays double."""
import re
import shutil
import subprocess
from pathlib import Path

import pytest

import flatnr
from flatnr.artifacts.codegen import generate, render
from flatnr.artifacts.codegen_precision import compare_precision, relative_rmse
from flatnr.cli import main
from flatnr.core.errors import DerivationTimeout, FlatnrError

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "models"
BUNDLED = sorted(p.stem for p in MODELS.glob("*.toml"))
GCC = shutil.which("gcc")
needs_gcc = pytest.mark.skipif(GCC is None, reason="gcc is not installed")
STRICT = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-pedantic", "-Wdouble-promotion", "-Wfloat-conversion"]


@needs_gcc
def test_the_float_library_has_no_double_and_builds_strictly(tmp_path):
    model = flatnr.load_model(MODELS / "unicycle.toml")
    generate(model, "c", str(tmp_path), real="float")
    for fn in ("unicycle_controller.c", "unicycle_controller.h", "unicycle_casadi.c", "unicycle_casadi.h"):
        body = "\n".join(line for line in (tmp_path / fn).read_text().splitlines()
                         if not line.lstrip().startswith(("/*", "*")))
        assert not re.search(r"\bdouble\b", body), fn
    for src in ("unicycle_controller.c", "unicycle_casadi.c"):
        proc = subprocess.run([GCC, *STRICT, "-c", src], cwd=tmp_path, capture_output=True, text=True, check=False)
        assert proc.returncode == 0 and proc.stderr == "", proc.stderr
    header = (tmp_path / "unicycle_controller.h").read_text()
    assert "typedef float unicycle_real;" in header
    stack = int(re.search(r"stack per step <= (\d+) bytes", header).group(1))
    text = int(re.search(r"code size: (\d+) bytes text", header).group(1))
    assert 0 < stack < 100_000 and 0 < text < 1_000_000
    assert "unicycle_step" in header.split("stack per step")[1].split("code size")[0]


def test_the_python_target_is_double(tmp_path):
    model = flatnr.load_model(MODELS / "unicycle.toml")
    with pytest.raises(FlatnrError, match="--real float is for the C target"):
        render(model, "python", real="float")
    with pytest.raises(FlatnrError, match="--real must be one of double, float"):
        render(model, "c", real="half")


@needs_gcc
def test_the_cli_writes_a_float_build(tmp_path, capsys):
    assert main(["codegen", str(MODELS / "double_integrator.toml"), "--target", "c", "--out", str(tmp_path / "f"),
                 "--real", "float"]) == 0
    assert "typedef float double_integrator_real;" in (tmp_path / "f" / "double_integrator_controller.h").read_text()
    assert main(["codegen", "--all", "--real", "float", "--out", str(tmp_path / "all")]) == 2
    assert "--real" in capsys.readouterr().err


def test_relative_rmse_is_per_channel():
    import numpy as np
    b = np.column_stack([np.ones(10), np.zeros(10)])
    a = b + np.column_stack([np.full(10, 1e-4), np.full(10, 1e-9)])
    assert relative_rmse(a, b) == pytest.approx(1e-4)          # the zero channel: against 1e-3 of the largest
    assert relative_rmse(b, b) == 0


@needs_gcc
@pytest.mark.parametrize("name", ["unicycle", pytest.param("quadrotor", marks=pytest.mark.slow),
                                  *[pytest.param(n, marks=pytest.mark.slow) for n in BUNDLED
                                    if n not in ("unicycle", "quadrotor")]])
def test_float_tracks_like_double(name, tmp_path):
    model = flatnr.load_model(MODELS / f"{name}.toml")
    try:
        flatnr.control.laws.law_from_model(model)
    except DerivationTimeout:
        raise                   # a derivation that ran out of time is a failure, never a skip
    except (ValueError, FlatnrError):
        pytest.skip(f"{name}: no default law to generate")
    # -D<NAME>_NO_DISPATCH: the double build without the AVX copy of a 4-lane step (quadrotor, blimp,
    # hill_rendezvous): that copy gives the baseline's results bit for bit (test_codegen_cemit's dispatch
    # test), so the double trace is the same; the float build has no copy; it is a quarter of the compile
    p = compare_precision(model, workdir=str(tmp_path), cflags=[f"-D{model.name.upper()}_NO_DISPATCH"])
    print(f"\n{name} ({p.law}): relative RMSE float - double: outputs {p.outputs_rmse:.1e}, inputs {p.inputs_rmse:.1e}"
          f"; final error {p.final_error_double:.1e} (double), {p.final_error_float:.1e} (float)")
    if not p.tracks:
        pytest.skip(f"{name}: the example's loop does not track even in double precision (final error "
                    f"{p.final_error_double:.2g} from {p.initial_error:.2g}): no precision to compare")
    assert p.steps >= 100 and p.worst <= 1e-3
