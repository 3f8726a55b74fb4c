"""Lowered expressions: the small, hashable tree that analysis rewrites and code generation emits.

A node is a tuple `(tag, meta, *children)`, read through its named fields (`tag`, `meta`,
`children`, `left`, `right`, `operand`) and never by position outside them. Leaves: `("num", x)`, `("str", s)`, `("sig", name)`,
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
from rewardlang.codegen.nodes import children, left, meta, operand, right, tag
from rewardlang.diagnostics import SpecError, error

__all__ = ["CONSTANTS", "bound", "lower", "Shapes", "render"]


def num(x: float) -> tuple:
    return ("num", float(x))


def call(fname: str, args=(), kwargs=()) -> tuple:
    kwargs = sorted(kwargs)
    return ("call", (fname, len(args), tuple(k for k, _ in kwargs)), *args,
            *(v for _, v in kwargs))


def call_parts(node: tuple) -> tuple[str, tuple, dict]:
    fname, nargs, kwnames = meta(node)
    kids = children(node)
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


def contains(node: tuple, kind: str) -> bool:
    stack, seen = [node], set()
    while stack:
        n = stack.pop()
        if tag(n) == kind:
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
        first, links = ast.left_chain(expr)
        node = lower(first, resolve)
        for link in links:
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
            while tag(spine[-1]) in ("bin", "neg") and children(spine[-1])[0] not in self._memo:
                spine.append(children(spine[-1])[0])
            for link in reversed(spine):
                self._memo[link] = self._compute(link)
        return self._memo[node]

    def _compute(self, node: tuple) -> tuple:
        kind = tag(node)
        if kind == "sig":
            return tuple(self._signal(meta(node)))
        if kind == "stored":
            return tuple(self._stored(meta(node)))
        if kind in ("num", "str", "psi", "tuple"):
            return ()
        if kind == "neg":
            return self(operand(node))
        if kind == "bin":
            return broadcast(self(left(node)), self(right(node)))
        if kind == "vec":
            return (len(children(node)),)
        if kind == "index":
            return self(operand(node))[1:]
        if kind == "slice":
            shape = self(operand(node))
            return (len(range(*slice(*meta(node)).indices(shape[0]))),) + shape[1:]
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
    kind = tag(node)
    r = lambda n: render(n, names)  # noqa: E731
    if kind == "num":
        return f"{meta(node):g}"
    if kind == "str":
        return repr(meta(node))
    if kind == "sig":
        return meta(node)
    if kind in ("psi", "stored"):
        return f"{kind}[{meta(node)}]"
    if kind == "neg":
        return f"-{r(operand(node))}"
    if kind == "bin":  # a left-nested chain, innermost link first
        spine = [node]
        while tag(left(spine[-1])) == "bin" and names(left(spine[-1])) is None:
            spine.append(left(spine[-1]))
        text = r(left(spine[-1]))
        for link in reversed(spine):
            text = f"({text} {'^' if meta(link) == '^+' else meta(link)} {r(right(link))})"
        return text
    if kind == "tuple":
        return "(" + ", ".join(r(c) for c in children(node)) + ")"
    if kind == "vec":
        return "[" + ", ".join(r(c) for c in children(node)) + "]"
    if kind == "index":
        return f"{r(operand(node))}[{meta(node)}]"
    if kind == "slice":
        lo, hi, st = ("" if b is None else str(b) for b in meta(node))
        return f"{r(operand(node))}[{lo}:{hi}" + (f":{st}]" if st else "]")
    fname, args, kwargs = call_parts(node)
    parts = [r(a) for a in args] + [f"{k}={r(v)}" for k, v in kwargs.items()]
    return f"{fname}({', '.join(parts)})"
