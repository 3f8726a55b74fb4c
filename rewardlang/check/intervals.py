"""Interval analysis: a proven [lo, hi] for every term and reward, and the domain errors it exposes.

Signals are unbounded unless the env says otherwise (actions lie within the action bounds); params
range over their declared ranges. `tolerance` lies in [0, 1], squares and `abs` are >= 0, `exp` > 0.
With these facts the checker proves that `sqrt`, `log` and non-integer powers only see values they
are defined on, and warns where a divisor can be zero.
"""

from __future__ import annotations

import math

from rewardlang import ast
from rewardlang.check.builtins import bind
from rewardlang.check.shapes import ShapeChecker
from rewardlang.check.static import NotStatic, evaluate
from rewardlang.diagnostics import Diagnostic, error, warning

Interval = tuple[float, float]
UNBOUNDED: Interval = (-math.inf, math.inf)
UNIT: Interval = (0.0, 1.0)


def fmt(iv: Interval) -> str:
    return f"[{iv[0]:g}, {iv[1]:g}]"


def _clean(lo: float, hi: float) -> Interval:
    return (-math.inf if math.isnan(lo) else lo, math.inf if math.isnan(hi) else hi)


def hull(*ivs: Interval) -> Interval:
    return (min(i[0] for i in ivs), max(i[1] for i in ivs))


def add(a: Interval, b: Interval) -> Interval:
    return _clean(a[0] + b[0], a[1] + b[1])


def neg(a: Interval) -> Interval:
    return (-a[1], -a[0])


def _times(x: float, y: float) -> float:
    return 0.0 if x == 0 or y == 0 else x * y


def mul(a: Interval, b: Interval) -> Interval:
    products = [_times(x, y) for x in a for y in b]
    return (min(products), max(products))


def contains_zero(a: Interval) -> bool:
    return a[0] <= 0 <= a[1]


def div(a: Interval, b: Interval) -> Interval:
    if contains_zero(b):
        return (0.0, 0.0) if a == (0.0, 0.0) else UNBOUNDED
    return mul(a, (1 / b[1], 1 / b[0]))


def _pow(x: float, e: float) -> float:
    try:
        return math.pow(x, e)
    except OverflowError:
        return math.inf
    except (ZeroDivisionError, ValueError):
        return math.inf if x == 0 else math.nan


def int_power(a: Interval, n: int) -> Interval:
    """a ^ n for an integer n >= 0."""
    if n == 0:
        return (1.0, 1.0)
    ends = (_pow(a[0], n), _pow(a[1], n))
    if n % 2 == 1:
        return ends
    if contains_zero(a):
        return (0.0, max(ends))
    return (min(ends), max(ends))


def real_power(a: Interval, e: Interval) -> Interval:
    """a ^ e for a >= 0 and any exponent range: x^e is monotone in each argument."""
    vals = [_pow(x, y) for x in a for y in e]
    vals = [v for v in vals if not math.isnan(v)] or [0.0, math.inf]
    return (min(vals), max(vals))


def scale_sum(a: Interval, n: int | None) -> Interval:
    """The sum of n elements each in a (n unknown: any n >= 1)."""
    if n is not None:
        return mul(a, (float(n), float(n)))
    return (a[0] if a[0] >= 0 else -math.inf, a[1] if a[1] <= 0 else math.inf)


def product_of(a: Interval, n: int | None) -> Interval:
    """The product of n elements each in a (n unknown: any n >= 1)."""
    if n is not None and n <= 64:
        out = a
        for _ in range(n - 1):
            out = mul(out, a)
        return out
    if a[0] >= 0:
        return (0.0 if a[0] < 1 else a[0], a[1] if a[1] <= 1 else math.inf)
    return UNBOUNDED


def _monotone(f, a: Interval) -> Interval:
    def safe(x):
        try:
            return f(x)
        except OverflowError:
            return math.inf
        except ValueError:
            return -math.inf

    return _clean(safe(a[0]), safe(a[1]))


class IntervalChecker:
    """Intervals of expressions in one scope; `names` maps each visible name to its interval."""

    def __init__(self, names: dict[str, Interval], shapes: ShapeChecker, out: list[Diagnostic]):
        self.names, self.shapes, self.out = names, shapes, out

    def interval(self, e) -> Interval:
        if isinstance(e, ast.Number):
            return (e.value, e.value)
        if isinstance(e, ast.Name):
            return self.names.get(e.id, UNBOUNDED)
        if isinstance(e, ast.UnaryOp):
            a = self.interval(e.operand)
            return neg(a) if e.op == "-" else a
        if isinstance(e, ast.BinOp):
            return self.binop(e)
        if isinstance(e, ast.Vector):
            return hull(*(self.interval(i) for i in e.items)) if e.items else (0.0, 0.0)
        if isinstance(e, ast.Index):
            return self.interval(e.value)
        if isinstance(e, ast.Call):
            return self.call(e)
        return UNBOUNDED

    def binop(self, e: ast.BinOp) -> Interval:
        if e.op == "^":
            return self.power(e)
        a, b = self.interval(e.left), self.interval(e.right)
        if e.op == "+":
            return add(a, b)
        if e.op == "-":
            return add(a, neg(b))
        if e.op == "*":
            return mul(a, b)
        if e.op == "/":
            if contains_zero(b):
                self.out.append(
                    warning(
                        "W501",
                        f"division by a value that can be zero (divisor in {fmt(b)})",
                        e.right.span,
                        "guard it, e.g. x / max(d, 1e-6)",
                    )
                )
            return div(a, b)
        return UNIT  # comparisons are 0 or 1

    def power(self, e: ast.BinOp) -> Interval:
        base, expo = self.interval(e.left), self.interval(e.right)
        n = _constant(e.right)
        if n is not None and math.isfinite(n) and n == int(n):
            if n >= 0:
                return int_power(base, int(n))
            if contains_zero(base):
                self.out.append(
                    warning(
                        "W501",
                        f"negative power of a value that can be zero (base in {fmt(base)})",
                        e.left.span,
                    )
                )
            return div((1.0, 1.0), int_power(base, int(-n)))
        if base[0] < 0:
            self.out.append(
                error(
                    "E503",
                    f"non-integer power of a value that can be negative (base in {fmt(base)})",
                    e.left.span,
                    "take abs(...) or clip(...) of the base first",
                )
            )
            return UNBOUNDED
        return real_power(base, expo)

    def call(self, e: ast.Call) -> Interval:
        fname = e.func.id
        args = bind(e, fname)
        if fname == "tolerance":
            self.interval(args["x"])
            return UNIT
        if fname in ("sum", "prod", "min", "max"):
            ivs = [self.interval(a) for a in e.args]
            if len(ivs) == 1:
                n = _size(self.shapes.shape(e.args[0]))
                if fname == "sum":
                    return scale_sum(ivs[0], n)
                if fname == "prod":
                    return product_of(ivs[0], n)
                return ivs[0]
            if fname == "sum":
                out = ivs[0]
                for iv in ivs[1:]:
                    out = add(out, iv)
                return out
            if fname == "prod":
                out = ivs[0]
                for iv in ivs[1:]:
                    out = mul(out, iv)
                return out
            pick = min if fname == "min" else max
            return (pick(i[0] for i in ivs), pick(i[1] for i in ivs))
        if fname == "clip":
            x, lo, hi = (self.interval(args[k]) for k in ("x", "lo", "hi"))
            m = (max(x[0], lo[0]), max(x[1], lo[1]))
            return (min(m[0], hi[0]), min(m[1], hi[1]))
        if fname == "where":
            self.interval(args["cond"])
            then_names, else_names = self.narrowed(args["cond"])
            return hull(
                IntervalChecker(then_names, self.shapes, self.out).interval(args["a"]),
                IntervalChecker(else_names, self.shapes, self.out).interval(args["b"]),
            )
        return self.unary(e, fname, self.interval(args["x"]), args["x"])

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

    def unary(self, e: ast.Call, fname: str, a: Interval, x) -> Interval:
        if fname == "abs":
            if a[0] >= 0:
                return a
            if a[1] <= 0:
                return neg(a)
            return (0.0, max(-a[0], a[1]))
        if fname == "sqrt":
            if a[0] < 0:
                self.out.append(
                    error(
                        "E501",
                        f"sqrt of a value that can be negative (argument in {fmt(a)})",
                        x.span,
                        "take abs(...) or clip(..., 0, inf) first",
                    )
                )
            return _monotone(math.sqrt, (max(a[0], 0.0), max(a[1], 0.0)))
        if fname == "log":
            if a[0] <= 0:
                self.out.append(
                    error(
                        "E502",
                        f"log of a value that can be zero or negative (argument in {fmt(a)})",
                        x.span,
                        "add a positive offset or clip it, e.g. log(clip(x, 1e-6, inf))",
                    )
                )
            return _monotone(lambda v: math.log(v) if v > 0 else -math.inf, a)
        if fname == "exp":
            return _monotone(math.exp, a)
        if fname == "tanh":
            return _monotone(math.tanh, a)
        if fname in ("cos", "sin"):
            return (-1.0, 1.0)
        if fname == "mean":
            return a
        n = _size(self.shapes.shape(x))  # norm
        top = _times(max(abs(a[0]), abs(a[1])), math.sqrt(n) if n is not None else math.inf)
        low = 0.0 if contains_zero(a) else _times(min(abs(a[0]), abs(a[1])), math.sqrt(n or 1))
        return (low, top)


_FLIP = {"<": ">", "<=": ">=", ">": "<", ">=": "<="}


def _constant(e) -> float | None:
    try:
        return evaluate(e)
    except NotStatic:
        return None


def _size(shape) -> int | None:
    return None if shape is None else math.prod(shape)
