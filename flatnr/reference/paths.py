"""Reference paths as CasADi expressions of time, with exact derivatives of every order.

    path(names, build, description="") -> Path
    Path.value(t), Path.rate(t), Path.derivative(t, k), Path.jets(order)
    ramp_path_time(t, ramp) -> s(t)      (the smooth start from rest, as an SX expression)

:mod:`flatnr.reference.references` gives a reference's value and first derivative, which
is what the NR laws need.  Flat reference shaping (:mod:`flatnr.control.shaping`)
needs more: the endogenous map turns a reference into the desired state and
input, and the input of an order-``r`` output needs ``y, y', ..., y^(r)``
(its rate one derivative more).  Here a path is written once, as a CasADi
expression of a scalar time symbol, and every derivative comes from CasADi's
automatic differentiation: exact, with no hand-written derivative formula to
fall out of step with the value.  Evaluation at an array of times goes
through ``Function.map`` (one call for all times).
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

__all__ = ["MAX_ORDER", "Path", "path", "ramp_path_time"]

#: derivatives are built up to this order (the flat maps of the bundled models use at most 4)
MAX_ORDER = 6


def ramp_path_time(t, ramp: float):
    """Path time ``s(t)`` of a start from rest: ``ds/dt`` rises smoothly from 0 to 1 over ``ramp`` seconds.

    The same septic smoothstep as :func:`flatnr.reference.references.ramp_time`
    (``ds/dt = 35 x^4 - 84 x^5 + 70 x^6 - 20 x^7``, ``x = t/ramp``, its first
    three derivatives vanishing at both ends), here as a CasADi expression so
    that it can be differentiated: ``s`` is 0 before ``t = 0`` and
    ``t - ramp/2`` after the ramp.  Without a ramp ``s = t``.
    """
    if ramp <= 0:
        return t
    # nested if_else, not a clamp: fmin/fmax have a half-and-half derivative at a tie, which
    # would give the wrong rate exactly at t = ramp (a sample time of most loops)
    x = t / ramp
    on_ramp = ramp * x ** 5 * (7 + x * (-14 + x * (10 - 2.5 * x)))
    return ca.if_else(t >= ramp, t - ramp / 2, ca.if_else(t > 0, on_ramp, 0.0))


@dataclass(frozen=True, eq=False)
class Path:
    """A reference ``y(t)`` (one entry per name) and its derivatives as CasADi functions of ``t``.

    ``derivatives[k]`` is the function ``t -> y^(k)(t)`` for ``k = 0 ..
    MAX_ORDER``; the methods evaluate them at arrays of times and return
    arrays ``(len(t), m)``, so a path can stand wherever a reference's
    ``value`` and ``rate`` are expected.
    """

    names: tuple[str, ...]
    t: ca.SX
    expressions: tuple[ca.SX, ...]          # y, y', ..., y^(MAX_ORDER) as (m, 1) SX of t
    description: str = ""
    derivatives: tuple[ca.Function, ...] = field(default=(), repr=False)

    @property
    def m(self) -> int:
        return len(self.names)

    def derivative(self, t, k: int) -> np.ndarray:
        """``y^(k)`` at the times ``t``: an array ``(len(t), m)``."""
        if not 0 <= k <= MAX_ORDER:
            raise ValueError(f"derivative order must be 0..{MAX_ORDER}, not {k}")
        times = np.atleast_1d(np.asarray(t, dtype=float)).ravel()
        if times.size == 0:
            return np.zeros((0, self.m))
        out = self.derivatives[k].map(times.size)(times.reshape(1, -1))
        return np.array(out, dtype=float).T.reshape(times.size, self.m)

    def value(self, t) -> np.ndarray:
        return self.derivative(t, 0)

    def rate(self, t) -> np.ndarray:
        return self.derivative(t, 1)

    def jets(self, order: int) -> list[ca.SX]:
        """``[y, y', ..., y^(order)]`` as SX expressions of :attr:`t`."""
        if not 0 <= order <= MAX_ORDER:
            raise ValueError(f"jet order must be 0..{MAX_ORDER}, not {order}")
        return list(self.expressions[:order + 1])


def path(names: Sequence[str], build: Callable[[ca.SX], Sequence], description: str = "") -> Path:
    """The path ``t -> build(t)``: ``build`` maps a scalar SX time to one expression per name.

    ``build`` may use CasADi's operations (``ca.sin``, ``ca.if_else``, ...,
    and :func:`ramp_path_time`) and plain arithmetic; a constant entry is
    allowed.
    """
    names = tuple(str(n) for n in names)
    t = ca.SX.sym("t")
    entries = list(build(t))
    if len(entries) != len(names):
        raise ValueError(f"the path builds {len(entries)} entries for {len(names)} names {names}")
    y = ca.vertcat(*[ca.SX(e) if not isinstance(e, ca.SX) else e for e in entries])
    exprs = [y]
    for _ in range(MAX_ORDER):
        exprs.append(ca.jacobian(exprs[-1], t))
    functions = tuple(ca.Function(f"path_d{k}", [t], [e]) for k, e in enumerate(exprs))
    return Path(names, t, tuple(exprs), description, functions)
