"""Turning a signal's source expression into one flat closure over a live env.

Both env kinds share the same shape of problem: a signal is a small tree (`data.qpos[1:3]`,
`physics.height() - 1`) whose leaves are env sources. Each env module supplies a `resolve(expr)`
that turns one source (a Name, Attribute or Call it recognises) into a zero-argument getter; this
module handles everything around the sources (numbers, arithmetic, indexing) and checks shapes
against the live env, so that a bad index is a spec error with a span instead of a crash later.
The result is composed once, so reading a signal per env step walks no tree. Where a resolver
knows the range of a source's values (a rotation-matrix entry, a bounded action), it returns a
`Known`; the ranges go through the same arithmetic and indexing, per element, for the checker.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Callable, Iterable, NamedTuple

import numpy as np

from rewardlang import ast
from rewardlang.diagnostics import Diagnostic, SpecError, did_you_mean

Getter = Callable[[], np.ndarray]
Resolver = Callable[[ast.Expr], "Getter | Known | None"]

E_UNKNOWN_ENV = "E801"
E_UNKNOWN_SOURCE = "E802"
E_BAD_INDEX = "E803"
E_BAD_CALL = "E804"
E_BAD_SIGNAL = "E805"
E_ENV_UNAVAILABLE = "E808"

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


def root_of(expr: ast.Expr) -> ast.Name | None:
    """The name a source chain starts with: `physics` in `physics.named.data.xpos["torso"]`."""
    while isinstance(expr, (ast.Attribute, ast.Call, ast.Index)):
        expr = expr.func if isinstance(expr, ast.Call) else expr.value
    return expr if isinstance(expr, ast.Name) else None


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


@dataclass(frozen=True)
class Known:
    """A source whose values the env guarantees to lie within [low, high] (per element, or one
    bound for all): what a resolver returns instead of a bare getter when it knows a range."""

    get: Getter
    low: np.ndarray | float = -np.inf
    high: np.ndarray | float = np.inf


@dataclass(frozen=True)
class Compiled:
    get: Getter  # a fresh float64 value per call: a scalar or a flat vector
    shape: tuple[int, ...]
    low: np.ndarray  # per element of `shape`: the range the env guarantees (-inf/inf: none)
    high: np.ndarray


class _Node(NamedTuple):
    get: Getter
    probe: np.ndarray  # the value on the probe env, to check shapes against
    low: np.ndarray
    high: np.ndarray


def compile_source(expr: ast.Expr, resolve: Resolver) -> Compiled:
    """Compile a signal expression to a getter returning a fresh float64 value, its shape and range.

    Arrays with more than one axis (`data.cfrc_ext`) are flattened in C order, so every signal is
    a scalar (an immutable `np.float64`) or a vector (a copy, valid after the next physics step).
    """
    node = _compile(expr, resolve)
    get, probe = node.get, node.probe
    low, high = (np.broadcast_to(b, probe.shape).ravel() for b in (node.low, node.high))
    if probe.ndim == 0:
        return Compiled(lambda: np.float64(get()), (), low.reshape(()), high.reshape(()))
    if probe.ndim == 1:
        return Compiled(lambda: np.array(get(), dtype=np.float64), probe.shape, low, high)
    return Compiled(lambda: np.array(get(), dtype=np.float64).ravel(), (probe.size,), low, high)


def _compile(expr: ast.Expr, resolve: Resolver) -> _Node:
    number = constant(expr)
    if number is not None:
        value = np.float64(number)
        return _Node(lambda: value, value, value, value)
    if isinstance(expr, ast.BinOp) and expr.op in _ARITHMETIC:
        left, right = _compile(expr.left, resolve), _compile(expr.right, resolve)
        _check_broadcast(expr, left.probe, right.probe)
        op, a, b = _ARITHMETIC[expr.op], left.get, right.get
        get = lambda: op(a(), b())  # noqa: E731
        with np.errstate(all="ignore"):
            return _Node(get, np.asarray(get(), dtype=np.float64), *_bounds(expr.op, left, right))
    if isinstance(expr, ast.UnaryOp):
        inner = _compile(expr.operand, resolve)
        if expr.op != "-":
            return inner
        get = inner.get
        return _Node(lambda: -get(), -inner.probe, -inner.high, -inner.low)
    got = resolve(expr)
    if got is None and isinstance(expr, ast.Index) and not is_named_index(expr):
        return _index(expr, _compile(expr.value, resolve))
    if got is None:
        raise fail(E_BAD_SIGNAL, f"'{dotted(expr)}' is not an env source",
                   expr.span, "a signal reads env sources and may combine them with + - * / ^")
    known = got if isinstance(got, Known) else Known(got)
    probe = _numeric(expr, known.get)
    return _Node(known.get, probe, np.asarray(known.low, np.float64), np.asarray(known.high, np.float64))


def _numeric(expr: ast.Expr, get: Getter) -> np.ndarray:
    """The source's value on the probe env; SpecError if reading it fails or gives no numbers."""
    try:
        value = np.asarray(get())
    except Exception as err:  # a method called with arguments it cannot use, a failing read
        code = E_BAD_CALL if isinstance(expr, ast.Call) else E_BAD_SIGNAL
        raise fail(code, f"reading '{dotted(expr)}' failed: {type(err).__name__}: {err}", expr.span) from None
    if value.dtype.kind not in "biuf":
        raise fail(E_BAD_SIGNAL, f"'{dotted(expr)}' does not give numbers (it gives {_kind(value)})", expr.span,
                   "a signal reads numeric sources")
    return value.astype(np.float64)


def _kind(value: np.ndarray) -> str:
    if value.dtype == object and value.ndim == 0:
        return f"a {type(value.item()).__name__}"
    return f"an array of {value.dtype}"


def _bounds(op: str, a: _Node, b: _Node) -> tuple[np.ndarray, np.ndarray]:
    """Interval arithmetic per element; `^` (and `/` by a range holding 0) is left unbounded."""
    if op == "+":
        return a.low + b.low, a.high + b.high
    if op == "-":
        return a.low - b.high, a.high - b.low
    if op == "/" and (np.all(b.low > 0) or np.all(b.high < 0)):
        b = b._replace(low=1 / b.high, high=1 / b.low)
        op = "*"
    if op == "*":
        ends = [np.where((x == 0) | (y == 0), 0.0, x * y) for x in (a.low, a.high) for y in (b.low, b.high)]
        return np.minimum.reduce(ends), np.maximum.reduce(ends)
    shape = np.broadcast_shapes(a.probe.shape, b.probe.shape)
    return np.full(shape, -np.inf), np.full(shape, np.inf)


def _check_broadcast(expr: ast.BinOp, a: np.ndarray, b: np.ndarray) -> None:
    try:
        np.broadcast_shapes(a.shape, b.shape)
    except ValueError:
        raise fail(E_BAD_SIGNAL, f"cannot combine shapes {a.shape} and {b.shape} with '{expr.op}'", expr.span,
                   "index the sources so that both sides have the same length") from None


def _index(expr: ast.Index, node: _Node) -> _Node:
    """`value[i]` or `value[a:b:c]` with literal integers, checked against the live array."""
    shape = node.probe.shape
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
    value = node.get
    low, high = (np.broadcast_to(b, shape)[key] for b in (node.low, node.high))
    return _Node(lambda: value()[key], node.probe[key], low, high)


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
