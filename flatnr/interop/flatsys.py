"""Export a flat model as a python-control ``FlatSystem``.

    to_flatsys(model, params=None, transform=None) -> control.flatsys.FlatSystem

The exported system carries the endogenous transformation derived by
:func:`flatnr.flat.derive.derive_transform`, so python-control's trajectory
generators (``point_to_point``, ``solve_flat_optimal``) work on flatnr models:

* ``forward(x, u, params)`` gives the flag as python-control wants it, a list
  with one array (y_i, y_i', ..., y_i^(r_i)) per flat output;
* ``reverse(zflag, params)`` gives ``(x, u)`` from the closed-form maps, or from
  the numeric Newton reverse map when no closed form was found;
* ``updfcn`` is the model's vector field, ``outfcn`` the flat outputs h(x).

All sympy maps are lambdified once, here, not per call.
"""
from __future__ import annotations

from typing import Callable, Mapping, Sequence

import numpy as np
import sympy
from control.flatsys import FlatSystem

from flatnr.core.errors import FlatnrError
from flatnr.core.model import Model

__all__ = ["to_flatsys"]


def to_flatsys(model: Model, params: Mapping[str, float] | None = None, transform=None) -> FlatSystem:
    """Export ``model`` as a ``control.flatsys.FlatSystem``.

    Parameters
    ----------
    model : Model
        A flat model (its declared, or for linear models derived, flat outputs).
    params : mapping of str to float, optional
        Parameter values by name overriding the model's nominal values; the
        result becomes the system's ``params`` (python-control's defaults).
    transform : FlatTransform, optional
        A transformation already derived for ``model``; derived (without
        certificate) when omitted.

    Returns
    -------
    control.flatsys.FlatSystem
        States, inputs and name from the model, outputs named after the flat
        outputs. ``forward(x, u, params=None)`` returns the flag: a list with
        one array (y_i, y_i', ..., y_i^(r_i)) per flat output. Input
        derivatives the forward map needs (e.g. v' of the unicycle) are not
        arguments of ``forward``, so they are taken as zero: the flag is exact
        at points where the inputs are momentarily constant, such as the end
        points of a rest-to-rest or constant-speed manoeuvre (python-control's
        own examples make the same choice). ``reverse(zflag, params=None)``
        returns the arrays ``(x, u)``. Both accept a ``params`` dict by name
        that overrides the export-time values.

    Raises
    ------
    FlatnrError
        If the model is not flat (the message gives the reason), or the
        numeric reverse map does not converge at a flag.
    ValueError
        If ``params`` names a parameter the model does not have, or
        ``transform`` belongs to another model.

    Notes
    -----
    The system's ``params`` are the nominal values updated by ``params``:
    ``point_to_point`` and ``SystemTrajectory.eval`` pass them to ``forward``
    and ``reverse`` whenever they are given no params of their own. The
    dynamics and output functions ignore parameter names the model does not
    have, because python-control gives every subsystem of an interconnection
    the params of all of them.
    """
    from flatnr.flat.derive import derive_transform

    if transform is None:
        transform = derive_transform(model, certify=False)
    _check_transform(model, transform)
    names = tuple(q.name for q in model.parameters)
    values = _merge({q.name: float(q.value) for q in model.parameters}, params, names)
    forward = _forward(model, transform, values)
    reverse = _reverse(model, transform, values)
    updfcn = _io_function(model, model.dynamics, values)
    outfcn = _io_function(model, [c.forward[0] for c in transform.channels], values)
    return FlatSystem(forward, reverse, updfcn=updfcn, outfcn=outfcn, states=list(model.state_names),
                      inputs=list(model.input_names), outputs=[c.output.name for c in transform.channels],
                      name=model.name, params=dict(values))


def _check_transform(model: Model, transform) -> None:
    """Raise unless ``transform`` is a flat transformation of ``model``."""
    if tuple(transform.model.x) != tuple(model.x) or tuple(transform.model.u) != tuple(model.u):
        raise ValueError(f"the transform was derived for model '{transform.model.name}', not '{model.name}'")
    if not transform.flat:
        raise FlatnrError(f"model '{model.name}' cannot be exported as a python-control FlatSystem: "
                          f"it is not flat with its flat outputs ({transform.reason})")
    if len(transform.channels) != model.m:
        raise FlatnrError(f"model '{model.name}': {len(transform.channels)} flat outputs for {model.m} "
                          "inputs; python-control needs one flat output per input")


def _merge(base: Mapping[str, float], override: Mapping[str, float] | None,
           names: Sequence[str], strict: bool = True) -> dict[str, float]:
    """``base`` updated by ``override``; unknown names raise ValueError when ``strict``."""
    out = dict(base)
    if not override:
        return out
    unknown = sorted(set(override) - set(names))
    if unknown and strict:
        known = ", ".join(names) if names else "none"
        raise ValueError(f"unknown parameter(s) {', '.join(map(str, unknown))} (the model's parameters: {known})")
    out.update({k: float(v) for k, v in override.items() if k in out})
    return out


def _pvec(values: Mapping[str, float], names: Sequence[str]) -> np.ndarray:
    return np.array([values[n] for n in names], dtype=float)


def _vector(value, size: int, what: str) -> np.ndarray:
    """``value`` as a float vector of length ``size`` (ValueError otherwise)."""
    arr = np.asarray(value, dtype=float).reshape(-1)
    if arr.size != size:
        raise ValueError(f"{what} must have {size} entries, got {arr.size}")
    return arr


def _lambdify(args: Sequence[sympy.Symbol], exprs: Sequence[sympy.Expr]) -> Callable[[np.ndarray], np.ndarray]:
    """A numpy function of one vector (``args`` in order) giving the vector of ``exprs``."""
    fn = sympy.lambdify(list(args), list(exprs), modules="numpy")
    return lambda vec: np.array(fn(*vec), dtype=float).reshape(-1)


def _io_function(model: Model, exprs: Sequence[sympy.Expr], values: Mapping[str, float]):
    """``f(t, x, u, params)`` for python-control: the model dynamics or the flat outputs h(x).

    python-control hands every subsystem of an interconnection the union of all
    subsystems' params, so names this model does not have are ignored here
    (``forward`` and ``reverse``, called directly, reject them).
    """
    fn = _lambdify(model.x + model.u + model.p, exprs)
    names = tuple(q.name for q in model.parameters)

    def function(t, x, u, params=None):
        p = _pvec(_merge(values, params, names, strict=False), names)
        return fn(np.concatenate([_vector(x, model.n, "x"), _vector(u, model.m, "u"), p]))
    return function


def _forward(model: Model, transform, values: Mapping[str, float]):
    """The forward map (x, u) -> zflag, with input derivatives set to zero."""
    zero = {s: sympy.S.Zero for s in transform.input_jets}
    exprs = [e.xreplace(zero) for c in transform.channels for e in c.forward]
    fn = _lambdify(model.x + model.u + model.p, exprs)
    splits = np.cumsum([c.order + 1 for c in transform.channels])[:-1]
    names = tuple(q.name for q in model.parameters)

    def forward(x, u, params=None):
        p = _pvec(_merge(values, params, names), names)
        flag = fn(np.concatenate([_vector(x, model.n, "x"), _vector(u, model.m, "u"), p]))
        return np.split(flag, splits)
    return forward


def _flag_vector(zflag, channels) -> np.ndarray:
    """Concatenate the flag of each channel, checking its length r_i + 1."""
    if len(zflag) != len(channels):
        raise ValueError(f"zflag must have one entry per flat output ({len(channels)}), got {len(zflag)}")
    parts = []
    for z, c in zip(zflag, channels):
        arr = np.asarray(z, dtype=float).reshape(-1)
        if arr.size != c.order + 1:
            raise ValueError(f"zflag for flat output '{c.output.name}' must hold {c.name} and its first "
                             f"{c.order} derivatives ({c.order + 1} entries), got {arr.size}")
        parts.append(arr)
    return np.concatenate(parts)


def _reverse(model: Model, transform, values: Mapping[str, float]):
    """The reverse map zflag -> (x, u): closed form when available, else numeric Newton."""
    names = tuple(q.name for q in model.parameters)
    channels = transform.channels
    if transform.closed_form:
        fn = _lambdify(transform.flag_symbols + model.p, tuple(transform.state_map) + tuple(transform.input_map))
        solve = lambda flag, p: fn(np.concatenate([flag, _pvec(p, names)]))  # noqa: E731
    else:
        solve = lambda flag, p: _numeric(transform.numeric, flag, p, model.name)  # noqa: E731

    def reverse(zflag, params=None):
        xu = solve(_flag_vector(zflag, channels), _merge(values, params, names))
        return xu[:model.n], xu[model.n:model.n + model.m]
    return reverse


def _numeric(numeric, flag: np.ndarray, params: Mapping[str, float], name: str) -> np.ndarray:
    """(x, u) from the Newton reverse map; FlatnrError when it does not converge."""
    xu, residual = numeric.solve(flag, params=params)
    scale = max(1.0, float(np.max(np.abs(flag))))
    error = float(np.max(np.abs(residual))) if np.size(residual) else 0.0
    if not np.isfinite(error) or error > 1e-8 * scale:
        raise FlatnrError(f"model '{name}': the numeric reverse map did not converge at flag {flag.tolist()} "
                          f"(flag residual {error:.3g}); the flag may be singular or outside the region")
    return np.asarray(xu, dtype=float)
