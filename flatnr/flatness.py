"""The endogenous transformation of a flat system: derivation and result object.

    derive_transform(model) -> FlatTransform

1. structure (flatnr.structure): are the flat outputs flat, with which orders r_i?
2. forward map: the flag y_i^(k) = D^k h_i(x) along x' = f(x, u), k <= r_i, with
   input derivatives as new symbols (flatnr.jets);
3. reverse map in closed form (flatnr.solve), simplified; otherwise, when the
   rank test says the flag map is invertible, a numeric reverse map
   (flatnr.numeric_reverse);
4. dynamic extension: the input derivatives the flat state depends on;
5. singular set of the reverse map, and the certificate (flatnr.certificate).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np
import sympy

from .jets import derivative_map, jet, split_jet, total_derivative
from .model import Model, Output
from .region import parameter_point, sample_region
from .solve import FlagProblem, Step, nice, solve_flag
from .structure import Structure, analyse_structure
from .timeout import time_limit


@dataclass(frozen=True)
class Channel:
    """One flat output y_i of order r_i with its flag symbols and forward map."""

    output: Output
    order: int
    flag: tuple[sympy.Symbol, ...]        # y_i, y_i', ..., y_i^(r_i)
    forward: tuple[sympy.Expr, ...]       # D^k h_i(x, u, u', ...), k = 0..r_i

    @property
    def name(self) -> str:
        return self.output.name


@dataclass(frozen=True)
class Singularity:
    """Where the reverse map is undefined: ``flag_expr = 0`` (and the same in x, u)."""

    flag_expr: sympy.Expr
    original: sympy.Expr | None
    cause: str


@dataclass(frozen=True)
class FlatTransform:
    """The endogenous transformation x = phi(flag), u = psi(flag) and its evidence.

    ``compensator`` lists the input derivatives (and inputs) the flat state
    depends on beyond x: they become controller states (dynamic extension).
    ``jet_maps`` gives each input derivative that appears in the forward map as
    a function of the flag. When ``closed_form`` is False the reverse map is
    numeric (``numeric``) and ``state_map``/``input_map`` are None.
    """

    model: Model
    flat: bool
    reason: str
    structure: Structure
    channels: tuple[Channel, ...] = ()
    state_map: tuple[sympy.Expr, ...] | None = None
    input_map: tuple[sympy.Expr, ...] | None = None
    jet_maps: Mapping[sympy.Symbol, sympy.Expr] = field(default_factory=dict)
    compensator: tuple[sympy.Symbol, ...] = ()
    steps: tuple[Step, ...] = ()
    closed_form: bool = False
    numeric: object | None = None
    singular: tuple[Singularity, ...] = ()
    certificate: object | None = None
    derived_outputs: bool = False
    elapsed: float = 0.0

    @property
    def orders(self) -> tuple[int, ...]:
        return tuple(c.order for c in self.channels)

    @property
    def extension_dimension(self) -> int:
        """sum(r_i) - n: the number of compensator states a minimal dynamic extension needs."""
        return sum(self.orders) - self.model.n

    @property
    def outputs(self) -> tuple[Output, ...]:
        return tuple(c.output for c in self.channels)

    @property
    def flat_state(self) -> tuple[sympy.Symbol, ...]:
        """(y_i^(k), k < r_i) for every channel, channel by channel."""
        return tuple(s for c in self.channels for s in c.flag[:-1])

    @property
    def flat_input(self) -> tuple[sympy.Symbol, ...]:
        """The top derivatives y_i^(r_i), the inputs of the Brunovsky chains."""
        return tuple(c.flag[-1] for c in self.channels)

    @property
    def flag_symbols(self) -> tuple[sympy.Symbol, ...]:
        return tuple(s for c in self.channels for s in c.flag)

    @property
    def input_jets(self) -> tuple[sympy.Symbol, ...]:
        """Input derivative symbols (order >= 1) that appear in the forward map."""
        used = set().union(*(set(e.free_symbols) for c in self.channels for e in c.forward))
        inputs = set(self.model.u)
        return tuple(sorted((s for s in used if s not in inputs and s not in set(self.model.x)
                             and s not in set(self.model.p)), key=str))


def _forward_flags(model: Model, outputs: Sequence[Output], orders: Sequence[int]) -> tuple[Channel, ...]:
    top = max(orders)
    dmap = derivative_map(model.x, model.dynamics, model.u, top)
    channels = []
    for out, r in zip(outputs, orders):
        chain = [out.expr]
        for _ in range(r):
            # expand_trig + cancel: a rational normal form in sin/cos of the states, without the
            # double-angle forms simplify() would create (they hide the sin/cos pairs from the solver)
            chain.append(sympy.cancel(sympy.expand_trig(total_derivative(chain[-1], dmap))))
        flag = tuple(jet(out.name, k) if k else sympy.Symbol(out.name, real=True) for k in range(r + 1))
        channels.append(Channel(out, r, flag, tuple(chain)))
    return tuple(channels)


def flag_derivative(channels: Sequence[Channel], extra: int = 0):
    """Total derivative along the flag; orders up to r_i - 1 + extra are differentiated."""
    dmap = {}
    for c in channels:
        for k in range(c.order + extra):
            dmap[jet(c.output.name, k) if k else c.flag[0]] = jet(c.output.name, k + 1)
    return lambda expr: total_derivative(expr, dmap)


def _bounded_flag_derivative(channels: Sequence[Channel]):
    """d/dt of an expression that must stay inside the flag (None when it would leave it)."""
    tops = {c.flag[-1] for c in channels}
    inner = flag_derivative(channels)

    def derivative(expr):
        if expr.free_symbols & tops:
            return None
        return inner(expr)
    return derivative


def _points(model: Model, channels: Sequence[Channel], jets: Sequence[sympy.Symbol], n: int, seed: int):
    """Consistent (manifold) points and unrelated (generic) points, as sympy Floats."""
    rng = np.random.default_rng(seed)
    sample = sample_region(model, n, rng, jets=jets)
    params = parameter_point(model)
    manifold = []
    for i in range(n):
        pt = {s: sympy.Float(float(v[i])) for s, v in sample.items()}
        pt.update({s: sympy.Float(v) for s, v in params.items()})
        for c in channels:
            for sym, expr in zip(c.flag, c.forward):
                pt[sym] = sympy.Float(complex(sympy.N(expr.xreplace(pt))).real)
        manifold.append(pt)
    generic = []
    symbols = set(model.x) | set(model.u) | set(jets) | {s for c in channels for s in c.flag}
    for i in range(n):
        pt = {s: sympy.Float(rng.uniform(0.3, 1.7) * rng.choice([-1, 1])) for s in symbols}
        # parameters random too (with their sign): identities must hold for every parameter value,
        # and a nominal mass of 1 would hide a missing factor of the mass
        pt.update({s: sympy.Float(rng.uniform(0.5, 2.0) * (1 if v >= 0 else -1)) for s, v in params.items()})
        generic.append(pt)
    return tuple(manifold), tuple(generic)


def _angles(model: Model) -> frozenset:
    """States and inputs that enter the model only through periodic functions."""
    exprs = list(model.dynamics) + [o.expr for o in model.flat_outputs] + [o.expr for o in model.outputs]
    out = set()
    for s in model.x + model.u:
        users = [e for e in exprs if s in e.free_symbols]
        if not users:
            continue
        masked = [e.replace(lambda a: isinstance(a, (sympy.sin, sympy.cos)) and s in a.free_symbols,
                            lambda a: sympy.Dummy()) for e in users]
        if all(s not in e.free_symbols for e in masked):
            out.add(s)
    return frozenset(out)


def derive_transform(model: Model, timeout: float | None = 60.0, seed: int = 0,
                     certify: bool = True, numeric_points: int = 1000) -> FlatTransform:
    """Derive and certify the endogenous transformation of ``model``.

    Returns a FlatTransform with ``flat=False`` and a reason when the outputs
    are not flat; raises DerivationTimeout when ``timeout`` seconds pass.
    """
    from .certificate import certify_transform
    from .linear_flat import linear_flat_outputs
    from .numeric_reverse import NumericReverse
    from .singular import singular_set

    start = time.perf_counter()
    with time_limit(timeout, f"flat transformation of '{model.name}'"):
        derived = False
        outputs = model.flat_outputs
        if not outputs:
            if not model.is_linear():
                structure = Structure(False, None, None, "", ())
                return FlatTransform(model, False, "no [flat_outputs] declared (flat outputs are derived "
                                     "automatically only for linear models); declare them", structure)
            outputs = linear_flat_outputs(model)
            if outputs is None:
                structure = Structure(False, None, None, "", ())
                return FlatTransform(model, False, "the linear model is not controllable, so it has no flat output",
                                     structure)
            model = model.with_flat_outputs(outputs)
            derived = True
        structure = analyse_structure(model, outputs)
        if not structure.flat:
            return FlatTransform(model, False, structure.reason, structure, derived_outputs=derived,
                                 elapsed=time.perf_counter() - start)
        channels = _forward_flags(model, outputs, structure.orders)
        forward_syms = set().union(*(e.free_symbols for c in channels for e in c.forward))
        jets = tuple(sorted((s for s in forward_syms if split_jet(s)[1] > 0), key=str))
        unknowns = frozenset(model.x) | frozenset(model.u) | frozenset(jets)
        manifold, generic = _points(model, channels, jets, 6, seed)
        equations = tuple((c.flag[k] - c.forward[k], c.name + "'" * k if k <= 3 else f"{c.name}^({k})")
                          for c in channels for k in range(c.order + 1))
        problem = FlagProblem(equations, unknowns, model.x + model.u, dict(zip(model.x, model.dynamics)),
                              _bounded_flag_derivative(channels), manifold, generic, _angles(model))
        solution = solve_flag(problem)
        numeric = None
        state_map = input_map = None
        jet_maps: dict = {}
        compensator = _compensator(model, channels)
        if solution.complete:
            state_map = tuple(nice(solution.solved[s]) for s in model.x)
            input_map = tuple(nice(solution.solved[s]) for s in model.u)
            # symbolic maps only for the compensator's input derivatives (reported, and needed by
            # controllers); the certificate differentiates psi numerically for the others
            jet_maps = _jet_maps(model, channels, input_map, [s for s in compensator if split_jet(s)[1] > 0])
        else:
            numeric = NumericReverse.build(model, channels, jets)
        transform = FlatTransform(
            model, True, "", structure, channels, state_map, input_map, jet_maps, compensator,
            solution.steps, solution.complete, numeric, derived_outputs=derived)
        if solution.complete:
            transform = _replace(transform, singular=singular_set(transform))
        if certify:
            transform = _replace(transform, certificate=certify_transform(transform, numeric_points, seed))
        return _replace(transform, elapsed=time.perf_counter() - start)


def _replace(t: FlatTransform, **changes) -> FlatTransform:
    from dataclasses import replace
    return replace(t, **changes)


def _jet_maps(model: Model, channels, input_map, jets) -> dict:
    """Reverse maps of the input derivatives in the forward map, by differentiating psi along the flag."""
    need: dict[sympy.Symbol, int] = {}
    for s in jets:
        base, k = split_jet(s)
        need[base] = max(need.get(base, 0), k)
    extra = max(need.values(), default=0)
    D = flag_derivative(channels, extra=extra + 1)
    out = {}
    for u, psi in zip(model.u, input_map):
        current = psi
        for k in range(1, need.get(u.name, 0) + 1):
            current = D(current)
            # only short maps are worth simplifying; long ones are for numeric use and proofs
            out[jet(u, k)] = current = nice(current) if sympy.count_ops(current) < 300 else current
    return out


def _compensator(model: Model, channels) -> tuple[sympy.Symbol, ...]:
    """Inputs and input derivatives the flat state (flag below the top) depends on."""
    used = set()
    for c in channels:
        for e in c.forward[:-1]:
            used |= e.free_symbols
    inputs = {s for s in model.u}
    return tuple(sorted((s for s in used if s in inputs or (split_jet(s)[1] > 0 and s not in set(model.p))),
                        key=lambda s: (split_jet(s)[0], split_jet(s)[1])))
