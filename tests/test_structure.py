"""The generic-rank flatness test."""
from __future__ import annotations

import pytest

from flatnr import build_model, load_model
from flatnr.flat.structure import analyse_structure

from conftest import time_limit


def test_orders_of_the_bundled_flat_models():
    expected = {"unicycle": (2, 2), "pvtol": (4, 4), "overhead_crane": (4, 4), "quadrotor": (3, 3, 3, 1)}
    for name, orders in expected.items():
        s = analyse_structure(load_model(f"models/{name}.toml"))
        assert s.flat and s.orders == orders, name


def test_single_input_deficit_is_reported_with_the_unrecovered_variables():
    s = analyse_structure(load_model("models/cart_pole.toml"))
    assert not s.flat and "theta, omega, F" in s.reason and "never closes" in s.reason
    assert s.steps[-1].rank == s.steps[-1].rows  # the outputs are independent; states are missing


def test_stiff_model_ranks_are_not_fooled_by_scale():
    # tyre stiffness over mass makes high flag derivatives huge; equilibration keeps the rank honest
    s = analyse_structure(load_model("models/dynamic_bicycle.toml"))
    assert not s.flat and "differential relation" not in s.reason


def test_output_of_relative_degree_n_is_flat():
    m = build_model(name="chain", states={"a": "", "b": "", "c": ""}, inputs={"u": ""},
                    dynamics={"a": "b", "b": "c", "c": "u - sin(a)"}, flat_outputs={"y": "a"})
    s = analyse_structure(m)
    assert s.flat and s.orders == (3,) and s.state_orders == (2,)


def test_huge_entries_do_not_fake_a_dependency():
    # w' = a + 3**64 (w + 1)**64 (2 - w)**64: the input's column is 1 beside entries of 1e90; the
    # floating-point rank said "not flat", the high-precision rank test says flat
    m = build_model(name="hostile", states={"w": ""}, inputs={"a": ""}, parameters={"p": 2.0},
                    dynamics={"w": "a + (p+1)**64*(w+1)**64*(p-w)**64"}, flat_outputs={"y": "w"})
    s = analyse_structure(m)
    assert s.flat and s.orders == (1,)


def test_hostile_model_is_derived_and_certified():
    from flatnr.flat.derive import derive_transform

    m = build_model(name="hostile", states={"w": ""}, inputs={"a": ""}, parameters={"p": 2.0},
                    dynamics={"w": "a + (p+1)**64*(w+1)**64*(p-w)**64"}, flat_outputs={"y": "w"})
    t = derive_transform(m, numeric_points=200, cache=False)
    assert t.flat and t.closed_form and t.certificate.ok


def test_exact_rank_agrees_with_the_numeric_one_on_a_clean_case():
    from flatnr.flat.structure import exact_rank

    model = load_model("models/unicycle.toml")
    rows, cols, rank, recovered, dependent = exact_rank(model, model.flat_outputs, (2, 2))
    assert rank == rows == 6 and recovered.all() and dependent is None


@pytest.mark.slow
def test_exact_rank_refuses_flag_derivatives_beyond_its_size_bound():
    """The dynamic bicycle's X grows to 28,146 operations at order 6 and 259,257 at order 7 (minutes of
    sympy): beyond EXACT_OPS the test answers None (undecided) at once instead of expanding further."""
    import time

    from flatnr.flat.structure import EXACT_OPS, exact_rank

    assert EXACT_OPS == 20_000
    model = load_model("models/dynamic_bicycle.toml")
    start = time.perf_counter()
    assert exact_rank(model, model.flat_outputs, (6, 6)) is None       # X at order 6: over the bound
    elapsed = time.perf_counter() - start
    assert elapsed < time_limit(2), elapsed                          # 4 s idle; unbounded, order 7 is 45 s
    assert exact_rank(model, model.flat_outputs, (2, 2)) is not None     # small derivatives: decided
