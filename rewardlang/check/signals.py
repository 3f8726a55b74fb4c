"""Signal shapes and ranges from the env, when its binding can be loaded.

Without the env library (or without an `env` declaration) signal shapes are unknown and signals
unbounded; the other checks still run. Errors the binding reports (unknown task, unknown source)
become part of the spec's diagnostics. A signal's interval is the hull of the per-element ranges
the binding knows as facts (a bounded action, a rotation-matrix entry), narrowed by the range the
spec declares (both hold); a declared range that no value the env can produce satisfies is an
error at the declaration.
"""

from __future__ import annotations

import math

import numpy as np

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


def bind_signals(env: EnvRef | None, scope: Scope, declared: dict, out: list[Diagnostic]) -> tuple[dict, dict]:
    """Each signal's shape (None if unknown) and interval; `declared` holds the declared ranges."""
    shapes = {name: None for name in scope.signals}
    intervals = {name: declared.get(name, UNBOUNDED) for name in scope.signals}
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
        lo, hi = intervals[name]
        if source.low.size:
            lo, hi = max(lo, float(np.min(source.low))), min(hi, float(np.max(source.high)))
        if name in declared and not _check_declared(name, decl, declared[name], source, binding, out):
            continue
        intervals[name] = _finite_or_open(lo, hi)
    return shapes, intervals


def _finite_or_open(lo: float, hi: float) -> tuple[float, float]:
    return (lo if not math.isnan(lo) else -math.inf, hi if not math.isnan(hi) else math.inf)


def _check_declared(name: str, decl, declared: tuple, source, binding, out: list[Diagnostic]) -> bool:
    """A declared range must meet every element's known range, else no value can satisfy it."""
    lo, hi = declared
    disjoint = (source.high < lo) | (source.low > hi)
    if not np.any(disjoint):
        return True
    env = f"{binding.kind}('{binding.id}')"
    i = int(np.argmax(disjoint.ravel()))
    known = (float(source.low.ravel()[i]), float(source.high.ravel()[i]))
    where = f" (entry {i})" if source.shape else ""
    out.append(error(E_RANGE_CONTRADICTS_ENV,
                     f"signal '{name}' is declared in {fmt(declared)}, but {env} guarantees it lies in "
                     f"{fmt(known)}{where}", decl.range.span,
                     f"declare a range that meets {fmt(known)}, or drop it to use the env's"))
    return False
