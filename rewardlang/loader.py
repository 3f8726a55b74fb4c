"""`load` / `loads`: a `.rew` file or string -> a checked `Spec` (or a `SpecError`).

Parsing and checking run through `rewardlang.deep`, so long chains and wide calls do not meet
Python's recursion limit; a tree too deep even for that is an E004 diagnostic.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from rewardlang import deep
from rewardlang.ast import Span
from rewardlang.check import check
from rewardlang.check.declarations import instance
from rewardlang.check.scope import collect
from rewardlang.diagnostics import SpecError, error, warning
from rewardlang.parser import parse, parse_reward_instance, point
from rewardlang.spec import RewardInstance, SetFamily, Spec


def loads(text: str, path: str = "<string>") -> Spec:
    """Parse and check spec source text; `path` names it in diagnostics."""
    return deep.run(_loads, text, path)


def _loads(text: str, path: str) -> Spec:
    try:
        spec = check(parse(text, path), text, path)
    except RecursionError:
        raise SpecError(
            [error("E004", "the spec is nested too deeply to check", Span(path, 1, 1, 1, 2, 0, 1))], text
        ) from None
    found = list(identical_members(spec))
    if not found:
        return spec
    warnings = sorted(spec.warnings + tuple(found), key=lambda d: (d.span.line, d.span.col))
    return dataclasses.replace(spec, warnings=tuple(warnings))


def identical_members(spec: Spec):
    """W701 for members of a `set` that are the same reward instance, at the repeated member.
    (`compile` also finds members that differ only in parameters their reward never reads.)"""
    for fam in spec.families.values():
        if not isinstance(fam.kind, SetFamily):
            continue
        seen: dict[tuple, int] = {}
        for i, member in enumerate(fam.kind.members, start=1):
            key = (member.reward, tuple(sorted(member.args)))
            if key in seen:
                first = fam.kind.members[seen[key] - 1]
                yield warning("W701", f"members {seen[key]} ({instance_label(first)}) and {i} "
                              f"({instance_label(member)}) of family '{fam.name}' are the same reward",
                              member.span, "drop one, or vary a parameter the reward actually reads")
            seen.setdefault(key, i)


def instance_label(inst: RewardInstance) -> str:
    """`stand_at(h=0.5)`: how family members are named in diagnostics and summaries."""
    args = ", ".join(f"{k}={v:.4g}" for k, v in inst.args)
    return f"{inst.reward}({args})" if args else inst.reward


def load(path: str | Path) -> Spec:
    """Parse and check a `.rew` file."""
    data = Path(path).read_bytes()
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        before = data[: exc.start].decode("utf-8")
        span = point(str(path), before, len(before))
        raise SpecError([error("E001", "the file is not valid UTF-8", span)]) from None
    return loads(text, str(path))


def reward_instance(spec: Spec, text: str, path: str = "<reward>") -> RewardInstance:
    """`text` (e.g. "stand_at(h=0.5)") as a reward instance of `spec`, checked as its `nominal`
    would be: a known reward (else "did you mean"), its parameters bound and in range."""
    expr = parse_reward_instance(text, path)
    scope, _ = collect(parse(spec.source, spec.path))
    out: list = []
    found = instance(expr, scope, spec.rewards, spec.params, out)
    if found is None:
        raise SpecError(out, text)
    return found
