"""Evaluation of static expressions: numbers, constants and parameters combined arithmetically.

Ranges, defaults, grid values and `tolerance` options must be static. Parameters are evaluated at
given values, which lets the checker test a condition at chosen points of the parameters' ranges.
Values follow NumPy float64 arithmetic, as the generated code computes them: `1 / 0` is inf,
`inf - inf` is nan, `10 ^ 400` overflows to inf.
"""

from __future__ import annotations

import itertools
import math

import numpy as np

from rewardlang import ast
from rewardlang.builtins import BUILTINS, CONSTANTS

MAX_CORNER_PARAMS = 8


class NotStatic(Exception):
    """The expression reads something other than numbers, constants and the given parameters."""

    def __init__(self, node):
        self.node = node


def evaluate(e, values: dict[str, float] | None = None) -> float:
    """The value of a static expression (nan where the arithmetic is undefined)."""
    with np.errstate(all="ignore"):
        return float(_eval(e, values or {}, None))


def first_nonfinite(e, values: dict[str, float] | None = None):
    """(node, value, operands) of the innermost sub-expression that turns finite operands into
    inf or nan (or numbers into nan), or None; the value of `e` must be static."""
    found = []
    with np.errstate(all="ignore"):
        _eval(e, values or {}, found)
    return found[0] if found else None


def _eval(e, values, found):
    if isinstance(e, ast.Number):
        return np.float64(e.value)
    if isinstance(e, ast.Name):
        if e.id in values:
            return np.float64(values[e.id])
        if e.id in CONSTANTS:
            return np.float64(CONSTANTS[e.id])
        raise NotStatic(e)
    if isinstance(e, ast.UnaryOp):
        v = _eval(e.operand, values, found)
        return -v if e.op == "-" else v
    if isinstance(e, ast.BinOp):
        first, links = ast.left_chain(e)
        v = _eval(first, values, found)
        for link in links:
            b = _eval(link.right, values, found)
            v = _note(link, (v, b), binop(link.op, v, b), found)
        return v
    if isinstance(e, ast.Call) and isinstance(e.func, ast.Name) and not e.kwargs:
        builtin = BUILTINS.get(e.func.id)
        if builtin is not None and builtin.static is not None and (
                builtin.variadic or len(e.args) == len(builtin.params)):
            args = [_eval(a, values, found) for a in e.args]
            return _note(e, args, np.float64(builtin.static(*args)), found)
    raise NotStatic(e)


def nonfinite_error(node, value: float, operands=(), what: str = "this arithmetic"):
    """(code, message, hint) for arithmetic on `operands` that made a value nan or infinite."""
    divisor = operands[1] if len(operands) == 2 else None
    if isinstance(node, ast.BinOp) and (node.op == "/" and (divisor == 0 or _is_zero(node.right)) or (
            node.op in ("/", "^") and math.isinf(value) and (node.op == "/" or _is_zero(node.left)))):
        return "E505", f"{what} divides by zero", "a divisor (or the base of a negative power) must not be 0"
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id in BUILTINS:
        name, domain = node.func.id, BUILTINS[node.func.id].domain
        if domain is not None and (math.isnan(value) or value == -math.inf):
            return domain.code, f"{what} takes {name}() of a value outside its domain", domain.hint
        if math.isnan(value):
            return "E504", f"{what} is undefined (nan)", f"{name}() has no value at an infinite argument"
    if math.isnan(value):
        return "E504", f"{what} is undefined (nan)", "inf - inf, 0 * inf and inf / inf have no value"
    return "E504", f"{what} overflows to {value:g}", ("the reward is computed in float32, whose largest "
                                                      "finite value is about 3.4e38")


def _is_zero(e) -> bool:
    try:
        return evaluate(e) == 0
    except NotStatic:
        return False


def _note(node, operands, value, found):
    """Record the first place where the arithmetic itself makes a value non-finite."""
    if found is not None and not found and not math.isfinite(value):
        if math.isnan(value) and not any(math.isnan(o) for o in operands):
            found.append((node, float(value), [float(o) for o in operands]))
        elif math.isinf(value) and all(math.isfinite(o) for o in operands):
            found.append((node, float(value), [float(o) for o in operands]))
    return value


def binop(op, a, b):
    if op == "+":
        return a + b
    if op == "-":
        return a - b
    if op == "*":
        return a * b
    if op == "/":
        return a / b
    if op == "^":
        return np.power(a, b)
    return np.float64({"==": a == b, "!=": a != b, "<": a < b, "<=": a <= b, ">": a > b, ">=": a >= b}[op])


def names_in(e) -> list[str]:
    """Names an expression reads, in order of first appearance."""
    return ast.names(e)


_ARITHMETIC = (ast.UnaryOp, ast.BinOp, ast.Call)


def static_parts(e) -> list:
    """The arithmetic and calls inside an expression, innermost first (each before the node
    that uses it); neither their keyword arguments nor indexing, tuples or vectors are entered."""
    inside = ast.walk(e, into=lambda n: isinstance(n, _ARITHMETIC), innermost_first=True)
    return [n for n in inside if isinstance(n, _ARITHMETIC)]


def static_numbers(e) -> list:
    """The number literals of an expression (not inside strings, tuples or vectors)."""
    return [n for n in ast.walk(e, into=lambda n: isinstance(n, _ARITHMETIC)) if isinstance(n, ast.Number)]


def corners(ranges: dict[str, tuple[float, float]], exprs) -> list[dict[str, float]]:
    """Every corner of the ranges of the parameters the expressions read (capped in number)."""
    names = []
    for e in exprs:
        names += [n for n in names_in(e) if n in ranges and n not in names]
    names = names[:MAX_CORNER_PARAMS]
    choices = [sorted({ranges[n][0], ranges[n][1]}) for n in names]
    return [dict(zip(names, combo)) for combo in itertools.product(*choices)]


def affine(e, params) -> bool:
    """Whether a static expression is affine in the named parameters (finite coefficients), so
    that its extremes over a box of parameter values lie at the box's corners."""
    stack = [e]
    while stack:
        node = stack.pop()
        if not any(n in params for n in names_in(node)):
            continue  # a constant
        if isinstance(node, ast.Name):
            continue
        if isinstance(node, ast.UnaryOp):
            stack.append(node.operand)
        elif isinstance(node, ast.BinOp) and node.op in ("+", "-"):
            stack.extend((node.left, node.right))
        elif isinstance(node, ast.BinOp) and node.op in ("*", "/"):
            sides = (node.right,) if node.op == "/" else (node.left, node.right)
            const = next((s for s in sides if not any(n in params for n in names_in(s))), None)
            if const is None:
                return False
            c = evaluate(const)
            if not math.isfinite(c) or (node.op == "/" and c == 0):
                return False
            stack.append(node.left if const is node.right else node.right)
        else:
            return False
    return True
