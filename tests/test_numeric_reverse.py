"""The numeric reverse map (Newton on the flag equations)."""
from __future__ import annotations

import numpy as np

from flatnr import load_model
from flatnr.flat.derive import derive_transform
from flatnr.flat.numeric_reverse import NumericReverse


def test_branch_is_chosen_by_the_operating_region():
    # from the region's centre (heading 0), Newton on a flag with heading near pi lands on the
    # mirrored branch (heading ~0, negative speed) unless the region v > 0 is enforced
    t = derive_transform(load_model("models/unicycle.toml"), certify=False)
    nr = NumericReverse.build(t.model, t.channels, t.input_jets)
    rng = np.random.default_rng(0)
    flag_names = [str(s) for s in nr.flags]
    for theta in np.linspace(-3.0, 3.0, 13):
        v, omega, vdot = rng.uniform(0.5, 2.5), rng.uniform(-1, 1), rng.uniform(-1, 1)
        x, y = rng.uniform(-1, 1, 2)
        c, s = np.cos(theta), np.sin(theta)
        values = {"px": x, "px_d1": v * c, "px_d2": vdot * c - v * omega * s,
                  "py": y, "py_d1": v * s, "py_d2": vdot * s + v * omega * c}
        xu, r = nr.solve(np.array([values[n] for n in flag_names]))
        assert np.max(np.abs(r)) < 1e-10
        assert abs((xu[2] - theta + np.pi) % (2 * np.pi) - np.pi) < 1e-9
        assert abs(xu[3] - v) < 1e-9 and abs(xu[4] - omega) < 1e-9
