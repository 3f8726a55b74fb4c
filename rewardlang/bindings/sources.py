"""Turning a signal's source expression into one flat closure over a live env.

Both env kinds share the same shape of problem: a signal is a small tree (`data.qpos[1:3]`,
`physics.height() - 1`) whose leaves are env sources. Each env module supplies a `resolve(expr)`
that turns one source (a Name, Attribute or Call it recognises) into a zero-argument getter; this
module handles everything around the sources (numbers, arithmetic, indexing) and checks shapes
against the live env, so that a bad index is a spec error with a span instead of a crash later.
The result is composed once, so reading a signal per env step walks no tree.
"""

from __future__ import annotations

import operator
from typing import Callable, Iterable

import numpy as np

from rewardlang import ast
from rewardlang.diagnostics import Diagnostic, SpecError, did_you_mean

Getter = Callable[[], np.ndarray]
Resolver = Callable[[ast.Expr], "Getter | None"]

E_UNKNOWN_ENV = "E801"
E_UNKNOWN_SOURCE = "E802"
E_BAD_INDEX = "E803"
E_BAD_CALL = "E804"
E_BAD_SIGNAL = "E805"

_ARITHMETIC = {"+": operator.add, "-": operator.sub, "*": operator.mul, "/": operator.truediv,
               "^": np.power}


def fail(code: str, message: str, span: ast.Span, hint: str | None = None) -> SpecError:
    """A one-diagnostic `SpecError` for the caller to raise."""
    return SpecError([Diagnostic(code, "error", message, span, hint)])


def choices_hint(name: str, options: Iterable[str], what: str) -> str:
    """A hint naming the closest option, else listing (a few of) the valid ones."""
    options = sorted(options)
    close = did_you_mean(name, options)
    if close:
        return close
    shown = ", ".join(options[:12]) + (", ..." if len(options) > 12 else "")
    return f"{what}: {shown}" if options else f"this env has no {what}"


def dotted(expr: ast.Expr) -> str:
    """The source text of a Name/Attribute chain (`physics.named.data`), for messages."""
    if isinstance(expr, ast.Name):
        return expr.id
    if isinstance(expr, ast.Attribute):
        return f"{dotted(expr.value)}.{expr.attr}"
    if isinstance(expr, ast.Call):
        return f"{dotted(expr.func)}(...)"
    if isinstance(expr, ast.Index):
        return f"{dotted(expr.value)}[...]"
    return "expression"


def constant(expr: ast.Expr) -> float | None:
    """The value of a literal number (possibly negated), else None."""
    if isinstance(expr, ast.Number):
        return expr.value
    if isinstance(expr, ast.UnaryOp) and isinstance(expr.operand, ast.Number):
        return -expr.operand.value if expr.op == "-" else expr.operand.value
    return None


def is_named_index(expr: ast.Index) -> bool:
    """`sensor["touch"]`: a lookup by name, which the env resolves."""
    return isinstance(expr.index, ast.String)


def compile_source(expr: ast.Expr, resolve: Resolver) -> tuple[Getter, tuple[int, ...]]:
    """Compile a signal expression to a getter returning a fresh float64 value, and its shape.

    Arrays with more than one axis (`data.cfrc_ext`) are flattened in C order, so every signal is
    a scalar (an immutable `np.float64`) or a vector (a copy, valid after the next physics step).
    """
    get = _compile(expr, resolve)
    probe = np.asarray(get(), dtype=np.float64)
    if probe.ndim == 0:
        return (lambda: np.float64(get())), ()
    if probe.ndim == 1:
        return (lambda: np.array(get(), dtype=np.float64)), probe.shape
    return (lambda: np.array(get(), dtype=np.float64).ravel()), (probe.size,)


def _compile(expr: ast.Expr, resolve: Resolver) -> Getter:
    number = constant(expr)
    if number is not None:
        value = np.float64(number)
        return lambda: value
    if isinstance(expr, ast.BinOp) and expr.op in _ARITHMETIC:
        op, left, right = _ARITHMETIC[expr.op], _compile(expr.left, resolve), _compile(expr.right, resolve)
        _check_broadcast(expr, left, right)
        return lambda: op(left(), right())
    if isinstance(expr, ast.UnaryOp):
        inner = _compile(expr.operand, resolve)
        return (lambda: -inner()) if expr.op == "-" else inner
    if isinstance(expr, ast.Index) and not is_named_index(expr):
        return _index(expr, _compile(expr.value, resolve))
    got = resolve(expr)
    if got is None:
        raise fail(E_BAD_SIGNAL, f"'{dotted(expr)}' is not an env source",
                   expr.span, "a signal reads env sources and may combine them with + - * / ^")
    return got


def _check_broadcast(expr: ast.BinOp, left: Getter, right: Getter) -> None:
    a, b = np.shape(left()), np.shape(right())
    try:
        np.broadcast_shapes(a, b)
    except ValueError:
        raise fail(E_BAD_SIGNAL, f"cannot combine shapes {a} and {b} with '{expr.op}'", expr.span,
                   "index the sources so that both sides have the same length") from None


def _index(expr: ast.Index, value: Getter) -> Getter:
    """`value[i]` or `value[a:b:c]` with literal integers, checked against the live array."""
    shape = np.shape(value())
    what = dotted(expr.value)
    if not shape:
        raise fail(E_BAD_INDEX, f"'{what}' is a scalar and cannot be indexed", expr.span)
    n = shape[0]
    key = _index_key(expr)
    if isinstance(key, int):
        if not -n <= key < n:
            raise fail(E_BAD_INDEX, f"index {key} is out of range", expr.span,
                       f"{what} has {n} entr{'y' if n == 1 else 'ies'} (valid indices 0..{n - 1})")
    elif len(range(n)[key]) == 0:
        raise fail(E_BAD_INDEX, "this slice selects nothing", expr.span, f"{what} has {n} entries")
    return lambda: value()[key]


def _index_key(expr: ast.Index) -> int | slice:
    index = expr.index
    if isinstance(index, ast.Slice):
        parts = [_integer(p, expr) if p is not None else None for p in (index.lower, index.upper, index.step)]
        if parts[2] == 0:
            raise fail(E_BAD_INDEX, "slice step cannot be zero", index.span)
        return slice(*parts)
    return _integer(index, expr)


def _integer(part: ast.Expr, expr: ast.Index) -> int:
    value = constant(part)
    if value is None or value != int(value):
        raise fail(E_BAD_INDEX, "a source index must be a literal integer", part.span,
                   f"e.g. {dotted(expr.value)}[0] or {dotted(expr.value)}[1:3]; joints and "
                   "sensors are selected by name with '.', e.g. qpos.rootz")
    return int(value)
