"""Families: each `family NAME = kind(...)` reduced to a `spec.FamilyKind`, with its checks.

The checks here are about the family as a set of rewards: its reward exists and can be varied the
way the kind says, its axes name real parameters with values inside their ranges, its distribution
is well formed, and the nominal reward lies inside its support.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from rewardlang import ast
from rewardlang.check.declarations import constant, inside, instance
from rewardlang.check.intervals import FLOAT32_MAX, fmt, range_hint
from rewardlang.check.scope import Scope
from rewardlang.check.static import NotStatic, evaluate, names_in
from rewardlang.diagnostics import Diagnostic, did_you_mean, error, warning
from rewardlang.spec import (
    Combination,
    Distribution,
    FamilyDef,
    GridFamily,
    ParamDef,
    PerturbFamily,
    RewardDef,
    RewardInstance,
    SampleFamily,
    SetFamily,
    Slot,
)

KINDS = ("perturb", "grid", "set", "sample")
MAX_GRID = 100_000
SAMPLE_DISTS = {"uniform": 2, "loguniform": 2, "normal": 2, "lognormal": 2}


def slots(expr, interval_of, shape_of) -> Combination | None:
    """The coefficient slots of a reward whose top level is `sum(...)` or `prod(...)`.

    A single argument must be a scalar: `sum(v)` of a vector is a reduction, not a combination.
    """
    if not (
        isinstance(expr, ast.Call) and isinstance(expr.func, ast.Name) and expr.func.id in ("sum", "prod")
    ):
        return None
    if not expr.args or (len(expr.args) == 1 and shape_of(expr.args[0]) != ()):
        return None
    split = _weighted if expr.func.id == "sum" else _powered
    out = []
    for arg in expr.args:
        coefficient, body = split(arg)
        out.append(Slot(coefficient, body, interval_of(body), arg.span))
    return Combination(expr.func.id, tuple(out))


def _weighted(arg) -> tuple[float, ast.Expr]:
    """`w * t`, `t * w`, `t / w`, `-t`: a constant weight w (numbers and constants only)."""
    if isinstance(arg, ast.UnaryOp) and arg.op == "-" and _coefficient(arg) is None:
        w, body = _weighted(arg.operand)
        return -w, body
    if isinstance(arg, ast.BinOp) and arg.op == "*":
        for c, body in ((arg.left, arg.right), (arg.right, arg.left)):
            w = _coefficient(c)
            if w is not None:
                return w, body
    if isinstance(arg, ast.BinOp) and arg.op == "/":
        w = _coefficient(arg.right)
        if w:
            return 1.0 / w, arg.left
    return 1.0, arg


def _powered(arg) -> tuple[float, ast.Expr]:
    """`t ^ e` with a constant exponent e."""
    if isinstance(arg, ast.BinOp) and arg.op == "^":
        e = _coefficient(arg.right)
        if e is not None:
            return e, arg.left
    return 1.0, arg


def _coefficient(e) -> float | None:
    """The value of a finite constant expression (`2`, `-0.1`, `1 / 3`); None if it reads a name."""
    if isinstance(e, (ast.String, ast.Tuple, ast.Vector)):
        return None
    try:
        value = evaluate(e)
    except NotStatic:
        return None
    return value if math.isfinite(value) else None


@dataclass
class FamilyContext:
    scope: Scope
    rewards: dict[str, RewardDef]
    params: dict[str, ParamDef]
    nominal: RewardInstance | None
    out: list[Diagnostic]
    unranged: dict[str, str] = field(default_factory=dict)  # see intervals.unranged_sources


def reduce_family(decl: ast.FamilyDecl, ctx: FamilyContext) -> FamilyDef | None:
    if decl.kind not in KINDS:
        hint = did_you_mean(decl.kind, KINDS) or f"family kinds: {', '.join(KINDS)}"
        ctx.out.append(error("E601", f"unknown family kind '{decl.kind}'", decl.kind_span, hint))
        return None
    errors = lambda: sum(d.is_error for d in ctx.out)  # noqa: E731 - warnings keep the family
    before = errors()
    kind = {"perturb": _perturb, "grid": _grid, "set": _set, "sample": _sample}[decl.kind](decl, ctx)
    if kind is None or errors() > before:
        return None
    return FamilyDef(decl.name, kind, decl.span)


def _reward_arg(decl: ast.FamilyDecl, ctx: FamilyContext) -> RewardDef | None:
    """The family's first argument: the name of the reward it varies."""
    first = decl.args[0] if decl.args else None
    if not isinstance(first, ast.Name):
        span = first.span if first is not None else decl.kind_span
        ctx.out.append(
            error("E606", f"{decl.kind}(...) takes a reward name first", span, f"e.g. {_usage(decl.kind)}")
        )
        return None
    if first.id not in ctx.scope.rewards:
        what = ctx.scope.kind_of(first.id)
        if what:
            ctx.out.append(error("E104", f"'{first.id}' is a {what}, not a reward", first.span))
        else:
            ctx.out.append(
                error(
                    "E201", f"unknown reward '{first.id}'", first.span, did_you_mean(first.id, ctx.scope.rewards)
                )
            )
        return None
    return ctx.rewards.get(first.id)


def _usage(kind: str) -> str:
    return {
        "perturb": "perturb(R, loguniform(0.25, 4.0), stratified, size=1024)",
        "grid": "grid(R, p = 0.3 .. 0.7 step 0.05)",
        "set": "set(R1, R2(p=0.5))",
        "sample": "sample(R, p ~ uniform(0.3, 0.7))",
    }[kind]


def _nominal_values(reward: RewardDef, ctx: FamilyContext) -> dict[str, float] | None:
    """Parameter values of the nominal when it is `reward`, else None."""
    if ctx.nominal is None or ctx.nominal.reward != reward.name:
        return None
    values = {n: p.nominal for n, p in ctx.params.items()}
    values.update(ctx.nominal.args)
    return values


def _require_bound(decl, reward: RewardDef, bound: set[str], ctx: FamilyContext) -> None:
    """Every parameter of the reward without a default must be given a value by the family."""
    nominal = _nominal_values(reward, ctx) or {}
    for p in reward.params:
        if p.name not in bound and p.default is None and p.name not in nominal:
            ctx.out.append(
                error(
                    "E405",
                    f"family '{decl.name}' leaves parameter '{p.name}' of '{reward.name}' without a value",
                    decl.span,
                    f"add an axis for '{p.name}' or give it a default",
                )
            )


def _axis_range(name: str, span, reward: RewardDef, ctx: FamilyContext) -> tuple[float, float] | None:
    for p in reward.params:
        if p.name == name:
            return p.low, p.high
    if name in ctx.params:
        return ctx.params[name].low, ctx.params[name].high
    hint = did_you_mean(name, [p.name for p in reward.params] + list(ctx.params))
    ctx.out.append(
        error("E404", f"'{reward.name}' has no parameter '{name}' (nor is it a global param)", span, hint)
    )
    return None


# --- perturb ---------------------------------------------------------------------------------


def _perturb(decl: ast.FamilyDecl, ctx: FamilyContext) -> PerturbFamily | None:
    reward = _reward_arg(decl, ctx)
    if reward is None:
        return None
    dist_call = stratified = size = None
    size_given = False
    for arg in decl.args[1:]:
        if isinstance(arg, ast.Call) and isinstance(arg.func, ast.Name):
            if dist_call is not None:
                ctx.out.append(error("E606", "perturb takes one distribution", arg.span))
            dist_call = dist_call or arg
        elif isinstance(arg, ast.Name) and arg.id == "stratified":
            if stratified is not None:
                ctx.out.append(error("E606", "stratified is given twice", arg.span))
            stratified = arg
        elif isinstance(arg, ast.Keyword) and arg.name == "size":
            if size_given:
                ctx.out.append(error("E606", "size is given twice", arg.span))
            size, size_given = _size(arg, ctx.out), True
        elif isinstance(arg, ast.Keyword):
            ctx.out.append(
                error("E606", f"perturb has no option '{arg.name}'", arg.span, did_you_mean(arg.name, ["size"]))
            )
        else:
            hint = did_you_mean(arg.id, ["stratified"]) if isinstance(arg, ast.Name) else None
            ctx.out.append(
                error("E606", "unexpected perturb argument", arg.span, hint or f"e.g. {_usage('perturb')}")
            )
    if dist_call is None:
        ctx.out.append(error("E606", "perturb needs a distribution", decl.span, f"e.g. {_usage('perturb')}"))
        return None
    dist = _perturb_dist(dist_call, ctx.out)
    if dist is None:
        return None
    kind, low, high, sigma = dist
    if stratified is not None and kind != "loguniform":
        ctx.out.append(error("E606", "stratified applies to loguniform only", stratified.span))
    if kind == "loguniform" and not low <= 1.0 <= high:
        ctx.out.append(
            error(
                "E605",
                f"the nominal (Delta = 1) is outside loguniform({low:g}, {high:g})",
                dist_call.span,
                "the support must contain 1",
            )
        )
    _check_slots(decl, reward, ctx)
    _check_scaled(reward, high, ctx)
    _require_bound(decl, reward, set(), ctx)
    return PerturbFamily(reward.name, kind, low, high, sigma, stratified is not None, size)


def _perturb_dist(call: ast.Call, out: list[Diagnostic]) -> tuple[str, float, float, float] | None:
    """(kind, low, high, sigma) of `loguniform(lo, hi)` or `lognormal(sigma)`."""
    parsed = _distribution_args(call, {"loguniform": 2, "lognormal": 1}, "perturb distribution",
                                "loguniform(lo, hi) or lognormal(sigma)", out)
    if parsed is None:
        return None
    name, values = parsed
    if name == "loguniform":
        low, high = values
        if not 0 < low < high < math.inf:
            out.append(
                error("E604", f"loguniform needs 0 < lo < hi < inf, got ({low:g}, {high:g})", call.span,
                      "a zero-width range perturbs nothing; the nominal is member 0 anyway"
                      if low == high else None)
            )
            return None
        return ("loguniform", low, high, 0.0)
    (sigma,) = values
    if not 0 < sigma < math.inf:
        out.append(error("E604", f"lognormal sigma must be positive, got {sigma:g}", call.span))
        return None
    return ("lognormal", 0.0, math.inf, sigma)


def _distribution_args(call: ast.Call, arity: dict[str, int], what: str, usage: str,
                       out: list[Diagnostic]) -> tuple[str, list[float]] | None:
    """The name and constant arguments of a distribution call such as `uniform(0.3, 0.7)`."""
    name = call.func.id
    if name not in arity:
        out.append(error("E604", f"unknown {what} '{name}'", call.func.span,
                         did_you_mean(name, arity) or usage))
        return None
    if call.kwargs or len(call.args) != arity[name]:
        count = arity[name]
        out.append(error("E604", f"{name} takes {count} number{'s' if count > 1 else ''}", call.span))
        return None
    values = [constant(a, f"{name} argument", out) for a in call.args]
    return None if any(v is None for v in values) else (name, values)


def _size(kw: ast.Keyword, out: list[Diagnostic]) -> int | None:
    value = constant(kw.value, "size", out)
    if value is None:
        return None
    if not (1 <= value <= 10_000_000 and value == int(value)):
        out.append(error("E606", f"size must be a positive integer, got {value:g}", kw.value.span))
        return None
    return int(value)


def _check_slots(decl, reward: RewardDef, ctx: FamilyContext) -> None:
    combo = reward.combination
    if combo is None:
        ctx.out.append(
            error(
                "E602",
                f"perturb needs '{reward.name}' to be sum(w * t, ...) or prod(t ^ e, ...) at its top level",
                reward.expr.span,
                "perturb scales the weights of a sum or the exponents of a prod",
            )
        )
        return
    if combo.kind != "prod":
        return
    for slot in combo.slots:
        if slot.interval[0] < 0:
            ctx.out.append(
                error(
                    "E603",
                    f"perturbed exponent on a value that can be negative (in {fmt(slot.interval)})",
                    slot.body.span,
                    range_hint(slot.body, ctx.unranged,
                               f"family '{decl.name}' makes this exponent non-integer; keep the factor >= 0"),
                )
            )


def _check_scaled(reward: RewardDef, high: float, ctx: FamilyContext) -> None:
    """A perturbed coefficient is a float32 psi slot: w * Delta must fit for every Delta up to
    `high` (lognormal's support is unbounded; its draws are not bounded here)."""
    if reward.combination is None or not math.isfinite(high):
        return
    for slot in reward.combination.slots:
        top = abs(slot.coefficient) * high
        if FLOAT32_MAX < top < math.inf or (top == math.inf and math.isfinite(slot.coefficient)):
            what = "weight" if reward.combination.kind == "sum" else "exponent"
            ctx.out.append(error(
                "E504", f"the perturbed {what} {slot.coefficient:g} reaches {top:g} at Delta = "
                f"{high:g}, which overflows float32", slot.span,
                f"psi is float32 (largest about 3.4e38): rescale the {what}, or narrow the distribution"))


# --- grid ------------------------------------------------------------------------------------


def _grid(decl: ast.FamilyDecl, ctx: FamilyContext) -> GridFamily | None:
    reward = _reward_arg(decl, ctx)
    if reward is None:
        return None
    axes: list[tuple[str, tuple[float, ...]]] = []
    for arg in decl.args[1:]:
        if not isinstance(arg, (ast.AxisRange, ast.AxisList)):
            ctx.out.append(
                error(
                    "E606",
                    "grid axes are `p = a .. b step s` or `p in [v1, v2]`",
                    arg.span,
                    f"e.g. {_usage('grid')}",
                )
            )
            continue
        if arg.name in dict(axes):
            ctx.out.append(error("E406", f"grid axis '{arg.name}' is given twice", arg.span))
            continue
        rng = _axis_range(arg.name, arg.span, reward, ctx)
        values = _axis_values(arg, ctx.out)
        if rng is None or values is None:
            continue
        for v, span in values:
            if not inside(v, rng):
                ctx.out.append(
                    error("E402", f"grid value {arg.name} = {v:g} is outside its range {fmt(rng)}", span)
                )
                break
        repeated = _first_repeat(values)
        if repeated is not None:
            ctx.out.append(warning("W701", f"grid axis '{arg.name}' lists {repeated[0]:g} twice: its "
                                   "members are the same reward", repeated[1], "drop one"))
        axes.append((arg.name, tuple(v for v, _ in values)))
    if len(decl.args) < 2:
        ctx.out.append(error("E606", "grid needs at least one axis", decl.span, f"e.g. {_usage('grid')}"))
    if not axes:
        return None
    total = math.prod(len(v) for _, v in axes)
    if total > MAX_GRID:
        ctx.out.append(error("E407", f"grid has {total} members; at most {MAX_GRID}", decl.span))
    _require_bound(decl, reward, {n for n, _ in axes}, ctx)
    nominal = _nominal_values(reward, ctx)
    if nominal is not None:
        for (name, values), arg in zip(axes, decl.args[1:]):
            v = nominal.get(name)
            if v is not None and not min(values) <= v <= max(values):
                ctx.out.append(
                    error(
                        "E605",
                        f"the nominal {name} = {v:g} is outside the grid [{min(values):g}, {max(values):g}]",
                        arg.span,
                    )
                )
    return GridFamily(reward.name, tuple(axes))


def _first_repeat(values: list[tuple[float, object]]):
    """The first (value, span) whose value came before, or None: one pass, for any axis length."""
    seen = set()
    for v, span in values:
        if v in seen:
            return v, span
        seen.add(v)
    return None


def _axis_values(arg, out: list[Diagnostic]) -> list[tuple[float, object]] | None:
    """The values of a grid axis, each with the span to blame if it is out of range."""
    if isinstance(arg, ast.AxisList):
        if not isinstance(arg.values, ast.Vector) or not arg.values.items:
            out.append(error("E606", f"grid axis '{arg.name}' needs a list [v1, v2, ...]", arg.values.span))
            return None
        values = [(constant(v, f"a value of '{arg.name}'", out), v.span) for v in arg.values.items]
        return None if any(v is None for v, _ in values) else values
    lo = constant(arg.low, f"the start of '{arg.name}'", out)
    hi = constant(arg.high, f"the end of '{arg.name}'", out)
    if arg.step is None:
        out.append(
            error(
                "E403", f"grid axis '{arg.name}' needs a step", arg.span, f"write {arg.name} = a .. b step s"
            )
        )
        return None
    step = constant(arg.step, f"the step of '{arg.name}'", out)
    if lo is None or hi is None or step is None:
        return None
    if not (step > 0 and math.isfinite(step)):
        out.append(error("E403", f"grid step must be positive, got {step:g}", arg.step.span))
        return None
    if not (math.isfinite(lo) and math.isfinite(hi)):
        out.append(error("E107", "grid ends must be finite", arg.span))
        return None
    if lo > hi:
        out.append(error("E401", f"grid axis '{arg.name}' is empty: {lo:g} > {hi:g}", arg.span))
        return None
    count = (hi - lo) / step
    if not count < MAX_GRID:
        out.append(error("E407", f"grid axis '{arg.name}' has more than {MAX_GRID} values", arg.span))
        return None
    n = math.floor(count * (1 + 1e-9)) + 1  # a relative tolerance: 1e-13 .. 1e-12 step 1e-13 is 10
    span = arg.span
    return [(min(float(f"{lo + i * step:.12g}"), hi), span) for i in range(n)]


# --- set -------------------------------------------------------------------------------------


def _set(decl: ast.FamilyDecl, ctx: FamilyContext) -> SetFamily | None:
    members = []
    for arg in decl.args:
        if isinstance(arg, (ast.Keyword, ast.AxisRange, ast.AxisList, ast.AxisSample)):
            ctx.out.append(error("E606", "set(...) lists rewards", arg.span, f"e.g. {_usage('set')}"))
            continue
        member = instance(arg, ctx.scope, ctx.rewards, ctx.params, ctx.out)
        if member is not None:
            members.append(member)
    if not decl.args:
        ctx.out.append(error("E606", "set needs at least one reward", decl.span, f"e.g. {_usage('set')}"))
    _duplicates(decl, members, ctx)
    return SetFamily(tuple(members))


def _duplicates(decl, members: list[RewardInstance], ctx: FamilyContext) -> None:
    """W701 for members that are the same reward: the same reward bound to the same values of the
    parameters it reads (a global param it never reads makes no difference)."""
    seen: dict[tuple, int] = {}
    for i, m in enumerate(members, start=1):
        read = _reads(m.reward, ctx)
        key = (m.reward, tuple(sorted((k, v) for k, v in m.args if k in read)))
        if key in seen:
            ctx.out.append(warning("W701", f"members {seen[key]} and {i} of family '{decl.name}' are "
                                   f"the same reward ({m.label})", m.span,
                                   "drop one, or vary a parameter the reward reads"))
        seen.setdefault(key, i)


def _reads(reward: str, ctx: FamilyContext) -> set[str]:
    """The names a reward reads, through the terms it uses."""
    found, stack = set(), [ctx.rewards[reward].expr]
    while stack:
        for name in names_in(stack.pop()):
            if name not in found:
                found.add(name)
                if name in ctx.scope.terms:
                    stack.append(ctx.scope.terms[name].expr)
    return found


# --- sample ----------------------------------------------------------------------------------


def _sample(decl: ast.FamilyDecl, ctx: FamilyContext) -> SampleFamily | None:
    reward = _reward_arg(decl, ctx)
    if reward is None:
        return None
    axes: list[tuple[str, Distribution]] = []
    nominal = _nominal_values(reward, ctx)
    for arg in decl.args[1:]:
        if not isinstance(arg, ast.AxisSample):
            ctx.out.append(
                error("E606", "sample axes are `p ~ dist(...)`", arg.span, f"e.g. {_usage('sample')}")
            )
            continue
        if arg.name in dict(axes):
            ctx.out.append(error("E406", f"sample axis '{arg.name}' is given twice", arg.span))
            continue
        rng = _axis_range(arg.name, arg.span, reward, ctx)
        dist = _sample_dist(arg.dist, ctx.out)
        if rng is None or dist is None:
            continue
        lo, hi = _support(dist)
        if not (rng[0] <= lo and hi <= rng[1]):
            ctx.out.append(
                error(
                    "E402",
                    f"samples of '{arg.name}' from {_dist_text(dist)} can leave its range {fmt(rng)}",
                    arg.dist.span,
                )
            )
        v = (nominal or {}).get(arg.name)
        if v is not None and not (lo <= v <= hi and not (dist.kind == "lognormal" and v <= 0)):
            ctx.out.append(
                error(
                    "E605",
                    f"the nominal {arg.name} = {v:g} is outside the support of {_dist_text(dist)}",
                    arg.span,
                )
            )
        axes.append((arg.name, dist))
    if len(decl.args) < 2:
        ctx.out.append(error("E606", "sample needs at least one axis", decl.span, f"e.g. {_usage('sample')}"))
    if not axes:
        return None
    _require_bound(decl, reward, {n for n, _ in axes}, ctx)
    return SampleFamily(reward.name, tuple(axes))


def _sample_dist(e, out: list[Diagnostic]) -> Distribution | None:
    if not (isinstance(e, ast.Call) and isinstance(e.func, ast.Name)):
        out.append(error("E604", "expected a distribution, e.g. uniform(0.3, 0.7)", e.span))
        return None
    parsed = _distribution_args(e, SAMPLE_DISTS, "distribution", ", ".join(SAMPLE_DISTS), out)
    if parsed is None:
        return None
    name, (a, b) = parsed
    bad = {
        "uniform": not (math.isfinite(a) and math.isfinite(b) and a < b),
        "loguniform": not (0 < a < b < math.inf),
        "normal": not (math.isfinite(a) and 0 < b < math.inf),
        "lognormal": not (math.isfinite(a) and 0 < b < math.inf),
    }[name]
    if bad:
        need = {
            "uniform": "finite lo < hi",
            "loguniform": "0 < lo < hi < inf",
            "normal": "(mean, std) with std > 0",
            "lognormal": "(mu, sigma) of log(x) with sigma > 0",
        }[name]
        hint = "a single value is a grid axis: p in [v]" if a == b and name in ("uniform", "loguniform") else None
        out.append(error("E604", f"invalid {name}({a:g}, {b:g}): needs {need}", e.span, hint))
        return None
    return Distribution(name, (a, b))


def _support(d: Distribution) -> tuple[float, float]:
    if d.kind in ("uniform", "loguniform"):
        return d.args
    return (-math.inf, math.inf) if d.kind == "normal" else (0.0, math.inf)


def _dist_text(d: Distribution) -> str:
    return f"{d.kind}({', '.join(f'{a:g}' for a in d.args)})"
