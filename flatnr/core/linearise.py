"""A model's linearisation at an operating point, as a model of its own.

    linearised_model(model, x0, u0) -> Model   (x' = f0 + A (x - x0) + B (u - u0))

The result has the same states, inputs and input bounds, no declared flat
outputs (a controllable linear model gets them from its controllability
indices, :mod:`flatnr.flat.linear_flat`) and the same controller defaults, so
every flat law can be designed on it and run on the original nonlinear
plant (``flatnr.sim.simulate.simulate(..., plant=model)``): the linear flat
DNRC of Niu et al. 2025 for a plant that is not flat itself.
"""
from __future__ import annotations

import numpy as np

from flatnr.core.loader import model_from_dict
from flatnr.core.model import Model
from flatnr.core.plant import plant_of

__all__ = ["linearised_model"]


def _coefficient(v: float) -> str:
    return repr(float(v))


def linearised_model(model: Model, x0, u0, tol: float = 1e-12) -> Model:
    """The linearisation of ``model`` at ``(x0, u0)`` (nominal parameters), as a Model."""
    x0, u0 = np.asarray(x0, float), np.asarray(u0, float)
    plant = plant_of(model)
    A, B, _ = plant.linearise(x0, u0)
    f0 = np.array(plant.f_function(x0, u0, plant.p_nominal)).ravel()
    dyn = {}
    for i, name in enumerate(model.state_names):
        terms = [] if abs(f0[i]) <= tol else [_coefficient(f0[i])]
        for j, xn in enumerate(model.state_names):
            if abs(A[i, j]) > tol:
                terms.append(f"{_coefficient(A[i, j])}*({xn} - {_coefficient(x0[j])})" if x0[j] else
                             f"{_coefficient(A[i, j])}*{xn}")
        for k, un in enumerate(model.input_names):
            if abs(B[i, k]) > tol:
                terms.append(f"{_coefficient(B[i, k])}*({un} - {_coefficient(u0[k])})" if u0[k] else
                             f"{_coefficient(B[i, k])}*{un}")
        dyn[name] = " + ".join(terms) if terms else "0"
    inputs = {}
    for i in model.inputs:
        entry = {"description": i.description or i.name}
        if i.min is not None:
            entry["min"] = float(i.min)
        if i.max is not None:
            entry["max"] = float(i.max)
        inputs[i.name] = entry
    cfg = model.controller
    controller = {"law": cfg.law if cfg.law in ("dnrc", "snrc") else "dnrc", "horizon": cfg.horizon,
                  "alpha": list(cfg.alpha) if len(cfg.alpha) > 1 else cfg.alpha[0], "dt": cfg.dt}
    data = {"name": f"{model.name}_linearised",
            "description": f"Linearisation of {model.name} at "
                           + ", ".join(f"{n} = {v:g}" for n, v in zip(model.state_names + model.input_names,
                                                                      np.concatenate([x0, u0]))),
            "states": {s.name: s.description or s.name for s in model.states}, "inputs": inputs,
            "dynamics": dyn, "controller": controller}
    return model_from_dict(data, source=f"{model.source} (linearised)")
