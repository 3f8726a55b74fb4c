"""Signal shapes and ranges from the env, when its binding can be loaded.

Without the env library (or without an `env` declaration) signal shapes are unknown and signals
unbounded; the other checks still run. Errors the binding reports (unknown task, unknown source)
become part of the spec's diagnostics. A signal's interval is the hull of the per-element ranges
the binding knows as facts (a bounded action, a rotation-matrix entry); a declared range that no
value the env can produce satisfies is an error at the declaration.
"""

from __future__ import annotations

import math

import numpy as np

from rewardlang.check.declarations import number_range
from rewardlang.check.intervals import UNBOUNDED, fmt
from rewardlang.check.scope import Scope
from rewardlang.diagnostics import Diagnostic, SpecError, error
from rewardlang.spec import EnvRef

E_RANGE_CONTRADICTS_ENV = "E809"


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
            source = binding.source(decl.expr)
        except SpecError as err:
            out.extend(err.diagnostics)
            continue
        shapes[name] = tuple(int(n) for n in source.shape)
        if source.low.size:
            intervals[name] = _finite_or_open(float(np.min(source.low)), float(np.max(source.high)))
        if decl.range is not None:
            _check_declared(name, decl, source, f"{binding.kind}('{binding.id}')", out)
    return shapes, intervals


def _finite_or_open(lo: float, hi: float) -> tuple[float, float]:
    return (lo if not math.isnan(lo) else -math.inf, hi if not math.isnan(hi) else math.inf)


def _check_declared(name: str, decl, source, env: str, out: list[Diagnostic]) -> None:
    """A declared range must meet every element's known range: else no value can satisfy it."""
    declared = number_range(decl.range, f"signal '{name}'", [])
    if declared is None:
        return
    lo, hi = declared
    disjoint = (source.high < lo) | (source.low > hi)
    if not np.any(disjoint):
        return
    i = int(np.argmax(disjoint.ravel()))
    known = (float(source.low.ravel()[i]), float(source.high.ravel()[i]))
    where = f" (entry {i})" if source.shape else ""
    out.append(error(E_RANGE_CONTRADICTS_ENV,
                     f"signal '{name}' is declared in {fmt(declared)}, but {env} guarantees it lies in "
                     f"{fmt(known)}{where}", decl.range.span,
                     f"declare a range that meets {fmt(known)}, or drop it to use the env's"))
