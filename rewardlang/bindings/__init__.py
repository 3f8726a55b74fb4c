"""Env bindings: from a spec's `env ...` declaration to the sources its signals may read.

    binding = bind(spec.env)                       # cached per env: loading a model costs ~0.5 s
    binding.source_shape(signal.expr)              # SpecError with the span if it does not exist
    binding.source(signal.expr).low                # the range the env guarantees, per element
    env = binding.make({n: s.expr for n, s in spec.signals.items()}, seed=0)
    obs = env.reset(); step = env.step(action)     # step.signals: every signal after this env step

The env kinds and the roots of their sources are registered in `kinds.py`; the source syntax of each
kind is documented in `dmc.py` and `gym.py`. Diagnostics: E101 no env declared (for what needs an
env), E801 unknown or unsupported env (domain, task or gymnasium id), E802 unknown source, E803 bad
index, E804 bad physics-method call, E805 not a (numeric) source, E808 an env this machine cannot
make; the gymnasium wrapper adds E806 (spec written for another env) and E807 (a vector reward
needs a linear spec).
"""

from __future__ import annotations

from rewardlang.ast import Span
from rewardlang.bindings.base import Binding, BoundEnv, Step
from rewardlang.bindings.kinds import KINDS, binding_module
from rewardlang.bindings.sources import E_UNKNOWN_ENV, fail
from rewardlang.spec import EnvRef

__all__ = ["bind", "Binding", "BoundEnv", "Step"]

E_NO_ENV = "E101"

_CACHE: dict[tuple[str, tuple[str, ...]], Binding] = {}


def bind(env: EnvRef | None, path: str = "<unknown>") -> Binding:
    """The binding of `env`, loaded once per process; SpecError at `env.span` if it is unknown or
    cannot be made here, and at line 1 of `path` if the spec declares no env."""
    if env is None:
        raise fail(E_NO_ENV, "this spec declares no env, and rolling out a reward needs one", Span.unknown(path),
                   'add an env line, e.g. env dmc("hopper", "hop") or env gym("Hopper-v5")')
    key = (env.kind, tuple(env.args))
    if key not in _CACHE:
        _CACHE[key] = _load(env)
    return _CACHE[key]


def _load(env: EnvRef) -> Binding:
    if env.kind not in KINDS:
        examples = " or ".join(k.example for k in KINDS.values())
        raise fail(E_UNKNOWN_ENV, f"unknown env kind '{env.kind}'", env.span, f"use {examples}")
    module = binding_module(env.kind)
    module.check_ref(env.args, env.span)
    return module.BINDING(*env.args, span=env.span)
