"""Sampled-data DNRC/SNRC conditions (flatnr.stability.sampled) against the implemented loop and limits."""
import math

import casadi as ca
import numpy as np
import pytest
import sympy as sp

from flatnr.analysis.sampled_check import boundary_runs, chain_model
from flatnr.control.laws import flat_law
from flatnr.core.plant import plant_rk4
from flatnr.flat.derive import derive_transform
from flatnr.stability.nrpoly import analyse_channel
from flatnr.stability.sampled import (analyse_sampled, dnrc_sampled_matrix, dnrc_sampled_stable, snrc_delta_set,
                                      snrc_sampled_matrix, snrc_sampled_stable)


@pytest.mark.parametrize("r,delta,lo,hi", [(3, 0.05, 2.79, 37.2), (3, 0.0125, 2.95, 157.0), (4, 0.0125, 6.21, 156.1)])
def test_limits_of_the_forward_euler_controller(r, delta, lo, hi):
    got = analyse_sampled(r, delta).limits
    assert got == pytest.approx((lo, hi), rel=2e-3)


def _loop_jacobian(r, kind, beta, delta, T=0.7):
    """Jacobian of one step of the implemented loop (law step + exact plant interval) on s = [x; z]."""
    law = flat_law(derive_transform(chain_model(r)), kind)
    dt = delta * T
    plant = plant_rk4(law.model, dt, 4)                 # RK4 is exact on a chain with u held
    s = ca.SX.sym("s", r + law.nz)
    x, zc = s[:r], s[r:]
    z_next, u, _ = law.step(zc, x, 0.0, law.defaults["p"], beta / T, T, dt, law.umin, law.umax)
    nxt = ca.vertcat(plant(x, u, law.defaults["p"]), z_next)
    J = np.array(ca.Function("J", [s], [ca.jacobian(nxt, s)])(np.zeros(r + law.nz)))
    ev = np.linalg.eigvals(J)
    return np.sort_complex(ev[np.abs(ev) > 1e-9])


@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_matrix_is_the_implemented_loop(r):
    beta, delta = 4.2, 0.04
    want = np.linalg.eigvals(np.array(dnrc_sampled_matrix(r, sp.Float(beta), sp.Rational(1, 25)), float))
    got = _loop_jacobian(r, "dnrc", beta, delta)
    assert np.allclose(np.sort_complex(want), got, atol=1e-9)
    want = np.linalg.eigvals(np.array(snrc_sampled_matrix(r, sp.Rational(1, 25)), float))
    got = _loop_jacobian(r, "snrc", beta, delta)
    assert np.allclose(np.sort_complex(want[np.abs(want) > 1e-9]), got, atol=1e-9)


@pytest.mark.parametrize("r", [1, 2, 3, 4, 5])
def test_exact_set_agrees_with_eigenvalues(r):
    rng = np.random.default_rng(r)
    for delta in (0.05, 0.02):
        chan = analyse_sampled(r, delta)
        for b in rng.uniform(0.05, 1.2 * 2 / delta, 25):
            rho = np.max(np.abs(np.linalg.eigvals(np.array(dnrc_sampled_matrix(r, sp.Float(b), sp.Rational(repr(delta))), float))))
            if abs(rho - 1) < 1e-6:
                continue
            assert chan.contains(b) == (rho < 1) == dnrc_sampled_stable(r, b, delta)


@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_continuous_threshold_is_recovered_as_dt_goes_to_zero(r):
    chan = analyse_sampled(r, 1e-4)
    lo, hi = chan.limits
    cont = analyse_channel(r).beta_threshold
    assert lo == pytest.approx(cont, abs=2e-3 * max(1.0, cont))
    assert hi * 1e-4 == pytest.approx(2.0, rel=1e-2)          # alpha dt below about 2
    if r >= 2:      # the lower end rises towards the continuous threshold as dt/T shrinks
        assert analyse_sampled(r, 0.05).limits[0] < analyse_sampled(r, 0.0125).limits[0] < cont


def test_orders_five_and_six_have_no_sampled_beta_either():
    for r in (5, 6):
        for delta in (0.05, 0.0125, 0.002):
            assert analyse_sampled(r, delta).stable_set is sp.EmptySet


def test_snrc_step_limits_in_closed_form():
    want = {1: 2, 2: 1, 3: sp.sqrt(3) - 1, 4: (sp.sqrt(5) - 1) / 2}
    for r, top in want.items():
        st = snrc_delta_set(r)
        assert st == sp.Interval.open(0, top)
        for d in (0.95 * float(top), 1.05 * float(top)):
            rho = np.max(np.abs(np.linalg.eigvals(np.array(snrc_sampled_matrix(r, sp.Float(d)), float))))
            assert (rho < 1) == (d < float(top)) == snrc_sampled_stable(r, d)
    assert snrc_delta_set(5) is sp.EmptySet


def test_boundary_simulation_confirms_both_ends():
    runs = boundary_runs(2, 0.05)
    assert len(runs) == 4 and all(run.agrees for run in runs)
    inside = [run for run in runs if run.predicted_stable]
    for run in inside:     # the measured decay rate is the exact spectral radius
        assert run.growth_per_step == pytest.approx(math.log(run.spectral_radius), rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("r", [1, 2, 3, 4])
def test_boundary_simulation_every_order(r):
    for delta in (0.05, 0.0125):
        assert all(run.agrees for run in boundary_runs(r, delta))
