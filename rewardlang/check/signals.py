"""Signal shapes and ranges from the env, when its binding can be loaded.

Without the env library (or without an `env` declaration) signal shapes are unknown and signals
unbounded; the other checks still run. Errors the binding reports (unknown task, unknown source)
become part of the spec's diagnostics.
"""

from __future__ import annotations

import math

from rewardlang import ast
from rewardlang.check.intervals import UNBOUNDED
from rewardlang.check.scope import Scope
from rewardlang.diagnostics import Diagnostic, SpecError
from rewardlang.spec import EnvRef


def _binding(env: EnvRef):
    """The env's binding, or None if the env library cannot be imported."""
    try:
        from rewardlang.bindings import bind
    except ImportError:
        return None
    return bind(env)


def bind_signals(env: EnvRef | None, scope: Scope, out: list[Diagnostic]) -> tuple[dict, dict]:
    """Each signal's shape (None if unknown) and interval."""
    shapes = {name: None for name in scope.signals}
    intervals = {name: UNBOUNDED for name in scope.signals}
    if env is None:
        return shapes, intervals
    try:
        binding = _binding(env)
    except SpecError as err:
        out.extend(err.diagnostics)
        return shapes, intervals
    except ImportError:
        return shapes, intervals
    if binding is None:
        return shapes, intervals
    for name, decl in scope.signals.items():
        try:
            shapes[name] = tuple(int(n) for n in binding.source_shape(decl.expr))
        except SpecError as err:
            out.extend(err.diagnostics)
        if isinstance(decl.expr, ast.Name) and decl.expr.id == "action":
            intervals[name] = _action_interval(binding)
    return shapes, intervals


def _action_interval(binding) -> tuple[float, float]:
    lo, hi = float(min(binding.action_low)), float(max(binding.action_high))
    return (lo if not math.isnan(lo) else -math.inf, hi if not math.isnan(hi) else math.inf)
