"""Structural flatness test: generic ranks of the flag map.

For candidate derivative orders K = (K_1, ..., K_m) the flag map
(x, u, u', ..., u^(q)) -> (y_i^(k), k <= K_i) is differentiated with CasADi
(sympy's expression swell makes high-order flags of e.g. the cart-pole take
minutes; CasADi's graphs take milliseconds) and its Jacobian J is evaluated
at random points of the operating region. A state or input z is a function of
the flag exactly when e_z lies in the row space of J, i.e. when the z-column
of every null vector of J vanishes. The outputs are flat with orders r when
every state and input is recovered and the flag rows are independent (no
differential relation among the outputs).

This decides flatness and the orders before any symbolic solving, and gives
the reason when the outputs are not flat.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import casadi
import numpy as np

import mpmath
import sympy

from flatnr.core.errors import ModelError, Problem
from flatnr.core.jets import derivative_map, jet, total_derivative
from flatnr.core.plant import prolongation
from flatnr.core.model import Model, Output
from flatnr.core.region import sample_region
from flatnr.core.timeout import SAFETY_SECONDS, attempt

RANK_RTOL = 1e-9


@dataclass(frozen=True)
class RankStep:
    """Generic rank of the flag Jacobian for one order vector (for reports)."""

    orders: tuple[int, ...]
    rows: int
    columns: int
    rank: int
    unrecovered: tuple[str, ...]


@dataclass(frozen=True)
class Structure:
    """Result of the structural test.

    ``orders`` are the flat orders r_i (x = phi(y..y^(r-1)), u = psi(y..y^(r)));
    ``state_orders`` the flag orders the states alone need. When ``flat`` is
    False, ``reason`` says which condition fails.
    """

    flat: bool
    orders: tuple[int, ...] | None
    state_orders: tuple[int, ...] | None
    reason: str
    steps: tuple[RankStep, ...]
    undecided: bool = False   # the floating-point rank was ill-conditioned and the high-precision test did not finish


class _FlagJacobian:
    """Numeric Jacobians of truncated flags at fixed sample points."""

    def __init__(self, model: Model, outputs: Sequence[Output], max_order: int, points: int, seed: int):
        m = model.m
        self.model, self.max_order = model, max_order
        self.outputs, self.seed = tuple(outputs), seed
        self.ill = self.undecided = False
        pro = prolongation(model, max_order)
        h = pro.translate([o.expr for o in outputs])
        self.z, self.zdot = pro.z, pro.zdot
        self.flags = [[hi] for hi in h]  # extended on demand by _chain: high orders are costly
        self.x, self.jets = pro.x, list(pro.jets)
        self.names = list(model.state_names) + list(model.input_names)
        rng = np.random.default_rng(seed)
        sample = sample_region(model, points, rng)
        self.points = []
        for p in range(points):
            xs = [sample[s][p] for s in model.x]
            us = [sample[s][p] for s in model.u]
            rest = rng.uniform(-1.0, 1.0, m * max_order).tolist()
            self.points.append(np.array(xs + us + rest))

    def _chain(self, i: int, order: int) -> list:
        chain = self.flags[i]
        while len(chain) <= order:
            chain.append(casadi.jtimes(chain[-1], self.z, self.zdot))
        return chain

    def analyse(self, orders: Sequence[int]) -> tuple[int, int, int, np.ndarray, int | None]:
        """(rows, columns, rank, recovered mask over x and u, first dependent row or None)."""
        top = max(orders)
        rows = [self._chain(i, K)[k] for i, K in enumerate(orders) for k in range(K + 1)]
        cols = casadi.vertcat(self.x, *self.jets[:max(top, 1)])
        allvars = casadi.vertcat(self.x, *self.jets)
        fn = casadi.Function("J", [allvars], [casadi.jacobian(casadi.vertcat(*rows), cols)])
        best = None
        self.ill = False
        for pt in self.points:
            raw = np.array(fn(pt))
            J = _equilibrate(raw)
            if not np.all(np.isfinite(J)):
                continue
            sv, vt = _svd(J)
            tol = RANK_RTOL * max(J.shape) * (sv[0] if sv.size and sv[0] > 0 else 1.0)
            rank = int(np.sum(sv > tol))
            self.ill = self.ill or _ill_conditioned(raw, sv, rank)
            null = vt[rank:, :]
            nz = self.model.n + self.model.m
            recovered = np.all(np.abs(null[:, :nz]) < 1e-7, axis=0) if null.size else np.ones(nz, bool)
            if best is None or rank > best[0]:
                best = (rank, recovered, J)
            elif rank == best[0]:
                best = (rank, best[1] & recovered, best[2])
        if best is None:           # the model's fault (sqrt or log of a negative number, ...): exit 2, not 4
            raise ModelError([Problem(self.model.source, "dynamics", f"the flat outputs' derivatives are not finite "
                                      f"(or not real) at any of the {len(self.points)} sample points of the "
                                      "operating region: an expression is undefined there (sqrt or log of a "
                                      "negative number, a division by zero, a non-integer power of a negative "
                                      "number); fix the dynamics or narrow [assumptions] region")])
        rank, recovered, J = best
        dependent = None
        if rank < J.shape[0]:
            dependent = _first_dependent_row(J)
        nz = self.model.n + self.model.m
        negative = dependent is not None or not np.all(recovered[:nz])
        if negative and self.ill:
            # the floating-point rank is not to be trusted: decide in high precision at a region point
            exact = attempt(2 * SAFETY_SECONDS, exact_rank, self.model, self.outputs, orders, self.seed)
            if exact is not None:
                return exact
            self.undecided = True
        return J.shape[0], J.shape[1], rank, recovered, dependent


def _equilibrate(J: np.ndarray, sweeps: int = 3) -> np.ndarray:
    """Scale rows and columns to unit norm.

    High derivatives of stiff models (tyre stiffness over mass, ...) differ by
    many orders of magnitude; scaling keeps the numeric rank honest. Neither
    scaling changes the row space's answer to "is e_j in it?".
    """
    J = J.copy()
    # entries at round-off level are structural zeros (e.g. 5/88 - 2*5/176 evaluated in floating
    # point); scaling would blow them up into spurious dependencies. "Round-off level" is relative
    # to the entry's row and column both: an entry of 1 beside one of 1e60 in its row, but the
    # largest of its column, is the only trace of an input and must stay (w' = a + 3**64 (w+1)**64 ...)
    mag = np.abs(J)
    row_max = np.max(mag, axis=1, initial=0.0)[:, None]
    col_max = np.max(mag, axis=0, initial=0.0)[None, :]
    J[(mag <= 1e-12 * np.maximum(row_max, 1e-300)) & (mag <= 1e-12 * np.maximum(col_max, 1e-300))] = 0.0
    for _ in range(sweeps):
        rows = np.linalg.norm(J, axis=1)
        J[rows > 0] /= rows[rows > 0, None]
        cols = np.linalg.norm(J, axis=0)
        J[:, cols > 0] /= cols[cols > 0]
    return J


#: decimal digits of the high-precision rank test, and its relative zero threshold
EXACT_DIGITS = 120
EXACT_TOL = mpmath.mpf(10) ** -60
#: operations a derivative of the flag may have in the high-precision test: each order multiplies the size
#: about tenfold (the dynamic bicycle's X: 3,550, 28,146 and 259,257 operations at orders 5, 6 and 7), and
#: differentiating and evaluating rows beyond this size does not finish within the test's time limit
EXACT_OPS = 20_000


def exact_rank(model: Model, outputs: Sequence[Output], orders: Sequence[int], seed: int = 1):
    """The flag Jacobian's rank in high precision (``EXACT_DIGITS`` digits) at a rational region point.

    The same answer as :meth:`_FlagJacobian.analyse` -- (rows, columns, rank, recovered mask,
    first dependent row or None) -- for the cases where floating point cannot decide (entries
    of 1 and 1e60 in one row).  The flag is built symbolically (sympy) and evaluated exactly where
    it is rational, at ``EXACT_DIGITS`` digits otherwise; rows and columns are equilibrated
    before the elimination, so the threshold is relative to unit-size entries.  None (undecided)
    when an entry is not real and finite at the point, or a derivative exceeds ``EXACT_OPS``.
    """
    top = max(orders)
    dmap = derivative_map(model.x, model.dynamics, model.u, top)
    rows = []
    for out, K in zip(outputs, orders):
        chain = [out.expr]
        for _ in range(K):
            chain.append(total_derivative(chain[-1], dmap))
            if sympy.count_ops(chain[-1]) > EXACT_OPS:
                return None     # beyond the size bound: undecided, as when the time limit expires
        rows += chain
    cols = list(model.x) + [jet(u, k) for k in range(max(top, 1)) for u in model.u]
    rng = np.random.default_rng(seed + 101)
    sample = sample_region(model, 1, rng)
    point = {s: sympy.Rational(round(float(v[0]) * 2 ** 20), 2 ** 20) for s, v in sample.items()}
    point.update({jet(u, k): sympy.Rational(int(rng.integers(-2 ** 20, 2 ** 20)), 2 ** 20)
                  for u in model.u for k in range(1, top + 1)})
    point.update(model.parameter_values)
    mpmath.mp.dps = EXACT_DIGITS + 20
    J = mpmath.matrix(len(rows), len(cols))
    for i, r in enumerate(rows):
        for j, c in enumerate(cols):
            value = sympy.N(sympy.diff(r, c).xreplace(point), EXACT_DIGITS + 20)
            if not (value.is_real and value.is_finite):
                return None        # complex or undefined at this point (x**(1/3) of x < 0): no exact rank here
            J[i, j] = mpmath.mpf(str(value))
    rank = _mp_rank(J)
    nz = model.n + model.m
    recovered = np.zeros(nz, bool)
    for z in range(nz):
        e = mpmath.matrix(1, len(cols))
        if z < model.n:
            e[0, z] = 1
        else:
            e[0, model.n + (z - model.n)] = 1   # u^(0) columns follow the states, in input order
        recovered[z] = _mp_rank(_stack(J, e)) == rank
    dependent = None
    if rank < len(rows):
        for k in range(1, len(rows) + 1):
            if _mp_rank(J[:k, :]) < k:
                dependent = k - 1
                break
    return len(rows), len(cols), rank, recovered, dependent


def _stack(A, B):
    out = mpmath.matrix(A.rows + B.rows, A.cols)
    for i in range(A.rows):
        for j in range(A.cols):
            out[i, j] = A[i, j]
    for i in range(B.rows):
        for j in range(B.cols):
            out[A.rows + i, j] = B[i, j]
    return out


def _mp_rank(A) -> int:
    """Rank by Gaussian elimination with complete pivoting after row/column equilibration."""
    M = [[A[i, j] for j in range(A.cols)] for i in range(A.rows)]
    if not M or not M[0]:
        return 0
    for _ in range(3):
        for row in M:
            big = max(abs(v) for v in row)
            if big:
                row[:] = [v / big for v in row]
        for j in range(len(M[0])):
            big = max(abs(M[i][j]) for i in range(len(M)))
            if big:
                for i in range(len(M)):
                    M[i][j] /= big
    rank = 0
    rows, cols = len(M), len(M[0])
    used_r, used_c = set(), set()
    while True:
        best, at = mpmath.mpf(0), None
        for i in range(rows):
            if i in used_r:
                continue
            for j in range(cols):
                if j not in used_c and abs(M[i][j]) > best:
                    best, at = abs(M[i][j]), (i, j)
        if at is None or best <= EXACT_TOL:
            return rank
        i0, j0 = at
        used_r.add(i0)
        used_c.add(j0)
        rank += 1
        for i in range(rows):
            if i in used_r:
                continue
            f = M[i][j0] / M[i0][j0]
            if f:
                M[i] = [a - f * b for a, b in zip(M[i], M[i0])]


def _ill_conditioned(raw: np.ndarray, sv: np.ndarray, rank: int) -> bool:
    """The numeric rank is not to be trusted: entries spanning more than 1e10, or no clear gap
    between the singular values kept and those counted as zero."""
    mag = np.where(np.isfinite(raw), np.abs(raw), 0.0)
    # round-off entries (tiny against their row and their column both) are zeros, as in _equilibrate
    row_max = np.max(mag, axis=1, initial=0.0)[:, None]
    col_max = np.max(mag, axis=0, initial=0.0)[None, :]
    kept = (mag > 1e-12 * np.maximum(row_max, 1e-300)) | (mag > 1e-12 * np.maximum(col_max, 1e-300))
    nz = mag[kept & (mag > 0)]
    if nz.size and np.max(nz) > 1e10 * np.min(nz):
        return True
    if 0 < rank < sv.size:
        return bool(sv[rank] > 1e-13 * sv[0] or sv[rank - 1] < 1e4 * max(sv[rank], 1e-300))
    return False


def _svd(J: np.ndarray):
    if J.size == 0:
        return np.zeros(0), np.eye(J.shape[1])
    _, sv, vt = np.linalg.svd(J)
    # complete vt to a square basis when J has fewer rows than columns
    return sv, vt


def _first_dependent_row(J: np.ndarray) -> int:
    for k in range(1, J.shape[0] + 1):
        sub = J[:k]
        sv = np.linalg.svd(sub, compute_uv=False)
        if int(np.sum(sv > RANK_RTOL * max(sub.shape) * max(sv[0], 1e-300))) < k:
            return k - 1
    return J.shape[0] - 1


def _row_name(outputs: Sequence[Output], orders: Sequence[int], row: int) -> str:
    for out, K in zip(outputs, orders):
        if row <= K:
            return out.name + "'" * row if row <= 3 else f"{out.name}^({row})"
        row -= K + 1
    return "?"


def analyse_structure(model: Model, outputs: Sequence[Output] | None = None,
                      max_order: int | None = None, points: int = 3, seed: int = 1) -> Structure:
    """Decide whether ``outputs`` (default: the model's flat outputs) are flat, and their orders.

    Orders are searched uniformly K = 0, 1, ..., max_order (default n + 1) and
    then lowered channel by channel while every state and input stays recovered.
    """
    outputs = tuple(outputs if outputs is not None else model.flat_outputs)
    m = model.m
    if len(outputs) != m:
        return Structure(False, None, None, f"{len(outputs)} outputs for {m} inputs: a flat output has one component per input", ())
    max_order = max_order if max_order is not None else model.n + 1
    flags = _FlagJacobian(model, outputs, max_order, points, seed)
    steps: list[RankStep] = []

    def run(orders, targets):
        rows, cols, rank, recovered, dependent = flags.analyse(orders)
        missing = tuple(name for name, ok in zip(flags.names, recovered) if not ok)
        steps.append(RankStep(tuple(orders), rows, cols, rank, missing))
        ok_targets = all(recovered[i] for i in targets)
        return ok_targets, dependent, missing, rank, rows, cols

    all_vars = range(model.n + m)
    for K in range(max_order + 1):
        orders = [K] * m
        ok, dependent, missing, rank, rows, cols = run(orders, all_vars)
        if dependent is not None:
            name = _row_name(outputs, orders, dependent)
            if flags.undecided:
                return _undecided(rank, rows, steps)
            return Structure(False, None, None,
                             f"{name} is a function of lower derivatives of the outputs (flag rank {rank} < {rows} rows): "
                             "the outputs satisfy a differential relation, so they are not independent flat outputs",
                             tuple(steps))
        if ok:
            break
    else:
        if flags.undecided:
            return _undecided(rank, rows, steps)
        return Structure(False, None, None,
                         f"with every output differentiated up to order {max_order} the flag map has rank {rank} "
                         f"in {cols} unknowns (states, inputs and input derivatives); "
                         f"{', '.join(missing)} {'is' if len(missing) == 1 else 'are'} not a function of the flag, "
                         f"so the declared outputs are not flat (searched up to order {max_order}; "
                         + ("for a single input each further derivative adds one equation and one new unknown, so the "
                            "deficit never closes)" if m == 1 else "higher orders were not searched)"), tuple(steps))
    full = _lower(run, [K] * m, all_vars)
    states_only = _lower(run, list(full), range(model.n))
    orders = tuple(max(a, b + 1) for a, b in zip(full, states_only))
    return Structure(True, orders, tuple(states_only), "", tuple(steps))


def _undecided(rank: int, rows: int, steps) -> Structure:
    return Structure(False, None, None,
                     f"undecided: the flag Jacobian's floating-point rank ({rank} of {rows} rows) is ill-conditioned "
                     "(entries of very different sizes, or no clear gap between its singular values) and the "
                     f"high-precision rank test did not finish within {2 * SAFETY_SECONDS:g} s (or a derivative of "
                     f"the flag exceeds {EXACT_OPS:,} operations, or the flag is not real at its test point); "
                     "flatness is neither confirmed nor refuted", tuple(steps), undecided=True)


def _lower(run, orders: list[int], targets) -> list[int]:
    """Lower each channel's order in turn while the targets stay recovered."""
    orders = list(orders)
    for i in range(len(orders)):
        while orders[i] > 0:
            trial = orders[:i] + [orders[i] - 1] + orders[i + 1:]
            if not run(trial, targets)[0]:
                break
            orders = trial
    return orders
