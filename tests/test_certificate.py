"""The certificate must be able to fail."""
from __future__ import annotations

from dataclasses import replace

import sympy

from flatnr import load_model
from flatnr.flat.certificate import certify_transform, prove_zero
from flatnr.flat.derive import derive_transform
from flatnr.core.jets import jet


def test_prove_zero_identities():
    a, b, c = sympy.symbols("a b c", real=True)
    r = sympy.sqrt(a ** 2 + b ** 2)
    assert prove_zero(sympy.cos(sympy.atan2(b, a)) * r - a) != "unproven"
    assert prove_zero(sympy.sin(c) ** 2 + sympy.cos(c) ** 2 - 1) != "unproven"
    assert prove_zero((r ** 3 - (a ** 2 + b ** 2) * r) / (a + 1)) != "unproven"


def test_prove_zero_rejects_nonzero():
    a, b = sympy.symbols("a b", real=True)
    assert prove_zero(sympy.sqrt(a ** 2 + b ** 2) - a) == "unproven"
    assert prove_zero(sympy.sin(a) - sympy.cos(a)) == "unproven"


def test_wrong_reverse_map_fails_the_certificate():
    t = derive_transform(load_model("models/unicycle.toml"), certify=False)
    wrong_theta = sympy.atan(jet("py", 1) / jet("px", 1)) + sympy.Rational(1, 10**6)
    bad = replace(t, state_map=(t.state_map[0], t.state_map[1], wrong_theta))
    cert = certify_transform(bad, points=200)
    assert not cert.ok and not cert.numeric_ok and cert.symbolic is False


def test_wrong_branch_is_caught_numerically():
    # atan instead of atan2: right on half the plane only; the region includes headings beyond pi/2
    t = derive_transform(load_model("models/unicycle.toml"), certify=False)
    wrong = sympy.atan(jet("py", 1) / jet("px", 1))
    cert = certify_transform(replace(t, state_map=(t.state_map[0], t.state_map[1], wrong)), points=300)
    assert cert.reverse_error > 1e-3 and not cert.ok
