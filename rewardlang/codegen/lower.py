"""Lowered expressions: the small, hashable tree that analysis rewrites and code generation emits.

A node is a tuple `(tag, meta, *children)`. Leaves: `("num", x)`, `("str", s)`, `("sig", name)`,
`("psi", slot)`, `("stored", slot)`. Inner nodes: `("call", (fname, nargs, kwnames), *args,
*kwvalues)`, `("bin", op, left, right)`, `("neg", None, x)`, `("tuple", None, *items)`, `("vec",
None, *items)`, `("index", i, x)`, `("slice", (lo, hi, step), x)`. Terms are inlined, params are
replaced by numbers or psi slots, so equal tuples mean equal computations (used to dedupe `stored`).
Shapes are the trailing (per-transition) dims; leading batch dims are implicit everywhere.
"""

from __future__ import annotations

from typing import Callable

from rewardlang import ast
from rewardlang.builtins import BUILTINS, CONSTANTS, Builtin
from rewardlang.diagnostics import SpecError, error

LEAVES = ("num", "str", "sig", "psi", "stored")
__all__ = ["CONSTANTS", "bound", "lower", "Shapes", "render"]


def num(x: float) -> tuple:
    return ("num", float(x))


def children(node: tuple) -> tuple:
    return () if node[0] in LEAVES else node[2:]


def rebuild(node: tuple, kids) -> tuple:
    return node if node[0] in LEAVES else node[:2] + tuple(kids)


def call(fname: str, args=(), kwargs=()) -> tuple:
    kwargs = sorted(kwargs)
    return ("call", (fname, len(args), tuple(k for k, _ in kwargs)), *args,
            *(v for _, v in kwargs))


def call_parts(node: tuple) -> tuple[str, tuple, dict]:
    fname, nargs, kwnames = node[1]
    kids = node[2:]
    return fname, kids[:nargs], dict(zip(kwnames, kids[nargs:]))


def bound(node: tuple) -> tuple[Builtin, list[tuple]]:
    """A call's built-in and its argument nodes in parameter order, defaults filled in (a
    variadic built-in's arguments in call order)."""
    fname, args, kwargs = call_parts(node)
    builtin = BUILTINS[fname]
    if builtin.variadic:
        return builtin, list(args)
    named = dict(zip(builtin.params, args)) | kwargs
    return builtin, [named[p] if p in named else _constant_node(builtin.defaults[p])
                     for p in builtin.params]


def _constant_node(value) -> tuple:
    if isinstance(value, str):
        return ("str", value)
    if isinstance(value, tuple):
        return ("tuple", None, *(num(v) for v in value))
    return num(value)


def contains(node: tuple, tag: str) -> bool:
    stack, seen = [node], set()
    while stack:
        n = stack.pop()
        if n[0] == tag:
            return True
        if id(n) not in seen:
            seen.add(id(n))
            stack.extend(children(n))
    return False


def _fail(msg: str, span, code="E309") -> SpecError:
    return SpecError([error(code, msg, span)])


def lower(expr: ast.Expr, resolve: Callable[[ast.Name], tuple]) -> tuple:
    """An AST expression as a lowered node; `resolve` maps a declared name to its node."""
    if isinstance(expr, ast.Number):
        return num(expr.value)
    if isinstance(expr, ast.String):
        return ("str", expr.value)
    if isinstance(expr, ast.Name):
        return resolve(expr)
    if isinstance(expr, ast.UnaryOp):
        inner = lower(expr.operand, resolve)
        return inner if expr.op == "+" else ("neg", None, inner)
    if isinstance(expr, ast.BinOp):
        spine = [expr]
        while isinstance(spine[-1].left, ast.BinOp):
            spine.append(spine[-1].left)
        node = lower(spine[-1].left, resolve)
        for link in reversed(spine):  # a left-nested chain, innermost link first
            node = ("bin", link.op, node, lower(link.right, resolve))
        return node
    if isinstance(expr, (ast.Tuple, ast.Vector)):
        tag = "tuple" if isinstance(expr, ast.Tuple) else "vec"
        return (tag, None, *(lower(x, resolve) for x in expr.items))
    if isinstance(expr, ast.Call) and isinstance(expr.func, ast.Name):
        return call(expr.func.id, [lower(a, resolve) for a in expr.args],
                    [(k.name, lower(k.value, resolve)) for k in expr.kwargs])
    if isinstance(expr, ast.Index):
        value = lower(expr.value, resolve)
        if isinstance(expr.index, ast.Slice):
            bounds = tuple(None if b is None else _static_int(b)
                           for b in (expr.index.lower, expr.index.upper, expr.index.step))
            return ("slice", bounds, value)
        return ("index", _static_int(expr.index), value)
    raise _fail("this expression cannot be computed from signals", expr.span, "E206")


def _static_int(expr: ast.Expr) -> int:
    sign = 1
    while isinstance(expr, ast.UnaryOp):
        sign, expr = (-sign if expr.op == "-" else sign), expr.operand
    if isinstance(expr, ast.Number) and float(expr.value).is_integer():
        return sign * int(expr.value)
    raise _fail("an index must be an integer constant", expr.span, "E310")


def broadcast(a: tuple, b: tuple) -> tuple:
    if a == () or a == b:
        return b
    if b == ():
        return a
    raise ValueError(f"shapes {a} and {b} do not broadcast")


class Shapes:
    """Trailing shapes of lowered nodes, memoized."""

    def __init__(self, signal_shape: Callable[[str], tuple], stored_shape=lambda i: ()):
        self._signal, self._stored, self._memo = signal_shape, stored_shape, {}

    def __call__(self, node: tuple) -> tuple:
        if node not in self._memo:
            spine = [node]  # a chain of unary/binary links, innermost computed first
            while spine[-1][0] in ("bin", "neg") and spine[-1][2] not in self._memo:
                spine.append(spine[-1][2])
            for link in reversed(spine):
                self._memo[link] = self._compute(link)
        return self._memo[node]

    def _compute(self, node: tuple) -> tuple:
        tag = node[0]
        if tag == "sig":
            return tuple(self._signal(node[1]))
        if tag == "stored":
            return tuple(self._stored(node[1]))
        if tag in ("num", "str", "psi", "tuple"):
            return ()
        if tag == "neg":
            return self(node[2])
        if tag == "bin":
            return broadcast(self(node[2]), self(node[3]))
        if tag == "vec":
            return (len(node) - 2,)
        if tag == "index":
            return self(node[2])[1:]
        if tag == "slice":
            shape = self(node[2])
            return (len(range(*slice(*node[1]).indices(shape[0]))),) + shape[1:]
        builtin, args = bound(node)
        if builtin.shaped_by is not None:
            args = [a for p, a in zip(builtin.params, args) if p in builtin.shaped_by]
        return builtin.shape([self(a) for a in args], _broadcast_all)


def _broadcast_all(shapes) -> tuple:
    shape = ()
    for s in shapes:
        shape = broadcast(shape, s)
    return shape


def render(node: tuple, names: Callable[[tuple], str | None] = lambda n: None) -> str:
    """Readable text of a node; `names` may name whole sub-trees (terms, signals)."""
    named = names(node)
    if named is not None:
        return named
    tag = node[0]
    r = lambda n: render(n, names)  # noqa: E731
    if tag == "num":
        return f"{node[1]:g}"
    if tag == "str":
        return repr(node[1])
    if tag in ("sig",):
        return node[1]
    if tag in ("psi", "stored"):
        return f"{tag}[{node[1]}]"
    if tag == "neg":
        return f"-{r(node[2])}"
    if tag == "bin":  # a left-nested chain, innermost link first
        spine = [node]
        while spine[-1][2][0] == "bin" and names(spine[-1][2]) is None:
            spine.append(spine[-1][2])
        text = r(spine[-1][2])
        for link in reversed(spine):
            text = f"({text} {'^' if link[1] == '^+' else link[1]} {r(link[3])})"
        return text
    if tag == "tuple":
        return "(" + ", ".join(r(c) for c in node[2:]) + ")"
    if tag == "vec":
        return "[" + ", ".join(r(c) for c in node[2:]) + "]"
    if tag == "index":
        return f"{r(node[2])}[{node[1]}]"
    if tag == "slice":
        lo, hi, st = ("" if b is None else str(b) for b in node[1])
        return f"{r(node[2])}[{lo}:{hi}" + (f":{st}]" if st else "]")
    fname, args, kwargs = call_parts(node)
    parts = [r(a) for a in args] + [f"{k}={r(v)}" for k, v in kwargs.items()]
    return f"{fname}({', '.join(parts)})"
