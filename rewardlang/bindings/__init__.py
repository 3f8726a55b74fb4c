"""Env bindings: from a spec's `env ...` declaration to the sources its signals may read.

    binding = bind(spec.env)                       # cached per env: loading a model costs ~0.5 s
    binding.source_shape(signal.expr)              # SpecError with the span if it does not exist
    env = binding.make({n: s.expr for n, s in spec.signals.items()}, seed=0)
    obs = env.reset(); step = env.step(action)     # step.signals: every signal after this env step

The source syntax of each env kind is documented in `dmc.py` and `gym.py`. Diagnostics:
E801 unknown env (domain, task or gymnasium id), E802 unknown source, E803 bad index, E804 bad
physics-method call, E805 not a source; the gymnasium wrapper adds E806 (spec written for another
env) and E807 (a vector reward needs a linear spec).
"""

from __future__ import annotations

from rewardlang.bindings.base import Binding, BoundEnv, Step
from rewardlang.bindings.sources import E_UNKNOWN_ENV, fail
from rewardlang.spec import EnvRef

__all__ = ["bind", "Binding", "BoundEnv", "Step"]

_CACHE: dict[tuple[str, tuple[str, ...]], Binding] = {}


def bind(env: EnvRef) -> Binding:
    """The binding of `env`, loaded once per process; SpecError at `env.span` if it is unknown."""
    key = (env.kind, tuple(env.args))
    if key not in _CACHE:
        _CACHE[key] = _load(env)
    return _CACHE[key]


def _load(env: EnvRef) -> Binding:
    if env.kind == "dmc":
        from rewardlang.bindings import dmc

        dmc.check_ref(env.args, env.span)
        return dmc.DmcBinding(*env.args)
    if env.kind == "gym":
        from rewardlang.bindings import gym

        gym.check_ref(env.args, env.span)
        return gym.GymBinding(env.args[0])
    raise fail(E_UNKNOWN_ENV, f"unknown env kind '{env.kind}'", env.span, 'use dmc("domain", "task") or gym("Id-v5")')
