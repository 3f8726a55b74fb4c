"""The typed syntax tree of a `.rew` file, and the one traversal every later stage uses.

Every node carries the `Span` of the source text it came from, so that any later stage (checks,
bindings, code generation) can point a diagnostic at the exact characters. Nodes are frozen
dataclasses: the tree is a value, safe to share and to hash.

`children` is the one place that knows which parts of an expression are expressions; `walk`
visits a tree through it (and only as deep as its caller wants), and `left_chain` unrolls the
left-nested chains of binary operators that evaluators fold without recursing once per link.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Iterator, Union


@dataclass(frozen=True)
class Span:
    """A half-open range of source text; lines and columns are 1-based, offsets 0-based."""

    file: str
    line: int
    col: int
    end_line: int
    end_col: int
    start: int
    end: int

    @staticmethod
    def unknown(file: str = "<unknown>") -> "Span":
        return Span(file, 1, 1, 1, 1, 0, 0)


def _span() -> Span:
    return field(default_factory=Span.unknown, compare=False, repr=False)


# --- expressions -----------------------------------------------------------------------------


@dataclass(frozen=True)
class Number:
    value: float
    span: Span = _span()


@dataclass(frozen=True)
class String:
    """A string literal: env ids, `sigmoid="linear"`, named indices like `xpos["torso"]`."""

    value: str
    span: Span = _span()


@dataclass(frozen=True)
class Name:
    """A reference to a signal, term, param, reward parameter, constant or built-in source."""

    id: str
    span: Span = _span()


@dataclass(frozen=True)
class Attribute:
    """`value.attr`, e.g. `physics.height` or `info.x_velocity`."""

    value: "Expr"
    attr: str
    span: Span = _span()


@dataclass(frozen=True)
class Keyword:
    name: str
    value: "Expr"
    span: Span = _span()


@dataclass(frozen=True)
class Call:
    """`func(args..., kw=value...)`; `func` is a Name for built-ins, an Attribute for sources."""

    func: "Expr"
    args: tuple["Expr", ...] = ()
    kwargs: tuple[Keyword, ...] = ()
    span: Span = _span()


@dataclass(frozen=True)
class Slice:
    lower: "Expr | None" = None
    upper: "Expr | None" = None
    step: "Expr | None" = None
    span: Span = _span()


@dataclass(frozen=True)
class Index:
    """`value[index]`, e.g. `data.qpos[0]` or `data.qvel[1:3]`."""

    value: "Expr"
    index: "Expr | Slice"
    span: Span = _span()


@dataclass(frozen=True)
class BinOp:
    """Arithmetic (`+ - * / ^`) and comparisons (`== != < <= > >=`)."""

    op: str
    left: "Expr"
    right: "Expr"
    span: Span = _span()


@dataclass(frozen=True)
class UnaryOp:
    op: str  # "-" or "+"
    operand: "Expr"
    span: Span = _span()


@dataclass(frozen=True)
class Tuple:
    """A parenthesized tuple, e.g. `bounds=(0.6, 2.0)`."""

    items: tuple["Expr", ...]
    span: Span = _span()


@dataclass(frozen=True)
class Vector:
    """A bracketed vector literal `[a, b, c]`."""

    items: tuple["Expr", ...]
    span: Span = _span()


Expr = Union[Number, String, Name, Attribute, Call, Index, BinOp, UnaryOp, Tuple, Vector]


# --- declarations ----------------------------------------------------------------------------
# What the parser produces for a whole file. Declared names keep their own span (`name_span`) so
# that "duplicate" and "unused" diagnostics point at the name, not the whole declaration.


@dataclass(frozen=True)
class EnvDecl:
    """`env dmc("hopper", "hop")`; the checker validates the call's shape."""

    target: Expr
    span: Span = _span()


@dataclass(frozen=True)
class SignalDecl:
    """`signal s = source` with an optional declared range `in [lo, hi]`."""

    name: str
    expr: Expr
    name_span: Span = _span()
    span: Span = _span()
    range: "Expr | None" = None


@dataclass(frozen=True)
class TermDecl:
    name: str
    expr: Expr
    name_span: Span = _span()
    span: Span = _span()


@dataclass(frozen=True)
class ParamDecl:
    """`param k = 1.0 in [lo, hi]`; `range` is normally a two-item Vector."""

    name: str
    value: Expr
    range: Expr
    name_span: Span = _span()
    span: Span = _span()


@dataclass(frozen=True)
class RewardParamDecl:
    """`h: real in [0.3, 0.7] = 0.5` inside a reward's parameter list."""

    name: str
    type: str
    range: Expr
    default: "Expr | None" = None
    type_span: Span = _span()
    span: Span = _span()


@dataclass(frozen=True)
class RewardDecl:
    name: str
    params: tuple[RewardParamDecl, ...]
    expr: Expr
    name_span: Span = _span()
    span: Span = _span()


@dataclass(frozen=True)
class NominalDecl:
    """`nominal hop` or `nominal stand_at(h=0.5)`; `nominal r custom`: a reward of the spec's own,
    meant to differ from the env's."""

    reward: Expr
    span: Span = _span()
    custom: bool = False


@dataclass(frozen=True)
class AxisRange:
    """`p = a .. b step s` inside `grid(...)`; `step` is None when left out (an error)."""

    name: str
    low: Expr
    high: Expr
    step: "Expr | None"
    span: Span = _span()


@dataclass(frozen=True)
class AxisList:
    """`p in [v1, v2, ...]` inside `grid(...)`."""

    name: str
    values: Expr
    span: Span = _span()


@dataclass(frozen=True)
class AxisSample:
    """`p ~ uniform(a, b)` inside `sample(...)`."""

    name: str
    dist: Expr
    span: Span = _span()


FamilyArg = Union[Expr, Keyword, AxisRange, AxisList, AxisSample]


@dataclass(frozen=True)
class FamilyDecl:
    """`family NAME = kind(args...)`; the checker reduces it to a `spec.FamilyKind`."""

    name: str
    kind: str
    args: tuple[FamilyArg, ...]
    name_span: Span = _span()
    kind_span: Span = _span()
    span: Span = _span()


Decl = Union[EnvDecl, SignalDecl, TermDecl, ParamDecl, RewardDecl, NominalDecl, FamilyDecl]


@dataclass(frozen=True)
class Module:
    """A whole `.rew` file: its declarations in source order."""

    decls: tuple[Decl, ...]
    span: Span = _span()


# --- traversal -------------------------------------------------------------------------------


def children(node) -> tuple:
    """The sub-expressions of an expression node, in source order. A call's callee is a
    function's name, not a value the expression reads: its children are its arguments (keyword
    arguments as `Keyword` nodes)."""
    if isinstance(node, BinOp):
        return (node.left, node.right)
    if isinstance(node, UnaryOp):
        return (node.operand,)
    if isinstance(node, Call):
        return (*node.args, *node.kwargs)
    if isinstance(node, (Tuple, Vector)):
        return node.items
    if isinstance(node, Index):
        return (node.value, node.index)
    if isinstance(node, Attribute):
        return (node.value,)
    if isinstance(node, Keyword):
        return (node.value,)
    if isinstance(node, Slice):
        return tuple(part for part in (node.lower, node.upper, node.step) if part is not None)
    return ()


def walk(node, into: Callable[[object], bool] | None = None, *, innermost_first: bool = False) -> Iterator:
    """Every node of the tree under `node` (itself included) in source order, each before its
    children, or after them with `innermost_first`. `into(n)` says whether to descend into n's
    children (default: always). Iterative, so a long chain does not exhaust Python's stack."""
    stack = [(node, False)]
    while stack:
        n, expanded = stack.pop()
        if expanded:
            yield n
            continue
        if not innermost_first:
            yield n
        else:
            stack.append((n, True))
        if into is None or into(n):
            stack.extend((c, False) for c in reversed(children(n)))


def names(node) -> list[str]:
    """The names an expression reads, in order of first appearance (an env source such as
    `physics.height` reads none: its root names the source)."""
    inside = walk(node, into=lambda n: not isinstance(n, Attribute))
    return list(dict.fromkeys(n.id for n in inside if isinstance(n, Name)))


def left_chain(e: BinOp) -> tuple["Expr", list[BinOp]]:
    """A left-nested chain `((a op b) op c) op d` as its innermost left operand `a` and its links
    from the innermost outwards, the order they evaluate in: fold `v = f(a)`, then
    `v = link(v, f(link.right))` for each link."""
    links = [e]
    while isinstance(links[-1].left, BinOp):
        links.append(links[-1].left)
    return links[-1].left, links[::-1]
