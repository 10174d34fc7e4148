"""Paths as CasADi expressions of time: values and derivatives exact, the ramp as in references."""
import casadi as ca
import numpy as np
import pytest

from flatnr.reference.paths import MAX_ORDER, path, ramp_path_time
from flatnr.reference.references import ramp_time


def test_sinusoid_derivatives_are_exact():
    w = 1.7
    p = path(["a", "b"], lambda t: [ca.sin(w * t), 3.0])
    t = np.linspace(-2, 5, 41)
    for k in range(MAX_ORDER + 1):
        expected = w ** k * np.sin(w * t + k * np.pi / 2)
        np.testing.assert_allclose(p.derivative(t, k)[:, 0], expected, atol=1e-12 * w ** k)
        np.testing.assert_array_equal(p.derivative(t, k)[:, 1], 3.0 if k == 0 else 0.0)
    np.testing.assert_array_equal(p.value(t), p.derivative(t, 0))
    np.testing.assert_array_equal(p.rate(t), p.derivative(t, 1))
    assert p.value([]).shape == (0, 2) and p.value(0.5).shape == (1, 2)


@pytest.mark.parametrize("ramp", [0.0, 2.0, 3.0])
def test_ramp_matches_the_numpy_ramp_including_its_ends(ramp):
    p = path(["s"], lambda t: [ramp_path_time(t, ramp)])
    t = np.concatenate([np.linspace(-1, 2 * ramp + 1, 57), [0.0, ramp]])
    s, ds = ramp_time(t, ramp)
    np.testing.assert_allclose(p.value(t)[:, 0], s, atol=1e-13)
    # exactly at t = ramp (a sample time of the loops) the rate must be 1, not a tie's average
    np.testing.assert_allclose(p.rate(t)[:, 0], ds, atol=1e-13)


def test_ramp_is_four_times_continuously_differentiable_at_its_ends():
    ramp, eps = 2.0, 1e-7
    p = path(["s"], lambda t: [ramp_path_time(t, ramp)])
    for end in (0.0, ramp):
        for k in (1, 2, 3, 4):
            left, right = p.derivative([end - eps, end + eps], k)[:, 0]
            assert abs(left - right) < 1e-4, (end, k, left, right)
    # ds/dt's first three derivatives vanish at the ends, so s is C4; its fifth derivative jumps
    # by p''''(1) / ramp^4 = -840 / ramp^4 at the end of the ramp (C4 covers the quadrotor's shaped rate)
    left, right = p.derivative([ramp - eps, ramp + eps], 5)[:, 0]
    assert abs(left - right + 840 / ramp ** 4) < 1e-3


def test_bad_paths_are_refused():
    with pytest.raises(ValueError, match="2 entries for 3 names"):
        path(["a", "b", "c"], lambda t: [t, t])
    p = path(["a"], lambda t: [t])
    with pytest.raises(ValueError, match="derivative order"):
        p.derivative([0.0], MAX_ORDER + 1)
    with pytest.raises(ValueError, match="jet order"):
        p.jets(-1)
