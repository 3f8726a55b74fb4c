"""Types and shapes: scalars and arrays, broadcasting, reductions, indexing; a reward is a scalar.

A shape is a tuple (`()` for a scalar) or None when it cannot be known (a signal of an env that
could not be bound). Elementwise operations follow NumPy broadcasting; `sum`, `prod`, `min` and
`max` of one argument reduce it to a scalar, of several combine them elementwise.
"""

from __future__ import annotations

import math

import numpy as np

from rewardlang import ast
from rewardlang.builtins import BUILTINS
from rewardlang.check.builtins import bind
from rewardlang.check.static import NotStatic, evaluate
from rewardlang.check.tolerance import check_tolerance
from rewardlang.diagnostics import Diagnostic, error

Shape = tuple[int, ...] | None


class ShapeChecker:
    """Shapes of expressions in one scope; `names` maps each visible name to its shape."""

    def __init__(
        self, names: dict[str, Shape], ranges: dict[str, tuple[float, float]], out: list[Diagnostic]
    ):
        self.names, self.ranges, self.out = names, ranges, out

    def shape(self, e) -> Shape:
        if isinstance(e, ast.Number):
            return ()
        if isinstance(e, ast.Name):
            return self.names.get(e.id, ())
        if isinstance(e, ast.String):
            self.out.append(error("E309", "a string is not a number", e.span))
            return ()
        if isinstance(e, ast.Tuple):
            self.out.append(
                error(
                    "E309", "a tuple is only allowed as tolerance bounds", e.span, "use [a, b] for a vector"
                )
            )
            return ()
        if isinstance(e, ast.Vector):
            return self.vector(e)
        if isinstance(e, ast.UnaryOp):
            return self.shape(e.operand)
        if isinstance(e, ast.BinOp):
            first, links = ast.left_chain(e)
            shape = self.shape(first)
            for link in links:
                shape = self.combine([shape, self.shape(link.right)], link)
            return shape
        if isinstance(e, ast.Index):
            return self.index(e)
        if isinstance(e, ast.Call):
            return self.call(e)
        self.out.append(error("E206", "env sources can only be read in a signal declaration", e.span))
        return ()

    def combine(self, shapes: list[Shape], where) -> Shape:
        """The elementwise combination of shapes (NumPy broadcasting), or an error at `where`."""
        if any(s is None for s in shapes):
            return None
        try:
            return tuple(np.broadcast_shapes(*shapes))
        except ValueError:
            described = " and ".join(_describe(s) for s in shapes)
            self.out.append(
                error(
                    "E301",
                    f"shapes do not broadcast: {described}",
                    where.span,
                    "elementwise operations need equal shapes, or a scalar on one side",
                )
            )
            return None

    def vector(self, e: ast.Vector) -> Shape:
        if not e.items:
            self.out.append(error("E309", "an empty vector", e.span))
            return (0,)
        for item in e.items:
            s = self.shape(item)
            if s:
                self.out.append(error("E301", f"vector items must be scalars, not {_describe(s)}", item.span))
        return (len(e.items),)

    def call(self, e: ast.Call) -> Shape:
        builtin = BUILTINS[e.func.id]
        args = bind(e, e.func.id)
        if e.func.id == "tolerance":
            self.out.extend(check_tolerance(e, args, self.ranges))
        if builtin.variadic:
            exprs = list(e.args)
        else:
            exprs = [args[p] for p in builtin.shaped_by or builtin.params]
        return builtin.shape([self.shape(x) for x in exprs], lambda shapes: self.combine(shapes, e))

    def index(self, e: ast.Index) -> Shape:
        base = self.shape(e.value)
        if base is None:
            return None
        if base == ():
            self.out.append(error("E310", "a scalar cannot be indexed", e.span))
            return ()
        n = base[0]
        if isinstance(e.index, ast.Slice):
            parts = [
                self.integer(p) if p is not None else None
                for p in (e.index.lower, e.index.upper, e.index.step)
            ]
            if parts[2] == 0:
                self.out.append(error("E310", "slice step cannot be zero", e.index.step.span))
                return None
            length = len(range(*slice(*parts).indices(n)))
            if length == 0:
                self.out.append(error("E310", f"empty slice of an axis of length {n}", e.index.span))
            return (length,) + base[1:]
        i = self.integer(e.index)
        if i is not None and not -n <= i < n:
            self.out.append(error("E310", f"index {i} is out of range for length {n}", e.index.span))
        return base[1:]

    def integer(self, e) -> int | None:
        try:
            value = evaluate(e) if not isinstance(e, (ast.String, ast.Tuple, ast.Vector)) else math.nan
        except NotStatic:
            value = math.nan
        if not math.isfinite(value) or value != int(value):
            self.out.append(error("E310", "an index must be a constant integer", e.span))
            return None
        return int(value)


def _describe(s: Shape) -> str:
    if s is None:
        return "unknown"
    return "a scalar" if s == () else f"shape {s}"


def check_reward_scalar(name: str, expr, checker: ShapeChecker, out: list[Diagnostic]) -> None:
    """A reward is a scalar, and so is each summand or factor of its top-level `sum` or `prod`:
    those are the slots `perturb` scales, and a vector there would be reduced silently."""
    shape = checker.shape(expr)
    if shape not in ((), None):
        out.append(
            error(
                "E302",
                f"reward '{name}' has {_describe(shape)}; a reward must be a scalar",
                expr.span,
                "reduce it with sum(...), mean(...) or norm(...)",
            )
        )
        return
    if not (isinstance(expr, ast.Call) and isinstance(expr.func, ast.Name)
            and expr.func.id in ("sum", "prod")):
        return
    quiet = ShapeChecker(checker.names, checker.ranges, [])
    what = "summand" if expr.func.id == "sum" else "factor"
    for arg in expr.args:
        s = quiet.shape(arg)
        if s not in ((), None):
            out.append(
                error(
                    "E302",
                    f"this {what} of reward '{name}' has {_describe(s)}; each {what} of a reward's "
                    f"top-level {expr.func.id}(...) must be a scalar",
                    arg.span,
                    "reduce the vector first with sum(...), mean(...) or norm(...), "
                    "e.g. in its own term",
                )
            )
