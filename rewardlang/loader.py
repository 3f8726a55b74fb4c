"""`load` / `loads`: a `.rew` file or string -> a checked `Spec` (or a `SpecError`).

Parsing and checking run through `rewardlang.deep`, so long chains and wide calls do not meet
Python's recursion limit; a tree too deep even for that is an E004 diagnostic.
"""

from __future__ import annotations

from pathlib import Path

from rewardlang import deep
from rewardlang.ast import Span
from rewardlang.check import check
from rewardlang.check.declarations import instance
from rewardlang.check.scope import collect
from rewardlang.diagnostics import SpecError, error
from rewardlang.files import read_bytes
from rewardlang.parser import parse, parse_reward_instance, point
from rewardlang.spec import RewardInstance, Spec


def loads(text: str, path: str = "<string>", cached_env: bool = False) -> Spec:
    """Parse and check spec source text; `path` names it in diagnostics. `cached_env` (what
    `rewardlang check` does): the env's facts from the cache where it has them, as a linter reads
    them (`rewardlang.check.env_facts`); compiling and training read the env itself."""
    return deep.run(_loads, text, path, cached_env)


def _loads(text: str, path: str, cached_env: bool = False) -> Spec:
    try:
        return check(parse(text, path), text, path, cached_env)
    except RecursionError:
        raise SpecError(
            [error("E004", "the spec is nested too deeply to check", Span(path, 1, 1, 1, 2, 0, 1))], text
        ) from None


def load(path: str | Path, cached_env: bool = False) -> Spec:
    """Parse and check a `.rew` file (`cached_env` as for `loads`)."""
    data = read_bytes(path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        before = data[: exc.start].decode("utf-8")
        span = point(str(path), before, len(before))
        raise SpecError([error("E001", "the file is not valid UTF-8", span)]) from None
    return loads(text, str(path), cached_env)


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
