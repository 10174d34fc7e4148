"""The solver's moves on small systems (the bundled models exercise them end to end)."""
from __future__ import annotations

import sympy

from flatnr import build_model
from flatnr.flat.derive import derive_transform


def test_pair_with_negative_factor_picks_the_right_branch():
    # speed negative on the whole region: the heading must come out as atan2(-y', -x')
    m = build_model(name="rev", states={"x": "", "y": "", "th": ""},
                    inputs={"v": {"min": -3.0, "max": -0.5}, "w": ""},
                    dynamics={"x": "v*cos(th)", "y": "v*sin(th)", "th": "w"},
                    flat_outputs={"px": "x", "py": "y"})
    t = derive_transform(m, numeric_points=300)
    assert t.flat and t.closed_form and t.certificate.ok
    px1, py1 = sympy.Symbol("px_d1", real=True), sympy.Symbol("py_d1", real=True)
    assert t.state_map[2] == sympy.atan2(-py1, -px1)
    assert sympy.simplify(t.input_map[0] + sympy.sqrt(px1 ** 2 + py1 ** 2)) == 0


def test_mixed_sign_factor_is_not_peeled():
    # v takes both signs on the region: no single atan2 branch is right, and the tool must not pick one
    m = build_model(name="both", states={"x": "", "y": "", "th": ""},
                    inputs={"v": {"min": -3.0, "max": 3.0}, "w": ""},
                    dynamics={"x": "v*cos(th)", "y": "v*sin(th)", "th": "w"},
                    flat_outputs={"px": "x", "py": "y"})
    t = derive_transform(m, numeric_points=200)
    # the map is two-valued here (heading or heading + pi with -v): no closed form is claimed, and the
    # numeric map cannot be certified on the whole region
    assert not t.closed_form
    assert not t.certificate.ok and t.certificate.reverse_error > 1e-3


def test_univariate_inverse_chooses_the_branch_of_the_region():
    m = build_model(name="arcsine", states={"a": ""}, inputs={"u": ""}, dynamics={"a": "u"},
                    flat_outputs={"y": "sin(a)"}, assumptions={"region": ["abs(a) < 1.2"]})
    t = derive_transform(m, numeric_points=300)
    assert t.closed_form and t.state_map[0] == sympy.asin(sympy.Symbol("y", real=True))
    assert t.certificate.ok



def test_linear_solve_divides_only_by_the_determinant():
    """A rotation is regular everywhere; LU would divide by its (0, 0) entry sin(phi), zero at phi = 0."""
    from flatnr.flat.solve import _solve_linear
    phi, b1, b2 = sympy.symbols("phi b1 b2")
    A = sympy.Matrix([[sympy.sin(phi), sympy.cos(phi)], [-sympy.cos(phi), sympy.sin(phi)]])
    b = sympy.Matrix([b1, b2])
    sol = _solve_linear(A, b)
    assert sympy.simplify(A * sol - b) == sympy.zeros(2, 1)
    at_zero = [e.subs({phi: 0, b1: sympy.Rational(3, 10), b2: sympy.Rational(-7, 10)}) for e in sol]
    assert at_zero == [sympy.Rational(7, 10), sympy.Rational(3, 10)]
