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


def bind_signals(env: EnvRef | None, scope: Scope, declared: dict, out: list[Diagnostic], text: str = "",
                 cached: bool = False) -> tuple[dict, dict]:
    """Each signal's shape (None if unknown) and interval; `declared` holds the declared ranges.
    With `cached`, the facts come from `env_facts`' cache where it has them (`text` is the
    spec's source, whose slices name the signals' sources there)."""
    shapes = {name: None for name in scope.signals}
    intervals = {name: declared.get(name, UNBOUNDED) for name in scope.signals}
    if env is None:
        return shapes, intervals
    sources = _sources(env, scope, out, text, cached)
    for name, decl in scope.signals.items():
        if name not in sources:
            continue
        source = sources[name]
        shapes[name] = tuple(int(n) for n in source.shape)
        lo, hi = intervals[name]
        if source.low.size:
            lo, hi = max(lo, float(np.min(source.low))), min(hi, float(np.max(source.high)))
        if name in declared and not _check_declared(name, decl, declared[name], source, env, out):
            continue
        intervals[name] = _finite_or_open(lo, hi)
    return shapes, intervals


def _finite_or_open(lo: float, hi: float) -> tuple[float, float]:
    return (lo if not math.isnan(lo) else -math.inf, hi if not math.isnan(hi) else math.inf)


def _sources(env: EnvRef, scope: Scope, out: list[Diagnostic], text: str, cached: bool) -> dict:
    """name -> the facts (shape, low, high) of each signal that binds; the binding's diagnostics
    for those that do not go to `out`. With `cached`, only signals the cache lacks bind the env."""
    from rewardlang.check import env_facts

    keys = {name: text[d.expr.span.start:d.expr.span.end] for name, d in scope.signals.items()}
    entry = env_facts.read(env.kind, tuple(env.args)) if cached and text else None  # None: the env unseen
    known = entry or {}
    found = {name: known[key] for name, key in keys.items() if key in known}
    if entry is not None and len(found) == len(keys):
        return found
    try:
        binding = _binding(env)
    except SpecError as err:
        out.extend(err.diagnostics)
        return found
    except ImportError:
        return found
    if binding is None:
        return found
    for name, decl in scope.signals.items():
        if name in found:
            continue
        try:
            source = binding.source(decl.expr)
        except SpecError as err:
            out.extend(err.diagnostics)
            continue
        found[name] = source
        known[keys[name]] = env_facts.Facts(source.shape, source.low, source.high)
    if cached and text:
        env_facts.write(env.kind, tuple(env.args), known)
    return found


def _check_declared(name: str, decl, declared: tuple, source, ref: EnvRef, out: list[Diagnostic]) -> bool:
    """A declared range must meet every element's known range, else no value can satisfy it."""
    lo, hi = declared
    disjoint = (source.high < lo) | (source.low > hi)
    if not np.any(disjoint):
        return True
    env = f"{ref.kind}({', '.join(repr(a) for a in ref.args)})"
    i = int(np.argmax(disjoint.ravel()))
    known = (float(source.low.ravel()[i]), float(source.high.ravel()[i]))
    where = f" (entry {i})" if source.shape else ""
    out.append(error(E_RANGE_CONTRADICTS_ENV,
                     f"signal '{name}' is declared in {fmt(declared)}, but {env} guarantees it lies in "
                     f"{fmt(known)}{where}", decl.range.span,
                     f"declare a range that meets {fmt(known)}, or drop it to use the env's"))
    return False
