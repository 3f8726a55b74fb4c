"""Evaluation of static expressions: numbers, constants and parameters combined arithmetically.

Ranges, defaults, grid values and `tolerance` options must be static. Parameters are evaluated at
given values, which lets the checker test a condition at every corner of the parameters' ranges.
"""

from __future__ import annotations

import itertools
import math

from rewardlang import ast
from rewardlang.check.builtins import CONSTANTS

_UNARY = {
    "abs": abs,
    "sqrt": math.sqrt,
    "exp": math.exp,
    "log": math.log,
    "cos": math.cos,
    "sin": math.sin,
    "tanh": math.tanh,
}
MAX_CORNER_PARAMS = 8


class NotStatic(Exception):
    """The expression reads something other than numbers, constants and the given parameters."""

    def __init__(self, node):
        self.node = node


def evaluate(e, values: dict[str, float] | None = None) -> float:
    """The value of a static expression; NaN where the arithmetic is undefined."""
    values = values or {}
    try:
        return float(_eval(e, values))
    except (ArithmeticError, ValueError, TypeError):
        return math.nan


def _eval(e, values):
    if isinstance(e, ast.Number):
        return e.value
    if isinstance(e, ast.Name):
        if e.id in values:
            return values[e.id]
        if e.id in CONSTANTS:
            return CONSTANTS[e.id]
        raise NotStatic(e)
    if isinstance(e, ast.UnaryOp):
        v = _eval(e.operand, values)
        return -v if e.op == "-" else v
    if isinstance(e, ast.BinOp):
        a, b = _eval(e.left, values), _eval(e.right, values)
        return _binop(e.op, a, b)
    if isinstance(e, ast.Call) and isinstance(e.func, ast.Name) and not e.kwargs:
        args = [_eval(a, values) for a in e.args]
        if e.func.id in _UNARY and len(args) == 1:
            return _UNARY[e.func.id](args[0])
        if e.func.id in ("min", "max") and len(args) >= 2:
            return (min if e.func.id == "min" else max)(args)
        if e.func.id == "clip" and len(args) == 3:
            return min(max(args[0], args[1]), args[2])
    raise NotStatic(e)


def _binop(op, a, b):
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "/":
        return a / b
    if op == "^":
        return a**b
    return float({"==": a == b, "!=": a != b, "<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op])


def names_in(e) -> list[str]:
    """Names an expression reads, in order of first appearance."""
    found, stack = [], [e]
    while stack:
        node = stack.pop()
        if isinstance(node, ast.Name):
            if node.id not in found:
                found.append(node.id)
        elif isinstance(node, ast.UnaryOp):
            stack.append(node.operand)
        elif isinstance(node, ast.BinOp):
            stack.extend((node.right, node.left))
        elif isinstance(node, ast.Call):
            stack.extend(reversed(node.args))
            stack.extend(kw.value for kw in node.kwargs)
        elif isinstance(node, (ast.Tuple, ast.Vector)):
            stack.extend(reversed(node.items))
        elif isinstance(node, ast.Index):
            stack.extend((node.index, node.value))
        elif isinstance(node, ast.Slice):
            stack.extend(p for p in (node.step, node.upper, node.lower) if p is not None)
    return found


def corners(ranges: dict[str, tuple[float, float]], exprs) -> list[dict[str, float]]:
    """Every corner of the ranges of the parameters the expressions read (capped in number)."""
    names = []
    for e in exprs:
        names += [n for n in names_in(e) if n in ranges and n not in names]
    names = names[:MAX_CORNER_PARAMS]
    choices = [sorted({ranges[n][0], ranges[n][1]}) for n in names]
    return [dict(zip(names, combo)) for combo in itertools.product(*choices)]

