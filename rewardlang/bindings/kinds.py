"""The env kinds a spec can declare, registered once: the roots of their sources and their loader.

Everything that needs to know an env kind (the checker's `env` line and name resolution, the
binding itself) asks this registry. It imports no env library: a binding module (and with it
dm_control or gymnasium) is imported only when an env of its kind is bound.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass


@dataclass(frozen=True)
class EnvKind:
    name: str
    fields: tuple[str, ...]  # the strings `env <name>(...)` takes
    module: str  # the binding module: `check_ref(args, span)` and `BINDING(*args, span=span)`
    roots: tuple[str, ...]  # the names a signal's source may start with
    example: str


KINDS = {kind.name: kind for kind in (
    EnvKind("dmc", ("domain", "task"), "rewardlang.bindings.dmc",
            ("physics", "sensor", "body", "qpos", "qvel", "control", "action", "obs", "next_obs"),
            'dmc("hopper", "hop")'),
    EnvKind("gym", ("id",), "rewardlang.bindings.gym",
            ("info", "data", "unwrapped", "state", "action", "obs", "next_obs"), 'gym("Hopper-v5")'),
)}


def source_roots(kind: str | None = None) -> frozenset[str]:
    """The roots of `kind`'s sources; of every kind when it is unknown (no or a bad env line)."""
    if kind in KINDS:
        return frozenset(KINDS[kind].roots)
    return frozenset(root for k in KINDS.values() for root in k.roots)


def binding_module(kind: str):
    return importlib.import_module(KINDS[kind].module)
