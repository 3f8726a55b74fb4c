"""Static checks: a parsed `ast.Module` -> a checked `spec.Spec`, or a `SpecError`.

The stages run in order and stop after the first stage that finds errors, because each relies on
the one before: names (every name means something) together with the declarations themselves
(env, ranges, defaults); types, shapes and intervals (per definition, in dependency order); then
the nominal and the families. All diagnostics of a stage are reported together.
"""

from __future__ import annotations

from rewardlang import ast
from rewardlang.check import declarations
from rewardlang.check.families import FamilyContext, reduce_family, slots
from rewardlang.check.intervals import IntervalChecker, unranged_sources
from rewardlang.check.names import cycles, resolve, unused
from rewardlang.check.scope import Scope, collect
from rewardlang.check.shapes import ShapeChecker, check_reward_scalar
from rewardlang.check.signals import bind_signals
from rewardlang.diagnostics import Diagnostic, SpecError
from rewardlang.spec import RewardDef, SignalDef, Spec, TermDef


def check(module: ast.Module, source: str, path: str, cached_env: bool = False) -> Spec:
    """`cached_env`: the env's facts from the cache where it has them (`check.env_facts`)."""
    out: list[Diagnostic] = []
    scope, found = collect(module)
    out += found
    deps, found = resolve(scope)
    out += found
    out += cycles(scope, deps)
    env = declarations.env_ref(scope, out)
    params = declarations.param_defs(scope, out)
    declared = declarations.signal_ranges(scope, out)
    reward_params = {name: declarations.reward_param_defs(d, out) for name, d in scope.rewards.items()}
    _stop(out, source)

    signal_shapes, signal_intervals = bind_signals(env, scope, declared, out, source, cached_env)
    ranges = {n: (p.low, p.high) for n, p in params.items()}
    shapes: dict = {n: () for n in params} | signal_shapes
    intervals: dict = dict(ranges) | signal_intervals
    unranged = unranged_sources(scope, deps, intervals)
    terms = {}
    for name in _term_order(scope, deps):
        terms[name] = _term(scope.terms[name], shapes, intervals, ranges, unranged, out)
    rewards = {
        name: _reward(decl, reward_params[name], shapes, intervals, ranges, unranged, out)
        for name, decl in scope.rewards.items()
    }
    _stop(out, source)

    nominal = declarations.nominal(scope, rewards, params, path, out)
    ctx = FamilyContext(scope, rewards, params, nominal, out, unranged)
    families = {}
    for name, decl in scope.families.items():
        fam = reduce_family(decl, ctx)
        if fam is not None:
            families[name] = fam
    out += unused(scope, deps, _used_by_families(scope, nominal))
    _stop(out, source)

    signals = {
        n: SignalDef(n, d.expr, signal_shapes.get(n), d.span, declared.get(n), signal_intervals[n])
        for n, d in scope.signals.items()
    }
    return Spec(
        path=path,
        source=source,
        env=env,
        signals=signals,
        terms=terms,
        params=params,
        rewards=rewards,
        nominal=nominal,
        families=families,
        warnings=tuple(sorted(out, key=lambda d: (d.span.line, d.span.col))),
        nominal_custom=bool(scope.nominals) and scope.nominals[0].custom,
    )


def _term(decl: ast.TermDecl, shapes: dict, intervals: dict, ranges: dict, unranged: dict,
          out: list) -> TermDef:
    """Check a term; record its shape and interval for the terms and rewards that use it."""
    shapes[decl.name] = ShapeChecker(shapes, ranges, out).shape(decl.expr)
    quiet_shapes = ShapeChecker(shapes, ranges, [])
    intervals[decl.name] = IntervalChecker(intervals, quiet_shapes, out, unranged).interval(decl.expr)
    return TermDef(decl.name, decl.expr, shapes[decl.name], intervals[decl.name], decl.span)


def _reward(
    decl: ast.RewardDecl, params: tuple, shapes: dict, intervals: dict, ranges: dict, unranged: dict,
    out: list
) -> RewardDef:
    """Check a reward in the scope of its own parameters: a scalar, with its interval and slots."""
    ranges = ranges | {p.name: (p.low, p.high) for p in params}
    shapes = shapes | {p.name: () for p in params}
    intervals = intervals | {p.name: (p.low, p.high) for p in params}
    check_reward_scalar(decl.name, decl.expr, ShapeChecker(shapes, ranges, out), out)
    quiet_shapes = ShapeChecker(shapes, ranges, [])
    interval = IntervalChecker(intervals, quiet_shapes, out, unranged).interval(decl.expr)
    combination = slots(decl.expr, IntervalChecker(intervals, quiet_shapes, []).interval, quiet_shapes.shape)
    return RewardDef(decl.name, params, decl.expr, interval, decl.span, combination)


def _stop(out: list[Diagnostic], source: str) -> None:
    if any(d.is_error for d in out):
        raise SpecError(out, source)


def _term_order(scope: Scope, deps: dict[str, set[str]]) -> list[str]:
    """Terms so that each comes after the terms it uses (the graph is acyclic by now)."""
    order, done = [], set()
    for root in scope.terms:
        stack = [(root, False)]
        while stack:
            name, expanded = stack.pop()
            if name in done:
                continue
            if expanded:
                done.add(name)
                order.append(name)
                continue
            stack.append((name, True))
            stack.extend((d, False) for d in sorted(deps.get(name, ())) if d in scope.terms and d not in done)
    return order


def _used_by_families(scope: Scope, nominal) -> set[str]:
    """Rewards and params that the nominal and the families refer to."""
    used = set()
    if nominal is not None:
        used.add(nominal.reward)
        used.update(n for n, _ in nominal.args)
    for decl in scope.families.values():
        for arg in decl.args:
            if isinstance(arg, (ast.AxisRange, ast.AxisList, ast.AxisSample)):
                used.add(arg.name)
            elif isinstance(arg, ast.Name):
                used.add(arg.id)
            elif isinstance(arg, ast.Call) and isinstance(arg.func, ast.Name):
                used.add(arg.func.id)
                used.update(kw.name for kw in arg.kwargs)
    return used


__all__ = ["check"]
