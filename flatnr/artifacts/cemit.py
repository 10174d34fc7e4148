"""C source of CasADi SX functions for the generated controllers' numeric core (``<name>_casadi.c``).

Why flatnr prints the law's graph itself instead of calling ``casadi.CodeGenerator`` (whose C
it replaces only there; the example plant still uses CasADi's): measured on the bundled
quadrotor predictor step (bench/codegen_speed.py), CasADi 3.8's C spends most of its time
on spill traffic (the straight-line code for RK4 x 8 and its sensitivities keeps ~660 work
variables live; llvm-mca names the FP load/store pipes as the bottleneck) and on 95 ``sincos``
plus 31 ``tan`` library calls, and no CasADi option changes either.  This printer walks the
same SX instruction list (:meth:`casadi.Function.instruction_id` ...), one C statement per
instruction and in CasADi's order, so every arithmetic operation is the one CasADi's virtual
machine performs, and adds four things:

* **vector lanes** for a :class:`~flatnr.control.lawbase.StepKernel`: the predictor's block is
  printed once with every value that depends on the seed (a tangent) held as a vector of
  ``lanes`` doubles, one lane per column of ``dg/du``; the partial derivatives, the prediction
  and the trigonometry are computed once for all columns.  GCC vector extensions when the
  compiler has them (AVX: 4 doubles per register; SSE2/NEON: 2), plain scalars otherwise;
* **shared trigonometry**: the sines and cosines at one trigonometric depth of the graph (the
  three angles of an RK4 stage) go to one call of ``<name>_sincos4`` -- Cody-Waite reduction by
  pi/2 in three parts and Taylor polynomials to degree 17/16 on [-pi/4, pi/4], branch-free in
  vector lanes, libm beyond |x| = 1e5 or for NaN; within 2 units in the last place of libm's
  result (tests/test_codegen_cemit.py compares them); ``tan(x)`` of such an argument is ``s/c``;
* ``float`` builds (``--real float``): single-precision types, literals and math functions
  (``sinf`` ...), no double-precision promotion anywhere;
* **run-time dispatch** for a double kernel of four or more lanes: with GCC on x86-64 and no AVX
  at compile time (the portable build), the step is printed a second time under
  ``#pragma GCC target("avx")`` (4 doubles per register instead of SSE2's 2) and called when the
  CPU has AVX -- the same operations in the same order, so the same results bit for bit.

Semantics follow CasADi's code generator op by op (``casadi_sign``, ``fmin``/``fmax``,
``c ? x : 0``, comparisons as 0/1); an operation without a printer here
(:func:`unsupported`) makes :mod:`flatnr.artifacts.codegen` fall back to CasADi's generator.
Outputs are written dense (structural zeros as 0); inputs are read without null checks (the
wrapper passes every argument).
"""
from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np

from flatnr.artifacts.cemit_macros import lane_macros, literal as _literal, modes, sign_function, suffix as _suffix
from flatnr.control.lawbase import StepKernel

__all__ = ["REALS", "Unit", "emit_unit", "lane_macros", "unsupported"]   # lane_macros: cemit_macros

#: C types of ``--real``
REALS = ("double", "float")
#: arguments above this (or NaN) leave the polynomial path of ``<name>_sincos4`` for libm
SINCOS_LIMIT = 1e5

_B = {ca.OP_ADD: "({0}+{1})", ca.OP_SUB: "({0}-{1})", ca.OP_MUL: "({0}*{1})", ca.OP_DIV: "({0}/{1})",
      ca.OP_LT: "({0}<{1})", ca.OP_LE: "({0}<={1})", ca.OP_EQ: "({0}=={1})", ca.OP_NE: "({0}!={1})",
      ca.OP_AND: "({0}&&{1})", ca.OP_OR: "({0}||{1})", ca.OP_IF_ELSE_ZERO: "({0}?{1}:0)",
      ca.OP_FMIN: "{P}_FMIN({0},{1})", ca.OP_FMAX: "{P}_FMAX({0},{1})", ca.OP_POW: "pow{f}({0},{1})",
      ca.OP_CONSTPOW: "pow{f}({0},{1})", ca.OP_ATAN2: "atan2{f}({0},{1})", ca.OP_FMOD: "fmod{f}({0},{1})",
      ca.OP_COPYSIGN: "copysign{f}({0},{1})", ca.OP_HYPOT: "hypot{f}({0},{1})",
      ca.OP_REMAINDER: "remainder{f}({0},{1})"}
_U = {ca.OP_ASSIGN: "{0}", ca.OP_LIFT: "{0}", ca.OP_NEG: "(-{0})", ca.OP_SQ: "({0}*{0})", ca.OP_TWICE: "({two}*{0})",
      ca.OP_INV: "({one}/{0})", ca.OP_NOT: "(!{0})", ca.OP_SIGN: "{prefix}_sign({0})",
      **{op: name + "{f}({0})" for op, name in (
          (ca.OP_EXP, "exp"), (ca.OP_LOG, "log"), (ca.OP_SQRT, "sqrt"), (ca.OP_SIN, "sin"), (ca.OP_COS, "cos"),
          (ca.OP_TAN, "tan"), (ca.OP_ASIN, "asin"), (ca.OP_ACOS, "acos"), (ca.OP_ATAN, "atan"),
          (ca.OP_FLOOR, "floor"), (ca.OP_CEIL, "ceil"), (ca.OP_FABS, "fabs"), (ca.OP_ERF, "erf"),
          (ca.OP_SINH, "sinh"), (ca.OP_COSH, "cosh"), (ca.OP_TANH, "tanh"), (ca.OP_ASINH, "asinh"),
          (ca.OP_ACOSH, "acosh"), (ca.OP_ATANH, "atanh"), (ca.OP_LOG1P, "log1p"), (ca.OP_EXPM1, "expm1"))}}
_TRIG = (ca.OP_SIN, ca.OP_COS, ca.OP_TAN)
#: operations a lane (tangent) value may take part in, with the macro suffix by operand kinds
_LANE_OPS = {ca.OP_ADD, ca.OP_SUB, ca.OP_MUL, ca.OP_DIV, ca.OP_NEG, ca.OP_TWICE, ca.OP_SQ, ca.OP_ASSIGN,
             ca.OP_LIFT}
_OP_NAMES = {getattr(ca, n): n[3:].lower() for n in dir(ca) if n.startswith("OP_") and isinstance(getattr(ca, n), int)}


# ----------------------------------------------------------------------------
# the instruction list in single assignment form
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class _Graph:
    """The SX algorithm of a function with one value per instruction.

    ``op[j]``, ``args[j]`` (value indices), ``extra[j]``: ``(input, nonzero)`` of an input,
    the number of a constant; ``outs``: ``(output, dense index, value)``; ``zeros``: the dense
    indices of structural zeros per output.
    """

    op: tuple[int, ...]
    args: tuple[tuple[int, ...], ...]
    extra: tuple
    outs: tuple[tuple[int, int, int], ...]
    zeros: tuple[tuple[int, int], ...]


def _graph(fn: ca.Function) -> _Graph:
    if not fn.is_a("SXFunction"):
        raise TypeError(f"{fn.name()}: only SX functions are printed, not {fn.class_name()}")
    for i in range(fn.n_in()):
        if not fn.sparsity_in(i).is_dense():
            raise ValueError(f"{fn.name()}: input {fn.name_in(i)} is not dense")
    ops, args, extra, outs, slot = [], [], [], [], {}
    dense = [np.array(fn.sparsity_out(o).row()) + fn.size1_out(o) * np.array(fn.sparsity_out(o).get_col())
             for o in range(fn.n_out())]
    for k in range(fn.n_instructions()):
        op, inp, out = fn.instruction_id(k), fn.instruction_input(k), fn.instruction_output(k)
        if op == ca.OP_OUTPUT:
            outs.append((out[0], int(dense[out[0]][out[1]]), slot[inp[0]]))
            continue
        if op == ca.OP_INPUT:
            a, e = (), (inp[0], inp[1])
        elif op == ca.OP_CONST:
            a, e = (), float(fn.instruction_constant(k))
        else:
            n_args = 2 if op in _B else 1
            a, e = tuple(slot[w] for w in inp[:n_args]), None
        ops.append(op)
        args.append(a)
        extra.append(e)
        slot[out[0]] = len(ops) - 1
    zeros = tuple((o, i) for o in range(fn.n_out()) for i in sorted(set(range(fn.numel_out(o))) - set(dense[o])))
    return _Graph(tuple(ops), tuple(args), tuple(extra), tuple(outs), zeros)


def unsupported(functions: Sequence[ca.Function]) -> str | None:
    """The first operation of ``functions`` this printer has no C for (e.g. ``erfinv``), or None."""
    for fn in functions:
        if not fn.is_a("SXFunction"):
            return f"{fn.name()} is a {fn.class_name()}"
        for k in range(fn.n_instructions()):
            op = fn.instruction_id(k)
            if op not in _B and op not in _U and op not in (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST):
                return _OP_NAMES.get(op, str(op))
    return None


# ----------------------------------------------------------------------------
# literals and types
# ----------------------------------------------------------------------------
# ----------------------------------------------------------------------------
# vector lanes
# ----------------------------------------------------------------------------
def _lane_kinds(g: _Graph, seed_input: int) -> list[bool]:
    lane = []
    for j, op in enumerate(g.op):
        if op == ca.OP_INPUT:
            lane.append(g.extra[j][0] == seed_input)
        else:
            lane.append(any(lane[a] for a in g.args[j]))
    return lane


def _lanes_printable(g: _Graph, lane: list[bool]) -> bool:
    return all(op in _LANE_OPS or op == ca.OP_INPUT for op, is_lane in zip(g.op, lane) if is_lane)


# ----------------------------------------------------------------------------
# statements
# ----------------------------------------------------------------------------
_LOGIC = (ca.OP_LT, ca.OP_LE, ca.OP_EQ, ca.OP_NE, ca.OP_NOT, ca.OP_AND, ca.OP_OR)


def _booleans(g: _Graph, lane: list[bool]) -> list[bool]:
    """Values that are 0 or 1 by construction: comparisons, logic, and the constants 0 and 1 used
    only as operands of logic (C's relational and logical operators yield int 0 or 1)."""
    logic_only = [True] * len(g.op)
    for j, op in enumerate(g.op):
        for a in g.args[j]:
            if op not in (ca.OP_AND, ca.OP_OR, ca.OP_NOT):
                logic_only[a] = False
    for _, _, j in g.outs:
        logic_only[j] = False
    return [not lane[j] and (op in _LOGIC or (op == ca.OP_CONST and g.extra[j] in (0.0, 1.0) and logic_only[j]))
            for j, op in enumerate(g.op)]


def _trig_batches(g: _Graph, lane: list[bool]) -> dict[int, tuple[int, ...]]:
    """Argument value -> the batch (up to 4 arguments of one trigonometric depth) it belongs to."""
    depth, args_at = [0] * len(g.op), {}
    for j, op in enumerate(g.op):
        d = max((depth[a] for a in g.args[j]), default=0)
        depth[j] = d + (1 if op in _TRIG else 0)
        if op in _TRIG and not lane[j]:
            lst = args_at.setdefault(depth[j], [])
            if g.args[j][0] not in lst:
                lst.append(g.args[j][0])
    batches = {}
    for level in sorted(args_at):
        lst = args_at[level]
        for i in range(0, len(lst), 4):
            chunk = tuple(lst[i:i + 4])
            if len(chunk) > 1:
                for a in chunk:
                    batches[a] = chunk
    return batches


class _Printer:
    """Statements of one function's graph, in CasADi's order (a sincos batch is printed where its
    first member is needed, after the arguments of the whole batch)."""

    def __init__(self, g: _Graph, tag: str, prefix: str, real: str, inputs, lanes: int = 0,
                 lane: list[bool] | None = None, seed_input: int | None = None, seed_values=None,
                 share_trig: bool = True, reciprocals: bool = True):
        self.g, self.tag, self.prefix, self.real, self.inputs = g, tag, prefix, real, inputs
        self.lanes, self.lane = lanes, lane or [False] * len(g.op)
        self.seed_input, self.seed_values = seed_input, seed_values
        self.lines: list[str] = []
        self.done = [False] * len(g.op)
        self.batches = _trig_batches(g, self.lane) if share_trig and real == "double" else {}
        self.batch_done: set[tuple[int, ...]] = set()
        self.needs = _trig_needs(g)
        self.boolean = _booleans(g, self.lane)
        self.reciprocals = reciprocals
        self.recips: set[int] = set()
        self.denominators: dict[int, int] = {}
        for j, op in enumerate(g.op):
            if op == ca.OP_DIV and not self.lane[j]:
                self.denominators[g.args[j][1]] = self.denominators.get(g.args[j][1], 0) + 1
        self.fmt = {"f": _suffix(real), "one": _literal(1.0, real), "two": _literal(2.0, real), "prefix": prefix,
                    "P": prefix.upper()}
        self.P = prefix.upper()

    def name(self, j: int) -> str:
        return f"{self.tag}{j}"

    def run(self) -> None:
        """CasADi's order for a scalar graph.  In a lane graph CasADi lists the whole primal
        before the first tangent, which keeps every partial derivative live (spilled to the
        stack) until the tangent sweep; here each tangent is printed in CasADi's order with the
        primal values it needs printed just before it (on demand), so a stage's tangents follow
        its partials."""
        for j in range(len(self.g.op)):     # tangents in CasADi's (forward sweep) order, partials on demand
            if self.lane[j]:
                self._emit(j)
        for j in range(len(self.g.op)):
            self._emit(j)

    def _emit(self, root: int) -> None:
        stack = [root]
        while stack:
            j = stack[-1]
            if self.done[j]:
                stack.pop()
                continue
            needs = [a for a in self.g.args[j] if not self.done[a]]
            if self.g.op[j] in _TRIG and self.g.args[j][0] in self.batches:
                batch = self.batches[self.g.args[j][0]]
                if batch not in self.batch_done:
                    needs += [a for a in batch if not self.done[a]]
            if needs:
                stack.extend(needs)
                continue
            stack.pop()
            self._statement(j)

    def _statement(self, j: int) -> None:
        g, op, real = self.g, self.g.op[j], self.real
        v = self.name(j)
        a = [self.name(x) for x in g.args[j]]
        if op == ca.OP_INPUT:
            i, k = g.extra[j]
            if self.lane[j]:
                self.lines.append(f"{self.P}_LSEED({v}, {', '.join(self.seed_values(k))});")
            else:
                self.lines.append(f"const {real} {v} = {self.inputs(i, k)};")
        elif op == ca.OP_CONST:
            if self.boolean[j]:
                self.lines.append(f"const int {v} = {int(g.extra[j])};")
            else:
                self.lines.append(f"const {real} {v} = {_literal(g.extra[j], real)};")
        elif self.boolean[j] and op in (ca.OP_AND, ca.OP_OR) and any(g.op[x] == ca.OP_CONST for x in g.args[j]):
            const = next(x for x in g.args[j] if g.op[x] == ca.OP_CONST)       # folded: no branch on a constant
            other = next((x for x in g.args[j] if x != const), const)
            value = bool(g.extra[const])
            if value == (op == ca.OP_OR):
                expr = str(int(value))
            else:
                expr = self.name(other) if self.boolean[other] else f"({self.name(other)}!=0)"
            self.lines.append(f"const int {v} = {expr};")
        elif self.boolean[j]:              # 0 or 1: held as int, logic on two of them bitwise (no branch)
            both = all(self.boolean[x] for x in g.args[j])
            template = {ca.OP_AND: "({0}&{1})" if both else "({0}&&{1})", ca.OP_OR: "({0}|{1})" if both else
                        "({0}||{1})", ca.OP_NOT: "(!{0})"}.get(op) or _B[op]
            self.lines.append(f"const int {v} = {template.format(*a, **self.fmt)};")
        elif self.lane[j]:
            self.lines.append(self._lane_statement(j, v, a))
        elif op in _TRIG and g.args[j][0] in self.batches:
            batch = self.batches[g.args[j][0]]
            if batch not in self.batch_done:
                self._sincos(batch)
            x = self.name(g.args[j][0])
            expr = {ca.OP_SIN: f"{x}s", ca.OP_COS: f"{x}c", ca.OP_TAN: f"{self.P}_TAN({x}, {x}s, {x}c)"}[op]
            self.lines.append(f"const {real} {v} = {expr};")
        elif op == ca.OP_DIV and self.reciprocals and self.denominators.get(g.args[j][1], 0) > 1:
            d = g.args[j][1]
            self.lines.append(f"const {real} {v} = {self.P}_QUO({a[0]}, {a[1]}, {self._reciprocal(d)});")
        else:
            template = _B.get(op) or _U[op]
            self.lines.append(f"const {real} {v} = {template.format(*a, **self.fmt)};")
        self.done[j] = True

    def _reciprocal(self, j: int) -> str:
        name = f"{self.name(j)}r"
        if j not in self.recips:
            self.recips.add(j)
            self.lines.append(f"{self.P}_RECIP({name}, {self.name(j)});")
        return name

    def _sincos(self, batch: tuple[int, ...]) -> None:
        xs = [self.name(a) for a in batch]
        pad = xs + [_literal(0.0, self.real)] * (4 - len(xs))
        tmp = f"{self.tag}t{batch[0]}"
        self.lines.append(f"{self.real} {tmp}s[4], {tmp}c[4];")
        self.lines.append(f"{self.prefix}_sincos4({', '.join(pad)}, {tmp}s, {tmp}c);")
        for i, (a, x) in enumerate(zip(batch, xs)):
            want = self.needs.get(a, "sc")
            parts = [f"{x}{k} = {tmp}{k}[{i}]" for k in "sc" if k in want]
            self.lines.append(f"const {self.real} {', '.join(parts)};")
        self.batch_done.add(batch)

    def _lane_statement(self, j: int, v: str, a: list[str]) -> str:
        op, args, P = self.g.op[j], self.g.args[j], self.P
        kinds = [self.lane[x] for x in args]
        if op in (ca.OP_ASSIGN, ca.OP_LIFT):
            return f"{P}_LCOPY({v}, {a[0]});"
        if op in (ca.OP_NEG, ca.OP_TWICE, ca.OP_SQ):
            return f"{P}_L{_OP_NAMES[op].upper()}({v}, {a[0]});"
        both = kinds[0] and kinds[1]
        name = {ca.OP_ADD: "ADD", ca.OP_SUB: "SUB", ca.OP_MUL: "MUL", ca.OP_DIV: "DIV"}[op]
        if both:
            return f"{P}_L{name}({v}, {a[0]}, {a[1]});"
        lane_first = kinds[0]
        a = [f"({self.real}) {x}" if self.boolean[i] else x for i, x in zip(args, a)]
        lane_arg, scalar_arg = (a[0], a[1]) if lane_first else (a[1], a[0])
        if op == ca.OP_DIV and lane_first and self.reciprocals:      # one division for every lane
            return f"{P}_LQUO({v}, {lane_arg}, {scalar_arg}, {self._reciprocal(args[1])});"
        mixed = {(ca.OP_ADD, True): "ADDS", (ca.OP_ADD, False): "ADDS", (ca.OP_SUB, True): "SUBS",
                 (ca.OP_SUB, False): "SSUB", (ca.OP_MUL, True): "SMUL", (ca.OP_MUL, False): "SMUL",
                 (ca.OP_DIV, True): "DIVS", (ca.OP_DIV, False): "SDIV"}[(op, lane_first)]
        return f"{P}_L{mixed}({v}, {lane_arg}, {scalar_arg});"

    def value(self, j: int, lane_index: int | None = None) -> str:
        """The C expression of value ``j`` (element ``lane_index`` of a lane value)."""
        if not self.lane[j]:
            return self.name(j)
        return f"{self.P}_LGET{lane_index}({self.name(j)})"


# ----------------------------------------------------------------------------
# translation units
# ----------------------------------------------------------------------------
@dataclass(frozen=True)
class Unit:
    """One printed translation unit: the ``.c`` text (after the banner), the ``.h`` text and the
    work sizes of its functions' calling convention."""

    source: str
    header: str
    sizes: Mapping[str, int]


def _pow2(n: int) -> int:
    return 1 << max(1, (n - 1).bit_length())


def _trig_needs(g: _Graph) -> dict[int, set[str]]:
    """Argument value -> which of its sine ("s") and cosine ("c") the graph uses."""
    needs: dict[int, set[str]] = {}
    for j, op in enumerate(g.op):
        if op in _TRIG:
            needs.setdefault(g.args[j][0], set()).update({ca.OP_SIN: "s", ca.OP_COS: "c", ca.OP_TAN: "sc"}[op])
    return needs


class _Body:
    """The statements of one C function: printers of one or more graphs, chained."""

    def __init__(self, prefix: str, real: str):
        self.prefix, self.real = prefix, real
        self.lines: list[str] = []
        self.uses_sign = self.uses_sincos = False

    def add(self, printer: _Printer) -> _Printer:
        printer.run()
        self.lines += printer.lines
        self.uses_sign |= ca.OP_SIGN in printer.g.op
        self.uses_sincos |= bool(printer.batch_done)
        return printer


def _direct_signature(c_name: str, real: str, n_in: int, n_out: int) -> str:
    args = [f"const {real}* a{i}" for i in range(n_in)] + [f"{real}* r{o}" for o in range(n_out)]
    return f"int {c_name}_direct({', '.join(args)})"


def _function(c_name: str, real: str, body: _Body, n_in: int, n_out: int, api: str | None = None,
              preamble: str = "") -> str:
    """The function with pointer arguments (``<c_name>_direct``, what the controller calls: no
    argument arrays), and CasADi's calling convention around it.  ``api``: the qualifier of the
    direct function (default ``<P>_CORE_API``); ``preamble``: C text before its statements."""
    used = [f"(void) a{i};" for i in range(n_in)] + [f"(void) r{o};" for o in range(n_out)]
    api = (body.prefix.upper() + "_CORE_API") if api is None else api
    direct = (api + " " + _direct_signature(c_name, real, n_in, n_out) + " {\n    " + " ".join(used) + "\n" +
              preamble + "".join(f"    {line}\n" for line in body.lines) + "    return 0;\n}\n\n")
    call = ", ".join([f"arg[{i}]" for i in range(n_in)] + [f"res[{o}]" for o in range(n_out)])
    return direct, (f"int {c_name}(const {real}** arg, {real}** res, long long int* iw, {real}* w, int mem) {{\n"
                    f"    (void) iw; (void) w; (void) mem;\n    return {c_name}_direct({call});\n}}\n")


def _inputs_of_args(i: int, k: int) -> str:
    return f"a{i}[{k}]"


def _emit_function(c_name: str, fn: ca.Function, prefix: str, real: str) -> tuple[str, _Body]:
    g = _graph(fn)
    body = _Body(prefix, real)
    pr = body.add(_Printer(g, "v", prefix, real, _inputs_of_args))
    body.lines += [f"r{o}[{i}] = {pr.value(j)};" for o, i, j in g.outs]
    body.lines += [f"r{o}[{i}] = {_literal(0.0, real)};" for o, i in g.zeros]
    return _function(c_name, real, body, fn.n_in(), fn.n_out()), body


def _emit_kernel(c_name: str, k: StepKernel, prefix: str, real: str, api: str | None = None,
                 preamble: str = "") -> tuple[str, _Body, int]:
    """The raw step of a kernel law: seeds, the block in lanes, the rest; returns the lane width."""
    lanes, n_args = k.lanes, k.post.n_in() - 2
    width = _pow2(lanes)
    body = _Body(prefix, real)
    gs = _graph(k.seeds)
    ps = body.add(_Printer(gs, "s", prefix, real, _inputs_of_args))
    rows = k.seeds.size1_out(0)
    seed_at = {i: ps.value(j) for o, i, j in gs.outs}
    zero = _literal(0.0, real)

    def seed_values(row: int) -> list[str]:
        return [seed_at.get(row + rows * lane, zero) if lane < lanes else zero for lane in range(width)]

    gb = _graph(k.block)
    lane = _lane_kinds(gb, n_args)
    if not _lanes_printable(gb, lane):
        raise ValueError(f"{c_name}: the kernel's tangents use operations lanes do not print")
    pb = body.add(_Printer(gb, "b", prefix, real, _inputs_of_args, width, lane, n_args, seed_values))
    block_out = {(o, i): j for o, i, j in gb.outs}

    def block_value(o: int, i: int, lane_index: int = 0) -> str:
        j = block_out.get((o, i))
        return zero if j is None else pb.value(j, lane_index)

    m = k.post.size1_in(n_args)

    def post_inputs(i: int, kk: int) -> str:
        if i < n_args:
            return f"a{i}[{kk}]"
        if i == n_args:
            return block_value(0, kk)
        return block_value(1, kk % m, kk // m)

    gp = _graph(k.post)
    pp = body.add(_Printer(gp, "p", prefix, real, post_inputs))
    body.lines += [f"r{o}[{i}] = {pp.value(j)};" for o, i, j in gp.outs if o < 3]
    body.lines += [f"r{o}[{i}] = {zero};" for o, i in gp.zeros if o < 3]
    return _function(c_name, real, body, n_args, 3, api, preamble), body, width


def _dispatches(kernel: StepKernel, real: str) -> bool:
    """Whether the kernel is also compiled for AVX: double lanes of 4 or more (SSE2 holds 2 per register)."""
    return real == "double" and _pow2(kernel.lanes) >= 4


def _dispatch_condition(P: str) -> str:
    return (f"/* Run-time dispatch: GCC on x86-64 without AVX at compile time (the portable build) also compiles\n"
            f" * the step for AVX (4 lanes per register instead of SSE2's 2, three-operand instructions) and takes\n"
            f" * that copy when the CPU has AVX. The same IEEE operations in the same order (AVX has no FMA, no\n"
            f" * contraction), so the same results bit for bit. {P}_NO_DISPATCH: the baseline only. */\n"
            f"#if defined(__GNUC__) && !defined(__clang__) && __GNUC__ >= 5 && defined(__x86_64__) && "
            f"!defined(__AVX__) && \\\n    !defined({P}_EXACT) && !defined({P}_NO_VECTOR) && !defined({P}_NO_DISPATCH)\n"
            f"#define {P}_DISPATCH_AVX 1\n#endif\n\n")


def _isa_copy(prefix: str, c_name: str, kernel: StepKernel, real: str, source_of) -> str:
    """The kernel's step again, named ``<c_name>_avx_direct`` with its helpers under ``<prefix>_avx``,
    compiled for AVX (``#pragma GCC target``, which also defines ``__AVX__`` there: the lane macros
    and the sincos kernel pick their 32-byte vectors)."""
    sub = f"{prefix}_avx"
    (direct, _), body, width = _emit_kernel(f"{c_name}_avx", kernel, sub, real, api="static")
    helpers = modes(sub, real) + (sign_function(sub, real) if body.uses_sign else "")
    if body.uses_sincos:
        helpers += source_of(sub).rstrip("\n") + "\n\n"
    helpers += lane_macros(sub, width, real, kernel.lanes)
    return (f"#if defined({prefix.upper()}_DISPATCH_AVX)\n#pragma GCC push_options\n#pragma GCC target(\"avx\")\n"
            f"{helpers}\n{direct}#pragma GCC pop_options\n#endif\n\n")


def emit_unit(prefix: str, entries: Sequence[tuple[str, ca.Function | StepKernel]], real: str = "double",
              kernel_source: str | Callable[[str], str] = "", comment: str | None = None) -> Unit:
    """C of ``entries`` (C name, function or kernel) with CasADi's calling convention
    ``int name(const real** arg, real** res, long long int* iw, real* w, int mem)``, each also as
    ``int name_direct(const real* a0, ..., real* r0, ...)`` (no argument arrays).

    ``kernel_source`` is the C of ``<prefix>_sincos4`` (the ``sincos4.c.j2`` template),
    included when a batch uses it; given as a function of the prefix, a double kernel of 4 or more
    lanes is also printed for run-time dispatch to AVX (:func:`_isa_copy`).  Work sizes: the largest argument and result counts;
    ``iw`` and ``w`` are not used (1).  ``comment``: the C comment opening the source (default:
    how ``<prefix>_controller.c`` includes it).
    """
    if real not in REALS:
        raise ValueError(f"real must be one of {', '.join(REALS)}, not {real!r}")
    P = prefix.upper()
    source_of = kernel_source if callable(kernel_source) else (lambda _prefix: kernel_source)
    functions, bodies, widths, used, io, copies = [], [], set(), set(), [], []
    n_in = n_out = 1
    for c_name, entry in entries:
        if isinstance(entry, StepKernel):
            preamble = ""
            if callable(kernel_source) and _dispatches(entry, real):
                copies.append(_isa_copy(prefix, c_name, entry, real, source_of))
                n_args = entry.post.n_in() - 2
                call = ", ".join([f"a{i}" for i in range(n_args)] + [f"r{o}" for o in range(3)])
                preamble = (f"#if defined({P}_DISPATCH_AVX)\n    if (__builtin_cpu_supports(\"avx\")) "
                            f"return {c_name}_avx_direct({call});\n#endif\n")
            text, body, width = _emit_kernel(c_name, entry, prefix, real, preamble=preamble)
            widths.add(width)
            used.add(entry.lanes)
            n_in, n_out = max(n_in, entry.post.n_in() - 2), max(n_out, 3)
            io.append((entry.post.n_in() - 2, 3))
        else:
            text, body = _emit_function(c_name, entry, prefix, real)
            n_in, n_out = max(n_in, entry.n_in()), max(n_out, entry.n_out())
            io.append((entry.n_in(), entry.n_out()))
        functions.append(text)
        bodies.append(body)
    if len(widths) > 1 or len(used) > 1:
        raise ValueError("one translation unit holds kernels of one lane count")
    helpers = modes(prefix, real)
    if any(b.uses_sign for b in bodies):
        helpers += sign_function(prefix, real)
    if any(b.uses_sincos for b in bodies):
        helpers += source_of(prefix).rstrip("\n") + "\n\n"
    if widths:
        helpers += lane_macros(prefix, widths.pop(), real, used.pop())
    if copies:
        helpers += _dispatch_condition(P) + "".join(copies)
    includes = "#include <math.h>\n" + ("#include <string.h>\n" if "memcpy" in helpers else "")
    comment = comment or (f"/* {prefix}_controller.c includes this file (defining {P}_CORE_INCLUDED and {P}_CORE_API "
                          f"static), so\n * that the step inlines into the wrapper; compiled on its own it exports both "
                          f"calling conventions. */\n")
    unity = (comment + f"#ifndef {P}_CORE_API\n#define {P}_CORE_API\n#include \"{prefix}_casadi.h\"\n#endif\n\n")
    source = (includes + "\n" + unity + helpers + "\n" + "\n".join(d for d, _ in functions) +
              f"#if !defined({P}_CORE_INCLUDED)\n" + "\n".join(c for _, c in functions) + "#endif\n")
    guard = f"{prefix.upper()}_CASADI_H"
    decls = ""
    for (c, entry), n_io in zip(entries, io):
        decls += (f"int {c}(const {real}** arg, {real}** res, long long int* iw, {real}* w, int mem);\n"
                  f"{_direct_signature(c, real, *n_io)};\n")
    header = (f"#ifndef {guard}\n#define {guard}\n\n#ifdef __cplusplus\nextern \"C\" {{\n#endif\n\n{decls}\n"
              f"#ifdef __cplusplus\n}}\n#endif\n\n#endif /* {guard} */\n")
    return Unit(source, header, {"arg": n_in, "res": n_out, "iw": 1, "w": 1})
