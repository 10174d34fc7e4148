"""Sampling of the operating region."""
from __future__ import annotations

import numpy as np
import pytest

from flatnr import build_model, load_model
from flatnr.core.errors import ModelError
from flatnr.core.region import region_box, sample_region


def test_samples_respect_bounds_and_inequalities():
    m = load_model("models/quadrotor.toml")
    pts = sample_region(m, 500, np.random.default_rng(0))
    T, phi = pts[m.u[0]], pts[m.x[6]]
    assert np.all(T > 2) and np.all(T <= 30) and np.all(np.abs(phi) < 1.0)


def test_box_keeps_a_margin_from_the_boundary():
    box = region_box(load_model("models/unicycle.toml"))
    v = load_model("models/unicycle.toml").u[0]
    assert 0 < box[v].lo < 0.1 and box[v].hi < 3.0


def test_empty_region_is_reported():
    m = build_model(name="empty", states={"a": ""}, inputs={"u": ""}, dynamics={"a": "u"},
                    flat_outputs={"y": "a"}, assumptions={"region": ["a > 1", "a < 0.5"]})
    with pytest.raises(ModelError, match="no values"):
        sample_region(m, 10, np.random.default_rng(0))
