"""A checked spec: what `rewardlang.load` returns and `rewardlang.compile` consumes.

The checker turns declarations into these resolved records: names are bound, shapes and proven
intervals are known, and every family is reduced to one of four plain kinds. Expressions stay as
`rewardlang.ast` trees so that code generation and diagnostics keep their spans.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Union

from rewardlang.ast import Expr, Span

Shape = tuple[int, ...]
Interval = tuple[float, float]  # a proven [lo, hi], possibly infinite


@dataclass(frozen=True)
class EnvRef:
    kind: str  # "dmc" or "gym"
    args: tuple[str, ...]  # ("hopper", "hop") or ("HalfCheetah-v5",)
    span: Span


@dataclass(frozen=True)
class SignalDef:
    name: str
    expr: Expr  # over env sources: physics.*, data.*, info.*, action, obs, next_obs
    shape: Shape | None  # None when the env could not be bound
    span: Span
    range: Interval | None = None  # declared `in [lo, hi]`, as written (validate holds the env to it)
    interval: Interval = (-math.inf, math.inf)  # what the analysis assumes: the env's known range, narrowed by `range`


@dataclass(frozen=True)
class TermDef:
    name: str
    expr: Expr  # over signals, params, constants, other terms
    shape: Shape | None  # None when it reads a signal of unknown shape
    interval: Interval
    span: Span


@dataclass(frozen=True)
class ParamDef:
    """A global parameter `param k = 1.0 in [lo, hi]`: its nominal value and range."""

    name: str
    nominal: float
    low: float
    high: float
    span: Span


@dataclass(frozen=True)
class RewardParamDef:
    """A typed parameter of a reward, `h: real in [0.3, 0.7]`, with an optional default."""

    name: str
    low: float
    high: float
    default: float | None
    span: Span


@dataclass(frozen=True)
class Slot:
    """One coefficient slot of a reward's top-level combination: `coefficient * body` in a `sum`,
    `body ^ coefficient` in a `prod`. `perturb` multiplies each coefficient by its own Delta_i.

    Coefficients are constant expressions (`-0.1`, `1 / 3`); an argument without one (`effort`,
    `k * effort` with a param k) has coefficient 1 and is its own body. `interval` is the body's
    proven range.
    """

    coefficient: float
    body: Expr
    interval: Interval
    span: Span  # the whole argument


@dataclass(frozen=True)
class Combination:
    """The top level of a reward that is `sum(...)` or `prod(...)` of scalar arguments."""

    kind: str  # "sum" | "prod"
    slots: tuple[Slot, ...]


@dataclass(frozen=True)
class RewardDef:
    name: str
    params: tuple[RewardParamDef, ...]
    expr: Expr
    interval: Interval
    span: Span
    combination: Combination | None = None  # None unless the top level is sum/prod with slots


@dataclass(frozen=True)
class RewardInstance:
    """A reward with all its parameters bound, e.g. `stand_at(h=0.5)` or plain `hop`.

    `args` binds reward parameters *and* any global params the instance overrides (grid axes may
    name global params); unbound global params take their nominal value.
    """

    reward: str
    args: tuple[tuple[str, float], ...] = ()
    span: Span = field(default_factory=Span.unknown, compare=False)

    @property
    def label(self) -> str:
        """`stand_at(h=0.5)`: how members are named in diagnostics and summaries."""
        args = ", ".join(f"{k}={v:.4g}" for k, v in self.args)
        return f"{self.reward}({args})" if args else self.reward


@dataclass(frozen=True)
class PerturbFamily:
    """`perturb(R, dist, ...)`: every coefficient slot of R's top-level sum/prod times Delta_i."""

    reward: str
    dist: str  # "loguniform" or "lognormal"
    low: float  # loguniform support (ignored for lognormal)
    high: float
    sigma: float  # lognormal sigma (ignored for loguniform)
    stratified: bool
    size: int | None  # finite set drawn once per seed, or None for continuous


@dataclass(frozen=True)
class GridFamily:
    """`grid(R, p = a .. b step s, ...)`: the cartesian product of the axes, in declared order."""

    reward: str
    axes: tuple[tuple[str, tuple[float, ...]], ...]


@dataclass(frozen=True)
class SetFamily:
    members: tuple[RewardInstance, ...]


@dataclass(frozen=True)
class Distribution:
    kind: str  # "uniform" | "loguniform" | "normal" | "lognormal"
    args: tuple[float, ...]


@dataclass(frozen=True)
class SampleFamily:
    """`sample(R, p ~ dist, ...)`: continuous, each axis drawn independently."""

    reward: str
    axes: tuple[tuple[str, Distribution], ...]


FamilyKind = Union[PerturbFamily, GridFamily, SetFamily, SampleFamily]


@dataclass(frozen=True)
class FamilyDef:
    name: str
    kind: FamilyKind
    span: Span


@dataclass(frozen=True)
class Spec:
    """A parsed and checked `.rew` file. Dicts keep declaration order."""

    path: str
    source: str
    env: EnvRef | None
    signals: dict[str, SignalDef]
    terms: dict[str, TermDef]
    params: dict[str, ParamDef]
    rewards: dict[str, RewardDef]
    nominal: RewardInstance
    families: dict[str, FamilyDef]
    warnings: tuple = ()  # rewardlang.diagnostics.Diagnostic values
    nominal_custom: bool = False  # `nominal r custom`: not meant to equal the env's reward (validate)
