"""Checks of the declarations themselves: env, params with their ranges, reward parameters, and
reward instances (`R` or `R(p=v)`) as the nominal and `set(...)` use them."""

from __future__ import annotations

import math

import numpy as np

from rewardlang import ast
from rewardlang.bindings.kinds import KINDS
from rewardlang.check.scope import Scope
from rewardlang.check.static import NotStatic, evaluate, first_nonfinite, nonfinite_error
from rewardlang.diagnostics import Diagnostic, did_you_mean, error
from rewardlang.spec import EnvRef, ParamDef, RewardInstance, RewardParamDef

ENV_KINDS = {name: kind.fields for name, kind in KINDS.items()}
FLOAT32_MAX = float(np.finfo(np.float32).max)


def constant(e, what: str, out: list[Diagnostic]) -> float | None:
    """The value of a constant expression (`0.5`, `-1`, `2 * pi`), or None after reporting why not."""
    try:
        if isinstance(e, (ast.String, ast.Tuple, ast.Vector)):
            raise NotStatic(e)
        value = evaluate(e)
    except NotStatic as exc:
        out.append(error("E107", f"{what} must be a constant number", exc.node.span))
        return None
    bad = first_nonfinite(e)
    if bad is not None:
        code, message, hint = nonfinite_error(*bad, what=what)
        out.append(error(code, message, bad[0].span, hint))
        return None
    if math.isnan(value):
        out.append(error("E107", f"{what} is not a number", e.span))
        return None
    return value


def number_range(e, what: str, out: list[Diagnostic]) -> tuple[float, float] | None:
    """A `[lo, hi]` range of constants with lo <= hi."""
    if not isinstance(e, ast.Vector) or len(e.items) != 2:
        out.append(error("E106", f"the range of {what} must be [lo, hi]", e.span, "e.g. in [0.0, 1.0]"))
        return None
    lo = constant(e.items[0], f"the lower bound of {what}", out)
    hi = constant(e.items[1], f"the upper bound of {what}", out)
    if lo is None or hi is None:
        return None
    if lo > hi:
        out.append(error("E401", f"the range of {what} is empty: {lo:g} > {hi:g}", e.span, "write [lo, hi]"))
        return None
    return lo, hi


def psi_number(value: float, what: str, span, out: list[Diagnostic]) -> bool:
    """Parameter values travel in the float32 psi vector: they must be finite there."""
    if abs(value) <= FLOAT32_MAX:
        return True
    out.append(error("E108", f"{what} = {value:g} is not a finite float32", span,
                     "parameters are stored as float32 (|x| <= 3.4e38); use a smaller range"))
    return False


def param_range(e, what: str, out: list[Diagnostic]) -> tuple[float, float] | None:
    """A parameter's range: a `[lo, hi]` range whose ends are finite float32 numbers."""
    rng = number_range(e, what, out)
    if rng is None:
        return None
    ok = [psi_number(v, f"the {end} of {what}", item.span, out)
          for v, end, item in zip(rng, ("lower bound", "upper bound"), e.items)]
    return rng if all(ok) else None


def inside(value: float, rng: tuple[float, float]) -> bool:
    return rng[0] <= value <= rng[1]


def env_ref(scope: Scope, out: list[Diagnostic]) -> EnvRef | None:
    for extra in scope.envs[1:]:
        out.append(error("E101", "a spec has one env declaration", extra.span, "remove this one"))
    if not scope.envs:
        return None
    decl = scope.envs[0]
    t = decl.target
    usage = 'write env dmc("domain", "task") or env gym("Name-v5")'
    if not (isinstance(t, ast.Call) and isinstance(t.func, ast.Name)):
        out.append(error("E101", "malformed env declaration", t.span, usage))
        return None
    fields = ENV_KINDS.get(t.func.id)
    if fields is None:
        out.append(
            error(
                "E101", f"unknown env kind '{t.func.id}'", t.func.span, did_you_mean(t.func.id, ENV_KINDS) or usage
            )
        )
        return None
    if t.kwargs or len(t.args) != len(fields) or not all(isinstance(a, ast.String) for a in t.args):
        wanted = ", ".join(f'"{f}"' for f in fields)
        out.append(
            error("E101", f"{t.func.id}(...) takes {len(fields)} string(s)", t.span, f"{t.func.id}({wanted})")
        )
        return None
    return EnvRef(t.func.id, tuple(a.value for a in t.args), decl.span)


def signal_ranges(scope: Scope, out: list[Diagnostic]) -> dict[str, tuple[float, float]]:
    """Declared signal ranges (`signal s = source in [lo, hi]`): facts the env guarantees."""
    ranges = {}
    for name, decl in scope.signals.items():
        if decl.range is not None:
            rng = number_range(decl.range, f"signal '{name}'", out)
            if rng is not None:
                ranges[name] = rng
    return ranges


def param_defs(scope: Scope, out: list[Diagnostic]) -> dict[str, ParamDef]:
    params = {}
    for decl in scope.params.values():
        rng = param_range(decl.range, f"param '{decl.name}'", out)
        nominal = constant(decl.value, f"the value of param '{decl.name}'", out)
        if rng is None or nominal is None:
            continue
        if not inside(nominal, rng):
            out.append(
                error(
                    "E402",
                    f"param '{decl.name}' = {nominal:g} is outside its range [{rng[0]:g}, {rng[1]:g}]",
                    decl.value.span,
                )
            )
            continue
        params[decl.name] = ParamDef(decl.name, nominal, rng[0], rng[1], decl.span)
    return params


def reward_param_defs(decl: ast.RewardDecl, out: list[Diagnostic]) -> tuple[RewardParamDef, ...] | None:
    """The reward's typed parameters, or None if any is invalid."""
    defs, ok = [], True
    for p in decl.params:
        what = f"parameter '{p.name}' of reward '{decl.name}'"
        if p.type != "real":
            out.append(
                error("E105", f"unknown parameter type '{p.type}'", p.type_span, "parameters are `real`")
            )
            ok = False
        rng = param_range(p.range, what, out)
        default = None if p.default is None else constant(p.default, f"the default of {what}", out)
        if rng is None or (p.default is not None and default is None):
            ok = False
            continue
        if default is not None and not inside(default, rng):
            out.append(
                error(
                    "E402",
                    f"default {default:g} of {what} is outside its range [{rng[0]:g}, {rng[1]:g}]",
                    p.default.span,
                )
            )
            ok = False
        defs.append(RewardParamDef(p.name, rng[0], rng[1], default, p.span))
    return tuple(defs) if ok else None


def instance(
    e,
    scope: Scope,
    rewards: dict,
    params: dict[str, ParamDef],
    out: list[Diagnostic],
) -> RewardInstance | None:
    """A reward with every parameter bound: explicit arguments first, then defaults.

    Arguments may also override global params; those not given keep their nominal value.
    """
    call = e if isinstance(e, ast.Call) else None
    head = call.func if call else e
    if not isinstance(head, ast.Name):
        out.append(error("E104", "expected a reward, e.g. `hop` or `stand_at(h=0.5)`", e.span))
        return None
    name = head.id
    if name not in scope.rewards:
        if scope.kind_of(name):
            out.append(error("E104", f"'{name}' is a {scope.kind_of(name)}, not a reward", head.span))
        else:
            out.append(error("E201", f"unknown reward '{name}'", head.span, did_you_mean(name, scope.rewards)))
        return None
    reward = rewards.get(name)
    if reward is None:  # its declaration had errors, already reported
        return None
    own = {p.name: p for p in reward.params}
    bound: dict[str, float] = {}
    ok = True
    pairs = []
    for i, a in enumerate(call.args if call else ()):
        if i >= len(reward.params):
            out.append(error("E303", f"reward '{name}' takes {len(reward.params)} argument(s)", a.span))
            ok = False
            continue
        pairs.append((reward.params[i].name, a, a.span))
    pairs += [(kw.name, kw.value, kw.span) for kw in (call.kwargs if call else ())]
    for pname, value_expr, span in pairs:
        rng = (own[pname].low, own[pname].high) if pname in own else None
        if rng is None and pname in params:
            rng = (params[pname].low, params[pname].high)
        if rng is None:
            hint = did_you_mean(pname, list(own) + list(params))
            out.append(error("E404", f"reward '{name}' has no parameter '{pname}'", span, hint))
            ok = False
            continue
        if pname in bound:
            out.append(error("E406", f"parameter '{pname}' is bound twice", span))
            ok = False
            continue
        value = constant(value_expr, f"the value of '{pname}'", out)
        if value is None:
            ok = False
            continue
        if not inside(value, rng):
            out.append(
                error(
                    "E402",
                    f"{pname} = {value:g} is outside its range [{rng[0]:g}, {rng[1]:g}]",
                    value_expr.span,
                )
            )
            ok = False
        bound[pname] = value
    for p in reward.params:
        if p.name not in bound:
            if p.default is None:
                out.append(
                    error(
                        "E405",
                        f"reward '{name}' needs a value for '{p.name}'",
                        e.span,
                        f"write {name}({p.name}=...)",
                    )
                )
                ok = False
            else:
                bound[p.name] = p.default
    if not ok:
        return None
    order = [p.name for p in reward.params] + [n for n in bound if n not in own]
    return RewardInstance(name, tuple((n, bound[n]) for n in order), e.span)


def nominal(
    scope: Scope, rewards: dict, params: dict, path: str, out: list[Diagnostic]
) -> RewardInstance | None:
    """The `nominal` declaration's reward; a spec with a single reward needs none."""
    for extra in scope.nominals[1:]:
        out.append(error("E103", "a spec has one nominal reward", extra.span, "remove this one"))
    if scope.nominals:
        return instance(scope.nominals[0].reward, scope, rewards, params, out)
    if len(scope.rewards) == 1:
        decl = next(iter(scope.rewards.values()))
        return instance(ast.Name(decl.name, decl.name_span), scope, rewards, params, out)
    if not scope.rewards:
        where = ast.Span(path, 1, 1, 1, 2, 0, 1)
        out.append(error("E102", "the spec declares no reward", where, "add `reward r = ...`"))
    else:
        first = next(iter(scope.rewards.values()))
        out.append(
            error("E102", "several rewards but no nominal", first.name_span, f"add `nominal {first.name}`")
        )
    return None
