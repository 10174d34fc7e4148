"""Singular sets of reverse maps."""
from __future__ import annotations

import pytest

from flatnr import load_model
from flatnr.flat.derive import derive_transform


def _singular(name):
    t = derive_transform(load_model(f"models/{name}.toml"), certify=False)
    return {(str(s.flag_expr), str(s.original)) for s in t.singular}


def test_unicycle_is_singular_at_zero_speed_only():
    assert _singular("unicycle") == {("px_d1**2 + py_d1**2", "v")}


def test_double_integrator_has_no_singularity():
    assert _singular("double_integrator") == set()


@pytest.mark.slow
def test_pvtol_is_singular_at_zero_effective_thrust():
    flag, original = next(iter(_singular("pvtol")))
    assert "hx_d2**2" in flag and original == "-eps*omega**2 + u1"
