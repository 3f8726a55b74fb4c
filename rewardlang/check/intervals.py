"""Interval analysis: a proven [lo, hi] for every term and reward, and the domain errors it exposes.

Signals are unbounded unless the env says otherwise (actions lie within the action bounds); params
range over their declared ranges. Each built-in's interval rule and domain come from the registry
(`tolerance` lies in [0, 1], `exp` > 0, `sqrt` needs >= 0, ...); squares `e * e` and `e ^ 2k` are
>= 0. With these facts the checker proves that `sqrt`, `log` and non-integer powers only see values
they are defined on, and warns where a divisor can be zero. Arithmetic on known values is exact:
`inf - inf`, `0 * inf`, `10 ^ 400` and a division by the constant 0 are errors at their span. The
reward is computed in float32, so a number, or arithmetic on numbers and params, that is finite
but beyond float32 (`1e39`, `1e20 * 1e20`, `1e38 * k` with k up to 10) is an error too. Where an
interval alone cannot decide a condition on params only (a domain, an overflow), it is decided
over the parameter box (`boxes.counterexample`).
"""

from __future__ import annotations

import math

import numpy as np

from rewardlang import ast
from rewardlang.builtins import BUILTINS, CONSTANTS
from rewardlang.builtins.interval import (UNBOUNDED, UNIT, Interval, add, contains_zero, div,
                                          fmt, hull, int_power, is_point, mul, neg, product,
                                          real_power)
from rewardlang.check import boxes
from rewardlang.check.boxes import Unproven
from rewardlang.check.builtins import bind
from rewardlang.check.static import (NotStatic, binop, evaluate, names_in, nonfinite_error,
                                     static_numbers, static_parts)
from rewardlang.diagnostics import Diagnostic, error, warning

__all__ = ["UNBOUNDED", "UNIT", "Interval", "IntervalChecker", "counterexample", "fmt", "hull"]


class _Scalars:
    """The shapes of static expressions: all scalars, over no parameter ranges."""

    ranges: dict = {}

    @staticmethod
    def shape(e):
        return ()


def counterexample(exprs, ranges: dict[str, Interval], holds, proven):
    """`boxes.counterexample` with this module's interval arithmetic over each piece of the box."""
    return boxes.counterexample(exprs, ranges, holds, proven, _static_interval)


def _static_interval(e, box: dict[str, Interval]) -> Interval:
    return IntervalChecker(box, _Scalars, []).interval(e)


class IntervalChecker:
    """Intervals of expressions in one scope; `names` maps each visible name to its interval.

    `unranged` maps a name to the signal whose unknown range it reads (`unranged_sources`): a
    diagnostic caused by one says how to declare that signal's range.
    """

    def __init__(self, names: dict[str, Interval], shapes, out: list[Diagnostic],
                 unranged: dict[str, str] | None = None):
        self.names, self.shapes, self.out, self.unranged = names, shapes, out, unranged or {}

    def interval(self, e) -> Interval:
        if isinstance(e, ast.Number):
            if FLOAT32_MAX < abs(e.value) < math.inf:
                self.out.append(error("E504", f"{e.value:g} overflows float32", e.span, FLOAT32_HINT))
            elif e.value != 0 and np.float32(e.value) == 0:
                self.out.append(error("E504", f"{e.value:g} underflows to 0 in float32", e.span,
                                      "the reward is computed in float32, whose smallest positive value "
                                      "is about 1.4e-45: rescale it, or write 0 where zero is meant"))
            return (e.value, e.value)
        if isinstance(e, ast.Name):
            if e.id in self.names:
                return self.names[e.id]
            return (CONSTANTS[e.id],) * 2 if e.id in CONSTANTS else UNBOUNDED
        if isinstance(e, ast.UnaryOp):
            a = self.interval(e.operand)
            return neg(a) if e.op == "-" else a
        if isinstance(e, ast.BinOp):
            first, links = ast.left_chain(e)
            a = self.interval(first)
            for link in links:
                a = self.fits(link, self.binop(link, a))
            return a
        if isinstance(e, ast.Vector):
            return hull(*(self.interval(i) for i in e.items)) if e.items else (0.0, 0.0)
        if isinstance(e, ast.Index):
            return self.interval(e.value)
        if isinstance(e, ast.Call):
            return self.fits(e, self.call(e))
        return UNBOUNDED

    def fits(self, e, a: Interval) -> Interval:
        """`a`, the interval of `e`, as float32 computes it: an end beyond float32 is infinite.
        An error where `e` is static (it reads params) and exceeds float32 for some parameter
        value, although it stays finite. Constants are `point`'s."""
        ranges = self.shapes.ranges
        if not (math.isfinite(a[0]) and math.isfinite(a[1]) and max(-a[0], a[1]) > FLOAT32_MAX):
            return a
        found = float32_overflow(e, ranges) if ranges and not is_point(a) else None
        if found is not None:
            self.out.append(found)
            return UNBOUNDED
        return tuple(math.copysign(math.inf, x) if abs(x) > FLOAT32_MAX else x for x in a)

    def binop(self, e: ast.BinOp, a: Interval) -> Interval:
        """`e` whose left operand has interval `a`."""
        b = self.interval(e.right)
        if e.op == "/" and b == (0.0, 0.0):
            self.out.append(error("E505", "division by zero", e.right.span, "a divisor must not be 0"))
            return UNBOUNDED
        if is_point(a) and is_point(b) and e.op != "^":
            return self.point(e, [a[0], b[0]], exact(e.op, a[0], b[0]))
        if e.op == "^":
            return self.power(e, a, b)
        if e.op == "+":
            return add(a, b)
        if e.op == "-":
            return (0.0, 0.0) if e.left == e.right and math.isfinite(a[0]) and math.isfinite(a[1]) \
                else add(a, neg(b))
        if e.op == "*":
            for inf, other in ((a, b), (b, a)):
                if is_point(inf) and math.isinf(inf[0]) and contains_zero(other):
                    self.out.append(error("E504", f"0 * inf is undefined (nan): a factor in "
                                          f"{fmt(other)} times inf", e.span,
                                          "keep the other factor away from 0, or drop the inf"))
                    return UNBOUNDED
            for zero, other in ((a, b), (b, a)):
                if zero == (0.0, 0.0) and not (math.isfinite(other[0]) and math.isfinite(other[1])):
                    return UNBOUNDED  # 0 times a value that may be inf is nan
            return self.repeated_factors(e) or mul(a, b)
        if e.op == "/":
            if is_point(b) and np.float32(b[0]) == 0:
                self.out.append(error("E505", f"division by {b[0]:g}, which is 0 in float32", e.right.span,
                                      "the reward is computed in float32, whose smallest nonzero value "
                                      "is about 1.4e-45"))
                return UNBOUNDED
            if contains_zero(b):
                self.out.append(
                    warning(
                        "W501",
                        f"division by a value that can be zero (divisor in {fmt(b)})",
                        e.right.span,
                        self.hint(e.right, "guard it, e.g. x / max(d, 1e-6)"),
                    )
                )
            return div(a, b)
        return UNIT  # comparisons are 0 or 1

    def repeated_factors(self, e: ast.BinOp) -> Interval | None:
        """A product with a repeated factor (`v * v`, `0.5 * v * v`) as the product of each
        distinct factor's power, so that squares are >= 0; None for any other product."""
        factors, stack = [], [e]
        while stack and len(factors) <= MAX_FACTORS:
            node = stack.pop()
            if isinstance(node, ast.BinOp) and node.op == "*":
                stack += [node.right, node.left]
            else:
                factors.append(node)
        if stack or len(set(factors)) == len(factors):
            return None
        counts: dict = {}
        for f in factors:
            counts[f] = counts.get(f, 0) + 1
        quiet = IntervalChecker(self.names, self.shapes, [], self.unranged)  # reported already
        return product([int_power(quiet.interval(f), k) for f, k in counts.items()])

    def point(self, e, operands: list[float], value: float) -> Interval:
        """The exact value of arithmetic on known values; an error where it stops being a number,
        or where it overflows the float32 the reward is computed in."""
        if (math.isnan(value) and not any(math.isnan(o) for o in operands)) or (
                math.isinf(value) and all(math.isfinite(o) for o in operands)):
            code, message, hint = nonfinite_error(e, value, operands)
            self.out.append(error(code, message, e.span, hint))
            return UNBOUNDED
        if _overflows(value) and not any(_overflows(o) for o in operands):
            self.out.append(error("E504", f"this arithmetic is {value:g}, which overflows float32",
                                  e.span, FLOAT32_HINT))
            return UNBOUNDED
        return (value, value)

    def power(self, e: ast.BinOp, base: Interval, expo: Interval) -> Interval:
        if is_point(base) and is_point(expo):
            value = exact("^", base[0], expo[0])
            if not (math.isnan(value) and base[0] < 0):  # that one is E503's
                return self.point(e, [base[0], expo[0]], value)
        n = expo[0] if is_point(expo) else None
        if n is not None and math.isfinite(n) and n == int(n):
            if n >= 0:
                return int_power(base, int(n))
            if contains_zero(base):
                self.negative_power_warning(e, base)
            return div((1.0, 1.0), int_power(base, int(-n)))
        found = self.over_params(e.left, lambda a: a[0] >= 0) if base[0] < 0 else None
        if found is not None:
            self.out.append(
                error(
                    "E503",
                    f"non-integer power of a value that can be negative (base in {fmt(base)}){at(found)}",
                    e.left.span,
                    self.hint(e.left, "take abs(...) or clip(...) of the base first"),
                )
            )
            return UNBOUNDED
        if expo[0] < 0 and contains_zero(base):
            self.negative_power_warning(e, base)
        return real_power((max(base[0], 0.0), base[1]), expo)

    def over_params(self, e, ok):
        """Where `ok(interval)` fails for the value of `e`: {} if `e` reads more than params (its
        interval is all there is), else over the parameter box (see `boxes.counterexample`)."""
        ranges = self.shapes.ranges
        if not ranges or any(n not in ranges and n not in CONSTANTS for n in names_in(e)):
            return {}
        try:
            return counterexample([e], ranges, lambda v: ok((v, v)), lambda I: ok(I(e)))
        except NotStatic:
            return {}

    def negative_power_warning(self, e: ast.BinOp, base: Interval) -> None:
        self.out.append(
            warning(
                "W501",
                f"negative power of a value that can be zero (base in {fmt(base)})",
                e.left.span,
                self.hint(e.left, "keep the base away from 0, e.g. max(x, 1e-6) ^ -0.5"),
            )
        )

    def call(self, e: ast.Call) -> Interval:
        builtin = BUILTINS[e.func.id]
        bound = bind(e, e.func.id)
        exprs = list(e.args) if builtin.variadic else [bound[p] for p in builtin.params]
        if builtin.chooses:
            return self.choose(exprs)
        if builtin.variadic:
            ivs = [self.interval(x) for x in exprs]
        else:
            used = builtin.shaped_by or builtin.params  # the rest are static options
            ivs = [self.interval(x) if p in used else None for p, x in zip(builtin.params, exprs)]
        if builtin.domain is not None and not builtin.domain.ok(ivs[0]):
            d = builtin.domain
            found = self.over_params(exprs[0], d.ok)
            if found is not None:
                self.out.append(error(d.code, d.message.format(fmt(ivs[0])) + at(found), exprs[0].span,
                                      self.hint(exprs[0], d.hint)))
                return UNBOUNDED  # one cause, one diagnostic: not also the nan or inf it computes
        if builtin.ordered is not None:
            self.ordered(e, builtin, bound)
        if builtin.static is not None and all(i is not None and is_point(i) for i in ivs) and all(
                self.shapes.shape(x) == () for x in exprs):  # known single values: exact
            values = [i[0] for i in ivs]
            with np.errstate(all="ignore"):
                value = float(builtin.static(*(np.float64(v) for v in values)))
            return self.point(e, values, value)
        return builtin.interval(ivs, _Sizes(exprs, self.shapes))

    def choose(self, exprs) -> Interval:
        """`where(cond, a, b)`: each branch seen under its side of the condition."""
        cond, a, b = exprs
        self.interval(cond)
        then_names, else_names = self.narrowed(cond)
        return hull(
            IntervalChecker(then_names, self.shapes, self.out, self.unranged).interval(a),
            IntervalChecker(else_names, self.shapes, self.out, self.unranged).interval(b),
        )

    def ordered(self, e: ast.Call, builtin, bound: dict) -> None:
        """Static bounds (`clip(x, lo, hi)`) must satisfy lo <= hi for every parameter value."""
        lo, hi = (bound[p] for p in builtin.ordered)
        try:
            gap = ast.BinOp("-", lo, hi, e.span)
            found = counterexample([lo, hi], self.shapes.ranges, lambda a, b: a <= b,
                                   lambda I: I(lo)[1] <= I(hi)[0] or I(gap)[1] <= 0)
        except NotStatic:
            return
        if found is not None:
            names = builtin.ordered
            values = ([f"{n} = {evaluate(x, found):g}" for n, x in zip(names, (lo, hi))]
                      if isinstance(found, dict) else list(names))
            self.out.append(error("E306", f"{e.func.id} bounds are inverted: {values[0]} > {values[1]}"
                                  f"{at(found, [lo, hi])}", e.span,
                                  f"{builtin.signature} needs {names[0]} <= {names[1]}"))

    def narrowed(self, cond) -> tuple[dict, dict]:
        """Names as each branch of `where(x > c, a, b)` sees them: x > c in a, x <= c in b.

        Only a comparison of a name with a constant narrows, so `where(x > 0, sqrt(x), 0)` is proven
        safe; anything else leaves both branches with the unnarrowed intervals.
        """
        if not (isinstance(cond, ast.BinOp) and cond.op in _FLIP):
            return self.names, self.names
        op, name, bound = cond.op, cond.left, cond.right
        if not isinstance(name, ast.Name):
            op, name, bound = _FLIP[op], cond.right, cond.left
        c = _constant(bound)
        if not isinstance(name, ast.Name) or name.id not in self.names or c is None or math.isnan(c):
            return self.names, self.names
        lo, hi = self.names[name.id]
        above = (max(lo, math.nextafter(c, math.inf) if op in (">", "<=") else c), hi)
        below = (lo, min(hi, c if op in (">", "<=") else math.nextafter(c, -math.inf)))
        then_iv, else_iv = (above, below) if op in (">", ">=") else (below, above)
        branches = []
        for iv in (then_iv, else_iv):
            branches.append(self.names | {name.id: iv} if iv[0] <= iv[1] else self.names)
        return branches[0], branches[1]

    def hint(self, e, default: str) -> str:
        """How to declare a range, when an unranged signal is what the analysis lacks."""
        return range_hint(e, self.unranged, default)


def unranged_sources(scope, deps: dict[str, set[str]], intervals: dict) -> dict[str, str]:
    """Each signal whose range nothing bounds, and each term that reads one (directly or through
    other terms), mapped to that signal."""
    found = {s: s for s in scope.signals if intervals.get(s, UNBOUNDED) == UNBOUNDED}
    changed = True
    while changed:
        changed = False
        for term in scope.terms:
            if term not in found:
                source = next((found[d] for d in sorted(deps.get(term, ())) if d in found), None)
                if source is not None:
                    found[term], changed = source, True
    return found


def range_hint(e, unranged: dict[str, str], default: str) -> str:
    """`default`, preceded by how to declare a range where an unranged signal is the cause."""
    signal = next((unranged[n] for n in names_in(e) if n in unranged), None)
    if signal is None:
        return default
    return (f"the range of signal '{signal}' is unknown; if the env bounds it, declare it as "
            f"`signal {signal} = ... in [lo, hi]`; else {default}")


class _Sizes:
    """Element counts of a call's arguments, computed only for the rules that read them."""

    def __init__(self, exprs, shapes):
        self.exprs, self.shapes = exprs, shapes

    def __getitem__(self, i: int) -> int | None:
        shape = self.shapes.shape(self.exprs[i])
        return None if shape is None else math.prod(shape)


FLOAT32_MAX = float(np.finfo(np.float32).max)
FLOAT32_HINT = ("the reward is computed in float32, whose largest finite value is about 3.4e38: "
                "rescale it, or write inf where an unbounded value is meant")


def _overflows(v: float) -> bool:
    """Finite, but beyond float32 (where it would be inf)."""
    return FLOAT32_MAX < abs(v) < math.inf


def float32_overflow(e, ranges: dict[str, Interval]) -> Diagnostic | None:
    """E504 where a static expression, or a number or arithmetic inside it, is finite but beyond
    float32 for some parameter value in the ranges (None where it fits, or is not static)."""
    big = next((n for n in static_numbers(e) if _overflows(n.value)), None)
    if big is not None:
        return error("E504", f"{big.value:g} overflows float32", big.span, FLOAT32_HINT)
    parts = static_parts(e)
    if not parts or any(n not in ranges and n not in CONSTANTS for n in names_in(e)):
        return None
    try:
        found = counterexample(parts, ranges, lambda *vs: not any(_overflows(v) for v in vs),
                               lambda I: all(max(-I(x)[0], I(x)[1]) <= FLOAT32_MAX for x in parts))
    except NotStatic:
        return None
    if found is None:
        return None
    if isinstance(found, dict):
        where = next(x for x in parts if _overflows(evaluate(x, found)))
        message = f"this arithmetic reaches {evaluate(where, found):g}{at(found)}, which overflows float32"
        return error("E504", message, where.span, FLOAT32_HINT)
    return error("E504", f"this arithmetic may overflow float32{at(found)}", e.span, FLOAT32_HINT)


_FLIP = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}
MAX_FACTORS = 16  # products longer than this are not searched for repeated factors


def exact(op: str, a: float, b: float) -> float:
    """NumPy float64 arithmetic on two known values, as the generated code computes it."""
    with np.errstate(all="ignore"):
        return float(binop(op, np.float64(a), np.float64(b)))


def _constant(e) -> float | None:
    try:
        return evaluate(e)
    except NotStatic:
        return None


def at(found, exprs=()) -> str:
    """' with p = 0.5' for failing parameter values; the region where no proof was found."""
    if isinstance(found, Unproven):
        return f" (it could not be proven otherwise for {found})"
    return (" with " + ", ".join(f"{k} = {v:g}" for k, v in found.items())) if found else ""
