"""The typed syntax tree of a `.rew` file.

Every node carries the `Span` of the source text it came from, so that any later stage (checks,
bindings, code generation) can point a diagnostic at the exact characters. Nodes are frozen
dataclasses: the tree is a value, safe to share and to hash.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union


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
    """`nominal hop` or `nominal stand_at(h=0.5)`."""

    reward: Expr
    span: Span = _span()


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
